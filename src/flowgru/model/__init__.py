"""The FlowGRU network, one module per part of Fig. 2 / Table I."""

from flowgru.model.config import ModelConfig
from flowgru.model.network import FlowGRU

__all__ = ["FlowGRU", "ModelConfig"]
