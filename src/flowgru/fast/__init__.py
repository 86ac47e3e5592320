"""The fast path: what this machine can do, and the inference copy that uses it.

One door, :func:`inference_copy` (:mod:`flowgru.fast.network`): a copy of a reference
:class:`~flowgru.model.FlowGRU` for inference whose depth and state are bit-identical to the
model's (fused oneDNN convolutions, C kernels for the element-wise chains, R3 computed alone,
the standardised frame reused), or with an int8 encoder (:func:`int8_copy`);
:func:`streaming_copy` picks the copy for a precision. Everything here asks
:mod:`flowgru.fast.capability` what the CPU or GPU supports; the reference network in
:mod:`flowgru.model` imports nothing from this package.

The names are imported on first use, so that ``flowgru.fast.capability`` alone stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "inference_copy": "flowgru.fast.network",
    "FastFlowGRU": "flowgru.fast.network",
    "int8_copy": "flowgru.fast.int8",
    "fusion_available": "flowgru.fast.fuse",
}

__all__ = [*_LAZY, "streaming_copy"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'flowgru.fast' has no attribute {name!r}")


def streaming_copy(model, precision: str):
    """The inference copy a stream runs for a resolved ``precision`` (``fp32``, ``bf16`` or
    ``int8``) on the model's device, each computing R3 alone (``extras["flows"]`` =
    [None, None, R3]; depth and state bit-identical: ``tests/fast/test_inference_copy.py``): fp32
    unfused (oneDNN's fused fp32 kernels measured slower); bf16 weights, fused where oneDNN's
    fused bf16 kernels run; int8: the bf16 copy with an int8 RGB encoder stream, calibrated
    here (CPU)."""
    import torch

    from flowgru.fast.fuse import fusion_available
    from flowgru.fast.int8 import int8_copy
    from flowgru.fast.network import inference_copy

    if precision == "int8":
        return int8_copy(model)
    if precision == "bf16":
        device = next(model.parameters()).device
        return inference_copy(model, torch.bfloat16, fuse=fusion_available(device))
    return inference_copy(model, torch.float32, fuse=False)
