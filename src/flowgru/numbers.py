"""Numeric options checked before any work: finite and inside their range, one line naming
the option (``--fps must be a finite number > 0, got nan``)."""

from __future__ import annotations

import math
from typing import Any

from flowgru.errors import ConfigError

# the largest depth a uint16 PNG at metres x 256 can hold
PNG_MAX_DEPTH = 65535 / 256.0
# --png-scale (PNG value per unit: 256 KITTI metres, 1000 millimetres, 5000 TUM): values
# 0..65535 read at a scale in this range stay ordinary float32 numbers, their squares and
# reciprocals too (1e300 made every map 0 and blamed the prediction)
PNG_SCALE_RANGE = (1e-6, 1e6)
# the largest depth an option in metres takes (--cap, --min-depth): 1000 km
MAX_METRES = 1e6


def check_png_scale(value: Any, name: str = "--png-scale") -> float:
    """``value`` when a finite number > 0 within ``PNG_SCALE_RANGE``; else a ConfigError."""
    check_number(value, name, low=0, low_open=True)
    return check_number(value, name, low=PNG_SCALE_RANGE[0], high=PNG_SCALE_RANGE[1])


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
