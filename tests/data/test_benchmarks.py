"""Benchmark readers, each on a tiny fixture written here in the dataset's documented format
(the bytes of .dpt / .cam files by hand with ``struct``, not with the module's writers)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from flowgru.data.benchmarks import list_layout
from flowgru.data.benchmarks.sintel import read_cam, read_dpt
from flowgru.data.benchmarks.tum import associate, quaternion_pose
from flowgru.data.poses import camera_geometry
from flowgru.errors import ConfigError, DataError


# -- ScanNet (SensReader export) -------------------------------------------------------------
def write_scannet_scene(folder: Path, stems, depth_hw=(24, 32), colour_hw=(30, 40), seed=0):
    rng = np.random.default_rng(seed)
    for sub in ("color", "depth", "pose", "intrinsic"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    K = np.array([[30.0, 0, 16.2, 0], [0, 31.0, 11.7, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.savetxt(folder / "intrinsic" / "intrinsic_depth.txt", K)
    depths, poses = {}, {}
    for n, i in enumerate(stems):
        colour = rng.integers(0, 255, (*colour_hw, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / "color" / f"{i}.jpg"), colour)
        mm = rng.integers(500, 4000, depth_hw).astype(np.uint16)
        mm[0, 0] = 0
        cv2.imwrite(str(folder / "depth" / f"{i}.png"), mm)
        pose = np.eye(4)
        pose[:3, 3] = (0.1 * n, 0.0, 0.05 * n)
        np.savetxt(folder / "pose" / f"{i}.txt", pose)
        depths[i], poses[i] = mm, pose
    return K, depths, poses


def test_scannet_sensreader_layout(tmp_path):
    K, depths, poses = write_scannet_scene(tmp_path / "scene0001_00", [0, 10, 20, 30, 100])
    write_scannet_scene(tmp_path / "scene0000_00", [0, 1])
    seqs = list_layout("scannet", tmp_path)
    assert [s.key for s in seqs] == ["scene0000_00", "scene0001_00"]  # sorted
    seq = seqs[1]
    assert seq.frames == [0, 1, 2, 3, 4] and seq.size == (30, 40)  # colour size
    assert [seq.frame_name(f) for f in seq.frames] == ["0", "10", "20", "30", "100"]  # int sort
    assert seq.relative_path(4, ".npy") == Path("scene0001_00/100.npy")
    gt = seq.ground_truth(4)
    assert gt.shape == (24, 32) and gt[0, 0] == 0.0
    np.testing.assert_allclose(gt, depths[100] / 1000.0, rtol=1e-6)  # millimetres
    Kd, P = camera_geometry(seq)
    np.testing.assert_array_equal(Kd, K[:3, :3])
    np.testing.assert_array_equal(P[3], poses[30])
    assert seq.camera.size == (24, 32)
    strided = list_layout("scannet", tmp_path / "scene0001_00", max_frames=2, stride=2)[0]
    assert [strided.frame_name(f) for f in strided.frames] == ["0", "20"]
    assert list_layout("scannet", tmp_path, scenes=1)[0].key == "scene0000_00"


def test_scannet_bad_inputs_name_the_file(tmp_path):
    scene = tmp_path / "scene0002_00"
    write_scannet_scene(scene, [0, 1])
    (scene / "pose" / "1.txt").write_text("-inf -inf -inf -inf\n" * 4)
    seq = list_layout("scannet", scene)[0]
    with pytest.raises(DataError, match=r"1\.txt.*non-finite"):
        camera_geometry(seq)
    cv2.imwrite(str(scene / "depth" / "1.png"), np.zeros((24, 32), np.uint8))
    with pytest.raises(DataError, match=r"1\.png.*uint16"):
        seq.ground_truth(1)
    (scene / "intrinsic" / "intrinsic_depth.txt").unlink()
    with pytest.raises(DataError, match="intrinsic_depth.txt.*not found"):
        list_layout("scannet", scene)
    with pytest.raises(DataError, match="no ScanNet scene"):
        list_layout("scannet", tmp_path / "scene0002_00" / "pose")


# -- MPI Sintel ------------------------------------------------------------------------------
TAG = struct.pack("<f", 202021.25)


def write_sintel(root: Path, scene="alley_1", frames=3, hw=(6, 8), pass_name="final"):
    train = root / "training"
    rng = np.random.default_rng(1)
    out = {}
    for f in range(1, frames + 1):
        for sub in (pass_name, "depth", "camdata_left"):
            (train / sub / scene).mkdir(parents=True, exist_ok=True)
        cv2.imwrite(
            str(train / pass_name / scene / f"frame_{f:04d}.png"),
            rng.integers(0, 255, (*hw, 3), dtype=np.uint8),
        )
        depth = rng.uniform(1, 50, hw).astype(np.float32)
        header = TAG + struct.pack("<ii", hw[1], hw[0])  # width, height
        (train / "depth" / scene / f"frame_{f:04d}.dpt").write_bytes(header + depth.tobytes())
        M = np.array([[100.0, 0, 4], [0, 100, 3], [0, 0, 1]])
        N = np.hstack([np.eye(3), [[0.0], [0.0], [-0.5 * f]]])  # world to camera
        data = TAG + struct.pack("<9d", *M.ravel()) + struct.pack("<12d", *N.ravel())
        (train / "camdata_left" / scene / f"frame_{f:04d}.cam").write_bytes(data)
        out[f] = (depth, M, N)
    return out


def test_sintel_dpt_cam_and_passes(tmp_path):
    data = write_sintel(tmp_path)
    (seq,) = list_layout("sintel", tmp_path)
    assert seq.key == "alley_1" and seq.frames == [1, 2, 3] and seq.size == (6, 8)
    assert seq.relative_path(2, ".npy") == Path("alley_1/frame_0002.npy")
    np.testing.assert_array_equal(seq.ground_truth(2), data[2][0])
    K, poses = camera_geometry(seq)
    np.testing.assert_array_equal(K, data[1][1])
    # world-to-camera z' = z - 0.5 f: the camera sits at z = +0.5 f in the world
    np.testing.assert_allclose(poses[3][:3, 3], [0, 0, 1.5])
    np.testing.assert_array_equal(
        read_dpt(tmp_path / "training/depth/alley_1/frame_0001.dpt"), data[1][0]
    )
    with pytest.raises(DataError, match="clean.*not found"):
        list_layout("sintel", tmp_path, pass_name="clean")
    assert list_layout("sintel", tmp_path / "training", max_frames=2)[0].frames == [1, 2]


def test_sintel_bad_files(tmp_path):
    write_sintel(tmp_path)
    dpt = tmp_path / "training/depth/alley_1/frame_0002.dpt"
    dpt.write_bytes(dpt.read_bytes()[:-8])
    with pytest.raises(DataError, match="frame_0002.dpt.*truncated"):
        read_dpt(dpt)
    (seq,) = list_layout("sintel", tmp_path)
    cam = tmp_path / "training/camdata_left/alley_1/frame_0003.cam"
    M = np.array([[200.0, 0, 4], [0, 200, 3], [0, 0, 1]])  # another focal length
    cam.write_bytes(cam.read_bytes()[:4] + M.tobytes() + cam.read_bytes()[76:])
    with pytest.raises(DataError, match="frame_0003.cam.*intrinsics differ"):
        camera_geometry(seq)
    cam = tmp_path / "training/camdata_left/alley_1/frame_0001.cam"
    cam.write_bytes(b"\0\0\0\0" + cam.read_bytes()[4:])
    with pytest.raises(DataError, match="frame_0001.cam.*tag"):
        read_cam(cam)


# -- TUM RGB-D and Bonn ------------------------------------------------------------------------
def test_associate_takes_the_closest_pairs_first():
    # 0.004 is 0.004 from 0.0 and 0.006 from 0.01: it goes to 0.0; 0.01 stays unmatched
    assert associate([0.0, 0.01], [0.004]) == [(0, 0)]
    assert associate([0.0, 1.0], [1.015, 0.03]) == [(1, 0)]  # 0.03 is too far from 0.0
    assert associate([0.0, 1.0], [0.019, 1.0]) == [(0, 0), (1, 1)]


def test_quaternion_pose():
    s = math.sqrt(0.5)
    T = quaternion_pose([1, 2, 3, 0, 0, s, s])  # 90° about z
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_array_equal(T[:3, 3], [1, 2, 3])


def write_tum(folder: Path, n=4, hw=(6, 8)):
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    rng = np.random.default_rng(2)
    rgb_lines, depth_lines, gt_lines, depths = ["# color images"], ["# depth"], ["# gt"], []
    for i in range(n):
        t = 1305031102.0 + i / 30
        name = f"{t:.6f}"
        cv2.imwrite(
            str(folder / "rgb" / f"{name}.png"), rng.integers(0, 255, (*hw, 3), dtype=np.uint8)
        )
        raw = rng.integers(1000, 20000, hw).astype(np.uint16)
        dname = f"{t + 0.004:.6f}"
        cv2.imwrite(str(folder / "depth" / f"{dname}.png"), raw)
        depths.append(raw)
        rgb_lines.append(f"{name} rgb/{name}.png")
        depth_lines.append(f"{dname} depth/{dname}.png")
        gt_lines.append(f"{t - 0.003:.4f} {0.1 * i} 0 0 0 0 0 1")
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (folder / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
    return depths


@pytest.mark.parametrize("kind", ["tum", "bonn"])
def test_tum_and_bonn_layout(tmp_path, kind):
    depths = write_tum(tmp_path / "rgbd_dataset_freiburg1_xyz")
    (seq,) = list_layout(kind, tmp_path)
    assert seq.frames == [0, 1, 2, 3] and seq.kind == kind
    assert seq.frame_name(1) == f"{1305031102.0 + 1 / 30:.6f}"
    np.testing.assert_allclose(seq.ground_truth(2), depths[2] / 5000.0, rtol=1e-6)
    K, poses = camera_geometry(seq)
    expected = (525.0, 319.5) if kind == "tum" else (542.822841, 315.593520)
    assert (K[0, 0], K[0, 2]) == expected
    np.testing.assert_allclose(poses[3][:3, 3], [0.3, 0, 0])
    (tmp_path / "rgbd_dataset_freiburg1_xyz" / "intrinsics.txt").write_text("1 2 3 4\n")
    K, _ = camera_geometry(list_layout(kind, tmp_path, max_frames=2, start=1)[0])
    assert (K[0, 0], K[1, 1], K[0, 2], K[1, 2]) == (1, 2, 3, 4)


def test_tum_bad_inputs(tmp_path):
    folder = tmp_path / "seq"
    write_tum(folder)
    gt = folder / "groundtruth.txt"
    gt.write_text("# nothing near\n1.0 0 0 0 0 0 0 1\n")
    with pytest.raises(DataError, match="groundtruth.txt.*no ground-truth pose"):
        camera_geometry(list_layout("tum", folder)[0])
    (folder / "depth.txt").write_text("abc depth/x.png\n")
    with pytest.raises(DataError, match=r"depth.txt:1.*not a number"):
        list_layout("tum", folder)
    with pytest.raises(ConfigError, match="layout"):
        list_layout("nope", folder)


# -- splits shipped with the package ---------------------------------------------------------
def test_shipped_splits_by_name():
    from flowgru.data.splits import SPLIT_NAMES, read_split, split_path

    sizes = {"eigen": 697, "eigen-first-frame": 675, "eigen-test-drives": 28, "eigen-tmpr": 27}
    for name in SPLIT_NAMES:
        assert split_path(name).is_file(), name
    for name, count in sizes.items():
        assert len(read_split(name).entries) == count, name
    assert read_split("eigen").format == "monodepth"
    assert read_split("eigen-first-frame").format == "image_paths"
    with pytest.raises(DataError, match="not found"):
        read_split("eigen-nope")


# -- NYU-v2 sync sequences ---------------------------------------------------------------------
def test_nyu_sync_layout(tmp_path):
    scene = tmp_path / "sync" / "kitchen_0028b"
    scene.mkdir(parents=True)
    rng = np.random.default_rng(7)
    maps = {}
    for n in (0, 1, 2, 5):  # a gap: frames are numbered by position, named by stem
        cv2.imwrite(str(scene / f"rgb_{n:05d}.jpg"), rng.integers(0, 255, (12, 16, 3), np.uint8))
        mm = rng.integers(500, 9000, (12, 16)).astype(np.uint16)
        cv2.imwrite(str(scene / f"sync_depth_{n:05d}.png"), mm)
        maps[n] = mm
    (seq,) = list_layout("nyu", tmp_path)
    assert seq.key == "kitchen_0028b" and seq.frames == [0, 1, 2, 3]
    assert seq.relative_path(3, ".npy") == Path("kitchen_0028b/rgb_00005.npy")
    np.testing.assert_allclose(seq.ground_truth(3), maps[5] / 1000.0, rtol=1e-6)
    assert seq.camera is None
    with pytest.raises(DataError, match="no camera poses"):
        camera_geometry(seq)
    assert list_layout("nyu", scene, max_frames=2)[0].frames == [0, 1]
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no NYU-v2 scene"):
        list_layout("nyu", tmp_path / "empty")
