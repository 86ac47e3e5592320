"""Shot cuts (issue 12): drives of different synthetic streets concatenated into one video.

The cut positions are known (where one drive ends and the next begins): every cut must be
found and no false cut declared inside a drive; at a cut the memory starts anew, so the
depth there equals that of the next drive predicted on its own.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from flowgru.cli import main
from flowgru.data.synthetic import render, writer
from flowgru.engine.cuts import CutDetector, Cuts, read_cut_file
from flowgru.errors import ConfigError, DataError
from flowgru.flow.backends import get_backend
from flowgru.io.depth_png import read_depth_png
from flowgru.model import FlowGRU, ModelConfig
from flowgru.weights import save_weights

W, H, FRAMES, SEEDS = 256, 80, 5, (2000, 2001, 2002)
CUTS = [FRAMES * i for i in range(1, len(SEEDS))]


@pytest.fixture(scope="module")
def concatenated(tmp_path_factory) -> tuple[Path, list[np.ndarray]]:
    """An image folder: the drives one after the other; and the frames in memory."""
    out = tmp_path_factory.mktemp("cuts")
    intr = render.Intrinsics.kitti(W, H)
    writer.write_calib(out / "synth", intr)
    frames = []
    for seed in SEEDS:
        writer.write_drive(out / "synth", seed, FRAMES, intr)
        folder = out / "synth" / writer.DATE / writer.drive_name(seed) / "image_02" / "data"
        for path in sorted(folder.glob("*.png")):
            frames.append(cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB))
    video = out / "video"
    video.mkdir()
    for i, rgb in enumerate(frames):
        cv2.imwrite(str(video / f"{i:05d}.png"), rgb[..., ::-1])
    return video, frames


def test_every_cut_found_no_false_cut(concatenated):
    _, frames = concatenated
    flow = get_backend("dis", preset="medium")
    cuts = Cuts()
    cuts.begin("video")
    for i in range(1, len(frames)):
        cuts.check(i, frames[i - 1], frames[i], flow(frames[i - 1], frames[i]))
    assert cuts.end() == CUTS
    # margins: inside a drive both cues stay well below the thresholds
    det = CutDetector()
    inside = [
        det.scores(frames[i - 1], frames[i], flow(frames[i - 1], frames[i]))
        for i in range(1, len(frames))
        if i not in CUTS
    ]
    assert (
        max(d for d, _ in inside) < det.hist_low and max(f for _, f in inside) < det.fail_threshold
    )


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=0.125, output_bias=8.0)).eval()
    path = tmp_path_factory.mktemp("ckpt") / "tiny.safetensors"
    save_weights(path, model)
    return path


def _write(folder: Path, frames: list[np.ndarray]) -> Path:
    folder.mkdir()
    for i, rgb in enumerate(frames):
        cv2.imwrite(str(folder / f"{i:05d}.png"), rgb[..., ::-1])
    return folder


def test_predict_resets_memory_at_cuts(concatenated, tiny_checkpoint, tmp_path):
    _, frames = concatenated
    clip = _write(tmp_path / "clip", frames[FRAMES - 3 : FRAMES + 3])  # a cut at index 3
    out = tmp_path / "pred"
    args = ["predict", str(clip), "--out", str(out), "--checkpoint", str(tiny_checkpoint)]
    args += ["--no-video", "--quiet", "--device", "cpu"]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cuts"]["mode"] == "auto"
    assert summary["sequences"][0]["cuts"] == [3]
    # the frame after a cut is predicted from a zero state: as the next drive's first frame
    alone = _write(tmp_path / "alone", frames[FRAMES : FRAMES + 1])
    assert main([*args[:1], str(alone), "--out", str(tmp_path / "p2"), *args[4:]]) == 0
    got = read_depth_png(out / "depth" / f"{3:010d}.png")
    np.testing.assert_array_equal(got, read_depth_png(tmp_path / "p2" / "depth" / f"{0:010d}.png"))
    off = tmp_path / "off"
    assert main([*args[:3], str(off), *args[4:], "--cuts", "off"]) == 0
    assert not np.array_equal(got, read_depth_png(off / "depth" / f"{3:010d}.png"))
    # a file: exactly the listed cuts (INDEX for every sequence, or KEY INDEX)
    listed = tmp_path / "cuts.txt"
    listed.write_text("# shots\n2\nclip 4\nother 5\n")
    assert read_cut_file(listed) == {None: {2}, "clip": {4}, "other": {5}}
    bom = tmp_path / "bom.txt"  # a Windows editor's byte-order mark, read as split files are
    bom.write_bytes(b"\xef\xbb\xbf2\nclip 4\n")
    assert read_cut_file(bom) == {None: {2}, "clip": {4}}
    assert main([*args, "--cuts", str(listed), "--force"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sequences"][0]["cuts"] == [2, 4] and summary["cuts"]["mode"] == str(listed)


def test_bad_cut_options(tmp_path):
    with pytest.raises(ConfigError, match="--cuts"):
        Cuts.from_option(str(tmp_path / "missing.txt"))
    bad = tmp_path / "bad.txt"
    bad.write_text("0\n")
    with pytest.raises(DataError, match="line 1"):
        Cuts.from_option(str(bad))
    assert Cuts.from_option("off") is None
