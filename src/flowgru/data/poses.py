"""Camera poses and intrinsics of a sequence, for pose-based metrics (TAE).

``camera_geometry(sequence)`` returns ``(K, poses)``: the 3×3 intrinsics of the sequence's
camera and a dict frame → 4×4 camera-to-world pose, from

- a synthetic drive: ``DRIVE/poses/image_0X.txt`` (one camera-to-world 3×4 row-major per line,
  line i = frame i) and ``DATE/calib_cam_to_cam.txt``;
- a KITTI raw drive: ``DRIVE/oxts/data/NNNNNNNNNN.txt`` (GPS/IMU: lat, lon, alt, roll, pitch,
  yaw first) with ``DATE/calib_imu_to_velo.txt`` and ``calib_velo_to_cam.txt``. The IMU pose
  follows the KITTI devkit's ``convertOxtsToPose``: Mercator projection with the scale of the
  first frame's latitude, Earth radius 6378137 m, ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``; the
  camera X's pose is ``T_w_imu · inv(T_camX_imu)`` with
  ``T_camX_imu = S_X · R_rect_00 · T_cam0_velo · T_velo_imu`` (``S_X`` the rectified camera's
  offset ``P_rect_0X[:, 3] / fx``).

- a benchmark sequence (ScanNet, Sintel, TUM / Bonn RGB-D): its ``camera`` source
  (``flowgru.data.benchmarks``).

A sequence with none of these gives a DataError naming what is missing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flowgru.data.calib import read_calib_file, read_kitti_calib
from flowgru.errors import DataError

EARTH_RADIUS = 6378137.0
BENCHMARK_KINDS = ("scannet", "sintel", "tum", "bonn", "nyu")  # flowgru.data.benchmarks


def _camera_number(sequence) -> int:
    name = Path(sequence.rel_dir).name  # image_0X
    try:
        return int(name.rsplit("_", 1)[1])
    except (IndexError, ValueError):
        raise DataError(f"{sequence.key}: not a camera folder (image_0X); no poses") from None


def _drive_dir(sequence) -> Path:
    first = sequence.images[sequence.frames[0]]
    return first.parent.parent.parent  # DRIVE/image_0X/data/NNNNNNNNNN.png


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    out = np.eye(3)
    out[i, i], out[i, j], out[j, i], out[j, j] = c, -s, s, c
    if axis == 1:  # Ry has the sine signs the other way round
        out[i, j], out[j, i] = s, -s
    return out


def oxts_pose(values: np.ndarray, scale: float) -> np.ndarray:
    """4×4 IMU-to-world pose of one OXTS record (lat, lon, alt, roll, pitch, yaw, ...)."""
    lat, lon, alt, roll, pitch, yaw = (float(v) for v in values[:6])
    tx = scale * lon * np.pi * EARTH_RADIUS / 180.0
    ty = scale * EARTH_RADIUS * np.log(np.tan((90.0 + lat) * np.pi / 360.0))
    out = np.eye(4)
    out[:3, :3] = _rot(2, yaw) @ _rot(1, pitch) @ _rot(0, roll)
    out[:3, 3] = (tx, ty, alt)
    return out


def _read_rows(path: Path, count: int | None = None) -> np.ndarray:
    try:
        rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
        array = np.array(rows, dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: unreadable pose file ({exc})") from None
    if array.ndim != 2 or (count is not None and array.shape[1] < count):
        raise DataError(f"{path}: expected rows of at least {count} numbers")
    return array


def _synthetic_poses(path: Path, sequence) -> dict[int, np.ndarray]:
    rows = _read_rows(path, 12)
    if rows.shape[1] != 12:
        raise DataError(f"{path}: expected 12 numbers (a 3×4 pose) per line")
    poses = {}
    for frame in sequence.frames:
        if frame >= len(rows):
            raise DataError(
                f"{path}: has {len(rows)} poses, frame {frame} of {sequence.key} has none"
            )
        pose = np.eye(4)
        pose[:3] = rows[frame].reshape(3, 4)
        poses[frame] = pose
    return poses


def _oxts_poses(drive: Path, date_dir: Path, camera: int, sequence) -> dict[int, np.ndarray]:
    calib = read_kitti_calib(date_dir)
    imu = read_calib_file(date_dir / "calib_imu_to_velo.txt")
    velo_imu = np.eye(4)
    velo_imu[:3, :3] = imu.matrix("R", 3, 3)
    velo_imu[:3, 3] = imu.get("T", 3)
    P = calib.projection(camera)
    shift = np.eye(4)
    shift[:3, 3] = [P[0, 3] / P[0, 0], P[1, 3] / P[1, 1], P[2, 3]]
    cam_imu = shift @ calib.rect() @ calib.velo_to_camera() @ velo_imu
    imu_cam = np.linalg.inv(cam_imu)
    poses, scale = {}, None
    for frame in sequence.frames:
        path = drive / "oxts" / "data" / f"{frame:010d}.txt"
        if not path.is_file():
            raise DataError(f"{path}: OXTS record missing (TAE needs a pose for every frame)")
        values = _read_rows(path, 6)[0]
        if scale is None:
            scale = float(np.cos(values[0] * np.pi / 180.0))
        poses[frame] = oxts_pose(values, scale) @ imu_cam
    return poses


class NoPoses(DataError):
    """A sequence without camera poses at all (TAE cannot be scored; nothing is wrong)."""


def camera_geometry(sequence) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """``(K, {frame: 4×4 camera-to-world})`` of a sequence (DataError if none): a benchmark
    sequence's own ``camera`` source, else the KITTI-layout files above."""
    if getattr(sequence, "camera", None) is not None:
        return sequence.camera.geometry()
    if getattr(sequence, "kind", "kitti") in BENCHMARK_KINDS:
        raise NoPoses(
            f"{sequence.key}: the {sequence.kind} data has no camera poses for TAE; pass "
            "--no-tae to score without it"
        )
    camera = _camera_number(sequence)
    drive = _drive_dir(sequence)
    date_dir = drive.parent
    synthetic = drive / "poses" / f"image_{camera:02d}.txt"
    oxts = drive / "oxts" / "data"
    if synthetic.is_file():
        poses = _synthetic_poses(synthetic, sequence)
    elif oxts.is_dir():
        poses = _oxts_poses(drive, date_dir, camera, sequence)
    else:
        raise NoPoses(
            f"{drive}: no camera poses for TAE (expected {synthetic.relative_to(drive)} or "
            "oxts/data/*.txt); pass --no-tae to score without it"
        )
    K = read_calib_file(date_dir / "calib_cam_to_cam.txt").matrix(f"P_rect_{camera:02d}", 3, 4)
    return K[:, :3].copy(), poses
