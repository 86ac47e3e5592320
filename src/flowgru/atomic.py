"""Atomic file writes: write to a temporary file in the same folder, fsync, then rename.

A reader never sees a half-written file, and an interrupted job leaves either the old file or
the new one, so resumption can trust every file that exists.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once: os.umask is process-wide and not thread-safe


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it is renamed onto ``path``.

    The temporary name is ``.NAME.flowgru-XXXXXXXX.part`` (:data:`PART_PATTERN`): globs for the
    real extension never pick up a half-written file, and no file of the user's is taken for one
    (only names with flowgru's tag are ever cleaned up). Writers that infer the format from the
    file name (matplotlib) can pass ``suffix`` (e.g. ``".png"``), otherwise prefer encoding to
    bytes and ``write_bytes``.
    """
    path = Path(path)
    special = special_file(path)
    if special is not None:  # the last guard: every output's checks run before any work
        from flowgru.errors import ConfigError

        raise ConfigError(f"{path}: is {special}, not a file: it is never replaced")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.{PART_TAG}",
        suffix=".part" if suffix is None else f".part{suffix}",
        dir=path.parent,
    )
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp_path, 0o666 & ~_UMASK)  # mkstemp makes 0600: give the usual mode
        os.replace(tmp_path, path)
    except OSError as exc:  # a full disk: the write says no file; name the output's
        if exc.filename is None or is_part_file(exc.filename):
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
        raise
    except Exception:  # a writer's own error (torch.save: "unexpected pos"): a full disk?
        if _disk_full(path.parent):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path)) from None
        raise
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


FULL_DISK_BYTES = 1 << 20  # less free space than this after a failed write: the disk is full


def _disk_full(folder: Path) -> bool:
    """Whether ``folder``'s file system has (next to) no space left for this user."""
    try:
        return shutil.disk_usage(folder).free < FULL_DISK_BYTES
    except OSError:
        return False


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


PART_TAG = "flowgru-"
# ``.NAME.flowgru-XXXXXXXX.part`` or ``.NAME.flowgru-XXXXXXXX.part.EXT``: the temporary names
# of atomic_path (XXXXXXXX: mkstemp's eight random characters)
PART_PATTERN = re.compile(r"^\.(?P<target>.+)\.flowgru-[A-Za-z0-9_]{8}\.part(\.[A-Za-z0-9]+)?$")


def is_part_file(path: str | os.PathLike) -> bool:
    """True for the temporary file name of an unfinished ``atomic_path`` write."""
    return bool(PART_PATTERN.match(Path(path).name))


def part_target(path: str | os.PathLike) -> str | None:
    """The name of the file a temporary file of ``atomic_path`` was to become (None: not one)."""
    match = PART_PATTERN.match(Path(path).name)
    return match["target"] if match else None


def remove_orphans(
    folder: str | os.PathLike, recursive: bool = True, min_age_s: float = 0.0
) -> list[Path]:
    """Delete the temporary files a killed job left in ``folder``; return their paths.

    Only names of the ``atomic_path`` pattern are touched, and only those last modified at
    least ``min_age_s`` seconds ago (a folder other processes write into passes a margin).
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    now = time.time()
    found = folder.rglob(".*.part*") if recursive else folder.glob(".*.part*")
    removed = []
    for path in found:
        try:
            if not is_part_file(path) or not path.is_file():
                continue
            if now - path.stat().st_mtime < min_age_s:
                continue
            path.unlink()
        except OSError:  # gone meanwhile, or not ours to delete: leave it
            continue
        removed.append(path)
    return removed


def special_file(path: str | os.PathLike) -> str | None:
    """What ``path`` is when it exists and is neither a regular file nor a folder (through
    symlinks): "a device", "a FIFO (named pipe)", "a socket"; None otherwise. An atomic write
    renames a new file onto its target, which would replace such a node (``/dev/null``)."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return None


def check_output_file(path: str | os.PathLike | None, what: str = "output") -> None:
    """Before any work: an OSError-free check that ``path`` can be written as a file.

    Raises :class:`~flowgru.errors.ConfigError` naming ``path`` when it is a folder, when a
    folder above it is a file, or when the nearest existing folder is not writable.
    """
    from flowgru.errors import ConfigError

    if path is None:
        return
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: {what} is a folder, expected a file name")
    special = special_file(path)
    if special is not None:
        raise ConfigError(f"{path}: {what} is {special}, not a file: it is never replaced")
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"{path}: {what} lies under {parent}, which is a file")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise ConfigError(f"{parent}: not writable (read-only or no permission)")
            return
