"""A PNG file's chunk structure checked before OpenCV decodes it.

libpng reports a damaged file on stderr ("libpng error: IDAT: CRC error", once per decode
attempt) before OpenCV returns nothing, so a refusal would read as several lines, the first
not the project's. Every PNG chunk is ``length (4, big-endian) | type (4) | data | CRC-32 of
type and data (4)`` after the 8-byte signature, and the last one is IEND (PNG specification,
section 5.3): walking them finds a file cut short or with damaged bytes (any change to a
chunk's type or data changes its CRC) without decoding a pixel (~0.5 ms for 1 MB).
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path

import cv2
import numpy as np

from flowgru.errors import DataError
from flowgru.io.reading import read_input_bytes

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_problem(data: bytes) -> str | None:
    """What is wrong with the chunks of the PNG bytes ``data`` (None when nothing is, or when
    ``data`` is not a PNG): cut short, or a chunk whose CRC does not match."""
    if not data.startswith(PNG_SIGNATURE):
        return None
    view, at = memoryview(data), len(PNG_SIGNATURE)
    while at + 12 <= len(data):
        length = int.from_bytes(view[at : at + 4], "big")
        end = at + 12 + length
        if end > len(data):
            break
        kind = bytes(view[at + 4 : at + 8])
        if zlib.crc32(view[at + 4 : end - 4]) != int.from_bytes(view[end - 4 : end], "big"):
            name = kind.decode("latin-1").encode("unicode_escape").decode("ascii")
            return f"corrupt PNG (chunk {name} at byte {at} fails its CRC: damaged bytes)"
        if kind == b"IEND":
            return None
        at = end
    return "truncated PNG (no IEND chunk: the file is cut short)"


def read_png_unchanged(path: str | os.PathLike, what: str = "PNG") -> np.ndarray:
    """A PNG (or another image OpenCV reads: a float TIFF) decoded unchanged (16-bit stays
    16-bit) from its bytes after :func:`png_problem`; DataError naming ``path`` (``what``
    names the file's role) for a missing, damaged or undecodable file."""
    path = Path(path)
    data = read_input_bytes(path, what)
    problem = png_problem(data)
    if problem is not None:
        raise DataError(f"{path}: not a readable {what}: {problem}")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DataError(f"{path}: not a readable {what} (corrupt or truncated)")
    return image
