"""On-disk flow cache and ``FlowProvider``: backward flow per frame, computed once.

Layout::

    CACHE/<backend>-<paramhash>/params.json                     backend name and parameters
    CACHE/<backend>-<paramhash>/<sequence.relative_path(N, ".flo")>

that is ``CACHE/dis-1a2b3c4d5e/DATE/DRIVE/image_0X/NNNNNNNNNN.flo`` for KITTI raw and synthetic
roots and ``CACHE/dis-.../SPLIT/CITY/CITY_SEQ_FRAME.flo`` for Cityscapes (the prediction layout).
``CACHE`` defaults to ``ROOT/flow_cache``. ``<paramhash>`` is the first 10 hex digits of the
SHA-1 of the canonical JSON of ``{"backend", "params", "version"}``: another backend, preset or
parameter gets another folder, never a stale file. File N holds the backward flow of frame N
(into frame N−1); the first frame of a sequence has no file. Files are written atomically, so
every file present is complete; a file whose header or size does not fit the frames, or that
holds NaN, infinite or implausibly large values (a corrupt file with a valid header), is
recomputed.

The ``file`` backend is not cached (it reads files already). Synthetic drives carry ground
truth flow in ``ROOT/DATE/DRIVE/flow_gt/image_0X/NNNNNNNNNN.flo`` (occlusion masks in
``flow_gt/image_0X/occlusion/NNNNNNNNNN.png``); use ``get_backend("file")`` to read it.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from flowgru.atomic import write_text
from flowgru.data.sequence import Sequence
from flowgru.errors import DataError
from flowgru.flow.backends import FlowBackend
from flowgru.io.flo import FLO_MAGIC, check_plausible, read_flo, write_flo

CACHE_VERSION = 1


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


def is_valid_flo(path: Path, height: int, width: int) -> bool:
    """Cheap check that ``path`` is a complete ``.flo`` of H×W (header and file size)."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(12)
    except OSError:
        return False
    if len(head) < 12 or size != 12 + height * width * 8:
        return False
    magic = np.frombuffer(head, "<f4", 1)[0]
    w, h = (int(v) for v in np.frombuffer(head, "<i4", 2, 4))
    return magic == FLO_MAGIC and (h, w) == (height, width)


def read_cached_flo(path: Path, height: int, width: int) -> np.ndarray | None:
    """The cached flow at ``path`` when it is complete, of H×W, finite and of plausible
    magnitude (``flo.check_plausible``); None when it must be (re)computed."""
    if not is_valid_flo(path, height, width):
        return None
    try:
        flow = read_flo(path)
        check_plausible(flow, path)
    except DataError:
        return None
    return flow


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
    ) -> None:
        self.root = Path(root)
        self.backend = backend
        self.cache_dir = Path(cache_dir) if cache_dir is not None else self.root / "flow_cache"
        self.computed = 0
        self.cached = backend.needs_images  # the file backend reads files already

    def path(self, sequence: Sequence, frame: int) -> Path:
        return cache_path(self.cache_dir, self.backend, sequence, frame)

    def flow(self, sequence: Sequence, frame: int) -> np.ndarray:
        if sequence.previous(frame) is None:
            return np.zeros((*sequence.size, 2), dtype=np.float32)
        if not self.cached:
            return compute_flow(self.backend, sequence, frame)
        path = self.path(sequence, frame)
        cached = read_cached_flo(path, *sequence.size)
        if cached is not None:
            return cached
        flow = compute_flow(self.backend, sequence, frame)
        self.computed += 1
        write_params(self.cache_dir, self.backend)
        write_flo(path, flow)
        return flow
