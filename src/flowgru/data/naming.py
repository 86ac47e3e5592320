"""Natural order of file names: ``2.png`` before ``10.png``.

Every listing of frames, drives or sequences sorts with ``natural_key``, so a folder of
``0.png … 11.png`` is read 0, 1, 2, …, 11 (not 0, 1, 10, 11, 2, …). Names with zero-padded
numbers (KITTI's ``0000000005.png``) keep their usual order.
"""

from __future__ import annotations

import os
import re
from pathlib import PurePath

_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str | os.PathLike) -> tuple:
    """Sort key of a name: its runs of digits compare as numbers, the rest as text.

    A path sorts by its file name (then the full path, to break ties). Equal numbers written
    with different zero padding (``01`` and ``1``) are ordered by the padding, so the order is
    total and deterministic.
    """
    text = PurePath(name).name if isinstance(name, PurePath) else str(name)
    parts: list[tuple[int, int | str, int]] = []
    for i, chunk in enumerate(_DIGITS.split(text)):
        if i % 2:
            parts.append((1, int(chunk), len(chunk)))
        elif chunk:
            parts.append((0, chunk.casefold(), 0))
    return (tuple(parts), str(name))


def natural_sorted(names) -> list:
    """``sorted(names, key=natural_key)``."""
    return sorted(names, key=natural_key)


def index_key(name: str | os.PathLike) -> tuple:
    """The frame a name stands for: its stem with numbers compared by value (``1.png``,
    ``01.jpg`` and ``0000000001.png`` are the same frame)."""
    stem = PurePath(name).stem
    return tuple(
        int(chunk) if i % 2 else chunk.casefold()
        for i, chunk in enumerate(_DIGITS.split(stem))
        if chunk or i % 2
    )


def check_unique_frames(paths) -> None:
    """DataError naming both files when two names stand for one frame (``1.png`` beside
    ``0000000001.png``): which one is read would depend on the listing order."""
    from flowgru.errors import DataError

    seen: dict[tuple, object] = {}
    for path in sorted(paths, key=str):
        key = index_key(path)
        if key in seen:
            raise DataError(
                f"{path}: names the same frame as {seen[key]} (numbers equal but for zero "
                "padding or extension); keep one of them"
            )
        seen[key] = path


IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm")  # frames read
# image formats OpenCV may decode that flowgru does not read as frames: a folder holding one
# would otherwise lose that frame without a word (a .webp last frame: 5 maps for 6 frames)
UNREAD_IMAGE_EXTENSIONS = (
    ".webp", ".jp2", ".j2k", ".jpx", ".gif", ".exr", ".hdr", ".pic", ".pgm", ".pbm", ".pnm",
    ".pxm", ".pfm", ".ras", ".sr", ".heic", ".heif", ".avif", ".jxl",
)  # fmt: skip


def check_no_unread_images(folder, read: tuple[str, ...]) -> None:
    """DataError naming the first file in ``folder`` whose image format is not one of
    ``read`` (the extensions its reader takes) but an image all the same."""
    from flowgru.errors import DataError

    unread = sorted(
        name
        for name in os.listdir(folder)
        if os.path.splitext(name)[1].lower() in IMAGE_EXTENSIONS + UNREAD_IMAGE_EXTENSIONS
        and os.path.splitext(name)[1].lower() not in read
        and not name.startswith(".")
    )
    if unread:
        more = f" and {len(unread) - 1} more" if len(unread) > 1 else ""
        raise DataError(
            f"{os.path.join(folder, unread[0])}{more}: {os.path.splitext(unread[0])[1]} images "
            f"are not read as frames here (read: {', '.join(read)}); convert them (e.g. to "
            "PNG) or move them out, so that no frame is left out"
        )
