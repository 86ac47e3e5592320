"""Scoring other methods' outputs: formats, kinds, alignments, TAE and OPW (issue 12).

Each metric is checked against a case small enough to compute by hand; the end-to-end tests
score a tiny synthetic drive (exact poses) written in the test.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from flowgru.cli import main
from flowgru.data.poses import camera_geometry, oxts_pose
from flowgru.data.synthetic import render, writer
from flowgru.errors import ConfigError, DataError
from flowgru.evaluate.align import DisparityFit, apply_disparity_fit
from flowgru.evaluate.formats import read_map, to_depth, to_disparity
from flowgru.evaluate.opw import frame_opw
from flowgru.evaluate.runner import evaluate
from flowgru.evaluate.tae import frame_tae, reproject_depth
from flowgru.io.depth_png import read_depth_png

W, H, FRAMES, SEED = 128, 48, 5, 3
CONTRACT = {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "tdt", "tdt_lt1"}
CONTRACT |= {"tdt_lt2", "tdt_lt3", "frames"}


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth12")
    intr = render.Intrinsics.kitti(W, H)
    writer.write_calib(out, intr)
    writer.write_drive(out, SEED, FRAMES, intr)
    return out


def _gt_dir(root: Path) -> Path:
    return root / writer.DATE / writer.drive_name(SEED) / "proj_depth" / "groundtruth" / "image_02"


def _rel(frame: int | None = None) -> Path:
    base = Path(writer.DATE) / writer.drive_name(SEED) / "image_02"
    return base if frame is None else base / f"{frame:010d}"


def _gt(root: Path) -> np.ndarray:
    return np.stack([read_depth_png(_gt_dir(root) / f"{f:010d}.png") for f in range(FRAMES)])


def _run(pred: Path, root: Path, tmp: Path, *extra: str) -> dict:
    out = tmp / "m.json"
    args = ["evaluate", "--pred", str(pred), "--data", str(root), "--crop", "none"]
    args += ["--tdt-flow", "gt", "--quiet", "--out", str(out), *extra]
    assert main(args) == 0
    return json.loads(out.read_text())


# -- hand-computed metric cases ----------------------------------------------------------
def test_tae_hand_case():
    """Camera moves 1 m forward; a plane at 4 m. Predicted 2.5 m at t (true 3 m):
    forward |3 − 2.5| / 2.5 = 0.2, backward |3.5 − 4| / 4 = 0.125, TAE = 0.1625."""
    K = np.array([[10.0, 0, 4], [0, 10.0, 4], [0, 0, 1]])
    prev_pose, pose = np.eye(4), np.eye(4)
    pose[2, 3] = 1.0
    prev = np.full((7, 7), 4.0)
    assert frame_tae(np.full((7, 7), 3.0), prev, K, pose, prev_pose) == pytest.approx(0.0)
    assert frame_tae(np.full((7, 7), 2.5), prev, K, pose, prev_pose) == pytest.approx(0.1625)


def test_reprojection_lands_where_expected_and_zbuffers():
    """A 1 m sideways move with fx = 10 at 5 m shifts points by 2 pixels; nearest point wins."""
    K = np.array([[10.0, 0, 3], [0, 10.0, 3], [0, 0, 1]])
    T = np.eye(4)
    T[0, 3] = -1.0  # the target camera is 1 m to the right: points move left
    depth = np.full((5, 5), 5.0)
    out = reproject_depth(depth, K, T)
    assert np.all(np.isnan(out[:, 3:])) and np.allclose(out[:, :3], 5.0)
    depth[2, 2] = 2.5  # 4 pixels of shift: lands on column -2 (outside); (2, 4) -> column 2
    depth[2, 4] = 1.0 / (1.0 / 5.0 + 0.0)  # stays 5 m
    T[0, 3] = -0.5  # at 5 m: 1 pixel; at 2.5 m: 2 pixels -> (2,2) lands on (2,0), (2,1) on (2,0)
    out = reproject_depth(depth, K, T)
    assert out[2, 0] == pytest.approx(2.5)  # 2.5 m and 5 m points meet: the nearer wins


def test_opw_hand_case():
    """Zero flow, equal images: n(1/[1,2,4]) = [1, 1/3, 0], n(1/[1,1,4]) = [1, 1, 0];
    OPW = (0 + 2/3 + 0) / 3 = 2/9. A pixel whose colour changed is masked out."""
    image = np.full((1, 3, 3), 100, np.uint8)
    flow = np.zeros((1, 3, 2))
    d_t, d_prev = np.array([[1.0, 2.0, 4.0]]), np.array([[1.0, 1.0, 4.0]])
    assert frame_opw(d_t, d_prev, image, image, flow) == pytest.approx(2 / 9)
    changed = image.copy()
    changed[0, 0] = 200
    assert frame_opw(d_t, d_prev, image, changed, flow) == pytest.approx(1 / 3)
    assert frame_opw(d_t * 7.0, d_prev * 3.0, image, image, flow) == pytest.approx(2 / 9)


def test_scale_shift_fit_recovers_an_affine_disparity():
    rng = np.random.default_rng(0)
    gt = rng.uniform(2, 60, (2, 10, 12)).astype(np.float32)
    disp = (1.0 / gt - 0.01) / 0.5  # gt disparity = 0.5 · disp + 0.01
    fit = DisparityFit()
    for d, g in zip(disp, gt, strict=True):
        fit.add_frame(d, g, "disparity", min_depth=1e-3, cap=80, crop="none")
    s, t = fit.solve(shift=True)
    assert (s, t) == (pytest.approx(0.5, rel=1e-6), pytest.approx(0.01, abs=1e-7))
    depth = apply_disparity_fit(disp[0], "disparity", s, t, min_depth=1e-3, cap=80)
    np.testing.assert_allclose(depth, gt[0], rtol=1e-4)
    fit = DisparityFit()
    fit.add_frame(gt[0] * 3, gt[0], "depth", min_depth=1e-3, cap=80, crop="none")
    assert fit.solve(shift=False) == (pytest.approx(3.0), 0.0)  # depth ×3 -> disparity ×1/3
    with pytest.raises(DataError, match="constant"):
        const = DisparityFit()
        const.add_frame(
            np.ones((4, 4)), gt[0, :4, :4], "depth", min_depth=1e-3, cap=80, crop="none"
        )
        const.solve(shift=True)


def test_kinds_and_oxts():
    x = np.array([[2.0, 0.0, 0.5]], np.float32)
    np.testing.assert_allclose(to_depth(x, "disparity"), [[0.5, 0.0, 2.0]])
    np.testing.assert_allclose(to_disparity(x, "depth"), [[0.5, 0.0, 2.0]])
    np.testing.assert_allclose(to_depth(x, "depth"), x)
    # 1e-5 degrees north at the equator: 1.113 m along y (Mercator, R = 6378137)
    a = oxts_pose(np.array([0.0, 0.0, 10.0, 0, 0, 0]), 1.0)
    b = oxts_pose(np.array([1e-5, 0.0, 10.0, 0, 0, np.pi / 2]), 1.0)
    assert b[1, 3] - a[1, 3] == pytest.approx(6378137 * np.pi / 180 * 1e-5, rel=1e-6)
    np.testing.assert_allclose(b[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_readers_png_scale_npy_tiff(tmp_path):
    depth = np.linspace(1, 30, 20, dtype=np.float32).reshape(4, 5)
    cv2.imwrite(str(tmp_path / "a.png"), np.round(depth * 1000).astype(np.uint16))
    np.save(tmp_path / "a.npy", depth)
    cv2.imwrite(str(tmp_path / "a.tif"), depth)
    np.testing.assert_allclose(read_map(tmp_path / "a.png", 1000.0), depth, atol=1e-3)
    np.testing.assert_array_equal(read_map(tmp_path / "a.npy"), depth)
    np.testing.assert_array_equal(read_map(tmp_path / "a.tif"), depth)
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    with pytest.raises(DataError, match="bad.npy"):
        read_map(tmp_path / "bad.npy")


# -- end to end on a synthetic drive -----------------------------------------------------
def test_every_format_gives_the_same_numbers(drive, tmp_path):
    gt = _gt(drive)
    pred = gt * 1.7 + 0.0  # a scaled true depth
    sky = gt == 0
    pred[sky] = 200.0
    results = {}
    # per-frame .npy
    for f in range(FRAMES):
        path = tmp_path / "npy" / (str(_rel(f)) + ".npy")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, pred[f])
    results["npy"] = _run(tmp_path / "npy", drive, tmp_path)
    # per-frame PNG at another scale
    for f in range(FRAMES):
        path = tmp_path / "png" / (str(_rel(f)) + ".png")
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), np.round(pred[f] * 100).astype(np.uint16))
    results["png"] = _run(tmp_path / "png", drive, tmp_path, "--png-scale", "100")
    # one array per video, as Video Depth Anything writes (disparity)
    vda = tmp_path / "vda" / (str(_rel()) + ".npz")
    vda.parent.mkdir(parents=True)
    np.savez_compressed(vda, depths=1.0 / pred)
    results["npz"] = _run(tmp_path / "vda", drive, tmp_path, "--pred-kind", "disparity")
    for name, r in results.items():
        assert CONTRACT <= set(r), name
        assert r["frames"] == FRAMES and r["abs_rel"] < 2e-3, name
        assert r["tae"] is not None and r["tae"] < 0.1, name  # true depth (edges, cars)
        assert r["opw"] is not None and r["tae_frames"] == FRAMES - 1, name
        assert r["settings"]["alignment"]["tae"] == "median-frame"
    assert results["npz"]["settings"]["pred_kind"] == "disparity"
    assert results["npy"]["tae"] == pytest.approx(results["npz"]["tae"], rel=1e-3)


def test_alignments_and_their_report(drive, tmp_path):
    gt = _gt(drive)
    disp = np.where(gt > 0, (1.0 / np.maximum(gt, 1e-3) - 0.02) / 4.0, 0.0)  # affine disparity
    disp[gt == 0] = 0.001
    vda = tmp_path / "p" / (str(_rel()) + ".npy")
    vda.parent.mkdir(parents=True)
    np.save(vda, disp.astype(np.float32))
    ss = _run(
        tmp_path / "p", drive, tmp_path, "--pred-kind", "disparity", "--align", "scale-shift-video"
    )
    fit = ss["settings"]["video_fits"][str(_rel())]
    assert fit["scale"] == pytest.approx(4.0, rel=1e-3) and fit["shift"] == pytest.approx(0.02)
    assert ss["abs_rel"] < 1e-3 and ss["settings"]["alignment"]["accuracy"] == "scale-shift-video"
    sv = _run(tmp_path / "p", drive, tmp_path, "--pred-kind", "disparity", "--align", "scale-video")
    assert sv["abs_rel"] > 10 * ss["abs_rel"]  # a shift cannot be fitted by a scale
    none = _run(tmp_path / "p", drive, tmp_path, "--pred-kind", "disparity", "--align", "none")
    assert none["settings"]["align"] == "none" and none["abs_rel"] > 0.5


def test_bad_inputs_one_line_each(drive, tmp_path, capsys):
    gt = _gt(drive) + 1.0
    root = tmp_path / "pred"
    for f in range(FRAMES):
        path = root / (str(_rel(f)) + ".npy")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, gt[f][:, :-2] if f == 3 else gt[f])  # mixed sizes
    out = tmp_path / "m.json"
    args = [
        "evaluate",
        "--pred",
        str(root),
        "--data",
        str(drive),
        "--crop",
        "none",
        "--tdt-flow",
        "gt",
        "--quiet",
        "--out",
        str(out),
    ]
    assert main(args) != 0
    err = capsys.readouterr().err.strip()
    assert "mixed sizes" in err and "0000000003.npy" in err and len(err.splitlines()) == 1
    assert not out.exists()
    bad = gt[3].copy()
    bad[5, 5] = np.nan
    np.save(root / (str(_rel(3)) + ".npy"), bad)
    assert main(args) != 0
    err = capsys.readouterr().err.strip()
    assert "NaN" in err and "0000000003.npy" in err and not out.exists()
    video = tmp_path / "v" / (str(_rel()) + ".npy")
    video.parent.mkdir(parents=True)
    np.save(video, gt[:3])
    args[2] = str(tmp_path / "v")
    assert main(args) != 0
    err = capsys.readouterr().err.strip()
    assert "holds 3 depth maps" in err and "5 frames" in err and not out.exists()
    np.save(video, gt)
    (drive / writer.DATE / writer.drive_name(SEED) / "poses" / "image_02.txt").rename(
        tmp_path / "poses.txt"
    )
    try:
        assert main([*args, "--tae"]) != 0
        err = capsys.readouterr().err.strip()
        assert "no camera poses for TAE" in err and not out.exists()
        auto = evaluate(tmp_path / "v", drive, crop="none", tdt_flow="gt")
        assert auto["tae"] is None and "tae_skipped" in auto["settings"]
    finally:
        (tmp_path / "poses.txt").rename(
            drive / writer.DATE / writer.drive_name(SEED) / "poses" / "image_02.txt"
        )
    with pytest.raises(ConfigError):
        evaluate(tmp_path / "v", drive, protocol="official", align="scale-video")


def test_synthetic_geometry_reads_the_pose_file(drive):
    from flowgru.data.groundtruth import list_sequences

    (seq,) = list_sequences(drive)
    K, poses = camera_geometry(seq)
    assert sorted(poses) == list(range(FRAMES)) and K[0, 0] == pytest.approx(721.5377 * W / 1242)
    assert not np.allclose(poses[0], poses[FRAMES - 1])


def test_kitti_oxts_camera_poses(tmp_path):
    """A KITTI-layout drive with OXTS records and identity calibrations: the camera moves as
    the IMU does (1e-5 degrees north = 1.113 m along the world's y), seen from camera 2."""
    from types import SimpleNamespace

    date = tmp_path / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    eye = " ".join(str(v) for v in np.eye(3).ravel())
    P = "100 0 50 0 0 100 20 0 0 0 1 0"
    (date).mkdir()
    (date / "calib_cam_to_cam.txt").write_text(f"R_rect_00: {eye}\nP_rect_02: {P}\n")
    (date / "calib_velo_to_cam.txt").write_text(f"R: {eye}\nT: 0 0 0\n")
    (date / "calib_imu_to_velo.txt").write_text(f"R: {eye}\nT: 0 0 0\n")
    (drive / "oxts" / "data").mkdir(parents=True)
    for frame, lat in ((0, 0.0), (1, 1e-5)):
        record = f"{lat} 0 10 0 0 0 " + " ".join(["0"] * 24)
        (drive / "oxts" / "data" / f"{frame:010d}.txt").write_text(record + "\n")
    images = {f: drive / "image_02" / "data" / f"{f:010d}.png" for f in (0, 1)}
    seq = SimpleNamespace(
        rel_dir=Path("2011_09_26/2011_09_26_drive_0001_sync/image_02"),
        frames=[0, 1],
        images=images,
        key="k",
    )
    K, poses = camera_geometry(seq)
    np.testing.assert_allclose(K, [[100, 0, 50], [0, 100, 20], [0, 0, 1]])
    step = poses[1][:3, 3] - poses[0][:3, 3]
    np.testing.assert_allclose(step, [0, 6378137 * np.pi / 180 * 1e-5, 0], atol=1e-6)
    (drive / "oxts" / "data" / f"{1:010d}.txt").unlink()
    with pytest.raises(DataError, match="OXTS record missing"):
        camera_geometry(seq)
