"""The fast path: what this machine can do, and the inference copy that uses it.

One entry point, :func:`inference_copy`: a copy of a reference :class:`~flowgru.model.FlowGRU`
for inference whose outputs are bit-identical to the model's in float32 and bf16 (fused
oneDNN convolutions, C kernels for the element-wise chains, R3 computed alone, the
standardised frame reused), or with an int8 encoder (:func:`int8_copy`). Everything here asks
:mod:`flowgru.fast.capability` what the CPU or GPU supports; the reference network in
:mod:`flowgru.model` imports nothing from this package.
"""

from flowgru.fast.fuse import inference_copy
from flowgru.fast.int8 import int8_copy

__all__ = ["inference_copy", "int8_copy"]
