"""Write synthetic drives in the KITTI raw layout (docs/contracts.md, "Files").

Per run: ``OUT/2000_01_01/calib_cam_to_cam.txt`` and ``calib_velo_to_cam.txt`` (one image size
per run). Per drive ``2000_01_01_drive_{seed:04d}_sync``: ``image_02/data/*.png``,
``velodyne_points/data/*.bin``, ``proj_depth/groundtruth/image_02/*.png`` (dense depth, sky 0),
``flow_gt/image_02/*.flo`` (backward flow, from frame 1) with ``flow_gt/image_02/occlusion``
masks, ``poses/image_02.txt`` (camera-2-to-world 3×4 per frame) and ``synth.json``.

Every file is written atomically. ``synth.json`` is written last and marks a complete drive,
which a re-run skips; an incomplete drive is completed, keeping the frames whose files all
exist (rendering is deterministic, so a resumed drive is byte-identical to an uninterrupted one).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from flowgru.atomic import write_bytes, write_text
from flowgru.data.synthetic import lidar, render
from flowgru.data.synthetic.scene import DT, build_scene
from flowgru.errors import DataError
from flowgru.io.depth_png import write_depth_png
from flowgru.io.flo import write_flo

DATE = "2000_01_01"
GENERATOR_VERSION = "1"
PIXEL_CONVENTION = "pixel (col, row) is centred at (u, v) = (col + 1, row + 1) under P_rect_02"


def drive_name(seed: int) -> str:
    return f"{DATE}_drive_{seed:04d}_sync"


def _fmt(values: np.ndarray) -> str:
    return " ".join(f"{v:.6e}" for v in np.asarray(values, float).reshape(-1))


def p_rect(intr: render.Intrinsics, cam: int) -> np.ndarray:
    """Rectified 3×4 projection of camera 0 or 2 (camera 2: ``P[0, 3] = fx · 0.06``)."""
    P = np.zeros((3, 4))
    P[:, :3] = intr.K
    if cam == 2:
        P[0, 3] = intr.fx * render.CAM2_OFFSET
    return P


def calib_cam_to_cam_text(intr: render.Intrinsics) -> str:
    size = _fmt([intr.width, intr.height])
    lines = ["calib_time: 01-Jan-2000 00:00:00", "corner_dist: 9.950000e-02"]
    for cam in (0, 2):
        # KITTI: x_cam = R_0X x_cam0 + T_0X, so camera 2 (6 cm left of camera 0) has T_02 = +0.06
        t = [render.CAM2_OFFSET if cam == 2 else 0.0, 0.0, 0.0]
        lines += [
            f"S_{cam:02d}: {size}",
            f"K_{cam:02d}: {_fmt(intr.K)}",
            f"D_{cam:02d}: {_fmt(np.zeros(5))}",
            f"R_{cam:02d}: {_fmt(np.eye(3))}",
            f"T_{cam:02d}: {_fmt(t)}",
            f"S_rect_{cam:02d}: {size}",
            f"R_rect_{cam:02d}: {_fmt(np.eye(3))}",
            f"P_rect_{cam:02d}: {_fmt(p_rect(intr, cam))}",
        ]
    return "\n".join(lines) + "\n"


def calib_velo_to_cam_text() -> str:
    T = lidar.velo_to_cam0()
    return (
        f"calib_time: 01-Jan-2000 00:00:00\nR: {_fmt(T[:3, :3])}\nT: {_fmt(T[:3, 3])}\n"
        "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n"
    )


def write_calib(out: Path, intr: render.Intrinsics) -> None:
    """Write the run's calibration files; refuse to mix image sizes in one output folder."""
    for name, text in (
        ("calib_cam_to_cam.txt", calib_cam_to_cam_text(intr)),
        ("calib_velo_to_cam.txt", calib_velo_to_cam_text()),
    ):
        path = out / DATE / name
        if path.exists():
            if path.read_text() != text:
                raise DataError(
                    f"{path}: already holds a different calibration (another --size or generator "
                    f"version); write {intr.width}x{intr.height} drives to another --out folder"
                )
            continue
        write_text(path, text)


def frame_paths(drive: Path, f: int) -> dict[str, Path]:
    name = f"{f:010d}"
    paths = {
        "image": drive / "image_02" / "data" / f"{name}.png",
        "velo": drive / "velodyne_points" / "data" / f"{name}.bin",
        "depth": drive / "proj_depth" / "groundtruth" / "image_02" / f"{name}.png",
    }
    if f > 0:
        paths["flow"] = drive / "flow_gt" / "image_02" / f"{name}.flo"
        paths["occ"] = drive / "flow_gt" / "image_02" / "occlusion" / f"{name}.png"
    return paths


def _png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise DataError("could not encode PNG")
    return buf.tobytes()


def _meta(seed: int, frames: int, intr: render.Intrinsics) -> dict:
    return {
        "generator": "flowgru.synthetic",
        "version": GENERATOR_VERSION,
        "seed": seed,
        "width": intr.width,
        "height": intr.height,
        "frames": frames,
        "dt": DT,
        "intrinsics": {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy},
        "P_rect_02": p_rect(intr, 2).tolist(),
        "pixel_convention": PIXEL_CONVENTION,
        "camera": "image_02",
        "flow": "backward (frame N into N-1), pixels",
        "depth": "z along the optical axis, metres; 0 = sky",
    }


def _describe(meta_path: Path) -> str:
    try:
        m = json.loads(meta_path.read_text())
        return f"a drive of {m['frames']} frames at {m['width']}x{m['height']} (v{m['version']})"
    except (ValueError, KeyError, TypeError):
        return "an unreadable drive description"


def write_drive(
    out: Path,
    seed: int,
    frames: int,
    intr: render.Intrinsics,
    progress: Callable[[int], None] | None = None,
) -> bool:
    """Render one drive into ``out``; returns False if it was already complete (skipped). A
    drive marked complete whose files are missing or empty (a frame deleted or emptied since)
    is completed again: those frames are rendered anew, bit for bit."""
    drive = out / DATE / drive_name(seed)
    meta = _meta(seed, frames, intr)
    meta_text = json.dumps(meta, indent=2, sort_keys=True) + "\n"
    done = drive / "synth.json"
    if done.exists():
        if done.read_text() != meta_text:
            raise DataError(
                f"{done}: {_describe(done)} is already there, not the requested "
                f"{frames} frames at {intr.width}x{intr.height}; use another --out"
            )
        damaged = [
            p
            for f in range(frames)
            for p in frame_paths(drive, f).values()
            if not p.is_file() or p.stat().st_size == 0
        ]
        if not damaged:
            if progress:
                progress(frames)
            return False
        for path in damaged:  # an empty file would pass for a rendered one
            path.unlink(missing_ok=True)
        done.unlink()
    pending = drive / ".synth_params.json"
    if pending.exists() and pending.read_text() != meta_text:
        raise DataError(
            f"{pending}: an unfinished drive with other settings ({_describe(pending)})"
            " is in the way; delete it or use another --out"
        )
    write_text(pending, meta_text)
    scene = build_scene(seed, frames)
    cam, beams = render.PinholeGrid(intr), lidar.SphericalGrid()
    poses = [render.cam2_pose(scene, f)[:3].reshape(-1) for f in range(frames)]
    write_text(drive / "poses" / "image_02.txt", "".join(_fmt(p) + "\n" for p in poses))
    prev_ids: np.ndarray | None = None
    for f in range(frames):
        paths = frame_paths(drive, f)
        if all(p.exists() for p in paths.values()):
            prev_ids = None
            if progress:
                progress(1)
            continue
        hit = render.cast_camera(scene, cam, f)
        write_bytes(paths["image"], _png(render.shade(scene, cam, hit)[:, :, ::-1]))
        write_depth_png(paths["depth"], np.where(np.isfinite(hit["t"]), hit["t"], 0.0))
        pts = lidar.sweep(scene, beams, f)
        write_bytes(paths["velo"], pts.astype("<f4").tobytes())
        if f > 0:
            if prev_ids is None:
                prev_ids = render.cast_camera(scene, cam, f - 1)["ids"]
            flow, occ = render.backward_flow(scene, cam, hit, f, prev_ids)
            write_flo(paths["flow"], flow)
            write_bytes(paths["occ"], _png(occ.astype(np.uint8) * 255))
        prev_ids = hit["ids"]
        if progress:
            progress(1)
    write_text(done, meta_text)
    pending.unlink(missing_ok=True)
    return True
