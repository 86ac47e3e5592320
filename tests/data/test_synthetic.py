"""Synthetic drives: geometry agrees across image, depth, flow, poses and LiDAR; files, CLI, resume.

The checks recompute what the files should hold from the files themselves (calibration, poses,
depth) with formulas written here, independently of the renderer's code.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from flowgru.cli import main
from flowgru.data.synthetic import lidar, render, writer
from flowgru.data.synthetic.raycast import cast
from flowgru.data.synthetic.scene import DT, build_scene
from flowgru.data.synthetic.street import Street
from flowgru.io.depth_png import read_depth_png
from flowgru.io.flo import read_flo
from flowgru.ops.warp import backward_warp

W, H, FRAMES, SEED = 320, 96, 6, 1


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth")
    intr = render.Intrinsics.kitti(W, H)
    writer.write_calib(out, intr)
    assert writer.write_drive(out, SEED, FRAMES, intr)
    return out


def _drive_dir(out: Path, seed: int = SEED) -> Path:
    return out / writer.DATE / writer.drive_name(seed)


def _calib(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, _, rest = line.partition(":")
        try:
            out[key] = np.array([float(v) for v in rest.split()])
        except ValueError:
            continue
    return out


def _image(path: Path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1].astype(np.float32)


def _moving_mask(f: int) -> np.ndarray:
    """Pixels of frame f showing a car that moves (from the scene, not from the files)."""
    scene = build_scene(SEED, FRAMES)
    ids = render.cast_camera(scene, render.PinholeGrid(render.Intrinsics.kitti(W, H)), f)["ids"]
    return (ids >= 0) & (scene.prims.parent[np.maximum(ids, 0)] >= 0)


def _implied_flow(out: Path, f: int) -> np.ndarray:
    """Backward flow of static scenery from GT depth, camera poses and P_rect_02 (H×W×2)."""
    d = _drive_dir(out)
    K = _calib(out / writer.DATE / "calib_cam_to_cam.txt")["P_rect_02"].reshape(3, 4)[:, :3]
    poses = np.loadtxt(d / "poses" / "image_02.txt").reshape(-1, 3, 4)
    T = [np.vstack([p, [0, 0, 0, 1]]) for p in poses]
    z = read_depth_png(d / "proj_depth" / "groundtruth" / "image_02" / f"{f:010d}.png")
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    # KITTI convention: pixel (col, row) <-> (u, v) = (col + 1, row + 1)
    pix = np.stack([cols + 1, rows + 1, np.ones_like(cols)], -1)
    X = (pix @ np.linalg.inv(K).T) * z[..., None]
    rel = np.linalg.inv(T[f - 1]) @ T[f]  # camera f -> camera f-1
    Xp = X @ rel[:3, :3].T + rel[:3, 3]
    p = Xp @ K.T
    return np.stack([p[..., 0] / p[..., 2] - 1 - cols, p[..., 1] / p[..., 2] - 1 - rows], -1)


def test_layout_calibration_and_poses(drive: Path) -> None:
    d = _drive_dir(drive)
    for f in range(FRAMES):
        assert (d / "image_02" / "data" / f"{f:010d}.png").is_file()
        assert (d / "velodyne_points" / "data" / f"{f:010d}.bin").is_file()
        assert (d / "proj_depth" / "groundtruth" / "image_02" / f"{f:010d}.png").is_file()
        has_flow = (d / "flow_gt" / "image_02" / f"{f:010d}.flo").is_file()
        assert has_flow == (f > 0)
        assert (d / "flow_gt" / "image_02" / "occlusion" / f"{f:010d}.png").is_file() == (f > 0)
    img = cv2.imread(str(d / "image_02" / "data" / "0000000000.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    cam = _calib(drive / writer.DATE / "calib_cam_to_cam.txt")
    P0, P2 = cam["P_rect_00"].reshape(3, 4), cam["P_rect_02"].reshape(3, 4)
    np.testing.assert_allclose(cam["R_rect_00"], np.eye(3).ravel())
    np.testing.assert_allclose(cam["S_rect_02"], [W, H])
    np.testing.assert_allclose(P2[0, 3], P0[0, 0] * 0.06, rtol=1e-6)
    np.testing.assert_allclose(P2[0, 3], P2[0, 0] * cam["T_02"][0], rtol=1e-6)  # same offset
    np.testing.assert_allclose(P0[0, 0], 721.5377 * W / 1242, rtol=1e-6)
    velo = _calib(drive / writer.DATE / "calib_velo_to_cam.txt")
    assert velo["R"].shape == (9,) and velo["T"].shape == (3,)
    poses = np.loadtxt(d / "poses" / "image_02.txt").reshape(-1, 3, 4)
    assert len(poses) == FRAMES
    for p in poses:
        np.testing.assert_allclose(p[:, :3] @ p[:, :3].T, np.eye(3), atol=1e-6)
    step = poses[-1][:, 3] - poses[0][:, 3]
    assert step @ poses[0][:, 2] > 1.0  # drives forward along the optical axis
    depth = read_depth_png(d / "proj_depth" / "groundtruth" / "image_02" / "0000000000.png")
    assert (depth == 0).any() and (depth > 0).mean() > 0.5  # sky is 0, the rest is dense


def test_warp_by_gt_flow_reproduces_frame(drive: Path) -> None:
    d = _drive_dir(drive)
    for f in range(1, FRAMES):
        cur = _image(d / "image_02" / "data" / f"{f:010d}.png")
        prev = _image(d / "image_02" / "data" / f"{f - 1:010d}.png")
        flow = read_flo(d / "flow_gt" / "image_02" / f"{f:010d}.flo")
        occ = cv2.imread(str(d / "flow_gt" / "image_02" / "occlusion" / f"{f:010d}.png"), 0)
        assert set(np.unique(occ)) <= {0, 255}
        ok = occ == 0
        assert ok.mean() > 0.5
        src = torch.from_numpy(prev).permute(2, 0, 1)[None]
        warped = backward_warp(src, torch.from_numpy(flow).permute(2, 0, 1)[None])
        err = np.abs(warped[0].permute(1, 2, 0).numpy() - cur).mean(-1)
        zero = np.abs(prev - cur).mean(-1)
        assert err[ok].mean() < 2.5, f"frame {f}: warp error {err[ok].mean():.2f}"
        assert np.percentile(err[ok], 95) < 10.0
        assert err[ok].mean() < 0.3 * zero[ok].mean()
        moving = _moving_mask(f) & ok
        assert moving.sum() > 200  # the drive shows a moving car
        assert err[moving].mean() < 4.0 and err[moving].mean() < 0.4 * zero[moving].mean()
        # ...whose GT flow is not the flow static scenery would have at its depth
        implied = _implied_flow(drive, f)
        assert np.abs(flow[moving] - implied[moving]).mean() > 0.3


def test_static_flow_equals_flow_from_depth_and_poses(drive: Path) -> None:
    d = _drive_dir(drive)
    K = _calib(drive / writer.DATE / "calib_cam_to_cam.txt")["P_rect_02"].reshape(3, 4)[:, :3]
    poses = np.loadtxt(d / "poses" / "image_02.txt").reshape(-1, 3, 4)
    for f in range(1, FRAMES):
        flow = read_flo(d / "flow_gt" / "image_02" / f"{f:010d}.flo")
        z = read_depth_png(d / "proj_depth" / "groundtruth" / "image_02" / f"{f:010d}.png")
        static = (z > 0) & ~_moving_mask(f)
        diff = np.linalg.norm(flow - _implied_flow(drive, f), axis=-1)[static]
        assert np.percentile(diff, 99) < 0.05 and diff.max() < 0.5, (f, diff.max())
        assert np.abs(flow[static]).max() > 2  # the camera really moves
        # sky: points at infinity move with the camera rotation only
        sky = z == 0
        sky &= ~_moving_mask(f)
        rows, cols = np.nonzero(sky)
        rot = poses[f - 1][:, :3].T @ poses[f][:, :3]
        p = np.stack([cols + 1.0, rows + 1.0, np.ones(len(cols))])
        q = K @ rot @ np.linalg.inv(K) @ p
        expect = np.stack([q[0] / q[2] - 1 - cols, q[1] / q[2] - 1 - rows], -1)
        np.testing.assert_allclose(flow[rows, cols], expect, atol=1e-3)


def test_lidar_agrees_with_dense_depth(drive: Path) -> None:
    d = _drive_dir(drive)
    cam = _calib(drive / writer.DATE / "calib_cam_to_cam.txt")
    velo = _calib(drive / writer.DATE / "calib_velo_to_cam.txt")
    Rt = np.eye(4)
    Rt[:3, :3], Rt[:3, 3] = velo["R"].reshape(3, 3), velo["T"]
    R0 = np.eye(4)
    R0[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    P = cam["P_rect_02"].reshape(3, 4) @ R0 @ Rt
    for f in (0, FRAMES - 1):
        raw = np.fromfile(d / "velodyne_points" / "data" / f"{f:010d}.bin", dtype="<f4")
        pts = raw.reshape(-1, 4)
        assert len(pts) > 50_000 and np.isfinite(pts).all()
        assert np.linalg.norm(pts[:, :3], axis=1).max() <= 120.0 + 1e-3
        pts = pts[pts[:, 0] >= 0]
        p = np.c_[pts[:, :3], np.ones(len(pts))] @ P.T
        u = np.round(p[:, 0] / p[:, 2]).astype(int) - 1
        v = np.round(p[:, 1] / p[:, 2]).astype(int) - 1
        inside = (p[:, 2] > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        u, v, z = u[inside], v[inside], p[inside, 2]
        sparse = np.zeros((H, W))
        order = np.argsort(-z)  # nearest point written last wins
        sparse[v[order], u[order]] = z[order]
        gt = read_depth_png(d / "proj_depth" / "groundtruth" / "image_02" / f"{f:010d}.png")
        both = (sparse > 0) & (gt > 0)
        assert both.sum() > 1000
        rel = np.abs(sparse[both] - gt[both]) / gt[both]
        assert np.median(rel) < 0.01 and (rel < 0.05).mean() > 0.9, np.median(rel)
        assert ((sparse > 0) & (gt == 0)).sum() < 0.01 * both.sum()  # no returns from sky


def test_culling_matches_brute_force() -> None:
    scene = build_scene(SEED, 3)
    grid = render.PinholeGrid(render.Intrinsics.kitti(W, H))
    hit = render.cast_camera(scene, grid, 2)
    R, c = scene.prim_poses(2)
    t, ids = cast(
        hit["C"],
        hit["dirs"],
        scene.prims,
        R,
        c,
        lambda _: [(0, H, 0, W)],
        render.MAX_RANGE / np.sqrt(grid.x**2 + grid.y**2 + 1),
    )
    np.testing.assert_array_equal(ids, hit["ids"])
    beams = lidar.SphericalGrid()
    Tv = scene.rig_pose(2) @ lidar.velo_to_cam0()
    dirs = np.einsum("ij,jrc->irc", Tv[:3, :3].astype(np.float32), beams.dirs)
    full = cast(Tv[:3, 3], dirs, scene.prims, R, c, lambda _: [(0, 64, 0, lidar.N_AZ)], 120.0)
    culled = cast(
        Tv[:3, 3],
        dirs,
        scene.prims,
        R,
        c,
        lambda cw: beams.rects((cw - Tv[:3, 3]) @ Tv[:3, :3]),
        120.0,
        120.0,
    )
    np.testing.assert_array_equal(full[1], culled[1])


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_same_seed_same_bytes_and_prefix(drive: Path, tmp_path: Path) -> None:
    intr = render.Intrinsics.kitti(W, H)
    for name in ("a", "b"):
        writer.write_calib(tmp_path / name, intr)
        writer.write_drive(tmp_path / name, SEED, 3, intr)
    a, b = _tree(tmp_path / "a"), _tree(tmp_path / "b")
    assert a == b and len(a) > 10
    # a shorter drive is the start of a longer one
    full = _tree(drive)
    frames = [k for k in a if "data" in k or "groundtruth" in k or "flow_gt" in k]
    assert frames and all(a[k] == full[k] for k in frames)


def test_a_damaged_complete_drive_is_completed_again(tmp_path: Path) -> None:
    """A review's case: a drive marked complete with a frame deleted, a frame emptied and a
    depth map deleted was reported "already complete". Its missing files are rendered again,
    bit for bit, and it counts as written."""
    intr = render.Intrinsics.kitti(W, H)
    writer.write_calib(tmp_path, intr)
    assert writer.write_drive(tmp_path, SEED, 3, intr)
    whole = _tree(tmp_path)
    paths = [
        writer.frame_paths(tmp_path / writer.DATE / writer.drive_name(SEED), f) for f in (1, 2)
    ]
    paths[0]["image"].unlink()
    paths[1]["image"].write_bytes(b"")
    paths[1]["depth"].unlink()
    assert writer.write_drive(tmp_path, SEED, 3, intr)  # written, not skipped
    assert _tree(tmp_path) == whole
    assert not writer.write_drive(tmp_path, SEED, 3, intr)  # now complete


def test_different_seeds_differ() -> None:
    intr = render.Intrinsics.kitti(W, H)
    grid = render.PinholeGrid(intr)
    imgs = [
        render.shade(s, grid, render.cast_camera(s, grid, 0))
        for s in (build_scene(10, 1), build_scene(11, 1))
    ]
    assert np.abs(imgs[0].astype(int) - imgs[1]).mean() > 10


def test_cli_resume_and_errors(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    args = [
        "synth",
        "--out",
        str(out),
        "--drives",
        "2",
        "--frames",
        "2",
        "--seed",
        "5",
        "--size",
        "64x32",
    ]
    assert main(args) == 0
    d5, d6 = _drive_dir(out, 5), _drive_dir(out, 6)
    assert (d5 / "synth.json").is_file() and (d6 / "synth.json").is_file()
    img = d5 / "image_02" / "data" / "0000000001.png"
    before = {p: p.stat().st_mtime_ns for p in d5.rglob("*") if p.is_file()}
    original = img.read_bytes()
    capsys.readouterr()
    assert main(args) == 0  # complete drives are skipped
    assert "0 drive(s) written, 2 already complete" in capsys.readouterr().out
    assert all(p.stat().st_mtime_ns == t for p, t in before.items())
    # an interrupted drive: synth.json and one frame missing -> only that frame is redone
    (d5 / "synth.json").unlink()
    img.unlink()
    assert main(args) == 0
    assert img.read_bytes() == original
    kept = d5 / "image_02" / "data" / "0000000000.png"
    assert kept.stat().st_mtime_ns == before[kept]
    assert (d5 / "synth.json").is_file() and not (d5 / ".synth_params.json").exists()
    capsys.readouterr()
    assert main(["synth", "--out", str(out), "--size", "64by32"]) == 1
    assert "--size" in capsys.readouterr().err
    assert main(["synth", "--out", str(out), "--frames", "2", "--size", "80x32"]) == 1
    assert "calibration" in capsys.readouterr().err


def test_drives_brake_and_turn() -> None:
    turned = 0
    for seed in range(6):
        scene = build_scene(seed, 100)
        speed = np.diff(scene.ego_s) / DT
        assert speed.min() >= 0 and speed.min() < 0.7 * speed.max()  # brakes, never reverses
        first, last = build_scene(seed, 100).rig_pose(0), scene.rig_pose(99)
        turned += np.degrees(np.arccos(np.clip(first[:3, 2] @ last[:3, 2], -1, 1))) > 10
    assert turned >= 3


@pytest.mark.parametrize("kappa", [0.0, 1 / 50, -1 / 80])
def test_street_coordinates_invert_placement(kappa: float) -> None:
    street = Street(20.0, 20.0 + (1.0 / abs(kappa) if kappa else 0.0), kappa)
    s = np.linspace(-30, 150, 200)
    d = np.linspace(-12, 12, 200)
    xy, heading = street.place(s, d)
    s2, d2 = street.to_sd(xy[:, 0].astype(np.float32), xy[:, 1].astype(np.float32))
    np.testing.assert_allclose(s2, s, atol=2e-3)
    np.testing.assert_allclose(d2, d, atol=2e-3)
    # the heading is the direction of travel along the centre line
    p, _ = street.frame(s + 1e-3)
    q, _ = street.frame(s)
    np.testing.assert_allclose(np.arctan2(*(p - q).T[::-1]), heading, atol=1e-3)


def test_synth_space_refusal_names_sizes_below_a_gigabyte():
    """A review's case: "need 0.0 GB, and its disk has 0.0 GB free"."""
    from flowgru.commands.synth import _size

    assert _size(25_300_000) == "25.3 MB" and _size(3_200_000_000) == "3.2 GB"


def test_synth_onto_a_read_only_file_system_says_read_only(tmp_path, monkeypatch, capsys):
    """A review's case: synth onto a read-only file system was told it had "0.0 GB free"."""
    import os
    from types import SimpleNamespace

    from flowgru.cli import main

    real = os.statvfs

    def read_only(path):
        st = real(path)
        fields = {name: getattr(st, name) for name in dir(st) if name.startswith("f_")}
        return SimpleNamespace(**{**fields, "f_flag": st.f_flag | os.ST_RDONLY})

    monkeypatch.setattr(os, "statvfs", read_only)
    argv = ["synth", "--out", str(tmp_path / "s"), "--drives", "1", "--frames", "2"]
    assert main([*argv, "--size", "64x32"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the file system is read-only" in err and "GB" not in err
    assert not (tmp_path / "s").exists()
