"""MPI Sintel with its depth and camera data (the training set; the test set has no depth).

    ROOT/training/{clean,final}/<scene>/frame_NNNN.png   the two render passes (1024×436)
    ROOT/training/depth/<scene>/frame_NNNN.dpt           depth, float32 (the SDK's format)
    ROOT/training/camdata_left/<scene>/frame_NNNN.cam    intrinsics M (3×3) and extrinsics
                                                         N (3×4, world to camera), float64
    ROOT/training/flow/<scene>/frame_NNNN.flo            *forward* flow NNNN -> NNNN+1

``ROOT`` may also be the ``training`` folder itself. A ``.dpt`` is a float32 tag 202021.25,
int32 width, int32 height, then width·height float32 values (row-major); a ``.cam`` is the
same tag, then M and N as float64 row-major. Sintel ships forward flow only; the evaluator's
flow is a backward flow (frame t into t−1), so TDT / OPW use ``--tdt-flow farneback|dis``
or a folder of backward ``.flo`` files computed elsewhere (``read_forward_flow`` reads the
shipped ones). Frame numbers start at 1; predictions go to ``PRED/<scene>/frame_NNNN.*`` or
one ``PRED/<scene>.npz``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flowgru.data.benchmarks.common import FileDepth, pick
from flowgru.data.sequence import Sequence, image_size
from flowgru.errors import DataError

TAG = 202021.25
PASSES = ("clean", "final")


def _open(path: Path, what: str) -> bytes:
    if not path.is_file():
        raise DataError(f"{path}: Sintel {what} not found")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: unreadable ({exc})") from None
    if len(data) < 4 or np.frombuffer(data[:4], np.float32)[0] != np.float32(TAG):
        raise DataError(f"{path}: not a Sintel {what} file (no 202021.25 tag)")
    return data


def read_dpt(path: str | os.PathLike) -> np.ndarray:
    """A Sintel ``.dpt`` depth map as H×W float32."""
    path = Path(path)
    data = _open(path, "depth (.dpt)")
    if len(data) < 12:
        raise DataError(f"{path}: truncated .dpt header")
    width, height = (int(v) for v in np.frombuffer(data[4:12], np.int32))
    values = np.frombuffer(data[12:], np.float32)
    if width <= 0 or height <= 0 or values.size != width * height:
        raise DataError(
            f"{path}: .dpt says {width}x{height} but holds {values.size} values (truncated?)"
        )
    return values.reshape(height, width).copy()


def write_dpt(path: str | os.PathLike, depth: np.ndarray) -> None:
    """Write a ``.dpt`` (fixtures and conversions)."""
    from flowgru.atomic import write_bytes

    depth = np.asarray(depth, np.float32)
    h, w = depth.shape
    head = np.array([TAG], np.float32).tobytes() + np.array([w, h], np.int32).tobytes()
    write_bytes(path, head + depth.tobytes())


def read_cam(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(M, N)`` of a ``.cam``: the 3×3 intrinsics and the 3×4 world-to-camera extrinsics."""
    path = Path(path)
    data = _open(path, "camera (.cam)")
    values = np.frombuffer(data[4:], np.float64)
    if values.size < 21:
        raise DataError(f"{path}: .cam holds {values.size} of the 21 float64 values (truncated?)")
    M, N = values[:9].reshape(3, 3).copy(), values[9:21].reshape(3, 4).copy()
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(N))):
        raise DataError(f"{path}: .cam holds non-finite values")
    return M, N


def write_cam(path: str | os.PathLike, M: np.ndarray, N: np.ndarray) -> None:
    from flowgru.atomic import write_bytes

    head = np.array([TAG], np.float32).tobytes()
    write_bytes(
        path, head + np.asarray(M, np.float64).tobytes() + np.asarray(N, np.float64).tobytes()
    )


def cam_to_world(N: np.ndarray) -> np.ndarray:
    """4×4 camera-to-world pose of a world-to-camera 3×4 extrinsic."""
    T = np.eye(4)
    T[:3] = N
    return np.linalg.inv(T)


def read_forward_flow(root: str | os.PathLike, scene: str, frame: int) -> np.ndarray:
    """The shipped forward flow of ``frame`` (into ``frame + 1``), H×W×2."""
    from flowgru.io.flo import read_flo

    return read_flo(_training(Path(root)) / "flow" / scene / f"frame_{frame:04d}.flo")


@dataclass(frozen=True)
class SintelCamera:
    """K and poses from the scene's ``.cam`` files; TAE takes one K per sequence, so a scene
    whose intrinsics change between frames is an error naming the first that differs."""

    paths: dict[int, Path] = field(repr=False)
    size: tuple[int, int]

    def geometry(self) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        K, poses = None, {}
        for frame, path in sorted(self.paths.items()):
            M, N = read_cam(path)
            if K is None:
                K = M
            elif not np.allclose(M, K, rtol=1e-9, atol=0):
                raise DataError(
                    f"{path}: intrinsics differ from the scene's first frame; TAE needs one K "
                    "per sequence"
                )
            poses[frame] = cam_to_world(N)
        return K, poses


def _training(root: Path) -> Path:
    return root / "training" if (root / "training").is_dir() else root


def _frames(folder: Path, ext: str) -> dict[int, Path]:
    out = {}
    for path in folder.glob(f"frame_*{ext}"):
        try:
            out[int(path.stem.split("_", 1)[1])] = path
        except (IndexError, ValueError):
            continue
    return out


def list_sintel_sequences(
    root: str | os.PathLike, *, pass_name: str = "final", max_frames: int | None = None
) -> list[Sequence]:
    """Every scene of the ``pass_name`` pass that has depth, sorted by name."""
    if pass_name not in PASSES:
        raise DataError(f"Sintel pass must be one of {', '.join(PASSES)}, got {pass_name!r}")
    train = _training(Path(root))
    images_root, depth_root = train / pass_name, train / "depth"
    for folder in (images_root, depth_root):
        if not folder.is_dir():
            raise DataError(f"{folder}: not found (expected an MPI Sintel training folder)")
    sequences = []
    for scene_dir in sorted(p for p in images_root.iterdir() if p.is_dir()):
        scene = scene_dir.name
        images = _frames(scene_dir, ".png")
        if not images:
            continue
        numbers = pick(sorted(images), max_frames)
        for a, b in zip(numbers, numbers[1:], strict=False):
            if b != a + 1:
                raise DataError(f"{scene_dir}: frames {a + 1}..{b - 1} are missing")
        depth = {f: p for f, p in _frames(depth_root / scene, ".dpt").items() if f in numbers}
        if not depth:
            raise DataError(f"{depth_root / scene}: no frame_NNNN.dpt for scene {scene}")
        first = depth[min(depth)]
        size = read_dpt(first).shape
        cams = {f: train / "camdata_left" / scene / f"frame_{f:04d}.cam" for f in numbers}
        camera = SintelCamera(cams, size) if cams[numbers[0]].is_file() else None
        sequences.append(
            Sequence(
                key=scene,
                frames=numbers,
                images={f: images[f] for f in numbers},
                size=image_size(images[numbers[0]]),
                rel_dir=Path(scene),
                name_format="frame_{frame:04d}",
                depth=FileDepth(depth, read_dpt, size),
                kind="sintel",
                camera=camera,
            )
        )
    if not sequences:
        raise DataError(f"{images_root}: no scene with frame_NNNN.png frames")
    return sequences
