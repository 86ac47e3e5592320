"""Numeric options checked before any work: finite and inside their range, one line naming
the option (``--fps must be a finite number > 0, got nan``)."""

from __future__ import annotations

import math
from typing import Any

from flowgru.errors import ConfigError

# the largest depth a uint16 PNG at metres x 256 can hold
PNG_MAX_DEPTH = 65535 / 256.0


def check_number(
    value: Any,
    name: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
    optional: bool = False,
) -> Any:
    """``value`` when it is a finite number (an int when ``integer``) in the range; else a
    ConfigError naming ``name``. ``low_open``/``high_open`` exclude the bounds."""
    if value is None and optional:
        return None
    kind = "an integer" if integer else "a finite number"
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(value):
        raise ConfigError(
            f"{name} must be {kind}{_range(low, high, low_open, high_open)}, got {value!r}"
        )
    if (low is not None and (value < low or (low_open and value == low))) or (
        high is not None and (value > high or (high_open and value == high))
    ):
        raise ConfigError(
            f"{name} must be {kind}{_range(low, high, low_open, high_open)}, got {value!r}"
        )
    return value


def _range(low, high, low_open, high_open) -> str:
    def fmt(x):
        return f"{x:g}" if isinstance(x, float) else str(x)

    if low is not None and high is not None:
        return f" in {'(' if low_open else '['}{fmt(low)}, {fmt(high)}{')' if high_open else ']'}"
    if low is not None:
        return f" {'>' if low_open else '>='} {fmt(low)}"
    if high is not None:
        return f" {'<' if high_open else '<='} {fmt(high)}"
    return ""
