"""``Sequence``: one monocular frame sequence (a KITTI drive camera, a Cityscapes snippet).

A sequence knows where its frames are, how to read them (RGB uint8), where its ground truth
depth comes from, and where a prediction or a cached flow of each frame belongs
(``relative_path``). It is plain picklable data, so worker processes can receive it.
"""

from __future__ import annotations

import hashlib
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from flowgru.errors import DataError
from flowgru.io.png_check import PNG_SIGNATURE, png_problem


class DepthSource(Protocol):
    """Where the ground-truth depth of a sequence comes from."""

    def has(self, frame: int) -> bool: ...

    def read(self, frame: int, height: int, width: int) -> np.ndarray | None: ...


class CameraSource(Protocol):
    """Camera geometry of a sequence read from its own files (benchmarks: ScanNet, Sintel,
    TUM/Bonn): ``geometry()`` is ``(K 3×3, {frame: 4×4 camera-to-world})``; K belongs to
    the ground-truth depth maps, whose size (H, W) is ``size``."""

    size: tuple[int, int]

    def geometry(self) -> tuple[np.ndarray, dict[int, np.ndarray]]: ...


@dataclass(frozen=True)
class NoDepth:
    def has(self, frame: int) -> bool:
        return False

    def read(self, frame: int, height: int, width: int) -> np.ndarray | None:
        return None


def png_size(path: Path) -> tuple[int, int] | None:
    """(height, width) from a PNG header (24 bytes), or None if the file is not a PNG."""
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError as exc:
        raise DataError(f"{path}: image unreadable ({exc})") from None
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", head[16:24])
    return height, width


def image_size(path: Path) -> tuple[int, int]:
    """(height, width) of an image file: PNG header, else a full decode."""
    size = png_size(path)
    if size is not None:
        return size
    return read_rgb(path).shape[:2]


PNG_END = b"IEND\xaeB`\x82"  # type and CRC of the IEND chunk, the last chunk of every PNG
JPEG_START, JPEG_END = b"\xff\xd8", b"\xff\xd9"  # SOI and EOI markers
# the first bytes of the formats an image folder's frames may have (OpenCV reads by content,
# so a JPEG named .png is read as one): PNG, JPEG, BMP, TIFF and BigTIFF (both byte orders),
# PBM/PGM/PPM, WebP
IMAGE_SIGNATURES = (
    PNG_SIGNATURE,
    JPEG_START,
    b"BM",
    b"II*\x00",
    b"MM\x00*",
    b"II+\x00",
    b"MM\x00+",
)
IMAGE_SIGNATURES += tuple(f"P{n}".encode() for n in range(1, 7)) + (b"RIFF",)  # PNM, WebP


def _complete(start: bytes, end: bytes) -> bool:
    """Whether a file whose first bytes are ``start`` and last bytes ``end`` is complete: a PNG
    holds its closing IEND chunk, a JPEG ends with the end-of-image marker (0x00 / 0xFF padding
    after it aside); other formats are left to their decoder."""
    if start[:8] == PNG_SIGNATURE:
        return PNG_END in end
    if start[:2] == JPEG_START:
        return end.rstrip(b"\x00\xff").endswith(JPEG_END)
    return True


def check_complete(data: bytes, path: Path) -> None:
    """DataError naming ``path`` when ``data``, the bytes of a PNG or JPEG, are cut short (or,
    for a PNG, a chunk fails its CRC): OpenCV decodes a cut JPEG as partly grey (libjpeg only
    warns on stderr) and refuses a damaged PNG with stray libpng lines."""
    if data[:8] == PNG_SIGNATURE:
        problem = png_problem(data)  # cut short, or damaged bytes (libpng's stderr lines)
        if problem is not None:
            raise DataError(f"{path}: not a readable image: {problem}")
        return
    if _complete(data, data):
        return
    raise DataError(
        f"{path}: not a readable image: truncated JPEG (it does not end with the end-of-image "
        "marker FF D9: the file is cut short, or holds data after the image)"
    )


def check_tail(path: Path, tail: int = 4096) -> None:
    """:func:`check_complete` from the first and last bytes of the file (the whole file only
    where its last ``tail`` bytes do not decide), and the file neither empty nor of no image
    format by its first bytes: cheap enough for every frame before any work."""
    try:
        with open(path, "rb") as f:
            start = f.read(8)
            size = f.seek(0, os.SEEK_END)
            f.seek(max(8, size - tail))
            end = f.read()
    except OSError as exc:
        raise DataError(f"{path}: image unreadable ({exc.strerror or exc})") from None
    if not start:
        raise DataError(f"{path}: not a readable image: the file is empty (0 bytes)")
    if not start.startswith(IMAGE_SIGNATURES):
        raise DataError(
            f"{path}: not a readable image: its first bytes are those of no image format "
            "(PNG, JPEG, BMP, TIFF, PBM/PGM/PPM, WebP)"
        )
    if not _complete(start, end):
        check_complete(path.read_bytes(), path)


def read_image_bytes(path: str | Path) -> bytes:
    """The bytes of an image file, after :func:`flowgru.arrays.check_image_header`."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: image not found")
    from flowgru.arrays import check_image_header

    check_image_header(path, "frame")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: image unreadable ({exc.strerror or exc})") from None


def decode_rgb(data: bytes, path: str | Path) -> np.ndarray:
    """The bytes of an image file (``path`` names it) as H×W×3 uint8 RGB; a truncated or
    undecodable file → DataError naming it."""
    from flowgru.arrays import to_rgb8

    path = Path(path)
    check_complete(data, path)
    buf = np.frombuffer(data, dtype=np.uint8)
    image = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if image is None:  # 32-bit float TIFFs decode only unchanged
        image = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
        if image is None:
            raise DataError(f"{path}: not a readable image (corrupt or truncated)")
        return to_rgb8(image, path)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_rgb(path: str | Path) -> np.ndarray:
    """Read an image as H×W×3 uint8 RGB; unreadable or truncated → DataError naming it."""
    return decode_rgb(read_image_bytes(path), path)


def check_frames(frames: list[int], paths: dict[int, Path], check_sizes: bool) -> tuple[int, int]:
    """Raise a DataError on gaps in numbering or frames of different sizes; return (H, W)."""
    for a, b in zip(frames, frames[1:]):
        if b != a + 1:
            raise DataError(
                f"gap in frame numbering between {paths[a]} and {paths[b]} "
                f"(frames {a + 1}..{b - 1} are missing)"
            )
    first = image_size(paths[frames[0]])
    if check_sizes:
        for frame in frames[1:]:
            size = image_size(paths[frame])
            if size != first:
                raise DataError(
                    f"{paths[frame]}: frame of size {size[1]}x{size[0]} in a sequence whose "
                    f"first frame {paths[frames[0]]} is {first[1]}x{first[0]}"
                )
    return first


@dataclass(frozen=True)
class Sequence:
    """One monocular sequence of consecutive frames.

    ``key`` identifies it (``DATE/DRIVE/image_02``, ``leftImg8bit_sequence/val/CITY/CITY_SEQ``);
    ``frames`` are its frame numbers, consecutive and ascending; ``size`` is (H, W) of every
    frame; ``rel_dir`` / ``name_format`` give the prediction layout (``relative_path``);
    ``flow_gt_dir`` holds ground-truth backward flow (synthetic drives) when not None;
    ``camera`` gives K and poses where the data has them in its own files (benchmarks), and
    ``names`` a frame's file stem where ``name_format`` cannot (e.g. TUM timestamps).
    """

    key: str
    frames: list[int]
    images: dict[int, Path] = field(repr=False)
    size: tuple[int, int]
    rel_dir: Path
    name_format: str
    depth: DepthSource = field(default_factory=NoDepth, repr=False)
    flow_gt_dir: Path | None = None
    kind: str = "kitti"
    camera: CameraSource | None = field(default=None, repr=False, compare=False)
    names: dict[int, str] | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.frames)

    def __hash__(self) -> int:
        return hash((self.kind, self.key, self.rel_dir))

    @property
    def height(self) -> int:
        return self.size[0]

    @property
    def width(self) -> int:
        return self.size[1]

    def _check(self, frame: int) -> None:
        if frame not in self.images:
            raise DataError(
                f"{self.key}: no frame {frame} (has {self.frames[0]}..{self.frames[-1]})"
            )

    def image_path(self, frame: int) -> Path:
        self._check(frame)
        return self.images[frame]

    def read_image(self, frame: int) -> np.ndarray:
        """H×W×3 uint8 RGB."""
        return self._of_size(frame, read_rgb(self.image_path(frame)))

    def read_image_and_digest(self, frame: int) -> tuple[np.ndarray, str]:
        """The frame (as ``read_image``) and the SHA-256 of the very bytes it was decoded from
        (the flow cache records it: ``flowgru.flow.cache``)."""
        path = self.image_path(frame)
        data = read_image_bytes(path)
        return self._of_size(frame, decode_rgb(data, path)), hashlib.sha256(data).hexdigest()

    def _of_size(self, frame: int, image: np.ndarray) -> np.ndarray:
        if image.shape[:2] != self.size:
            raise DataError(
                f"{self.images[frame]}: frame is {image.shape[1]}x{image.shape[0]}, "
                f"sequence {self.key} is {self.size[1]}x{self.size[0]}"
            )
        return image

    def previous(self, frame: int) -> int | None:
        """The frame before ``frame`` in this sequence, or None for the first one."""
        self._check(frame)
        return frame - 1 if frame - 1 in self.images else None

    def has_ground_truth(self, frame: int) -> bool:
        return frame in self.images and self.depth.has(frame)

    def ground_truth(self, frame: int) -> np.ndarray | None:
        """H×W float32 depth in metres (0 = invalid), or None where the frame has none."""
        self._check(frame)
        if not self.depth.has(frame):
            return None
        return self.depth.read(frame, *self.size)

    def relative_path(self, frame: int, ext: str = ".png") -> Path:
        """Where this frame's prediction (or cached flow) goes under an output root."""
        ext = ext if ext.startswith(".") else f".{ext}"
        return self.rel_dir / (self.frame_name(frame) + ext)

    def frame_name(self, frame: int) -> str:
        """The file stem of ``frame`` (predictions, cached flow)."""
        if self.names is not None and frame in self.names:
            return self.names[frame]
        return self.name_format.format(frame=frame)

    def flow_gt_path(self, frame: int) -> Path | None:
        """Ground-truth backward flow file of ``frame`` (synthetic drives), if configured."""
        if self.flow_gt_dir is None:
            return None
        return self.flow_gt_dir / (self.frame_name(frame) + ".flo")
