"""A file's bytes, or one DataError naming the file, its role and what went wrong."""

from __future__ import annotations

import os
from pathlib import Path

from flowgru.errors import DataError


def read_input_bytes(path: str | os.PathLike, what: str) -> bytes:
    """The bytes of the input file ``path``; DataError ``"PATH: WHAT not found"`` or
    ``"PATH: WHAT unreadable (reason)"`` (``what`` names its role: "flow file")."""
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise DataError(f"{path}: {what} is a folder, not a file") from None
    except OSError as exc:
        raise DataError(f"{path}: {what} unreadable ({exc.strerror or exc})") from None
