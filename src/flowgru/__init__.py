"""flowgru: temporally consistent monocular video depth with flow-guided memory units.

Implements FlowGRU (Eom, Park, Ham, "Temporally Consistent Depth Prediction with Flow-Guided
Memory Units", IEEE T-ITS): a two-stream dilated encoder, a flow refine network, a
flow-guided ConvGRU memory and a decoder, with the paper's losses, evaluation (Eigen metrics
and TDT) and constant-memory streaming inference.
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["FlowGRU", "ModelConfig", "load_model", "__version__"]


def __getattr__(name: str):
    # Lazy so that `import flowgru.data...` does not pay for building the network module.
    if name == "FlowGRU":
        from flowgru.model.network import FlowGRU

        return FlowGRU
    if name == "ModelConfig":
        from flowgru.model.config import ModelConfig

        return ModelConfig
    if name == "load_model":
        from flowgru.weights import load_model

        return load_model
    raise AttributeError(f"module 'flowgru' has no attribute {name!r}")
