"""One size type for the whole package: ``Size(width, height)`` in pixels, parsed from
``"WIDTHxHEIGHT"``. Arrays are indexed [height, width]; sizes are always written W×H."""

from __future__ import annotations

import re
from typing import NamedTuple

from flowgru.errors import ConfigError

_PATTERN = re.compile(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*")


class Size(NamedTuple):
    width: int
    height: int

    def __str__(self) -> str:
        return f"{self.width}x{self.height}"


def parse_size(
    text: str | None, *, minimum: int = 4, maximum: int = 16384, what: str = "size"
) -> Size | None:
    """``"960x320"`` → Size(960, 320); ``None``/``""``/``"input"`` → None (the input's size).

    A ConfigError names ``what`` when the text is not WIDTHxHEIGHT or a side is outside
    [minimum, maximum] pixels.
    """
    if text is None or str(text).strip().lower() in ("", "input", "native", "none"):
        return None
    m = _PATTERN.fullmatch(str(text))
    if not m:
        raise ConfigError(f"{what} must be WIDTHxHEIGHT (e.g. 960x320), got {text!r}")
    size = Size(int(m.group(1)), int(m.group(2)))
    if not (minimum <= size.width <= maximum and minimum <= size.height <= maximum):
        raise ConfigError(f"{what} {size}: width and height must be {minimum}..{maximum} pixels")
    return size
