"""The network and flow measurements of ``flowgru bench`` (what each figure is:
:mod:`flowgru.apps.bench`): one :class:`NetworkCase` per width × precision × backend, timed a
frame at a time, and the flow backend per frame; the models they time (:func:`bench_model`)."""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any


def ms_stats(samples: list[float]) -> dict[str, float]:
    """Mean, median and best of per-frame times in ms, rounded to µs."""
    return {
        "ms_per_frame": round(statistics.fmean(samples), 3),
        "ms_per_frame_median": round(statistics.median(samples), 3),
        "ms_per_frame_min": round(min(samples), 3),
    }


def random_model(width: float, variant: str):
    """A FlowGRU of ``width`` and ``variant``, initialised from seed 0."""
    import torch

    from flowgru.model import FlowGRU, ModelConfig

    torch.manual_seed(0)
    return FlowGRU(ModelConfig(variant=variant, width=width))


def model_width(model: str) -> float | None:
    """The width a model name gives as a number (``"0.25"``), else None."""
    try:
        return float(model)
    except ValueError:
        return None


def bench_model(name: str, variant: str = "official"):
    """The model a benchmark names: a width (``1``, ``0.25``: a seeded random model of that
    width), ``bundled`` (the default checkpoint), a bundled name, a weights file or a TF
    checkpoint."""
    from flowgru.weights import load_model

    width = model_width(name)
    if width is not None:
        return random_model(width, variant)
    return load_model(None if name == "bundled" else name)


class NetworkCase:
    """One network row: a streamer (or an onnxruntime session) and its prepared frames."""

    def __init__(self, width, variant, precision, backend, size, device, frames) -> None:
        from flowgru.data.synthetic.frames import synthetic_frames
        from flowgru.engine.streamer import DepthStreamer

        self.width, self.variant, self.backend = width, variant, backend
        model = random_model(width, variant)
        self.params = sum(p.numel() for p in model.parameters())
        onnx = backend.startswith("onnxruntime")
        self.streamer = DepthStreamer(
            model,
            flow="dis",
            precision="fp32" if onnx else precision,
            device=device,
            backend="eager" if onnx else backend,
            tf32=False,  # IEEE fp32 (CUDA), as the fp32 conv peak it is scored against
        )
        self.precision = precision if onnx else self.streamer.precision
        self.device = str(self.streamer.device)  # where the row runs: onnxruntime's on the CPU
        self.provider = "pytorch"
        # the first frame (no flow) starts the sequence; later rounds cycle through the rest
        prepared = [self.streamer.prepare(f) for f in synthetic_frames(frames + 1, *size, seed=1)]
        self.first, self.prepared = prepared[0], prepared[1:]
        self.samples: list[float] = []
        self.probe_rates: list[float] = []  # FLOP/s of the probe conv just before each sample
        self.session = None
        self._i = 0
        if backend.startswith("onnxruntime"):
            self._onnx(model, size, int8=backend.endswith("int8"))

    def _onnx(self, model, size, int8: bool) -> None:
        import numpy as np

        from flowgru.apps.export import OUTPUT_NAMES, export_onnx, onnx_session, quantize_int8

        self.tmp = tempfile.TemporaryDirectory()
        path = Path(self.tmp.name, "step.onnx")
        export_onnx(model, path, width=size[0], height=size[1], check=False)
        if int8:
            path = quantize_int8(path, Path(self.tmp.name, "step.int8.onnx"))
        self.session = onnx_session(path)
        self.provider = self.session.get_providers()[0]  # CPUExecutionProvider
        w, h = size
        self.feed = {
            "frame": np.random.default_rng(0).random((1, 3, h, w), np.float32),
            "prev_frame": np.random.default_rng(1).random((1, 3, h, w), np.float32),
            "flow": np.zeros((1, 2, h, w), np.float32),
            "state": np.zeros(model.state_shape(1, h, w), np.float32),
        }
        self.outputs = OUTPUT_NAMES

    def once(self) -> float:
        """ms of one frame through the network stage (the state carried)."""
        t0 = time.perf_counter()
        if self.session is not None:
            _, state = self.session.run(self.outputs, self.feed)
            self.feed["state"] = state
        elif self._i == 0:
            self.streamer.infer(self.first)
        else:
            self.streamer.infer(self.prepared[(self._i - 1) % len(self.prepared)])
        self._i += 1
        return 1000.0 * (time.perf_counter() - t0)


def time_network(
    width: float,
    size: tuple[int, int],
    precision: str,
    frames: int = 5,
    warmup: int = 2,
    device: str = "cpu",
    variant: str = "official",
    backend: str = "eager",
) -> dict[str, Any]:
    """ms per frame of the streamer's network stage for a randomly initialised model."""
    case = NetworkCase(width, variant, precision, backend, size, device, warmup + frames)
    for _ in range(warmup):
        case.once()
    samples = [case.once() for _ in range(frames)]
    return {
        "width": width,
        "variant": variant,
        "params": case.params,
        "precision": case.precision,
        "backend": backend,
        "channels_last": case.streamer.channels_last,
        "size": list(size),
        "frames": frames,
        **ms_stats(samples),
    }


def time_flow(
    size: tuple[int, int], method: str, params: dict, frames: int = 5, warmup: int = 1
) -> dict[str, Any]:
    """ms per frame of the backward-flow backend ``method`` on synthetic frames of ``size``."""
    from flowgru.data.synthetic.frames import synthetic_frames
    from flowgru.flow.backends import get_backend

    backend = get_backend(method, **params)
    samples, prev = [], None
    for i, rgb in enumerate(synthetic_frames(warmup + frames + 1, *size, seed=2)):
        if prev is not None:
            t0 = time.perf_counter()
            backend(prev, rgb)
            if i > warmup:
                samples.append(1000.0 * (time.perf_counter() - t0))
        prev = rgb
    return {
        "method": method,
        **params,
        "size": list(size),
        "frames": len(samples),
        "ms_per_frame": round(statistics.fmean(samples), 3),
        "ms_per_frame_median": round(statistics.median(samples), 3),
    }
