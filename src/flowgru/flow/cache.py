"""On-disk flow cache and ``FlowProvider``: backward flow per frame, computed once.

Layout::

    CACHE/<backend>-<paramhash>/params.json                     backend name and parameters
    CACHE/<backend>-<paramhash>/<sequence.relative_path(N, ".flo")>

that is ``CACHE/dis-1a2b3c4d5e/DATE/DRIVE/image_0X/NNNNNNNNNN.flo`` for KITTI raw and synthetic
roots and ``CACHE/dis-.../SPLIT/CITY/CITY_SEQ_FRAME.flo`` for Cityscapes (the prediction layout).
``CACHE`` defaults to ``ROOT/flow_cache`` (the contract, docs/contracts.md); where that place
(or another ``CACHE``) cannot be written, nothing is written and the provider is refused before
any work naming the option that chooses another (``--cache``, ``data.flow_cache``), or, given no
option (validation), computes its flows without caching them. ``<paramhash>`` is the first 10
hex digits of the SHA-1 of the canonical JSON of ``{"backend", "params", "version"}``: another
backend, preset or parameter gets another folder, never a stale file. File N holds the backward
flow of frame N (into frame N−1); the first frame of a sequence has no file. Files are written
atomically, so every file present is complete; a file whose header or size does not fit the
frames, or that holds NaN, infinite or implausibly large values (a corrupt file with a valid
header), is recomputed.

Beside each ``NNNNNNNNNN.flo`` lies its record ``NNNNNNNNNN.flo.json``: the SHA-256 of the
bytes of the two frame files it was computed from (frame N−1 and N) and of the ``.flo`` itself.
A cached flow is used only while all three still match (hashing two PNGs and the flow costs a
few milliseconds at 1242×375, DIS ``medium`` ~50 ms): a frame overwritten since, even with the
same size, or a ``.flo`` replaced by another writer, makes the entry stale, and it is
recomputed. The ``.flo`` is written first and its record after it, both atomically, so a run
killed between the two leaves an entry without a matching record, which is recomputed. An entry
without a record (written by a flowgru before records existed) is recomputed the first time it
is asked for and recorded then; a reader of that older flowgru ignores the records and still
reads every ``.flo``, which keeps the Middlebury layout.

The ``file`` backend is not cached (it reads files already). Synthetic drives carry ground
truth flow in ``ROOT/DATE/DRIVE/flow_gt/image_0X/NNNNNNNNNN.flo`` (occlusion masks in
``flow_gt/image_0X/occlusion/NNNNNNNNNN.png``); use ``get_backend("file")`` to read it.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from flowgru.atomic import write_bytes, write_text
from flowgru.data.sequence import Sequence
from flowgru.errors import ConfigError, DataError
from flowgru.flow.backends import FlowBackend
from flowgru.io.flo import FLO_MAGIC, check_plausible, encode_flo

CACHE_VERSION = 1  # part of the folder name: unchanged, so the caches already there stay in use
RECORD_VERSION = 1  # of the NNNNNNNNNN.flo.json records


def backend_tag(backend: FlowBackend) -> str:
    """``<name>-<paramhash>``: the cache folder of a backend and its parameters."""
    blob = json.dumps(
        {"backend": backend.name, "params": backend.params, "version": CACHE_VERSION},
        sort_keys=True,
        separators=(",", ":"),
    )
    return f"{backend.name}-{hashlib.sha1(blob.encode()).hexdigest()[:10]}"


def cache_folder(cache_dir: str | os.PathLike, backend: FlowBackend) -> Path:
    return Path(cache_dir) / backend_tag(backend)


def cache_path(
    cache_dir: str | os.PathLike, backend: FlowBackend, sequence: Sequence, frame: int
) -> Path:
    return cache_folder(cache_dir, backend) / sequence.relative_path(frame, ".flo")


def unwritable_folder(folder: Path) -> Path | None:
    """The existing folder (or the file) that keeps ``folder`` from being created or written
    in, or None when it can be: the nearest existing path at or above ``folder`` is a file, or a
    folder this process may not write (read-only file system, no permission) or that no one may
    write (no write bit: root may write anywhere, but a folder marked read-only is an input)."""
    path = Path(folder).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    if not path.is_dir() or not os.access(path, os.W_OK | os.X_OK):
        return path
    if hasattr(os, "geteuid") and os.geteuid() == 0 and not path.stat().st_mode & 0o222:
        return path
    return None


def cache_write_problem(cache_dir: Path, backend: FlowBackend, default: bool) -> str | None:
    """Why the flow cache of ``backend`` cannot be written under ``cache_dir`` (the start of a
    one-line error: the folder in the way and the cache it keeps out), or None when it can."""
    blocker = unwritable_folder(cache_folder(cache_dir, backend))
    if blocker is None:
        return None
    what = "is a file" if blocker.exists() and not blocker.is_dir() else "is read-only"
    where = " (the default: inside the data root)" if default else ""
    return f"{blocker}: {what}, so the flow cache cannot be written to {cache_dir}{where}"


def foreign_cache_problem(cache_dir: Path, backend: FlowBackend) -> str | None:
    """Why the cache folder of ``backend`` under ``cache_dir`` is not flowgru's to write (the
    start of a one-line error), or None: a folder of that name holding files but no
    ``params.json`` of this backend (flowgru writes it before its first ``.flo``) is someone
    else's, and writing the cache would replace their files."""
    folder = cache_folder(cache_dir, backend)
    if not folder.is_dir() or not any(folder.iterdir()):
        return None
    try:
        params = json.loads((folder / "params.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        params = None
    expected = {"backend": backend.name, "params": backend.params, "version": CACHE_VERSION}
    if params == json.loads(json.dumps(expected)):
        return None
    return (
        f"{folder}: holds files but no params.json of the {backend.name} flow cache, so "
        "flowgru did not write it and will not replace its files"
    )


def record_path(path: Path) -> Path:
    """The record of the cached flow ``NNNNNNNNNN.flo``: ``NNNNNNNNNN.flo.json`` beside it."""
    return path.with_name(path.name + ".json")


def file_digest(path: Path) -> str | None:
    """SHA-256 of the bytes of ``path``; None when it cannot be read (the reader names it)."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def _read_record(path: Path) -> dict | None:
    try:
        record = json.loads(record_path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("version") != RECORD_VERSION:
        return None
    return record


def _flow_of_bytes(data: bytes, path: Path, height: int, width: int) -> np.ndarray | None:
    """The H×W×2 flow held by the bytes ``data`` of a ``.flo``, when complete, of H×W, finite
    and plausible; else None."""
    if len(data) != 12 + height * width * 8 or np.frombuffer(data, "<f4", 1)[0] != FLO_MAGIC:
        return None
    if tuple(int(v) for v in np.frombuffer(data, "<i4", 2, 4)) != (width, height):
        return None
    flow = np.frombuffer(data, "<f4", offset=12).reshape(height, width, 2).astype(np.float32)
    try:
        check_plausible(flow, path)
    except DataError:
        return None
    return flow


def cached_flow(
    path: Path, sequence: Sequence, frame: int, digest: Callable[[Path], str | None] = file_digest
) -> np.ndarray | None:
    """The cached flow of ``frame`` at ``path`` when it is complete, of the frames' size,
    finite and of plausible magnitude (``flo.check_plausible``), and its record matches the
    ``.flo``'s bytes and the bytes of both frame files as they are now (``digest``: SHA-256 of
    a file; a memoised one where a caller hashes each frame once); None when it must be
    (re)computed: missing, damaged, unrecorded or stale."""
    record = _read_record(path)
    prev = sequence.previous(frame)
    if record is None or prev is None:
        return None
    height, width = sequence.size
    try:
        if path.stat().st_size != 12 + height * width * 8:
            return None
        data = path.read_bytes()
    except OSError:
        return None
    if hashlib.sha256(data).hexdigest() != record.get("flo_sha256"):
        return None  # another writer's .flo, or the record of another one
    if digest(sequence.image_path(frame)) != record.get("frame_sha256"):
        return None  # the frame changed since
    if digest(sequence.image_path(prev)) != record.get("prev_sha256"):
        return None
    return _flow_of_bytes(data, path, *sequence.size)


def write_params(cache_dir: str | os.PathLike, backend: FlowBackend) -> None:
    """Write ``params.json`` describing the backend of a cache folder (once)."""
    path = cache_folder(cache_dir, backend) / "params.json"
    if not path.exists():
        write_text(
            path,
            json.dumps(
                {"backend": backend.name, "params": backend.params, "version": CACHE_VERSION},
                indent=2,
                sort_keys=True,
            )
            + "\n",
        )


def compute_flow(backend: FlowBackend, sequence: Sequence, frame: int) -> np.ndarray:
    """The backend's flow of ``frame`` into its previous frame (no cache)."""
    prev = sequence.previous(frame)
    if prev is None:
        raise ValueError(f"{sequence.key}: frame {frame} is the first one and has no flow")
    if backend.needs_images:
        return backend.frame_flow(
            sequence, frame, sequence.read_image(prev), sequence.read_image(frame)
        )
    return backend.frame_flow(sequence, frame, None, None)


def compute_and_store(
    backend: FlowBackend, sequence: Sequence, frame: int, path: Path
) -> np.ndarray:
    """The backend's flow of ``frame`` (which has a previous frame), written to ``path`` with
    its record: the digests of the very bytes the two frames were decoded from."""
    prev = sequence.previous(frame)
    if prev is None:
        raise ValueError(f"{sequence.key}: frame {frame} is the first one and has no flow")
    prev_rgb, prev_sha = sequence.read_image_and_digest(prev)
    rgb, sha = sequence.read_image_and_digest(frame)
    data = encode_flo(backend.frame_flow(sequence, frame, prev_rgb, rgb))
    record = {
        "version": RECORD_VERSION,
        "flo_sha256": hashlib.sha256(data).hexdigest(),
        "frame": sequence.image_path(frame).name,
        "frame_sha256": sha,
        "prev": sequence.image_path(prev).name,
        "prev_sha256": prev_sha,
    }
    write_bytes(path, data)  # the .flo first: a stop between the two leaves no matching record
    write_text(record_path(path), json.dumps(record, indent=1, sort_keys=True) + "\n")
    return np.frombuffer(data, "<f4", offset=12).reshape(*sequence.size, 2).copy()


class FlowProvider:
    """Backward flow per frame from a backend, cached on disk under ``cache_dir``.

    ``flow(sequence, frame)`` returns H×W×2 float32; for the first frame of a sequence (no
    previous frame) it returns zeros, which is what the model sees on a sequence's first step.
    ``computed`` counts the flows computed (not read from the cache) by this provider.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        backend: FlowBackend,
        cache_dir: str | os.PathLike | None = None,
        option: str | None = None,
    ) -> None:
        """``option``: the setting that chooses ``cache_dir``, named in the ConfigError raised
        here when the cache cannot be written there (:func:`cache_write_problem`); None: such a
        provider computes every flow and writes nothing."""
        self.root = Path(root)
        self.backend = backend
        self.cache_dir = Path(cache_dir) if cache_dir is not None else self.root / "flow_cache"
        self.computed = 0
        self.cached = backend.needs_images  # the file backend reads files already
        if self.cached:
            problem = cache_write_problem(self.cache_dir, backend, default=cache_dir is None)
            if problem is not None and option is not None:
                raise ConfigError(f"{problem}; choose a writable cache folder with {option}")
            foreign = foreign_cache_problem(self.cache_dir, backend)
            if foreign is not None and option is not None:
                raise ConfigError(f"{foreign}; choose another cache folder with {option}")
            self.cached = problem is None and foreign is None

    def path(self, sequence: Sequence, frame: int) -> Path:
        return cache_path(self.cache_dir, self.backend, sequence, frame)

    def flow(self, sequence: Sequence, frame: int) -> np.ndarray:
        if sequence.previous(frame) is None:
            return np.zeros((*sequence.size, 2), dtype=np.float32)
        if not self.cached:
            return compute_flow(self.backend, sequence, frame)
        path = self.path(sequence, frame)
        cached = cached_flow(path, sequence, frame)
        if cached is not None:
            return cached
        write_params(self.cache_dir, self.backend)
        flow = compute_and_store(self.backend, sequence, frame, path)
        self.computed += 1
        return flow
