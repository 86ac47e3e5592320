"""Video files (mp4/avi/mkv/mov/webm, decoded by imageio-ffmpeg) and image folders as lazy
frame streams of H×W×3 uint8 RGB arrays.

``open_frames(path)`` returns a ``FrameSource``: iterate it for frames (each iteration starts
from the first frame and decodes one frame at a time), ``frame_count`` is the number of frames
where it is known (exact for folders; for videos the container's duration × fps, an estimate
that can be off by a frame or two; None when the container does not say) and ``size`` is
(height, width).
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flowgru.data.naming import (
    IMAGE_EXTENSIONS,
    check_no_unread_images,
    check_unique_frames,
    natural_sorted,
)
from flowgru.data.sequence import check_tail, image_size, png_size, read_rgb
from flowgru.errors import DataError

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v")


@dataclass
class FrameSource:
    """Base class of frame streams."""

    path: Path
    size: tuple[int, int]
    frame_count: int | None
    fps: float | None = None

    def __iter__(self) -> Iterator[np.ndarray]:
        raise NotImplementedError

    @property
    def name(self) -> str:
        return self.path.stem if self.path.is_file() else self.path.name

    def map_name(self, index: int) -> str:
        """The file stem of the map of frame ``index`` (0-based position): the position."""
        return f"{index:010d}"


@dataclass
class ImageFolder(FrameSource):
    """``numbers``: the frame number each file's name carries (:func:`frame_numbers`), or
    None; ``gap``: a line naming the gaps in those numbers, or None."""

    files: list[Path] = field(default_factory=list, repr=False)
    numbers: list[int] | None = field(default=None, repr=False)
    gap: str | None = None

    def map_name(self, index: int) -> str:
        """The map of a frame keeps the frame's own number (``5.png`` -> ``0000000005``);
        by position from 0 where the names carry no one numbering."""
        return f"{self.numbers[index] if self.numbers else index:010d}"

    def __iter__(self) -> Iterator[np.ndarray]:
        for path in self.files:
            image = read_rgb(path)
            if image.shape[:2] != self.size:
                raise DataError(
                    f"{path}: frame is {image.shape[1]}x{image.shape[0]}, the first frame "
                    f"{self.files[0]} is {self.size[1]}x{self.size[0]}"
                )
            yield image


class _ReadingSizeNote(logging.Filter):
    """Drops imageio-ffmpeg's "The frame size for reading ... is different from the source
    frame size": a video with rotation metadata decodes rotated, at the size read here and
    used for every frame, so the line (said twice per video) is noise."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("The frame size for reading")


logging.getLogger("imageio_ffmpeg").addFilter(_ReadingSizeNote())


@dataclass
class VideoFile(FrameSource):
    def __iter__(self) -> Iterator[np.ndarray]:
        import imageio_ffmpeg

        h, w = self.size
        reader = imageio_ffmpeg.read_frames(
            str(self.path), pix_fmt="rgb24", output_params=passthrough_params()
        )
        try:
            next(reader)  # metadata
            for buf in reader:
                if len(buf) != h * w * 3:
                    raise DataError(
                        f"{self.path}: decoded frame has {len(buf)} bytes, expected {h * w * 3}"
                    )
                yield np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3).copy()
        except (OSError, RuntimeError) as exc:
            raise DataError(f"{self.path}: video decoding failed ({_first_line(exc)})") from None
        finally:
            reader.close()


def passthrough_params() -> list[str]:
    """ffmpeg's output options for one decoded frame per coded frame: by default it resamples
    to the stream's nominal rate, so a variable-frame-rate video of 40 frames gave 264 (the
    copies repeated frames, map N no longer the video's frame N). ``-fps_mode`` is ffmpeg
    5.1's name of the older ``-vsync``."""
    import re

    import imageio_ffmpeg

    found = re.search(r"(\d+)\.(\d+)", imageio_ffmpeg.get_ffmpeg_version() or "")
    modern = found is None or (int(found.group(1)), int(found.group(2))) >= (5, 1)
    return ["-fps_mode", "passthrough"] if modern else ["-vsync", "passthrough"]


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__


def open_video(path: str | os.PathLike) -> VideoFile:
    """Open a video file; a DataError naming it if ffmpeg cannot read it."""
    import imageio_ffmpeg

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: video file not found")
    reader = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
    try:
        meta = next(reader)
    except (OSError, RuntimeError, StopIteration) as exc:
        raise DataError(f"{path}: not a readable video ({_first_line(exc)})") from None
    finally:
        reader.close()
    w, h = meta.get("size", (0, 0))
    if not w or not h:
        raise DataError(f"{path}: video has no decodable video stream")
    fps = meta.get("fps") or None
    duration = meta.get("duration") or None
    count = int(round(duration * fps)) if fps and duration else None
    return VideoFile(path=path, size=(int(h), int(w)), frame_count=count, fps=fps)


def open_folder(path: str | os.PathLike) -> ImageFolder:
    """Open a folder of images in natural name order (``2.png`` before ``10.png``); a
    DataError if it holds none."""
    path = Path(path)
    check_no_unread_images(path, IMAGE_EXTENSIONS)  # a .webp frame would be left out
    named = [p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS]
    for p in named:  # a frame that cannot be opened is named, not left out of the video
        if p.is_symlink() and not p.exists():
            raise DataError(
                f"{p}: frame is a symbolic link to {os.readlink(p)}, which does not exist (or "
                "is a loop of links)"
            )
    files = natural_sorted(p for p in named if p.is_file())
    if not files:
        raise DataError(f"{path}: folder holds no images ({', '.join(IMAGE_EXTENSIONS)})")
    check_unique_frames(files)
    size = image_size(files[0])
    _check_png_sizes(files, size)
    numbers = frame_numbers(files)
    return ImageFolder(
        path=path,
        size=size,
        frame_count=len(files),
        files=files,
        numbers=numbers,
        gap=_gap_line(path, files, numbers),
    )


_LAST_NUMBER = re.compile(r"^(.*?)(\d+)(\D*)$")


def frame_numbers(files: list[Path]) -> list[int] | None:
    """The frame number in each name: the last run of digits of its stem, where every stem is
    the same text around it (``5.png``, ``0000000005.png``, ``frame_0005.jpg``); None when a
    name has no digits or the names differ elsewhere (``left_1``, ``right_1``; timestamps)."""
    numbers, frame = [], None
    for path in files:
        found = _LAST_NUMBER.match(path.stem)
        if found is None:
            return None
        shape = (found.group(1).casefold(), found.group(3).casefold())
        if frame is not None and shape != frame:
            return None
        frame = shape
        numbers.append(int(found.group(2)))
    return numbers


def _gap_line(folder: Path, files: list[Path], numbers: list[int] | None) -> str | None:
    """The warning for frame numbers with gaps (``0, 1, 2, 5``), else None."""
    if not numbers:
        return None
    gaps = [i for i in range(1, len(numbers)) if numbers[i] != numbers[i - 1] + 1]
    if not gaps:
        return None
    from flowgru.outputs import show

    i = gaps[0]
    missing = sum(numbers[j] - numbers[j - 1] - 1 for j in gaps)
    return (
        f"{show(folder)}: the frame numbers have {len(gaps)} gap{'s' * (len(gaps) > 1)} "
        f"({missing} frame{'s' * (missing > 1)} missing; the first between {files[i - 1].name} "
        f"and {files[i].name}): the maps keep their frames' numbers, the flow and the memory "
        "span each gap"
    )


def check_not_also_images(folder: Path, reading: str) -> None:
    """DataError when ``folder``, which reads as ``reading`` (a KITTI raw root), also holds
    images of its own: which of the two is meant cannot be told, and one would be ignored."""
    images = natural_sorted(
        p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()
    )
    if images:
        from flowgru.outputs import show

        more = f" and {len(images) - 1} more" if len(images) > 1 else ""
        raise DataError(
            f"{show(folder)}: is both an image folder ({images[0].name}{more}) and {reading}; "
            "which is meant is ambiguous: move the images into a folder of their own"
        )


def _check_png_sizes(files: list[Path], size: tuple[int, int]) -> None:
    """DataError before any work when a PNG frame's header gives another size than the first
    frame's (other formats are checked as they are decoded), or a PNG or JPEG frame is cut
    short (:func:`flowgru.data.sequence.check_tail`)."""
    for path in files:
        check_tail(path)
    for path in files[1:]:
        other = png_size(path) if path.suffix.lower() == ".png" else None
        if other is not None and other != size:
            raise DataError(
                f"{path}: frame is {other[1]}x{other[0]}, the first frame {files[0]} is "
                f"{size[1]}x{size[0]}"
            )


def open_frames(path: str | os.PathLike) -> FrameSource:
    """A video file or an image folder as a lazy frame stream."""
    path = Path(path)
    if path.is_dir():
        return open_folder(path)
    if not path.exists():
        raise DataError(f"{path}: input not found")
    if path.suffix.lower() not in VIDEO_EXTENSIONS:
        raise DataError(f"{path}: not a video ({', '.join(VIDEO_EXTENSIONS)}) or image folder")
    return open_video(path)
