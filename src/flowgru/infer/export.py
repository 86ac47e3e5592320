"""ONNX export of one FlowGRU step with the hidden state as an explicit input and output.

The graph is ``(frame, prev_frame, flow, state) -> (depth, new_state)`` at a fixed size:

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

The warp is ``grid_sample`` (bilinear, border), which needs opset ≥ 16. ``export_onnx``
checks the file against PyTorch with onnxruntime on two sets of inputs and returns the
largest absolute differences.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from flowgru.atomic import atomic_path
from flowgru.errors import ConfigError, FlowGRUError

INPUT_NAMES = ["frame", "prev_frame", "flow", "state"]
OUTPUT_NAMES = ["depth", "new_state"]
MIN_OPSET = 16


class ExportError(FlowGRUError, RuntimeError):
    """The ONNX export or its check against PyTorch failed."""


class StepGraph(nn.Module):
    """``model.step`` with every input explicit and only (depth, new state) as outputs."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, frame, prev_frame, flow, state):
        depth, new_state, _ = self.model.step(frame, prev_frame, flow, state)
        return depth, new_state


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


def _run_torch(graph: StepGraph, inputs) -> list[np.ndarray]:
    with torch.inference_mode():
        return [t.numpy() for t in graph(*inputs)]


def check_onnx(path: str | os.PathLike, graph: StepGraph, inputs_list) -> dict[str, float]:
    """Max |ONNX − PyTorch| per output over ``inputs_list`` (onnxruntime, CPU)."""
    try:
        import onnxruntime as ort
    except ImportError:
        raise ExportError(
            "onnxruntime is not installed (pip install 'flowgru[onnx]'); use --no-check"
        ) from None
    options = ort.SessionOptions()
    options.log_severity_level = 3
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    diffs = dict.fromkeys(OUTPUT_NAMES, 0.0)
    for inputs in inputs_list:
        used = {i.name for i in session.get_inputs()}  # release_test drops prev_frame
        feed = {name: t.numpy() for name, t in zip(INPUT_NAMES, inputs) if name in used}
        got = session.run(OUTPUT_NAMES, feed)
        want = _run_torch(graph, inputs)
        for name, a, b in zip(OUTPUT_NAMES, got, want):
            if a.shape != b.shape:
                raise ExportError(f"{path}: ONNX {name} has shape {a.shape}, PyTorch {b.shape}")
            diffs[name] = max(diffs[name], float(np.abs(a - b).max()))
    return diffs


def export_onnx(
    model: nn.Module,
    path: str | os.PathLike,
    width: int = 960,
    height: int = 320,
    opset: int = 17,
    check: bool = True,
) -> dict[str, Any]:
    """Write ``path`` (atomically); returns the shapes, opset and max abs diffs (if checked)."""
    if opset < MIN_OPSET:
        raise ConfigError(f"opset must be >= {MIN_OPSET} (grid_sample), got {opset}")
    if width < 4 or height < 4:
        raise ConfigError(f"export size must be at least 4x4, got {width}x{height}")
    model = model.cpu().eval().to(memory_format=torch.contiguous_format)
    checks_before = getattr(model, "check_inputs", None)
    if checks_before is not None:
        model.check_inputs = False  # data-dependent validation cannot be traced
    graph = StepGraph(model).eval()
    try:
        inputs = example_inputs(model, width, height, seed=0)
        path = Path(path)
        with atomic_path(path, suffix=".onnx") as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                torch.onnx.export(
                    graph,
                    inputs,
                    str(tmp),
                    input_names=INPUT_NAMES,
                    output_names=OUTPUT_NAMES,
                    opset_version=opset,
                    do_constant_folding=True,
                    dynamo=False,
                )
            except Exception as exc:  # the exporter raises many types
                raise ExportError(f"ONNX export failed: {exc}") from None
        result: dict[str, Any] = {
            "onnx": str(path),
            "opset": opset,
            "size": [width, height],
            "inputs": {n: list(t.shape) for n, t in zip(INPUT_NAMES, inputs)},
            "outputs": {"depth": [1, 1, height, width], "new_state": list(inputs[3].shape)},
            "config": model.config.to_dict(),
            "bytes": path.stat().st_size,
        }
        if check:
            others = example_inputs(model, width, height, seed=1)
            result["max_abs_diff"] = check_onnx(path, graph, [inputs, others])
        return result
    finally:
        if checks_before is not None:
            model.check_inputs = checks_before
