"""One writer per output folder: an exclusive ``flock`` on the folder itself (nothing is
written), taken by :class:`flowgru.outputs.OutputFolder` when it claims the folder and held
until the command ends (``flowgru.cli`` calls :func:`release_locks`) or the process does."""

from __future__ import annotations

import os
from pathlib import Path

from flowgru.errors import ConfigError

_LOCKS: dict[str, int] = {}  # folder (resolved) -> the descriptor its lock is held on


def take_folder_lock(folder: Path, flag: str = "--out") -> None:
    """Lock ``folder`` for this process (once; see :meth:`OutputFolder._take_lock`); a
    ConfigError naming it when another process holds the lock. Where the file system has no
    locks (some network mounts), nothing is locked."""
    try:
        import fcntl
    except ImportError:  # Windows: no flock
        return
    key = os.path.realpath(folder)
    if key in _LOCKS:
        return
    try:
        fd = os.open(key, os.O_RDONLY)
    except OSError:  # a folder this user may write but not read: the writes name any problem
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ConfigError(
            f"{folder}: another flowgru process is writing into this {flag} now; wait "
            f"for it to end or choose another {flag}"
        ) from None
    except OSError:
        os.close(fd)
        return
    _LOCKS[key] = fd


def release_locks() -> None:
    """Release every folder lock this process holds (at the end of a command)."""
    while _LOCKS:
        _, fd = _LOCKS.popitem()
        os.close(fd)
