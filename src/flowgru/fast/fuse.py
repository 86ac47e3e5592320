"""The fused modules of the inference copy: weights cast once, conv + ReLU fused by oneDNN.

Costs of the eager bf16 step that the copy removes without changing a single output value:

* **weight casts**: under autocast every convolution casts its float32 weight to bfloat16 again
  on every frame (autocast's cache lives only inside one ``with`` block). Casting the weights
  of the copy once gives the same bfloat16 values, so the outputs are bit-identical.
* **small gate convolutions**: the memory's three x-path convs (eqs. 2-4) run as one conv
  with their output channels stacked, its two h̄-path convs of eqs. 2-3 as another
  (:class:`FusedGates`): each output channel is the same dot product, in fewer, larger calls.
* **separate ReLUs**: ``relu(round_bf16(conv))`` = ``round_bf16(relu(conv))`` (rounding is
  monotone and keeps the sign), so oneDNN's conv with a ReLU post-op (the kernel inductor's
  CPU backend calls) gives the same values as the conv followed by an in-place ReLU, one pass
  over each activation less. A float32 input (the standardised frame, h^t for Dconv1a) is cast
  to bf16 first, which is what autocast does for the conv anyway.
* **weight reorders**: oneDNN computes from weights in a blocked layout; given plain weights,
  it reorders them on every call (2-5 % of a conv's time here). Each conv keeps its weight
  reordered for the input size it last saw (:class:`PackedWeight`), and the convs without a
  ReLU (the gates', the refine heads', the depth output) take the same oneDNN call with no
  post-op: the same values.
* **oneDNN's dilated kernel**: where oneDNN runs on AMX, the dilation-16 convs run undilated
  on the 256 sub-grids of every 16th pixel as one batch (:class:`FusedConv`; the same
  products summed in the same order there, 1.1-1.2× on these layers; oneDNN's AVX-512 kernels
  sum them in another order, so the copy keeps the dilated conv on CPUs without AMX).
* **copies of cropped views**: Dconv2b reads Dconv2a's whole output with the rows and columns
  past the frame size zeroed (:class:`FusedDecoder`), which is what its zero padding would
  have read, instead of a cropped view that the conv copied first.
* **the gates' layouts and passes**: the CPU ``grid_sample`` returns an NCHW map, so the
  warped state h̄ of eq. 1 is written channels-last by the confidence product
  (:class:`FusedGates`); r ⊙ h̄ (cast for its conv), eq. 4's pre-activation (widened for the
  tanh) and eq. 5 are one pass each (:mod:`flowgru.fast.native`: the float32 operations and
  bf16 roundings autocast's chain of ops does, in one C loop). ``grid_sample`` shares its work
  between threads by batch entry only, so the state is warped one band of rows per thread
  (:func:`~flowgru.ops.warp.backward_warp_in_bands`; the same samples).
* **R3 alone**: the memory warps with R3 only, so the refine network computes R1 and R2 only
  at the pixels the next scale subsamples, as one stride-2 oneDNN call each
  (:class:`~flowgru.fast.network.FastRefine`); the step's ``extras["flows"]`` are then
  [None, None, R3].
* **small things**: TF 'SAME' padding into kept zero-bordered buffers (no fill per frame, a
  float32 input cast on the way in), one add and one sigmoid for both gates of eqs. 2-3, and
  eq. 4's tanh through float32 (the same bf16 values; the bf16 kernel is 2.3× slower here).

:func:`fuse_modules` puts them into the copy that
:func:`flowgru.fast.network.inference_copy` makes (``fuse=True``); the model passed in is left
as it is (it may go on training). ``tests/fast/test_fuse.py`` checks that the copy's outputs
equal the original's.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from flowgru.fast import capability, native
from flowgru.fast.subsample import check_subsampled, conv_subsampled
from flowgru.model.decoder import Decoder
from flowgru.model.layers import Conv, UpConv, tf_same_padding
from flowgru.model.memory import FlowGuidedMemory, matching_confidence
from flowgru.ops.warp import backward_warp, backward_warp_in_bands

_LAST = torch.channels_last


def fusion_available(device: torch.device) -> bool:
    """The model runs on the CPU and oneDNN's fused bf16 convolutions work on it
    (:func:`flowgru.fast.capability.bf16_fusion`)."""
    return device.type == "cpu" and capability.bf16_fusion()


def onednn_uses_amx() -> bool:
    """oneDNN runs bf16 convs on AMX tiles here (:func:`flowgru.fast.capability.onednn_amx`)."""
    return capability.onednn_amx()


def _autocast_input_dtype(x: torch.Tensor, weight: torch.Tensor) -> torch.dtype:
    """The weight's dtype where autocast would cast ``x`` to it for this conv anyway (a
    float32 input, autocast on in the weight's dtype), else ``x``'s own: casting first gives
    the same values, and the fused kernel then applies. Padding zeros and the rounding
    commute, so casting while padding is exact."""
    kind = x.device.type
    if (
        x.dtype == torch.float32
        and weight.dtype != torch.float32
        and torch.is_autocast_enabled(kind)
        and torch.get_autocast_dtype(kind) == weight.dtype
    ):
        return weight.dtype
    return x.dtype


class PadBuffer:
    """Zero padding into a buffer kept from frame to frame: only its inside is written (cast
    to ``dtype`` on the way), so its zero border is filled once (``F.pad`` fills a new tensor
    per call), and again when the input's size changes (two sizes can pad to one shape, at
    other offsets). The buffer takes the input's memory format; it is not module state."""

    def __init__(self) -> None:
        self.buffer: torch.Tensor | None = None  # zero border, the input copied inside
        self._key: tuple | None = None  # what the border was made for

    def pad(
        self, x: torch.Tensor, pads: tuple[int, int, int, int], dtype: torch.dtype | None = None
    ) -> torch.Tensor:
        """``x`` padded by ``pads`` = (left, right, top, bottom) zero columns and rows."""
        dtype = x.dtype if dtype is None else dtype
        h, w = x.shape[-2:]
        left, right, top, bottom = pads
        last = x.is_contiguous(memory_format=torch.channels_last)
        fmt = torch.channels_last if last else torch.contiguous_format
        key = (tuple(x.shape), pads, dtype, fmt, x.device)
        if self.buffer is None or key != self._key:
            shape = (*x.shape[:2], h + top + bottom, w + left + right)
            buffer = torch.empty(shape, dtype=dtype, device=x.device, memory_format=fmt)
            self.buffer, self._key = buffer.zero_(), key
        self.buffer[..., top : top + h, left : left + w].copy_(x)
        return self.buffer


class SamePadBuffer(PadBuffer):
    """TF 'SAME' padding (:func:`~flowgru.model.layers.tf_same_padding`) into a kept buffer."""

    def __init__(self, kernel: int, stride: int, dilation: int) -> None:
        super().__init__()
        self.kernel, self.stride, self.dilation = kernel, stride, dilation

    def __call__(self, x: torch.Tensor, dtype: torch.dtype | None = None) -> torch.Tensor:
        h, w = x.shape[-2:]
        pads = tf_same_padding(h, w, self.kernel, self.stride, self.dilation)
        return self.pad(x, pads, dtype)


class PackedWeight:
    """A conv's weight in oneDNN's blocked layout for one input size, made on first use and
    kept until the input size or the weight changes: oneDNN reorders a plain weight on every
    call otherwise. A weight change is seen by its storage and its version counter, so an
    in-place change through ``.data`` (which bypasses the counter) or of an inference tensor
    (which has none) is not: the inference copy's weights are meant to stay as made. Not
    module state: a deep copy of the module makes its own."""

    def __init__(self, conv: nn.Conv2d | nn.ConvTranspose2d) -> None:
        self.conv = conv
        self._key: tuple | None = None
        self._packed: torch.Tensor | None = None

    def __call__(self, x: torch.Tensor, *layout) -> torch.Tensor:
        """The packed weight for input ``x``; ``layout`` is the op's padding, (output padding
        for a transposed conv,) stride and dilation lists."""
        weight = self.conv.weight
        version = None if torch.is_inference(weight) else weight._version
        key = (tuple(x.shape), version, weight.data_ptr(), *map(tuple, layout))
        if key != self._key:
            groups, size = self.conv.groups, list(x.shape)
            if isinstance(self.conv, nn.ConvTranspose2d):
                pack = torch.ops.mkldnn._reorder_convolution_transpose_weight
            else:
                pack = torch.ops.mkldnn._reorder_convolution_weight
            self._packed, self._key = pack(weight, *layout, groups, size), key
        return self._packed

    def __deepcopy__(self, memo) -> PackedWeight:
        return PackedWeight(copy.deepcopy(self.conv, memo))


def conv_pointwise(
    conv: nn.Conv2d,
    packed: PackedWeight,
    x: torch.Tensor,
    padding: list[int],
    relu: bool,
    dilation: list[int] | None = None,
    stride: list[int] | None = None,
) -> torch.Tensor:
    """``conv`` of ``x`` (same dtype as its weight) with ``padding`` (and ``dilation`` and
    ``stride`` where given, else the conv's), + ReLU if ``relu``, as one oneDNN call on the
    packed weight."""
    stride = list(conv.stride) if stride is None else stride
    dilation = list(conv.dilation) if dilation is None else dilation
    return torch.ops.mkldnn._convolution_pointwise(
        x,
        packed(x, padding, stride, dilation),
        conv.bias,
        padding,
        stride,
        dilation,
        conv.groups,
        "relu" if relu else "none",
        [None] if relu else [],
        "",
    )


# The dilation from which FusedConv runs a conv undilated on sub-grids: from 16 it is faster
# (the encoder's 128→128 d16: 4.27 → 3.55 ms, 128→256 d16: 6.66 → 5.96 ms); d = 2, 4, 8 run
# 1.5-1.9× slower that way (docs/performance_history.md, run K).
SPACE_TO_BATCH_DILATION = 16


def space_to_batch(x: torch.Tensor, d: int) -> torch.Tensor:
    """N×C×H×W channels-last (H, W multiples of ``d``) → its d² sub-grids of every d-th pixel
    (row offset i, column offset j at batch index (n·d + i)·d + j), channels-last."""
    n, c, h, w = x.shape
    grid = x.permute(0, 2, 3, 1).reshape(n, h // d, d, w // d, d, c)
    batch = grid.permute(0, 2, 4, 1, 3, 5).reshape(n * d * d, h // d, w // d, c)
    return batch.permute(0, 3, 1, 2)


def batch_to_space(y: torch.Tensor, d: int) -> torch.Tensor:
    """The inverse of :func:`space_to_batch`."""
    nd, c, h, w = y.shape
    n = nd // (d * d)
    grid = y.permute(0, 2, 3, 1).reshape(n, d, d, h, w, c)
    space = grid.permute(0, 3, 1, 4, 2, 5).reshape(n, h * d, w * d, c)
    return space.permute(0, 3, 1, 2)


class PointwiseConv(nn.Module):
    """An ``nn.Conv2d`` (symmetric padding, no activation) as one oneDNN call on a packed
    weight; a float32 input under autocast is cast first, as autocast would."""

    def __init__(self, conv: nn.Conv2d) -> None:
        super().__init__()
        self.conv = conv
        self._packed = PackedWeight(conv)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        conv = self.conv
        x = x.to(_autocast_input_dtype(x, conv.weight))
        if x.dtype != conv.weight.dtype or not isinstance(conv.padding, tuple):
            return conv(x)
        return conv_pointwise(conv, self._packed, x, list(conv.padding), relu=False)


class FusedConv(nn.Module):
    """A :class:`~flowgru.model.layers.Conv` as one oneDNN call: conv + ReLU (or the conv
    alone for a linear layer) on a packed weight.

    A float32 input under autocast (the first conv of a stream sees the standardised frame)
    is cast first, as autocast would; any other dtype mismatch falls back to the plain conv.
    Where oneDNN runs on AMX, a stride-1 conv dilated by ``d`` ≥
    :data:`SPACE_TO_BATCH_DILATION` (the encoder's Econv6a and Econv7a, d = 16) runs undilated
    on the d² sub-grids of every d-th pixel, batched (:func:`space_to_batch`; the map
    zero-padded to multiples of d first, which is what its zero padding reads there). Each
    output is the same sum of the same products, and oneDNN's AMX kernel adds them in the same
    order (bit-identical, tested); its AVX-512 kernels do not (2-360 values of a map differ).
    """

    def __init__(self, layer: Conv) -> None:
        super().__init__()
        self.conv = layer.conv
        self.relu = layer.relu
        self.same_padding = layer.same_padding
        k, s, d = self.conv.kernel_size[0], self.conv.stride[0], self.conv.dilation[0]
        self._pad = SamePadBuffer(k, s, d)
        self._packed = PackedWeight(self.conv)
        padding = self.conv.padding
        self.undilated = (
            onednn_uses_amx()
            and s == 1
            and d >= SPACE_TO_BATCH_DILATION
            and self.conv.dilation == (d, d)
            and isinstance(padding, tuple)
            and padding[0] == padding[1]
            and padding[0] % d == 0
            and not self.same_padding
        )
        self._grid = PadBuffer()  # the input zero-padded to multiples of d

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        conv = self.conv
        dtype = _autocast_input_dtype(x, conv.weight)
        x = self._pad(x, dtype) if self.same_padding else x.to(dtype)
        if x.dtype != conv.weight.dtype:
            x = conv(x)
            return F.relu(x, inplace=True) if self.relu else x
        if self.undilated and x.is_contiguous(memory_format=torch.channels_last):
            return self._undilated(x)
        return conv_pointwise(conv, self._packed, x, list(conv.padding), self.relu)

    def subsampled(self, x: torch.Tensor) -> torch.Tensor:
        """:meth:`~flowgru.model.layers.Conv.subsampled`: the output at every 2nd pixel from
        the top-left, as one stride-2 call (the same values: oneDNN sums each output the same
        way, tested)."""
        conv = self.conv
        check_subsampled(conv, self.same_padding)
        x = x.to(_autocast_input_dtype(x, conv.weight))
        if x.dtype != conv.weight.dtype:
            return conv_subsampled(conv, x, self.relu, self.same_padding)
        padding = list(conv.padding)
        # the packed weight follows the stride: a head runs either forward or this, not both
        return conv_pointwise(conv, self._packed, x, padding, self.relu, stride=[2, 2])

    def _undilated(self, x: torch.Tensor) -> torch.Tensor:
        d = self.conv.dilation[0]
        h, w = x.shape[-2:]
        size = (-(-h // d) * d, -(-w // d) * d)
        if size != (h, w):  # zero rows and columns below and right
            x = self._grid.pad(x, (0, size[1] - w, 0, size[0] - h))
        padding = [self.conv.padding[0] // d] * 2
        batch = space_to_batch(x, d)
        y = conv_pointwise(self.conv, self._packed, batch, padding, self.relu, dilation=[1, 1])
        y = batch_to_space(y, d)
        if size != (h, w):
            y = y[..., :h, :w].contiguous(memory_format=torch.channels_last)
        return y


class FusedUpConv(nn.Module):
    """An :class:`~flowgru.model.layers.UpConv` as one oneDNN transposed conv + ReLU call."""

    def __init__(self, layer: UpConv) -> None:
        super().__init__()
        self.layer = layer
        self._packed = PackedWeight(layer.conv)

    def forward(self, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        return self.uncropped(x, size)[..., : size[0], : size[1]]

    def uncropped(self, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        """The output before the crop to ``size``, its rows and columns past ``size`` set to
        zero: a stride-1 conv over it gives, inside ``size``, what it gives over the cropped
        map with zero padding, and reads it without copying a cropped view first."""
        layer = self.layer
        x = x.to(_autocast_input_dtype(x, layer.conv.weight))  # h^t is float32
        if x.dtype != layer.conv.weight.dtype:
            return layer(x, size)
        extra = list(layer.output_padding(x.shape[-2:], size))
        padding, stride, dilation = [layer.padding] * 2, [2, 2], [1, 1]
        y = torch.ops.mkldnn._convolution_transpose_pointwise(
            x,
            self._packed(x, padding, extra, stride, dilation),
            layer.conv.bias,
            padding,
            extra,
            stride,
            dilation,
            1,
            "relu",
            [None],
            "",
        )
        return zero_past(y, size)


def zero_past(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``x`` with its rows from ``size[0]`` and columns from ``size[1]`` on set to zero."""
    x[..., size[0] :, :].zero_()
    x[..., : size[0], size[1] :].zero_()
    return x


class FusedDecoder(nn.Module):
    """The :class:`~flowgru.model.decoder.Decoder` with Dconv2b reading Dconv2a's whole
    output, zeroed past the frame size, instead of a cropped view that each conv would copy
    (a full-resolution copy per frame); the depth is cropped at the end."""

    def __init__(self, decoder: Decoder) -> None:
        super().__init__()
        self.up1, self.up2 = FusedUpConv(decoder.up1), FusedUpConv(decoder.up2)
        self.conv1, self.conv2 = FusedConv(decoder.conv1), FusedConv(decoder.conv2)
        self.output = PointwiseConv(decoder.output)

    def forward(
        self, hidden: torch.Tensor, skips: Sequence[torch.Tensor], size: tuple[int, int]
    ) -> torch.Tensor:
        x = self.up1(hidden, tuple(skips[0].shape[-2:]))
        x = self.conv1(torch.cat([x, *skips], dim=1))
        x = self.conv2(self.up2.uncropped(x, size))  # exact inside size (see uncropped)
        if self.output.conv.kernel_size[0] > 1:  # a wider output conv reads past size too
            x = zero_past(x, size)
        return self.output(x)[..., : size[0], : size[1]]


def _stacked(convs: list[nn.Conv2d]) -> nn.Conv2d:
    """One conv whose output channels are those of ``convs`` in turn (same input, kernel)."""
    first = convs[0]
    bias = first.bias is not None
    out = sum(c.out_channels for c in convs)
    conv = nn.Conv2d(first.in_channels, out, first.kernel_size, padding=first.padding, bias=bias)
    with torch.no_grad():
        conv.weight.copy_(torch.cat([c.weight for c in convs]))
        if bias:
            conv.bias.copy_(torch.cat([c.bias for c in convs]))
    last = first.weight.is_contiguous(memory_format=torch.channels_last)
    fmt = torch.channels_last if last else torch.contiguous_format
    return conv.to(first.weight.device, first.weight.dtype, memory_format=fmt)


class FusedGates(nn.Module):
    """:class:`~flowgru.model.memory.FlowGuidedMemory` with the gates' convolutions stacked:
    the three x-paths (W_xz, W_xr, W_xh̃) as one conv and the two h̄-paths of eqs. 2-3 as
    another, so h̄ is cast to bf16 once and five small convs become two larger ones (each
    output channel is the same dot product). ``align`` is the memory's own."""

    def __init__(self, memory: FlowGuidedMemory) -> None:
        super().__init__()
        self.memory = memory
        self.hidden_channels = memory.hidden_channels
        self.x_paths = PointwiseConv(
            _stacked([memory.x_update, memory.x_reset, memory.x_candidate])
        )
        self.h_paths = PointwiseConv(_stacked([memory.h_update, memory.h_reset]))
        self.h_candidate = PointwiseConv(memory.h_candidate)

    def align(
        self, hidden: torch.Tensor, flow: torch.Tensor, frame: torch.Tensor, prev: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The memory's eqs. 1 and 6 (:meth:`FlowGuidedMemory.align`), h̄ written in the
        state's memory format: the CPU ``grid_sample`` returns NCHW, which the gates' convs
        and products would otherwise read across layouts; the confidence product writes it so,
        with no copy of its own. The state of a single frame on the CPU is warped one band of
        rows per thread (``grid_sample`` splits its work by batch entry only; the same
        samples: :func:`~flowgru.ops.warp.backward_warp_in_bands`)."""
        memory = self.memory
        last = hidden.is_contiguous(memory_format=_LAST)
        if not (last and memory.use_confidence) or torch.is_grad_enabled():
            aligned, confidence = memory.align(hidden, flow, frame, prev)
            return (aligned.contiguous(memory_format=_LAST) if last else aligned), confidence
        confidence = matching_confidence(
            frame, backward_warp(prev, flow), memory.epsilon, memory.reduce
        )
        n, _, h, _ = hidden.shape
        bands = math.gcd(h, torch.get_num_threads()) if n == 1 and hidden.is_cpu else 1
        aligned = torch.empty_like(hidden, memory_format=_LAST)
        if bands == 1:
            return torch.mul(confidence, backward_warp(hidden, flow), out=aligned), confidence
        warped = backward_warp_in_bands(hidden, flow, bands)  # 1×C×bands×(H/bands)×W
        by_band = (bands, h // bands)
        torch.mul(confidence.unflatten(2, by_band), warped, out=aligned.unflatten(2, by_band))
        return aligned, confidence  # eq. 1

    def gates(self, x: torch.Tensor, aligned: torch.Tensor) -> torch.Tensor:
        c = self.hidden_channels
        xs, hs = self.x_paths(x), self.h_paths(aligned)
        both = (xs[:, : 2 * c] + hs).sigmoid_()  # z^t and r^t (eqs. 2-3) in one pass
        update, reset = both[:, :c], both[:, c:]
        # r ⊙ h̄ in float32, cast as the conv of eq. 4 would cast it (one pass: flowgru.fast.native)
        reset_aligned = native.mul_to(reset, aligned, self.h_candidate.conv.weight.dtype)
        # eq. 4's pre-activation in bf16, widened: tanh through float32 gives the same bf16
        # values 2.3x faster on this CPU
        pre = native.add_widen(xs[:, 2 * c :], self.h_candidate(reset_aligned)).tanh_()
        return native.gru_update(update, pre, aligned)  # h^t, eq. 5

    def forward(self, x, hidden, flow, frame, prev_frame) -> tuple[torch.Tensor, torch.Tensor]:
        aligned, confidence = self.align(hidden, flow, frame, prev_frame)
        return self.gates(x, aligned), confidence


def fuse_modules(module: nn.Module) -> None:
    """Replace, in place, ``module``'s convs, transposed convs, decoder and memory by their
    fused forms (the same values; :func:`flowgru.fast.copy.inference_copy` calls it on its
    copy)."""
    for name, child in module.named_children():
        if isinstance(child, Decoder):
            setattr(module, name, FusedDecoder(child))
        elif isinstance(child, Conv):
            setattr(module, name, FusedConv(child))
        elif isinstance(child, UpConv):
            setattr(module, name, FusedUpConv(child))
        elif isinstance(child, FlowGuidedMemory):
            setattr(module, name, FusedGates(child))
        else:
            fuse_modules(child)
