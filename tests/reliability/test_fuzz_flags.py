"""Every numeric flag of every command, fed values that are not finite or out of range: one
error line naming the flag, exit 1, nothing written (``flowgru.numbers``)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from reliability_helpers import kitti_root, snapshot, write_frames, write_predictions

from flowgru.cli import main

BAD_FLOATS = ("nan", "inf", "-inf", "-1")


def _setup(tmp, command, tiny_checkpoint):
    """argv of a sound run of ``command`` (each flag below is appended to it)."""
    if command == "predict":
        frames = write_frames(tmp / "frames")
        return ["predict", str(frames), "--out", str(tmp / "o"), "--quiet", "--no-video"] + [
            "--checkpoint",
            str(tiny_checkpoint),
            "--device",
            "cpu",
        ]
    if command == "evaluate":
        root, pred = kitti_root(tmp / "data"), write_predictions(tmp / "pred")
        return ["evaluate", "--pred", str(pred), "--data", str(root), "--quiet"]
    if command == "stabilize":
        frames, maps = write_frames(tmp / "frames"), tmp / "maps"
        maps.mkdir()
        for i in range(3):
            np.save(maps / f"{i}.npy", np.full((32, 48), 5.0, np.float32))
        return ["stabilize", "--pred", str(maps), "--frames", str(frames), "--out", str(tmp / "o")]
    if command == "flow":
        return ["flow", "--data", str(kitti_root(tmp / "data", velodyne=False)), "--no-progress"]
    if command == "demo":
        return ["demo", "--out", str(tmp / "d")]
    if command == "synth":
        return ["synth", "--out", str(tmp / "s"), "--size", "32x24"]
    if command == "export":
        return ["export", "--checkpoint", str(tiny_checkpoint), "--onnx", str(tmp / "m.onnx")]
    if command == "train":
        cfg = {
            "model": {"width": 0.125},
            "data": {"kind": "toy", "crop": [32, 64], "clip_length": 2, "chunk_size": 2},
            "train": {"epochs": 1, "batch_size": 2, "max_steps": 1, "progress": False},
        }
        (tmp / "c.yaml").write_text(yaml.safe_dump(cfg))
        return ["train", "--config", str(tmp / "c.yaml"), "--out", str(tmp / "r")]
    raise AssertionError(command)


FLAGS = [
    *[("predict", "--fps", v) for v in (*BAD_FLOATS, "0", "1e9")],
    *[("predict", "--min-depth", v) for v in (*BAD_FLOATS, "1e9")],
    *[("evaluate", "--cap", v) for v in (*BAD_FLOATS, "0", "1e300")],
    *[("evaluate", "--min-depth", v) for v in (*BAD_FLOATS, "1e300")],
    *[("evaluate", "--png-scale", v) for v in (*BAD_FLOATS, "0", "1e300", "1e-300")],
    *[("stabilize", "--png-scale", v) for v in (*BAD_FLOATS, "0", "1e300", "1e-300")],
    *[("stabilize", "--strength", v) for v in (*BAD_FLOATS, "1.5")],
    *[("flow", "--workers", v) for v in ("0", "-1", "100000")],
    *[("demo", "--frames", v) for v in ("0", "1", "-3", "1000000000")],
    ("demo", "--seed", "-1"),
    *[("synth", "--frames", v) for v in ("0", "-1")],
    ("synth", "--drives", "0"),
    ("synth", "--seed", "-1"),
    *[("export", "--opset", v) for v in ("0", "15", "99")],
    *[("export", "--size", v) for v in ("3x3", "0x0", "100000x10", "wide")],
    *[("predict", "--size", v) for v in ("3x3", "100000x10", "wide")],
    *[("synth", "--size", v) for v in ("8x8", "9000x9000")],
    *[
        ("train", "--set", v)
        for v in (
            "data.workers=-1",
            "val.every=0",
            "train.batch_size=0",
            "train.bptt=0",
            "optim.lr=.nan",
            "optim.lr=-1",
            "data.crop=[4,4]",
            "data.crop=[100000,64]",
            "data.clip_length=0",
        )
    ],
]


@pytest.mark.parametrize("command,flag,value", FLAGS, ids=[f"{c}{f}={v}" for c, f, v in FLAGS])
def test_bad_number_is_one_line_naming_the_flag(
    tmp_path, capsys, tiny_checkpoint, command, flag, value
):
    argv = _setup(tmp_path, command, tiny_checkpoint) + [f"{flag}={value}"]  # "-inf" too
    before = snapshot(tmp_path)
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    named = value.split("=")[0] if flag == "--set" else flag
    assert named in lines[0], lines[0]
    assert snapshot(tmp_path) == before
