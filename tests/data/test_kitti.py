"""KITTI raw discovery, Velodyne ground truth (Eigen convention) and bad-data errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from data_helpers import make_kitti_root, pattern_image, write_rgb

from flowgru.data.calib import read_calib_file, read_kitti_calib
from flowgru.data.groundtruth import list_sequences
from flowgru.data.kitti import list_kitti_sequences
from flowgru.data.velodyne import read_velodyne, velodyne_depth
from flowgru.errors import DataError

SNIPPET_DRIVE = "2011_09_26/2011_09_26_drive_snippet_sync"
# Measured once on frame 0 of the snippet with this code; the independent re-implementation
# below checks the pixels themselves.
EXPECTED_VALID_FRAME0 = 16340


def _matrix(text: str, key: str, shape: tuple[int, int]) -> list[list[float]]:
    for line in text.splitlines():
        if line.startswith(key + ":"):
            nums = [float(t) for t in line.split(":", 1)[1].split()]
            return [nums[r * shape[1] : (r + 1) * shape[1]] for r in range(shape[0])]
    raise AssertionError(key)


def _mul(m: list[list[float]], v: list[float]) -> list[float]:
    return [sum(a * b for a, b in zip(row, v)) for row in m]


def reference_depth(bin_path, calib_dir, camera: int, height: int, width: int) -> np.ndarray:
    """Plain-Python Eigen-convention projection: sort far-to-near, later (nearer) overwrites."""
    cam_txt = (calib_dir / "calib_cam_to_cam.txt").read_text()
    velo_txt = (calib_dir / "calib_velo_to_cam.txt").read_text()
    R = _matrix(velo_txt, "R", (3, 3))
    T = [row[0] for row in _matrix(velo_txt, "T", (3, 1))]
    R0 = _matrix(cam_txt, "R_rect_00", (3, 3))
    P = _matrix(cam_txt, f"P_rect_0{camera}", (3, 4))
    raw = np.fromfile(bin_path, dtype=np.float32).reshape(-1, 4).tolist()
    hits = []
    for x, y, z, _ in raw:
        if x < 0:
            continue
        cam = [c + t for c, t in zip(_mul(R, [x, y, z]), T)]
        rect = _mul(R0, cam)
        u, v, w = _mul(P, rect + [1.0])
        col, row = round(u / w) - 1, round(v / w) - 1
        if 0 <= col < width and 0 <= row < height and w > 0:
            hits.append((w, row, col))
    depth = np.zeros((height, width), np.float32)
    for w, row, col in sorted(hits, reverse=True):
        depth[row, col] = w
    return depth


def test_snippet_sequence(snippet):
    seqs = list_sequences(snippet)
    assert [s.key for s in seqs] == [f"{SNIPPET_DRIVE}/image_02"]
    s = seqs[0]
    assert s.frames == list(range(48)) and s.size == (375, 1242)
    img = s.read_image(3)
    bgr = cv2.imread(str(snippet / SNIPPET_DRIVE / "image_02" / "data" / "0000000003.png"))
    assert img.dtype == np.uint8 and img.shape == (375, 1242, 3)
    np.testing.assert_array_equal(img, bgr[..., ::-1])
    assert s.relative_path(3, ".png").as_posix() == f"{SNIPPET_DRIVE}/image_02/0000000003.png"
    assert s.has_ground_truth(0) and s.previous(0) is None and s.previous(5) == 4


def test_snippet_velodyne_ground_truth(snippet):
    s = list_sequences(snippet)[0]
    gt = s.ground_truth(0)
    assert gt.dtype == np.float32 and gt.shape == (375, 1242)
    valid = gt > 0
    assert 1000 < valid.sum() < 100_000
    assert abs(int(valid.sum()) - EXPECTED_VALID_FRAME0) <= 20
    assert gt[valid].min() > 0 and gt[valid].max() <= 120
    ref = reference_depth(
        snippet / SNIPPET_DRIVE / "velodyne_points" / "data" / "0000000000.bin",
        snippet / "2011_09_26",
        2,
        375,
        1242,
    )
    np.testing.assert_array_equal(ref > 0, valid)
    np.testing.assert_allclose(gt, ref, rtol=1e-5, atol=1e-5)


def test_velodyne_known_answer(tmp_path):
    root = make_kitti_root(tmp_path, frames=1)
    calib = read_kitti_calib(root / "2011_09_26")
    pts = np.array(
        [[10, 0, 0, 1], [20, 0, 0, 1], [-5, 0, 0, 1], [10, 2, 1, 1], [1, 100, 0, 1]], np.float32
    )
    depth = velodyne_depth(pts, calib, 0, 32, 64)
    # (10,0,0): camera (0,0,10) -> u=32, v=16 -> pixel (31, 15); nearer than (20,0,0).
    assert depth[15, 31] == pytest.approx(10)
    # (10,2,1): camera (-2,-1,10) -> u=22, v=11 -> pixel (21, 10).
    assert depth[10, 21] == pytest.approx(10)
    assert (depth > 0).sum() == 2  # behind and out-of-image points dropped
    # camera 2 has P[0,3] = 2: u = 32.2 still rounds to column 31
    assert velodyne_depth(pts[:1], calib, 2, 32, 64)[15, 31] == pytest.approx(10)


def test_annotation_maps_preferred_and_gt_root(tmp_path):
    root = make_kitti_root(tmp_path / "raw", frames=3, annotated=True)
    s = list_sequences(root)[0]
    gt = s.ground_truth(2)
    np.testing.assert_allclose(gt[0, :3], [3.0, 3.01, 3.02], atol=1 / 256)
    # the official layout: annotations in a separate tree, raw without proj_depth
    raw = make_kitti_root(tmp_path / "raw2", frames=3)
    ann = tmp_path / "raw" / "2011_09_26" / "2011_09_26_drive_0001_sync" / "proj_depth"
    gt_root = tmp_path / "gt"
    (gt_root / "val" / "2011_09_26_drive_0001_sync").mkdir(parents=True)
    ann.rename(gt_root / "val" / "2011_09_26_drive_0001_sync" / "proj_depth")
    s2 = list_sequences(raw, gt_root=gt_root)[0]
    np.testing.assert_array_equal(s2.ground_truth(2), gt)
    assert not list_sequences(raw)[0].has_ground_truth(2)  # no velodyne, no annotation


def test_both_cameras_are_sequences(tmp_path):
    make_kitti_root(tmp_path, frames=2, camera="image_02")
    make_kitti_root(tmp_path, frames=2, camera="image_03")
    keys = [s.key for s in list_kitti_sequences(tmp_path)]
    assert keys == [f"2011_09_26/2011_09_26_drive_0001_sync/image_0{c}" for c in (2, 3)]


def _data_dir(root):
    return root / "2011_09_26" / "2011_09_26_drive_0001_sync" / "image_02" / "data"


def test_truncated_and_garbage_png(tmp_path):
    root = make_kitti_root(tmp_path, frames=3)
    path = _data_dir(root) / "0000000001.png"
    path.write_bytes(path.read_bytes()[:-30])
    s = list_sequences(root)[0]
    with pytest.raises(DataError, match="0000000001.png"):
        s.read_image(1)
    (_data_dir(root) / "0000000002.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"junk" * 10)
    with pytest.raises(DataError, match="0000000002.png"):
        list_sequences(root)[0].read_image(2)


def test_bin_not_multiple_of_16(tmp_path):
    path = tmp_path / "0000000000.bin"
    path.write_bytes(np.zeros(9, np.float32).tobytes())
    with pytest.raises(DataError, match=r"0000000000\.bin.*multiple of 16"):
        read_velodyne(path)
    path.write_bytes(np.arange(8, dtype=np.float32).tobytes())
    np.testing.assert_array_equal(read_velodyne(path), np.arange(8).reshape(2, 4))


def test_calibration_missing_key(tmp_path):
    root = make_kitti_root(tmp_path, frames=1)
    cam = root / "2011_09_26" / "calib_cam_to_cam.txt"
    cam.write_text("\n".join(line for line in cam.read_text().splitlines() if "R_rect" not in line))
    with pytest.raises(DataError, match=r"calib_cam_to_cam\.txt.*R_rect_00"):
        read_kitti_calib(root / "2011_09_26").velo_to_image(2)
    assert read_calib_file(cam).get("P_rect_02", 12)[3] == 2


def test_frames_of_different_sizes(tmp_path):
    root = make_kitti_root(tmp_path, frames=3)
    write_rgb(_data_dir(root) / "0000000002.png", pattern_image(2, 30, 64))
    with pytest.raises(DataError, match=r"0000000002\.png.*64x30") as exc:
        list_sequences(root)
    assert "0000000000.png" in str(exc.value)


def test_gap_in_numbering(tmp_path):
    root = make_kitti_root(tmp_path, frames=5)
    (_data_dir(root) / "0000000002.png").unlink()
    with pytest.raises(DataError, match=r"0000000001\.png.*0000000003\.png"):
        list_sequences(root)


def test_synthetic_date_and_flow_gt(tmp_path):
    root = make_kitti_root(
        tmp_path, frames=2, date="2000_01_01", drive="2000_01_01_drive_0000_sync"
    )
    (root / "2000_01_01" / "2000_01_01_drive_0000_sync" / "flow_gt" / "image_02").mkdir(
        parents=True
    )
    s = list_sequences(root)[0]
    assert s.key == "2000_01_01/2000_01_01_drive_0000_sync/image_02"
    assert s.flow_gt_path(1).name == "0000000001.flo"


def test_not_a_data_root(tmp_path):
    with pytest.raises(DataError, match=str(tmp_path)):
        list_sequences(tmp_path)
