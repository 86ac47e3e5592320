"""Training-time validation runs through the streaming engine and gives the numbers of
``flowgru predict`` + ``flowgru evaluate`` on the same frames."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from flowgru.cli import main
from flowgru.data.groundtruth import list_sequences
from flowgru.data.synthetic import render, writer
from flowgru.engine.sinks import DepthPngSink
from flowgru.engine.stream import StreamJob, stream
from flowgru.engine.streamer import DepthStreamer
from flowgru.evaluate.runner import evaluate
from flowgru.flow.backends import get_backend
from flowgru.model import FlowGRU, ModelConfig
from flowgru.train.config import config_from_dict
from flowgru.train.validate import validate
from flowgru.weights import save_weights

W, H, FRAMES = 160, 48, 5
KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "tdt", "tdt_lt1", "tdt_lt2")


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    intr = render.Intrinsics.kitti(W, H)
    writer.write_calib(root, intr)
    writer.write_drive(root, 3, FRAMES, intr)
    return root


def _model() -> FlowGRU:
    torch.manual_seed(0)
    return FlowGRU(ModelConfig(width=0.125, init="residual", output_bias=10.0)).eval()


def test_validation_equals_predict_then_evaluate(synth_root, tmp_path):
    cfg = config_from_dict(
        {"val": {"root": str(synth_root), "flow": "gt", "crop": "none", "frames": FRAMES}}
    )
    model = _model()
    got = validate(model, cfg, torch.device("cpu"))
    assert got["frames"] == FRAMES and got["tdt_frames"] == FRAMES - 1

    # the same frames through the engine into depth PNGs, then the evaluation of those files
    seq = list_sequences(synth_root)[0]
    gt_flow = get_backend("file")
    items = lambda: (  # noqa: E731
        (seq.read_image(f), gt_flow.frame_flow(seq, f, None, None) if i else None)
        for i, f in enumerate(seq.frames)
    )
    job = StreamJob(seq.key, items, lambda i: seq.relative_path(seq.frames[i], ".png"))
    stream(DepthStreamer(_model(), flow=None), job, [DepthPngSink(tmp_path / "pred")])
    want = evaluate(tmp_path / "pred", synth_root, tdt_flow="gt", crop="none")
    for key in KEYS:  # equal up to the PNGs' 1/256 m steps
        assert got[key] == pytest.approx(want[key], rel=2e-3, abs=2e-3), key


def test_predict_cli_writes_what_the_engine_writes(synth_root, tmp_path):
    """`flowgru predict` is the engine with DIS flow and PNG sinks: the same bytes."""
    model_file = tmp_path / "m.safetensors"
    save_weights(model_file, _model())
    args = ["predict", str(synth_root), "--out", str(tmp_path / "cli"), "--checkpoint"]
    args += [str(model_file), "--no-video", "--quiet", "--precision", "fp32"]
    assert main(args) == 0
    seq = list_sequences(synth_root)[0]
    job = StreamJob(
        seq.key,
        lambda: (seq.read_image(f) for f in seq.frames),
        lambda i: seq.relative_path(seq.frames[i], ".png"),
    )
    streamer = DepthStreamer(_model(), flow="dis", precision="fp32")
    stream(streamer, job, [DepthPngSink(tmp_path / "lib")])
    lib = sorted((tmp_path / "lib").rglob("*.png"))
    assert len(lib) == FRAMES
    for png in lib:
        cli = tmp_path / "cli" / png.relative_to(tmp_path / "lib")
        assert cli.read_bytes() == png.read_bytes(), png.name
