"""ONNX export of one FlowGRU step with the hidden state as an explicit input and output.

The graph is ``(frame, prev_frame, flow, state) -> (depth, new_state)``; height H and width
W are dynamic (any size, as ``model.step``) unless exported with ``dynamic=False``:

=============  ==================  =========================================================
name           shape               meaning
=============  ==================  =========================================================
frame          1×3×H×W float32     I^t, RGB in [0, 1]
prev_frame     1×3×H×W float32     I^{t−1}; for the first frame pass the frame itself
flow           1×2×H×W float32     backward flow of frame t into t−1, pixels; zeros first
state          1×C×⌈H/4⌉×⌈W/4⌉     h^{t−1}; zeros for the first frame
depth          1×1×H×W float32     metres (raw regression; clamp to > 0 downstream)
new_state      like ``state``      h^t, to feed back as ``state`` on the next frame
=============  ==================  =========================================================

The warp is ``grid_sample`` (bilinear, border), which needs opset ≥ 16. The graph is traced
at a size ≡ 2 (mod 4) in both directions, so that the padding to a multiple of 4 is in it
(with amounts computed from the input's shape, zero where none is needed). ``export_onnx``
checks the file against PyTorch with onnxruntime on two sets of inputs at the given size
and, when dynamic, at a second size of other residues mod 4, and returns the largest absolute
differences. ``quantize_int8`` writes a statically quantised (QDQ, per-channel int8 weights,
uint8 activations calibrated on synthetic frames) copy for onnxruntime.
"""

from __future__ import annotations

import copy
import logging
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from flowgru.atomic import atomic_path
from flowgru.errors import ConfigError, FlowGRUError
from flowgru.model.network import StepGraph

INPUT_NAMES = ["frame", "prev_frame", "flow", "state"]
OUTPUT_NAMES = ["depth", "new_state"]
MIN_OPSET = 16


class ExportError(FlowGRUError, RuntimeError):
    """The ONNX export or its check against PyTorch failed."""


def example_inputs(
    model: nn.Module, width: int, height: int, seed: int = 0
) -> tuple[torch.Tensor, ...]:
    """Plausible inputs: two related random frames, a smooth flow and a state from one step."""
    g = torch.Generator().manual_seed(seed)
    prev = torch.rand(1, 3, height, width, generator=g)
    frame = (prev.roll(1, dims=-1) + 0.05 * torch.rand(1, 3, height, width, generator=g)).clamp(
        0, 1
    )
    flow = torch.randn(1, 2, 1, 1, generator=g) * 2 + 0.5 * torch.randn(
        1, 2, height, width, generator=g
    )
    with torch.inference_mode():
        _, state, _ = model.step(prev, None, None, None)
    return frame, prev, flow, state.clone()


def trace_size(width: int, height: int) -> tuple[int, int]:
    """The size a dynamic graph is traced at: ``(width, height)`` moved to ≡ 2 (mod 4), so
    that the tracer records the padding ops (a size with nothing to pad would leave them
    out, and the graph would then be wrong for sizes that need them)."""

    def fix(n: int) -> int:
        return n if n % 4 == 2 else max(n - n % 4, 4) + 2

    return fix(width), fix(height)


def onnx_session(path: str | os.PathLike, threads: int | None = None):
    """An onnxruntime CPU session for ``path`` (quiet logs; ``threads`` intra-op threads)."""
    try:
        import onnxruntime as ort
    except ImportError:
        raise ExportError(
            "onnxruntime is not installed (pip install 'flowgru[onnx]'); use --no-check"
        ) from None
    options = ort.SessionOptions()
    options.log_severity_level = 3
    if threads:
        options.intra_op_num_threads = threads
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def _run_torch(graph: StepGraph, inputs) -> list[np.ndarray]:
    with torch.inference_mode():
        return [t.numpy() for t in graph(*inputs)]


def check_onnx(path: str | os.PathLike, graph: StepGraph, inputs_list) -> dict[str, float]:
    """Max |ONNX − PyTorch| per output over ``inputs_list`` (onnxruntime, CPU)."""
    session = onnx_session(path)
    diffs = dict.fromkeys(OUTPUT_NAMES, 0.0)
    for inputs in inputs_list:
        used = {i.name for i in session.get_inputs()}  # release_test drops prev_frame
        feed = {name: t.numpy() for name, t in zip(INPUT_NAMES, inputs) if name in used}
        got = session.run(OUTPUT_NAMES, feed)
        want = _run_torch(graph, inputs)
        for name, a, b in zip(OUTPUT_NAMES, got, want):
            if a.shape != b.shape:
                raise ExportError(f"{path}: ONNX {name} has shape {a.shape}, PyTorch {b.shape}")
            if not np.isfinite(b).all():
                raise ExportError(
                    f"PyTorch's {name} holds NaN or infinite values on the check inputs: the "
                    "weights of --checkpoint are broken; nothing written"
                )
            if not np.isfinite(a).all():
                raise ExportError(
                    f"onnxruntime's {name} holds NaN or infinite values where PyTorch's is "
                    "finite: the graph is wrong; nothing written"
                )
            diff = float(np.abs(a - b).max())
            tolerance = CHECK_ATOL + CHECK_RTOL * float(np.abs(b).max())
            if diff > tolerance:
                raise ExportError(
                    f"onnxruntime's {name} differs from PyTorch's by up to {diff:.3g} (more than "
                    f"{tolerance:.3g}); nothing written"
                )
            diffs[name] = max(diffs[name], diff)
    return diffs


# how far onnxruntime may differ from PyTorch (float32 both; the tests see ~1e-5)
CHECK_ATOL, CHECK_RTOL = 1e-3, 1e-3


def max_opset() -> int:
    """The highest opset this torch's (TorchScript) ONNX exporter writes."""
    try:
        from torch.onnx import _constants

        return int(getattr(_constants, "ONNX_TORCHSCRIPT_EXPORTER_MAX_OPSET", 17))
    except ImportError:
        return 17


def _cpu_copy(model: nn.Module) -> nn.Module:
    """A copy of ``model`` in eval mode, contiguous, on the CPU; ``model`` is untouched."""
    return copy.deepcopy(model).cpu().eval().to(memory_format=torch.contiguous_format)


def export_onnx(
    model: nn.Module,
    path: str | os.PathLike,
    width: int = 960,
    height: int = 320,
    opset: int = 17,
    check: bool = True,
    dynamic: bool = True,
) -> dict[str, Any]:
    """Write ``path`` (atomically); returns the shapes, opset and max abs diffs (if checked).

    ``width``×``height`` is the size of the fixed graph (``dynamic=False``) or the first size
    the dynamic graph is checked at.
    """
    if opset < MIN_OPSET:
        raise ConfigError(f"opset must be >= {MIN_OPSET} (grid_sample), got {opset}")
    top = max_opset()
    if opset > top:  # torch would print its whole graph before failing
        raise ConfigError(f"opset must be <= {top} (this torch's exporter), got {opset}")
    if width < 4 or height < 4:
        raise ConfigError(f"export size must be at least 4x4, got {width}x{height}")
    # traced from a CPU copy: the caller's model keeps its device, memory format, mode and
    # checks (a CUDA model moved to the CPU in place would leave its streamer broken)
    model = _cpu_copy(model)
    checks_before = getattr(model, "check_inputs", None)
    if checks_before is not None:
        model.check_inputs = False  # data-dependent validation cannot be traced
    graph = StepGraph(model).eval()
    try:
        inputs = example_inputs(model, width, height, seed=0)
        traced = example_inputs(model, *trace_size(width, height), seed=0) if dynamic else inputs
        axes: dict[str, dict[int, str]] = {}
        if dynamic:
            full, quarter = {2: "height", 3: "width"}, {2: "height_4", 3: "width_4"}
            axes = {name: full for name in ("frame", "prev_frame", "flow", "depth")}
            axes.update(state=quarter, new_state=quarter)
        path = Path(path)
        with atomic_path(path, suffix=".onnx") as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                torch.onnx.export(
                    graph,
                    traced,
                    str(tmp),
                    input_names=INPUT_NAMES,
                    output_names=OUTPUT_NAMES,
                    opset_version=opset,
                    do_constant_folding=True,
                    dynamic_axes=axes or None,
                    dynamo=False,
                )
            except Exception as exc:  # the exporter raises many types, some with a graph
                lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
                raise ExportError(f"ONNX export failed: {(lines or ['?'])[0][:200]}") from None
            diffs = None
            if check:  # on the temporary file: a graph that fails replaces nothing
                checks = [inputs, example_inputs(model, width, height, seed=1)]
                if dynamic:  # a second size, of other residues mod 4 than the first
                    other = (width + 3 if width % 4 != 1 else width + 2, height + 1)
                    checks.append(example_inputs(model, *other, seed=2))
                diffs = check_onnx(tmp, graph, checks)
        result: dict[str, Any] = {
            "onnx": str(path),
            "opset": opset,
            "size": [width, height],
            "dynamic": dynamic,
            "inputs": {n: list(t.shape) for n, t in zip(INPUT_NAMES, inputs)},
            "outputs": {"depth": [1, 1, height, width], "new_state": list(inputs[3].shape)},
            "config": model.config.to_dict(),
            "bytes": path.stat().st_size,
        }
        if diffs is not None:
            if dynamic:
                result["checked_sizes"] = [[width, height], list(other)]
            result["max_abs_diff"] = diffs
        return result
    finally:
        if checks_before is not None:
            model.check_inputs = checks_before


def calibration_feeds(
    path: str | os.PathLike, frames: list[np.ndarray], flow: str = "dis"
) -> list[dict[str, np.ndarray]]:
    """Inputs of a real sequence for int8 calibration: ``frames`` (H×W×3 uint8 RGB, in order)
    with their DIS flows and the states the float graph at ``path`` carries through them."""
    from flowgru.flow.backends import get_backend, with_backward_flow

    session = onnx_session(path)
    feeds, prev, state = [], None, None
    for rgb, backward in with_backward_flow(frames, get_backend(flow)):
        frame = np.ascontiguousarray(rgb.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0
        h, w = rgb.shape[:2]
        if backward is None:
            flow_t = np.zeros((1, 2, h, w), np.float32)
            state_shape = [d.shape for d in session.get_inputs() if d.name == "state"][0]
            channels = state_shape[1]
            state = np.zeros((1, channels, -(-h // 4), -(-w // 4)), np.float32)
            prev = frame
        else:
            flow_t = np.ascontiguousarray(backward.transpose(2, 0, 1)[None])
        feed = {"frame": frame, "prev_frame": prev, "flow": flow_t, "state": state}
        feeds.append(feed)
        _, state = session.run(OUTPUT_NAMES, feed)
        prev = frame
    return feeds


def quantize_int8(
    path: str | os.PathLike,
    out: str | os.PathLike,
    frames: list[np.ndarray] | None = None,
) -> Path:
    """A statically quantised copy of the step graph at ``path``: QDQ format, int8 weights
    per output channel, uint8 activations with min/max ranges calibrated on ``frames``
    (default: 8 frames of a synthetic street drive at 384×128, seed 99, not one of the eval
    drives; calibrating on a random-texture pan instead raised Abs Rel by 18 %, on a drive
    it stays within about 1 % of fp32, docs/performance.md). Returns ``out``."""
    try:
        from onnxruntime.quantization import (
            CalibrationDataReader,
            QuantFormat,
            QuantType,
            quantize_static,
        )
    except ImportError:
        raise ExportError("onnxruntime is not installed (pip install 'flowgru[onnx]')") from None
    if frames is None:
        from flowgru.data.synthetic.frames import synthetic_drive_frames

        frames = synthetic_drive_frames(seed=99, count=8, width=384, height=128)
    feeds = calibration_feeds(path, frames)

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self._it = iter(feeds)

        def get_next(self):
            return next(self._it, None)

    out = Path(out)
    with atomic_path(out, suffix=".onnx") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        logging.disable(logging.WARNING)  # the quantiser logs advice on the root logger
        try:
            quantize_static(
                str(path),
                str(tmp),
                Reader(),
                quant_format=QuantFormat.QDQ,
                per_channel=True,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
                op_types_to_quantize=["Conv", "ConvTranspose"],
            )
        except Exception as exc:  # onnxruntime raises many types
            raise ExportError(f"int8 quantisation failed: {exc}") from None
        finally:
            logging.disable(logging.NOTSET)
    return out


def compare_int8(
    fp32: str | os.PathLike, int8: str | os.PathLike, frames: list[np.ndarray] | None = None
) -> dict[str, float]:
    """How far the int8 graph's depth is from the float graph's, both in onnxruntime, on the
    calibration drive's steps (the same inputs to both): the median and 95th percentile of
    ``|int8 − fp32| / fp32`` over every pixel. An int8 copy is approximate, so nothing is
    refused for its size; a non-finite output is an ExportError (nothing is kept)."""
    if frames is None:
        from flowgru.data.synthetic.frames import synthetic_drive_frames

        frames = synthetic_drive_frames(seed=99, count=8, width=384, height=128)
    session = onnx_session(int8)
    float_session = onnx_session(fp32)
    rel = []
    for feed in calibration_feeds(fp32, frames):
        used = {i.name for i in session.get_inputs()}
        got = session.run(["depth"], {k: v for k, v in feed.items() if k in used})[0]
        want = float_session.run(["depth"], {k: v for k, v in feed.items() if k in used})[0]
        if not np.isfinite(got).all():
            raise ExportError(f"{int8}: the int8 graph's depth holds NaN or infinite values")
        rel.append(np.abs(got - want).ravel() / np.maximum(np.abs(want).ravel(), 1e-6))
    values = np.concatenate(rel)
    return {
        "frames": len(rel),
        "depth_median_rel_diff": float(np.median(values)),
        "depth_p95_rel_diff": float(np.percentile(values, 95)),
    }
