"""Machine and model figures for ``flowgru bench``: FLOPs, the largest conv, a conv peak.

``model_flops`` counts the floating-point operations of one ``model.step``
(``torch.utils.flop_counter``: convolutions, transposed convolutions and matmuls, 2 per
multiply-add; the element-wise work is not counted). ``largest_conv`` finds the convolution of
the step with the most FLOPs, and ``conv_peak`` times that one convolution alone, in the
memory format and precision the streamer uses: the reference ``efficiency`` is measured
against (network FLOPs / network time / conv peak).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn


@dataclass(frozen=True)
class ConvShape:
    """One 2-D convolution: input N×C×H×W, ``out_channels``, kernel, stride, dilation,
    padding, and its FLOPs (2 per multiply-add)."""

    batch: int
    in_channels: int
    height: int
    width: int
    out_channels: int
    kernel: int
    stride: int
    dilation: int
    padding: int
    flops: int

    def to_dict(self) -> dict:
        return asdict(self)


def _inputs(model: nn.Module, width: int, height: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(0)
    frame = torch.rand(1, 3, height, width, generator=g)
    prev = torch.rand(1, 3, height, width, generator=g)
    flow = torch.randn(1, 2, height, width, generator=g)
    return frame, prev, flow, model.init_state(1, height, width, torch.device("cpu"))


def model_flops(model: nn.Module, width: int, height: int) -> int:
    """FLOPs of one ``model.step`` on a ``width``×``height`` frame (CPU, fp32)."""
    from torch.utils.flop_counter import FlopCounterMode

    model = model.cpu().eval()
    inputs = _inputs(model, width, height)
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        model.step(*inputs)
    return int(counter.get_total_flops())


def largest_conv(model: nn.Module, width: int, height: int) -> ConvShape:
    """The ``nn.Conv2d`` of one step on a ``width``×``height`` frame with the most FLOPs."""
    found: list[ConvShape] = []

    def hook(module: nn.Conv2d, args, output) -> None:
        x = args[0]
        k = module.kernel_size[0]
        flops = 2 * output.numel() * (module.in_channels // module.groups) * k * k
        found.append(
            ConvShape(
                x.shape[0],
                x.shape[1],
                x.shape[2],
                x.shape[3],
                module.out_channels,
                k,
                module.stride[0],
                module.dilation[0],
                module.padding[0] if isinstance(module.padding, tuple) else 0,
                int(flops),
            )
        )

    model = model.cpu().eval()
    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.inference_mode():
            model.step(*_inputs(model, width, height))
    finally:
        for h in handles:
            h.remove()
    return max(found, key=lambda c: c.flops)


def _int8_conv(shape: ConvShape, x: torch.Tensor, w: torch.Tensor):
    """The conv of ``shape`` as the int8 encoder runs it (uint8 input, bf16 output)."""
    from flowgru.fast.int8 import QuantConv, quantise
    from flowgru.model.layers import Conv

    with torch.random.fork_rng(devices=[]):  # the layer's init draws from the global state
        layer = Conv(
            shape.in_channels, shape.out_channels, shape.kernel, shape.stride, shape.dilation
        )
    with torch.no_grad():
        layer.conv.weight.copy_(w)
    quantised = QuantConv(layer, 4.0 / 255, None)
    q = quantise(x.clamp_min(0), 4.0 / 255)
    return lambda: quantised(q)


class ConvProbe:
    """One convolution of ``shape``, built once, to time alone at its best: in ``precision``
    ``fp32``, ``bf16`` or ``int8`` (oneDNN's uint8 × int8 conv with ReLU, bf16 output:
    ``flowgru.fast.int8``). Input, weight and bias are made in the compute dtype beforehand,
    as the network's inner convs get them (an autocast call on a float32 input also times the
    casts of input, weight and bias: 12.07 against 9.92 ms for the full model's largest conv
    here); where the inference copy fuses bf16 convs (``flowgru.fast.fuse.fusion_available``),
    the bf16 weight is kept in oneDNN's blocked layout as the copy keeps its own
    (``PackedWeight``). :meth:`time_call` gives one call's seconds, :meth:`__call__` the
    output, ``shape.flops`` its FLOPs. The global random state is left as it is."""

    def __init__(
        self,
        shape: ConvShape,
        precision: str,
        device: torch.device | str = "cpu",
        channels_last: bool = True,
    ) -> None:
        from flowgru.fast.fuse import PackedWeight, conv_pointwise, fusion_available

        self.shape, self.precision = shape, precision
        self.device = device = torch.device(device)
        fmt = torch.channels_last if channels_last else torch.contiguous_format
        g = torch.Generator().manual_seed(0)
        x = torch.randn(shape.batch, shape.in_channels, shape.height, shape.width, generator=g)
        conv = nn.utils.skip_init(
            nn.Conv2d,
            shape.in_channels,
            shape.out_channels,
            shape.kernel,
            shape.stride,
            shape.padding,
            shape.dilation,
        )
        with torch.no_grad():
            conv.weight.copy_(torch.randn(conv.weight.shape, generator=g))
            conv.bias.zero_()
        if precision == "int8":
            self._call = _int8_conv(shape, x.contiguous(memory_format=fmt), conv.weight)
            return
        dtype = torch.bfloat16 if precision == "bf16" else torch.float32
        conv = conv.to(device, dtype).to(memory_format=fmt).requires_grad_(False)
        x = x.to(device, dtype).contiguous(memory_format=fmt)
        if dtype == torch.bfloat16 and fusion_available(device) and channels_last:
            packed, padding = PackedWeight(conv), [shape.padding] * 2
            self._call = lambda: conv_pointwise(conv, packed, x, padding, relu=False)
        else:
            self._call = lambda: conv(x)

    def __call__(self) -> torch.Tensor:
        """The conv's output."""
        with torch.inference_mode():
            return self._call()

    def time_call(self) -> float:
        """Seconds of one call (the device synchronised)."""
        with torch.inference_mode():
            t0 = time.perf_counter()
            self._call()
            if self.device.type == "cuda":
                torch.cuda.synchronize(self.device)
            return time.perf_counter() - t0


def conv_peak(
    shape: ConvShape,
    precision: str,
    seconds: float = 0.3,
    device: torch.device | str = "cpu",
    channels_last: bool = True,
    probe: ConvProbe | None = None,
) -> dict:
    """TFLOP/s of one convolution of ``shape`` in ``precision`` (:class:`ConvProbe`; int8:
    TOP/s), or of ``probe`` where given.

    Runs for about ``seconds`` after two warm-up calls; returns the best and median rates.
    """
    probe = probe or ConvProbe(shape, precision, device, channels_last)
    probe.time_call(), probe.time_call()
    samples: list[float] = []
    start = time.perf_counter()
    while time.perf_counter() - start < seconds or len(samples) < 3:
        samples.append(probe.time_call())
    samples.sort()
    return {
        "precision": precision,
        "tflops": round(shape.flops / samples[0] / 1e12, 4),
        "tflops_median": round(shape.flops / samples[len(samples) // 2] / 1e12, 4),
        "calls": len(samples),
    }
