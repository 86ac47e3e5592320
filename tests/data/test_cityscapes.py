"""Cityscapes snippets (fixtures in the real layout) and depth from disparity."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from data_helpers import pattern_image, write_rgb

from flowgru.data.cityscapes import disparity_to_depth
from flowgru.data.groundtruth import list_sequences
from flowgru.errors import DataError

H, W = 16, 24
BASELINE, FX = 0.209313, 2262.52


def make_cityscapes(root, split="val", city="lindau", seq=1, frames=range(30), gt=(19,)):
    base = f"{city}_{seq:06d}"
    for f in frames:
        write_rgb(
            root / "leftImg8bit_sequence" / split / city / f"{base}_{f:06d}_leftImg8bit.png",
            pattern_image(f, H, W),
        )
    for f in gt:
        raw = np.arange(H * W, dtype=np.uint16).reshape(H, W) * 50
        raw[0, 0], raw[0, 1] = 0, 1  # invalid, zero disparity
        disp = root / "disparity" / split / city / f"{base}_{f:06d}_disparity.png"
        disp.parent.mkdir(parents=True, exist_ok=True)
        assert cv2.imwrite(str(disp), raw)
        cam = root / "camera" / split / city / f"{base}_{f:06d}_camera.json"
        cam.parent.mkdir(parents=True, exist_ok=True)
        cam.write_text(json.dumps({"extrinsic": {"baseline": BASELINE}, "intrinsic": {"fx": FX}}))
    return root


def test_snippet_and_depth_from_disparity(tmp_path):
    root = make_cityscapes(tmp_path)
    (s,) = list_sequences(root)
    assert s.key == "leftImg8bit_sequence/val/lindau/lindau_000001"
    assert s.frames == list(range(30)) and s.size == (H, W)
    assert s.relative_path(19, ".png").as_posix() == "val/lindau/lindau_000001_000019.png"
    assert [f for f in s.frames if s.has_ground_truth(f)] == [19]
    assert s.ground_truth(18) is None
    depth = s.ground_truth(19)
    p = np.arange(H * W, dtype=np.float64).reshape(H, W) * 50
    expected = BASELINE * FX / ((p - 1) / 256)
    ok = np.ones((H, W), bool)
    ok[0, :2] = False
    np.testing.assert_allclose(depth[ok], expected[ok], rtol=1e-6)
    assert depth[0, 0] == 0 and depth[0, 1] == 0
    np.testing.assert_array_equal(s.read_image(7), pattern_image(7, H, W))


def test_disparity_formula_values():
    raw = np.array([[0, 1, 257, 513]], np.uint16)
    np.testing.assert_allclose(disparity_to_depth(raw, 0.5, 1000.0), [[0, 0, 500.0, 250.0]])


def test_several_snippets_in_one_sequence_number(tmp_path):
    root = make_cityscapes(
        tmp_path, city="frankfurt", seq=0, frames=[*range(10, 40), *range(100, 130)], gt=(29, 119)
    )
    seqs = list_sequences(root)
    assert [s.key for s in seqs] == [
        "leftImg8bit_sequence/val/frankfurt/frankfurt_000000_000010",
        "leftImg8bit_sequence/val/frankfurt/frankfurt_000000_000100",
    ]
    assert seqs[1].frames == list(range(100, 130)) and seqs[1].has_ground_truth(119)


def test_bad_camera_file(tmp_path):
    root = make_cityscapes(tmp_path, frames=range(3), gt=(1,))
    cam = root / "camera" / "val" / "lindau" / "lindau_000001_000001_camera.json"
    cam.write_text(json.dumps({"intrinsic": {"fx": FX}}))
    with pytest.raises(DataError, match="lindau_000001_000001_camera.json"):
        list_sequences(root)[0].ground_truth(1)


def test_frames_of_different_sizes(tmp_path):
    root = make_cityscapes(tmp_path, frames=range(3), gt=())
    bad = root / "leftImg8bit_sequence" / "val" / "lindau" / "lindau_000001_000002_leftImg8bit.png"
    write_rgb(bad, pattern_image(2, H + 1, W))
    with pytest.raises(DataError, match="lindau_000001_000002_leftImg8bit.png"):
        list_sequences(root)


@pytest.mark.parametrize("baseline", ["NaN", -0.2, 0])
def test_a_camera_baseline_that_is_no_distance_is_named(tmp_path, baseline):
    """A review's case: a baseline of NaN, -0.2 or 0 gave no valid depth and was blamed on the
    depth range or crop; it is named in its camera file."""
    root = make_cityscapes(tmp_path, frames=range(3), gt=(1,))
    cam = root / "camera" / "val" / "lindau" / "lindau_000001_000001_camera.json"
    data = json.loads(cam.read_text())
    data["extrinsic"]["baseline"] = baseline
    cam.write_text(json.dumps(data).replace('"NaN"', "NaN"))
    with pytest.raises(DataError, match="camera file's extrinsic.baseline is .*must be > 0") as e:
        list_sequences(root)[0].ground_truth(1)
    assert "lindau_000001_000001_camera.json" in str(e.value)
