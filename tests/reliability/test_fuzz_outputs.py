"""Every output flag of every command pointed at every input (directly, through a symlink,
through ``..``, at a folder above it): refused in one line before any work, no file under the
test folder written, changed or lost (``flowgru.outputs``)."""

from __future__ import annotations

import numpy as np
import pytest
from reliability_helpers import (
    DATE,
    DRIVE,
    SEQ,
    kitti_root,
    snapshot,
    write_frames,
    write_predictions,
)

from flowgru.cli import main


def _evaluate_inputs(t):
    root, pred = kitti_root(t / "data"), write_predictions(t / "pred")
    (t / "split.txt").write_text(f"{DATE}/{DRIVE} 1 l\n")
    argv = ["evaluate", "--pred", str(pred), "--data", str(root), "--quiet"]
    argv += ["--split", str(t / "split.txt")]
    drive = root / DATE / DRIVE
    targets = {
        "calibration": root / DATE / "calib_cam_to_cam.txt",
        "prediction": pred / SEQ / "0000000001.png",
        "frame": drive / "image_02" / "data" / "0000000000.png",
        "sweep": drive / "velodyne_points" / "data" / "0000000002.bin",
        "split": t / "split.txt",
    }
    return argv, targets


def _with_links(t, targets):
    """Each target also through a symlink and through a ``..`` detour."""
    out = dict(targets)
    (t / "links").mkdir()
    (t / "detour").mkdir()
    for name, path in targets.items():
        link = t / "links" / f"{name}{path.suffix}"
        link.symlink_to(path)
        out[f"{name} (symlink)"] = link
        out[f"{name} (..)"] = t / "detour" / ".." / path.relative_to(t)
    return out


EVAL_FLAGS = ("--out", "--per-frame", "--plot", "--table")
EVAL_TARGETS = ("calibration", "prediction", "frame", "sweep", "split")
EVAL_CASES = [
    (flag, f"{name}{how}")
    for flag in EVAL_FLAGS
    for name in EVAL_TARGETS
    for how in ("", " (symlink)", " (..)")
]


@pytest.mark.parametrize("flag,target", EVAL_CASES, ids=[f"{f}={t}" for f, t in EVAL_CASES])
def test_evaluate_outputs_onto_inputs(tmp_path, capsys, flag, target):
    argv, targets = _evaluate_inputs(tmp_path)
    targets = _with_links(tmp_path, targets)
    _refused(tmp_path, capsys, argv + [flag, str(targets[target])], flag)


def _predict_setup(t, tiny_checkpoint):
    frames = write_frames(t / "in" / "frames")
    (t / "w").mkdir()
    ckpt = t / "w" / "m.safetensors"
    ckpt.write_bytes(tiny_checkpoint.read_bytes())
    (t / "lnk").symlink_to(frames)
    argv = ["predict", str(frames), "--checkpoint", str(ckpt), "--quiet", "--device", "cpu"]
    outs = {
        "the input": frames,
        "inside the input": frames / "d",
        "the input's parent": t / "in",
        "a symlink to the input": t / "lnk",
        "the input via ..": t / "in" / "x" / ".." / "frames",
        "the checkpoint's folder": t / "w",
    }
    return argv, outs


PREDICT_OUTS = (
    "the input",
    "inside the input",
    "the input's parent",
    "a symlink to the input",
    "the input via ..",
    "the checkpoint's folder",
)


@pytest.mark.parametrize("where", PREDICT_OUTS)
def test_predict_out_onto_inputs(tmp_path, capsys, tiny_checkpoint, where):
    argv, outs = _predict_setup(tmp_path, tiny_checkpoint)
    _refused(tmp_path, capsys, argv + ["--out", str(outs[where])], "--out")


STABILIZE_OUTS = ("pred", "frames", "pred's parent", "frames' parent", "symlink to pred")


@pytest.mark.parametrize("where", STABILIZE_OUTS)
def test_stabilize_out_onto_inputs(tmp_path, capsys, where):
    frames = write_frames(tmp_path / "a" / "frames")
    maps = tmp_path / "b" / "maps"
    maps.mkdir(parents=True)
    for i in range(3):
        np.save(maps / f"{i}.npy", np.full((32, 48), 5.0, np.float32))
    (tmp_path / "lnk").symlink_to(maps)
    out = {
        "pred": maps,
        "frames": frames,
        "pred's parent": tmp_path / "b",
        "frames' parent": tmp_path / "a",
        "symlink to pred": tmp_path / "lnk",
    }[where]
    argv = ["stabilize", "--pred", str(maps), "--frames", str(frames), "--out", str(out)]
    _refused(tmp_path, capsys, argv + ["--quiet"], "--out")


@pytest.mark.parametrize("flag", ["--onnx", "--json"])
@pytest.mark.parametrize("how", ["direct", "symlink"])
def test_export_outputs_onto_the_checkpoint(tmp_path, capsys, tiny_checkpoint, flag, how):
    ckpt = tmp_path / "m.safetensors"
    ckpt.write_bytes(tiny_checkpoint.read_bytes())
    target = ckpt
    if how == "symlink":
        target = tmp_path / "x.onnx"
        target.symlink_to(ckpt)
    argv = ["export", "--checkpoint", str(ckpt), "--size", "32x32"]
    argv += ["--onnx", str(tmp_path / "ok.onnx"), flag, str(target)]
    _refused(tmp_path, capsys, argv, flag)


def _refused(tmp_path, capsys, argv, flag):
    before = snapshot(tmp_path)
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert flag in lines[0] and "input" in lines[0], lines[0]
    assert snapshot(tmp_path) == before
