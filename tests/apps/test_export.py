"""``flowgru export``: the ONNX step graph equals ``model.step`` (onnxruntime vs PyTorch)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from flowgru.apps.export import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    compare_int8,
    example_inputs,
    export_onnx,
    onnx_session,
    quantize_int8,
)
from flowgru.cli import main
from flowgru.data.synthetic.frames import synthetic_frames
from flowgru.errors import ConfigError
from flowgru.model import FlowGRU, ModelConfig
from flowgru.weights import load_model, save_weights

ort = pytest.importorskip("onnxruntime")
W, H = 66, 42  # not multiples of 4: the padding and cropping are in the graph


def _model() -> FlowGRU:
    torch.manual_seed(3)
    model = FlowGRU(ModelConfig(width=0.125, output_bias=5.0))
    with torch.no_grad():  # He init: activations (and the state's influence) are not tiny
        for module in model.modules():
            if isinstance(module, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
                torch.nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
    return model.eval()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("onnx")
    model = _model()
    path = folder / "step.onnx"
    report = export_onnx(model, path, width=W, height=H)
    return model, path, report


def test_export_report_and_graph_signature(exported):
    model, path, report = exported
    assert path.is_file() and report["bytes"] == path.stat().st_size
    assert report["max_abs_diff"]["depth"] < 1e-4
    assert report["max_abs_diff"]["new_state"] < 1e-4
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == INPUT_NAMES
    assert [o.name for o in session.get_outputs()] == OUTPUT_NAMES
    state_shape = list(model.state_shape(1, H, W))
    assert report["dynamic"] and state_shape[:2] == [1, model.state_shape(1, H, W)[1]]
    assert [i.shape for i in session.get_inputs()] == [
        [1, 3, "height", "width"],
        [1, 3, "height", "width"],
        [1, 2, "height", "width"],
        [1, state_shape[1], "height_4", "width_4"],
    ]
    assert not [p for p in path.parent.iterdir() if ".part" in p.name]


def test_onnx_sequence_with_fed_back_state_matches_pytorch(exported):
    model, path, _ = exported
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    g = torch.Generator().manual_seed(7)
    frames = [torch.rand(1, 3, H, W, generator=g) for _ in range(4)]
    flows = [torch.randn(1, 2, H, W, generator=g) * 1.5 for _ in range(4)]
    state_pt, state_onnx = None, np.zeros(model.state_shape(1, H, W), np.float32)
    prev = None
    with torch.inference_mode():
        for t, frame in enumerate(frames):
            flow = None if t == 0 else flows[t]
            depth_pt, state_pt, _ = model.step(frame, prev, flow, state_pt)
            feed = {
                "frame": frame.numpy(),
                "prev_frame": (frame if prev is None else prev).numpy(),
                "flow": np.zeros((1, 2, H, W), np.float32) if flow is None else flow.numpy(),
                "state": state_onnx,
            }
            depth_onnx, state_onnx = session.run(OUTPUT_NAMES, feed)
            np.testing.assert_allclose(depth_onnx, depth_pt.numpy(), atol=1e-4, rtol=1e-4)
            np.testing.assert_allclose(state_onnx, state_pt.numpy(), atol=1e-4, rtol=1e-4)
            prev = frame
    assert float(np.abs(state_onnx).max()) > 1e-3  # the state really is carried


def test_export_command(tmp_path, capsys):
    checkpoint = tmp_path / "tiny.safetensors"
    save_weights(checkpoint, _model())
    onnx_path, report = tmp_path / "m.onnx", tmp_path / "r.json"
    argv = ["export", "--checkpoint", str(checkpoint), "--onnx", str(onnx_path)]
    assert main([*argv, "--size", "32x24", "--json", str(report)]) == 0
    out = capsys.readouterr().out
    assert "max abs diff" in out and onnx_path.is_file()
    data = json.loads(report.read_text())
    assert data["size"] == [32, 24] and data["max_abs_diff"]["depth"] < 1e-4
    assert main([*argv, "--opset", "13"]) == 1
    assert "--opset must be an integer in [16, " in capsys.readouterr().err
    with pytest.raises(ConfigError):
        export_onnx(load_model(checkpoint), tmp_path / "x.onnx", width=2, height=2)


@pytest.mark.parametrize(("width", "height"), [(64, 40), (37, 29)])
def test_dynamic_graph_matches_pytorch_at_other_sizes(exported, width, height):
    """One graph for every size: a multiple of 4 (nothing to pad) and an odd size."""
    model, path, _ = exported
    session = onnx_session(path)
    inputs = example_inputs(model, width, height, seed=4)
    depth, state = session.run(OUTPUT_NAMES, dict(zip(INPUT_NAMES, (t.numpy() for t in inputs))))
    with torch.inference_mode():
        want_depth, want_state, _ = model.step(*inputs)
    assert depth.shape == (1, 1, height, width)
    np.testing.assert_allclose(depth, want_depth.numpy(), atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(state, want_state.numpy(), atol=1e-4, rtol=1e-4)


def test_static_export_and_int8_copy(tmp_path):
    model = _model()
    static = tmp_path / "static.onnx"
    report = export_onnx(model, static, width=32, height=24, dynamic=False)
    assert not report["dynamic"] and report["max_abs_diff"]["depth"] < 1e-4
    assert onnx_session(static).get_inputs()[0].shape == [1, 3, 24, 32]

    dynamic = tmp_path / "dynamic.onnx"
    export_onnx(model, dynamic, width=48, height=32, check=False)
    calibration = list(synthetic_frames(4, 48, 32, seed=5))
    int8 = quantize_int8(dynamic, tmp_path / "dynamic.int8.onnx", calibration)
    names = {n.op_type for n in __import__("onnx").load(str(int8)).graph.node}
    assert "QuantizeLinear" in names and "DequantizeLinear" in names
    inputs = example_inputs(model, 48, 32, seed=2)
    feed = dict(zip(INPUT_NAMES, (t.numpy() for t in inputs)))
    depth8, _ = onnx_session(int8).run(OUTPUT_NAMES, feed)
    depth32, _ = onnx_session(dynamic).run(OUTPUT_NAMES, feed)
    # int8 is an approximation: close in the mean, not to the last bit
    assert np.abs(depth8 - depth32).mean() < 0.1 * np.abs(depth32).mean()

    # measured against the float graph on the same steps (a review's case: never checked)
    diff = compare_int8(dynamic, int8, calibration)
    assert diff["frames"] == 4 and 0 < diff["depth_median_rel_diff"] < 0.1
    assert diff["depth_median_rel_diff"] <= diff["depth_p95_rel_diff"]
    assert compare_int8(dynamic, dynamic, calibration)["depth_p95_rel_diff"] == 0


@pytest.mark.parametrize(
    "change,message",
    [
        (lambda out: out + 0.5, "differs from PyTorch's by up to 0.5"),
        (lambda out: out * np.nan, "onnxruntime's depth holds NaN"),
    ],
)
def test_check_failure_leaves_the_old_file(tmp_path, monkeypatch, change, message):
    """onnxruntime giving other or non-finite numbers fails the export and replaces nothing."""
    import flowgru.apps.export as export

    real = export.onnx_session

    class Session:
        def __init__(self, path):
            self.inner = real(path)

        def get_inputs(self):
            return self.inner.get_inputs()

        def run(self, names, feed):
            depth, state = self.inner.run(names, feed)
            return [change(depth), state]

    monkeypatch.setattr(export, "onnx_session", Session)
    path = tmp_path / "step.onnx"
    path.write_bytes(b"old")
    with pytest.raises(export.ExportError, match=message):
        export_onnx(_model(), path, width=24, height=16, dynamic=False)
    assert path.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == [
        "step.onnx"
    ]


def test_non_finite_pytorch_output_names_the_weights(tmp_path, monkeypatch):
    import flowgru.apps.export as export

    real = export._run_torch
    monkeypatch.setattr(export, "_run_torch", lambda g, i: [a * np.nan for a in real(g, i)])
    with pytest.raises(export.ExportError, match="weights of --checkpoint are broken"):
        export_onnx(_model(), tmp_path / "s.onnx", width=24, height=16, dynamic=False)
    assert not any(tmp_path.iterdir())
