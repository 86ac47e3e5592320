"""An int8 encoder on oneDNN's AMX-INT8 convolutions (``--precision int8``, CPU).

The two encoder streams hold ~80 % of the full model's FLOPs (Econv2a..Econv8b, 64-256
channels at 1/4 resolution). :func:`int8_copy` returns the bf16 inference copy
(:mod:`flowgru.fast.fuse`) with those of the spatial (RGB) stream (:data:`INT8_STREAMS`)
replaced by static int8 ones:

* weights int8, symmetric, one scale per output channel (max |w| / 127);
* activations uint8 with zero point 0: every quantised conv's input is a ReLU output (≥ 0);
  its scale is a high percentile (:data:`PERCENTILE`) of that input over calibration frames
  divided by 255 (values above it saturate);
* the chain stays uint8 from Econv2a to Econv8a: each conv (ReLU fused) writes its output
  already quantised with the next conv's input scale; Econv8b writes bf16 for the memory;
* Econv1a/1b (standardised input, the skip to the decoder), the temporal (flow) stream, the
  refine net, the memory's gates and the decoder stay bf16.

Calibration runs the float model (fp32) over real sequence inputs: frames with their backward
flows and the state carried. By default that is a synthetic street drive not used for
evaluation (seed 99, like the onnxruntime int8 path). ``benchmarks/bench_int8.py`` reports the
accuracy change against fp32 on the synthetic eval drives.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import torch
import torch.nn as nn

from flowgru.errors import ConfigError
from flowgru.fast import capability
from flowgru.fast.fuse import SamePadBuffer
from flowgru.fast.network import inference_copy
from flowgru.model.encoder import LAYERS, EncoderStream
from flowgru.model.layers import Conv

PERCENTILE = 99.99  # of each quantised conv's input over the calibration frames
# Only the spatial (RGB) stream: its input is standardised per frame, so its activation ranges
# carry over from the calibration drive to any video. The temporal stream's scale with the
# motion in the video (flow in pixels): calibrated statically on a drive, it put the depth of
# a slow random-texture pan 4-10 % away from fp32 (the RGB stream alone: 0.6-1.4 %).
INT8_STREAMS = ("rgb",)
QUANTISED = [name for name, *_ in LAYERS[1:]]  # Econv2a .. Econv8b of each stream


def int8_available(device: torch.device) -> bool:
    """``--precision int8`` runs here: the CPU, oneDNN's int8 convolutions and the fused bf16
    copy for the rest of the network (:func:`flowgru.fast.capability.int8_inference`)."""
    return device.type == "cpu" and capability.int8_inference()


def quantise(x: torch.Tensor, scale: float) -> torch.Tensor:
    """A ≥ 0 tensor as uint8 with zero point 0: round(x / scale), saturated at 255."""
    q = x.to(torch.float32, copy=True).mul_(1.0 / scale).round_().clamp_(0, 255).to(torch.uint8)
    return q.contiguous(memory_format=torch.channels_last)  # a no-op for channels-last inputs


class QuantConv(nn.Module):
    """A :class:`~flowgru.model.layers.Conv` (with ReLU) as one oneDNN int8 conv + ReLU.

    Takes the uint8 input (scale ``in_scale``, zero point 0); returns uint8 with scale
    ``out_scale``, or bf16 where ``out_scale`` is None.
    """

    def __init__(self, layer: Conv, in_scale: float, out_scale: float | None) -> None:
        super().__init__()
        conv = layer.conv
        weight = conv.weight.detach().float().contiguous()
        w_scales = (weight.abs().amax(dim=(1, 2, 3)) / 127.0).clamp_min(1e-12).double()
        q_weight = torch.clamp(torch.round(weight / w_scales.view(-1, 1, 1, 1).float()), -128, 127)
        self.stride, self.padding = list(conv.stride), list(conv.padding)
        self.dilation, self.kernel = list(conv.dilation), conv.kernel_size[0]
        self.pad = SamePadBuffer(self.kernel, self.stride[0], self.dilation[0])
        self.same_padding = layer.same_padding
        self.in_scale, self.out_scale = float(in_scale), out_scale
        self.register_buffer("w_scales", w_scales)
        self.register_buffer("w_zero_points", torch.zeros(len(w_scales), dtype=torch.int64))
        self.register_buffer("bias", conv.bias.detach().float().clone())
        # oneDNN's blocked int8 weight: an opaque tensor, kept out of the module's buffers
        # (``.to(memory_format=...)`` cannot convert it)
        self.packed = torch.ops.onednn.qconv_prepack(
            q_weight.to(torch.int8),
            w_scales,
            self.in_scale,
            0,
            self.stride,
            self.padding,
            self.dilation,
            1,
            None,
        )

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        if self.same_padding:  # zero point 0: a zero byte is 0.0
            q = self.pad(q)
        out_dtype = None if self.out_scale is not None else torch.bfloat16
        return torch.ops.onednn.qconv2d_pointwise(
            q,
            self.in_scale,
            0,
            self.packed,
            self.w_scales,
            self.w_zero_points,
            self.bias,
            self.stride,
            self.padding,
            self.dilation,
            1,
            self.out_scale if self.out_scale is not None else 1.0,
            0,
            out_dtype,
            "relu",
            [None],
            "",
        )


class Int8EncoderStream(nn.Module):
    """An :class:`~flowgru.model.encoder.EncoderStream` with Econv2a..Econv8b in int8."""

    def __init__(self, fused: nn.Module, original: EncoderStream, scales: list[float]) -> None:
        super().__init__()
        self.conv1a, self.conv1b = fused.conv1a, fused.conv1b  # bf16 (the skip is Econv1b)
        self.in_scale = scales[0]
        outs = [*scales[1:], None]
        self.layers = nn.ModuleList(
            QuantConv(getattr(original, name), s_in, s_out)
            for name, s_in, s_out in zip(QUANTISED, scales, outs)
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        skip = self.conv1b(self.conv1a(x))
        q = quantise(skip, self.in_scale)
        for layer in self.layers:
            q = layer(q)
        return q, skip


@torch.inference_mode()
def calibrate(
    model: nn.Module,
    sequence: Iterable[tuple[torch.Tensor, torch.Tensor | None]],
    streams: tuple[str, ...] = ("rgb", "flow"),
) -> dict[str, list[float]]:
    """Input scales of the quantised convs of each of ``streams`` (``rgb``, ``flow``): the
    :data:`PERCENTILE` of each conv's input over ``sequence`` (frames N×3×H×W in [0, 1] with
    their backward flows, ``None`` for the first), / 255. ``model`` runs in float32, in eval
    mode (its mode is restored afterwards)."""
    was_training = model.training
    model.eval()
    peaks: dict[tuple[str, str], float] = {}
    hooks = []
    for stream_name in streams:
        stream = getattr(model.encoder, stream_name)
        for name in QUANTISED:

            def record(_module, inputs, key=(stream_name, name)) -> None:
                x = inputs[0].detach().float().flatten()
                if x.numel() > 1_000_000:  # torch.quantile's limit is 16M; a fixed subsample
                    x = x[:: x.numel() // 1_000_000 + 1]
                value = float(torch.quantile(x, PERCENTILE / 100.0))
                peaks[key] = max(peaks.get(key, 0.0), value)

            hooks.append(getattr(stream, name).register_forward_pre_hook(record))
    try:
        prev, state = None, None
        for frame, flow in sequence:
            _, state, _ = model.step(frame, prev, flow, state)
            prev = frame
    finally:
        for hook in hooks:
            hook.remove()
        model.train(was_training)
    if not peaks:
        raise ConfigError("int8 calibration saw no frame")
    return {s: [max(peaks[(s, n)], 1e-6) / 255.0 for n in QUANTISED] for s in streams}


def calibration_sequence(
    frames: list[np.ndarray], flow: str = "dis"
) -> list[tuple[torch.Tensor, torch.Tensor | None]]:
    """Model inputs of ``frames`` (H×W×3 uint8, in order): tensors and their backward flows."""
    from flowgru.flow.backends import get_backend, with_backward_flow

    sequence = []
    for rgb, backward in with_backward_flow(frames, get_backend(flow)):
        frame = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255
        flow_t = None
        if backward is not None:
            flow_t = torch.from_numpy(backward).permute(2, 0, 1)[None].contiguous()
        sequence.append((frame, flow_t))
    return sequence


def default_calibration() -> list[tuple[torch.Tensor, torch.Tensor | None]]:
    """8 frames of the synthetic street drive 99 at 384×128 with their DIS flows."""
    from flowgru.data.synthetic.frames import synthetic_drive_frames

    return calibration_sequence(synthetic_drive_frames(seed=99, count=8, width=384, height=128))


def int8_copy(
    model: nn.Module,
    calibration: Iterable[tuple[torch.Tensor, torch.Tensor | None]] | None = None,
) -> nn.Module:
    """The bf16 inference copy of ``model`` with Econv2a..Econv8b of the encoder streams in
    :data:`INT8_STREAMS` (the RGB one) in int8 (module docstring), calibrated on
    ``calibration`` (default :func:`default_calibration`). Run it under bf16 autocast, like
    the bf16 copy."""
    refusal = capability.precision_refusal("int8", torch.device("cpu"))
    if refusal is not None:
        raise ConfigError(refusal)
    sequence = calibration if calibration is not None else default_calibration()
    scales = calibrate(model, sequence, INT8_STREAMS)  # only the streams that go int8
    fast = inference_copy(model, torch.bfloat16)
    for name in INT8_STREAMS:
        stream = Int8EncoderStream(
            getattr(fast.encoder, name), getattr(model.encoder, name), scales[name]
        )
        setattr(fast.encoder, name, stream)
    return fast
