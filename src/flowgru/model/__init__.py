"""The FlowGRU network, one module per part of Fig. 2 / Table I."""

from flowgru.model.config import ModelConfig

__all__ = ["FlowGRU", "ModelConfig"]


def __getattr__(name: str):
    # Lazy, so that the command-line parsers can read flowgru.model.config (choices) without
    # loading torch: the CLI sets GOMP_SPINCOUNT before torch starts its thread pool.
    if name == "FlowGRU":
        from flowgru.model.network import FlowGRU

        return FlowGRU
    raise AttributeError(f"module 'flowgru.model' has no attribute {name!r}")
