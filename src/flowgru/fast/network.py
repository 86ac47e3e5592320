"""The inference copy of a FlowGRU: the one door from the reference network to the fast path.

:mod:`flowgru.model` is the network as the paper and the release define it. For inference,
:func:`inference_copy` makes a copy whose step gives the same depth and state, bit for bit,
with less work:

* **the standardised frame reused**: frame t−1 was standardised by the step before; the
  copy's :meth:`FastFlowGRU.step` takes it back (``prev_standardised``) instead of
  standardising frame t−1 again (the same values: :func:`~flowgru.model.network.standardise`
  does not depend on the thread count);
* **one-pass concatenations**: the encoder's x^t = [k f_rgb, (1 − k) f_flow] and the refine
  network's input [O, I^t, I^{t−1}, I^t − I^{t−1}] (cast for its conv under bf16) in one C pass
  each (:mod:`flowgru.fast.native`), the refine heads' 2 + 2-channel cats word by word
  (:mod:`flowgru.fast.cat`);
* **R3 alone** (``r3_only``): the memory warps with R3 only, so R1 and R2 are computed only at
  the pixels the next scale subsamples, as stride-2 convs; the step's ``extras["flows"]`` are
  then [None, None, R3];
* with ``fuse``, conv + ReLU as single oneDNN calls on packed weights, the gates' convolutions
  stacked and the rest of :mod:`flowgru.fast.fuse`.

``tests/fast/test_fuse.py`` and ``tests/fast/test_copy.py`` check that the copy's outputs
equal the reference's; ``scripts/output_digests.py`` compares the depth maps' SHA-256 before
and after a change.
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn

from flowgru.errors import InputError
from flowgru.fast import native
from flowgru.fast.cat import cat_channels
from flowgru.fast.fuse import fuse_modules
from flowgru.fast.subsample import conv_subsampled
from flowgru.model.encoder import TwoStreamEncoder
from flowgru.model.layers import Conv
from flowgru.model.network import FlowGRU, standardise
from flowgru.model.refine import FlowRefineNet
from flowgru.ops.pyramid import halve


def _subsampled(layer: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``layer(x)[..., ::2, ::2]`` of a :class:`~flowgru.model.layers.Conv` or of its fused
    form (which has its own one-call ``subsampled``)."""
    if isinstance(layer, Conv):
        return conv_subsampled(layer.conv, x, layer.relu, layer.same_padding)
    return layer.subsampled(x)


def _conv_input_dtype(x: torch.Tensor) -> torch.dtype:
    """The dtype a conv's autocast would cast ``x`` to (float32 under autocast), else its own."""
    kind = x.device.type
    if kind == "meta":  # no autocast there (the host-sync tests run on it)
        return x.dtype
    if x.dtype == torch.float32 and torch.is_autocast_enabled(kind):
        return torch.get_autocast_dtype(kind)
    return x.dtype


def _cat_to(inputs: list[torch.Tensor], dtype: torch.dtype) -> torch.Tensor:
    """``torch.cat(inputs, 1).to(dtype)``; on the CPU in one pass (:func:`native.cat_to`, whose
    C kernels are built on first use: never for a CUDA run, which could not use them)."""
    if inputs[0].device.type != "cpu":
        return torch.cat(inputs, dim=1).to(dtype)
    return native.cat_to(inputs, dtype)


class FastEncoder(TwoStreamEncoder):
    """:class:`~flowgru.model.encoder.TwoStreamEncoder` with x^t written in one pass."""

    def forward(self, frame, flow):
        f_rgb, skip_rgb = self.rgb(frame)
        f_flow, skip_flow = self.flow(flow)
        x = native.scaled_cat([f_rgb, f_flow], [self.k, 1 - self.k])  # [k·f_rgb, (1 − k)·f_flow]
        return x, (skip_rgb, skip_flow)


class FastRefine(FlowRefineNet):
    """:class:`~flowgru.model.refine.FlowRefineNet` with one-pass cats and, with ``r3_only``
    (and ``downsample="subsample"``), R1 and R2 computed only where the next scale reads them:
    returns [None, None, R3]."""

    r3_only: bool = True

    def forward(self, frame, prev_frame, flows):
        inputs = [flows[0], frame, prev_frame]
        if self.with_difference:
            inputs.append(frame - prev_frame)
        # the input cast while concatenated: the values the conv's autocast would give
        f1 = self.feat1(_cat_to(inputs, _conv_input_dtype(inputs[0])))
        f2 = self.feat2(f1)
        f3 = self.feat3(f2)
        scale = 0.5 if self.rescale_refined else 1.0
        subsample = self.r3_only and self.downsample_mode == "subsample"

        def head(residual: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
            # the flow in the residual's dtype before the cat: under bf16 autocast the values
            # the conv would cast the float32 cat to, one float32 copy less
            return cat_channels([residual, flow.to(residual.dtype)])

        def refined(out: nn.Module, x: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor]:
            """R_i = out(x), and down(R_i) for the next scale's head."""
            if subsample:
                r, down = None, _subsampled(out, x)
            else:
                r = out(x)
                down = halve(r, self.downsample_mode)
            return r, (down * scale if scale != 1.0 else down)

        r1, down1 = refined(self.out1, head(self.residual1(f1), flows[0]))
        res2 = self.residual2(torch.cat([f2, down1], dim=1))
        r2, down2 = refined(self.out2, head(res2, flows[1]))
        res3 = self.residual3(torch.cat([f3, down2], dim=1))
        r3 = self.out3(head(res3, flows[2]))
        return [r1, r2, r3]


class FastFlowGRU(FlowGRU):
    """:class:`~flowgru.model.network.FlowGRU` whose step can take frame t−1's standardised
    form back from the step before."""

    def step(
        self,
        frame: torch.Tensor,
        prev_frame: torch.Tensor | None = None,
        flow: torch.Tensor | None = None,
        state: torch.Tensor | None = None,
        prev_standardised: torch.Tensor | None = None,
        *,
        check_finite: bool | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """:meth:`FlowGRU.step`; ``prev_standardised``: ``extras["standardised"]`` of the step
        that ran on ``prev_frame``, used instead of standardising it again (the same values;
        one pass over a full-resolution frame less)."""
        inputs = self.padded_inputs(frame, prev_frame, flow, state, check_finite)
        value_range = self.config.standardise_range
        std = standardise(inputs.frame, value_range)
        if inputs.self_previous:
            prev_std = std
        elif prev_standardised is not None:
            if prev_standardised.shape != std.shape:
                raise InputError(
                    f"prev_standardised must be {tuple(std.shape)} (the padded frame), got "
                    f"{tuple(prev_standardised.shape)}"
                )
            prev_std = prev_standardised
        else:
            prev_std = standardise(inputs.prev_frame, value_range)
        return self.network(inputs, std, prev_std)

    forward = step


def _recast(module: nn.Module, cls: type) -> None:
    """Give ``module`` (an instance of ``cls``'s reference base) the fast class: the same
    parameters and buffers, the fast forward."""
    if not isinstance(module, cls.__bases__[0]):
        raise TypeError(f"{type(module).__name__} is not a {cls.__bases__[0].__name__}")
    module.__class__ = cls


def inference_copy(
    model: FlowGRU,
    dtype: torch.dtype = torch.float32,
    fuse: bool = True,
    r3_only: bool = True,
) -> FastFlowGRU:
    """A copy of ``model`` for inference, in eval mode, same device and memory format.

    Args:
        model: a reference :class:`~flowgru.model.FlowGRU`; left as it is (it may go on
            training).
        dtype: of the convolutions' weights and biases (``torch.bfloat16`` for bf16 autocast;
            every other parameter stays float32).
        fuse: conv + ReLU and the gates as single oneDNN calls (:mod:`flowgru.fast.fuse`;
            CPUs where :func:`flowgru.fast.fuse.fusion_available`).
        r3_only: the refine network computes R3 alone (``extras["flows"]`` = [None, None,
            R3]); depth, state and the other extras are unchanged.
    """
    if not isinstance(model, FlowGRU):
        raise TypeError(f"inference_copy needs a FlowGRU, got {type(model).__name__}")
    fast = copy.deepcopy(model).eval()
    _recast(fast, FastFlowGRU)
    _recast(fast.encoder, FastEncoder)
    if fast.refine is not None:
        _recast(fast.refine, FastRefine)
        fast.refine.r3_only = r3_only
    for module in fast.modules():
        if isinstance(module, (nn.Conv2d, nn.ConvTranspose2d)):
            module.to(dtype)
    if fuse:
        fuse_modules(fast)
    return fast
