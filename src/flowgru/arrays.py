"""Reading arrays and images only after their headers were checked (docs/reliability.md).

A ``.npy`` header (or that of an ``.npz`` member) says dtype and shape before any data: the
array must be real numbers (no strings, bools, complex or objects), the bytes it claims
must be present in the file and fit in memory, and each of its maps (the last two
dimensions) must be at most ``MAX_PIXELS``; a PNG header says the size, which must be
at most ``MAX_PIXELS``. Each refusal is a :class:`~flowgru.errors.DataError` naming the file,
raised before anything is allocated.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import IO, Any

import numpy as np

from flowgru.errors import DataError

# the largest image flowgru decodes: 16384 x 16384 pixels (predict's --size limit)
MAX_PIXELS = 16384 * 16384


def available_memory() -> int | None:
    """Bytes of memory available now (Linux ``MemAvailable``; None where unknown)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB"


def _read_header(f: IO[bytes], path: Path) -> tuple[tuple[int, ...], np.dtype, bool]:
    fmt = np.lib.format
    try:
        version = fmt.read_magic(f)
        if version == (1, 0):
            return fmt.read_array_header_1_0(f, max_header_size=1 << 16)
        return fmt.read_array_header_2_0(f, max_header_size=1 << 16)
    except (ValueError, OSError, SyntaxError, TypeError, EOFError) as exc:
        raise DataError(f"{path}: not a readable .npy array ({_short(exc)})") from None


def _short(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return (lines[0] if lines else type(exc).__name__)[:160]


def check_real(dtype: np.dtype, where: str) -> None:
    """DataError unless ``dtype`` holds real numbers (integers or floats, not bool)."""
    if dtype.kind not in "iuf" or dtype.hasobject or dtype.fields is not None:
        raise DataError(f"{where}: holds {dtype} values, expected real numbers (integer or float)")


def _check(shape, dtype: np.dtype, present: int, path: str, in_memory: bool) -> None:
    check_real(dtype, path)
    count = 1
    for n in shape:
        count *= int(n)
    claimed = count * dtype.itemsize
    if claimed != present:
        raise DataError(
            f"{path}: its header claims shape {tuple(shape)} ({claimed:,} bytes of {dtype}) "
            f"but {present:,} bytes of data follow (truncated or damaged)"
        )
    if len(shape) >= 2 and int(shape[-2]) * int(shape[-1]) > MAX_PIXELS:
        raise DataError(
            f"{path}: array of shape {tuple(shape)} holds maps of {shape[-1]}x{shape[-2]} "
            f"pixels, more than the {MAX_PIXELS:,} flowgru reads"
        )
    free = available_memory() if in_memory else None
    if free is not None and claimed > free // 2:
        raise DataError(
            f"{path}: array of shape {tuple(shape)} needs {gib(claimed)}, more than half the "
            f"{gib(free)} of memory available"
        )


def load_npy(path: str | os.PathLike, mmap: bool = False) -> np.ndarray:
    """A ``.npy`` file after its header was checked (``mmap``: memory-mapped, read-only)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            shape, _, dtype = _read_header(f, path)
            present = os.fstat(f.fileno()).st_size - f.tell()
    except FileNotFoundError:
        raise DataError(f"{path}: array file not found") from None
    except IsADirectoryError:
        raise DataError(f"{path}: is a folder, not an array file") from None
    _check(shape, dtype, present, str(path), in_memory=not mmap)
    try:
        return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise DataError(f"{path}: not a readable .npy array ({_short(exc)})") from None


def load_npz_member(
    path: str | os.PathLike, keys: tuple[str, ...], check_shape: Any = None
) -> np.ndarray:
    """The first of ``keys`` (or the only member) of an ``.npz`` file, header checked (and
    given to ``check_shape(shape)``, which raises DataError to refuse it) before the member
    is inflated."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            names = [n.removesuffix(".npy") for n in z.namelist()]
            key = next((k for k in keys if k in names), None)
            if key is None and len(names) == 1:
                key = names[0]
            if key is None:
                raise DataError(
                    f"{path}: no array named {' / '.join(keys)} (holds "
                    f"{', '.join(names) or 'nothing'})"
                )
            info = z.getinfo(key + ".npy" if key + ".npy" in z.namelist() else key)
            with z.open(info) as f:
                shape, _, dtype = _read_header(f, path)
                header = f.tell()
            where = f"{path} [{key}]"
            _check(shape, dtype, info.file_size - header, where, in_memory=True)
            if check_shape is not None:
                check_shape(tuple(int(n) for n in shape))
    except (zipfile.BadZipFile, OSError, EOFError, KeyError) as exc:
        raise DataError(f"{path}: not a readable array file ({_short(exc)})") from None
    try:
        with np.load(path, allow_pickle=False) as z:
            return z[key]
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise DataError(f"{path}: not a readable array file ({_short(exc)})") from None


def check_image_header(path: str | os.PathLike, what: str = "image") -> None:
    """DataError when a PNG's or JPEG's header claims more than ``MAX_PIXELS`` pixels (before
    OpenCV would try to allocate it, or call the file corrupt past its own limit)."""
    import struct

    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError:
        return  # the reader names it
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        width, height = struct.unpack(">II", head[16:24])
    elif head[:2] == b"\xff\xd8":
        size = _jpeg_size(path)
        if size is None:
            return
        width, height = size
    else:
        return
    if width * height > MAX_PIXELS:
        raise DataError(
            f"{path}: {what} header claims {width}x{height} pixels, more than the "
            f"{MAX_PIXELS:,} flowgru reads"
        )


def _jpeg_size(path: Path, limit: int = 1 << 20) -> tuple[int, int] | None:
    """(width, height) from a JPEG's first start-of-frame marker within ``limit`` bytes."""
    import struct

    with open(path, "rb") as f:
        data = f.read(limit)
    pos = 2
    while pos + 9 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
            pos += 2
            continue
        length = struct.unpack(">H", data[pos + 2 : pos + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            height, width = struct.unpack(">HH", data[pos + 5 : pos + 9])
            return width, height
        pos += 2 + length
    return None


def to_rgb8(image: Any, path: Path) -> np.ndarray:
    """Any OpenCV-decoded image (gray, BGR, BGRA; uint8, uint16 or float) as RGB uint8."""
    import cv2

    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.shape[2] == 4:
        image = image[:, :, :3]
    elif image.shape[2] != 3:
        raise DataError(f"{path}: image has {image.shape[2]} channels, expected 1, 3 or 4")
    if image.dtype == np.uint16:
        image = (image.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif image.dtype.kind == "f":
        if not np.isfinite(image).all():
            raise DataError(f"{path}: float image holds NaN or infinite values")
        scale = 255.0 if float(image.max(initial=0.0)) <= 1.0 else 1.0  # [0, 1] or [0, 255]
        image = np.clip(image * scale + 0.5, 0, 255).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise DataError(f"{path}: image of {image.dtype} values, expected 8/16-bit or float")
    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2RGB)
