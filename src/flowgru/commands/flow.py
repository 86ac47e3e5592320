"""``flowgru flow``: precompute and cache backward optical flow for a data root.

Every frame that has a previous frame gets ``CACHE/<backend>-<paramhash>/<relative path>.flo``
(layout in ``flowgru.flow.cache``; CACHE defaults to ``ROOT/flow_cache``), with its record
``.flo.json`` (the SHA-256 of both frame files and of the flow). Files are written atomically; a
run skips every file already present, complete, sane (finite values of plausible magnitude) and
recorded for the frames as they are now; others (and those of a flowgru without records) are
recomputed, so an interrupted run resumes where it stopped and a changed frame is never missed.
A cache folder that cannot be written (the default one of a read-only ROOT) is refused before
any work, naming --cache. Workers are processes, each with OpenCV limited to one thread.
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path
from typing import Any

from flowgru.choices import DIS_PRESETS, FLOW_METHODS

_WORKER: dict[str, Any] = {}


def register(subparsers: Any, name: str, help_text: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help_text, description=__doc__.splitlines()[0])
    p.add_argument(
        "--data", required=True, type=Path, help="KITTI raw, synthetic or Cityscapes root"
    )
    p.add_argument("--method", default="dis", choices=FLOW_METHODS, help="flow backend")
    p.add_argument(
        "--preset", default=None, choices=DIS_PRESETS, help="DIS preset (default medium)"
    )
    p.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 1) // 2))
    p.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="cache folder (default ROOT/flow_cache; a read-only ROOT needs one elsewhere)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def _init_worker(method: str, params: dict[str, Any]) -> None:
    import cv2

    from flowgru.flow.backends import get_backend

    cv2.setNumThreads(1)
    _WORKER["backend"] = get_backend(method, **params)


def _compute(task: tuple[Any, int, str]) -> float:
    from flowgru.flow.cache import compute_and_store

    sequence, frame, out = task
    t0 = time.perf_counter()
    compute_and_store(_WORKER["backend"], sequence, frame, Path(out))
    return time.perf_counter() - t0


def _check_before_work(args: argparse.Namespace, backend, cache_dir: Path, sequences) -> None:
    """Refuse, before anything is written, a cache among the frames, a cache folder that
    cannot be written (a read-only data root: the option named) and frames too small for
    DIS."""
    from flowgru.errors import ConfigError
    from flowgru.flow.backends import check_dis_size
    from flowgru.flow.cache import cache_write_problem, foreign_cache_problem
    from flowgru.outputs import check_disjoint

    folders = {s.image_path(s.frames[0]).parent for s in sequences if s.frames}
    check_disjoint(  # the cache may lie inside the root (the default), not among its frames
        [("--cache", cache_dir)],
        [("--data", args.data)] + [("frames folder", f) for f in sorted(folders)],
        allow_inside=[("--cache", "--data")],
    )
    problem = cache_write_problem(cache_dir, backend, default=args.cache is None)
    if problem is not None:
        raise ConfigError(f"{problem}; choose a writable cache folder with --cache")
    problem = foreign_cache_problem(cache_dir, backend)
    if problem is not None:
        raise ConfigError(f"{problem}; choose another cache folder with --cache")
    if args.method == "dis":
        for s in sequences:
            check_dis_size(*s.size, what=f"{s.image_path(s.frames[0])}: frames")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from flowgru.atomic import remove_orphans
    from flowgru.data.groundtruth import list_sequences
    from flowgru.errors import ConfigError
    from flowgru.flow.backends import get_backend
    from flowgru.flow.cache import cache_folder, cache_path, cached_flow, file_digest, write_params
    from flowgru.numbers import check_number

    check_number(args.workers, "--workers", low=1, high=256, integer=True)
    if args.preset is not None and args.method != "dis":
        raise ConfigError(f"--preset is a DIS setting: --method {args.method} has none")
    params = {"preset": args.preset or "medium"} if args.method == "dis" else {}
    backend = get_backend(args.method, **params)
    cache_dir = args.cache if args.cache is not None else args.data / "flow_cache"
    sequences = list_sequences(args.data, gt="none")
    _check_before_work(args, backend, cache_dir, sequences)
    tasks, skipped = [], 0
    digest = functools.lru_cache(maxsize=None)(file_digest)  # each frame hashed once
    for s in sequences:
        for frame in s.frames[1:]:
            out = cache_path(cache_dir, backend, s, frame)
            if cached_flow(out, s, frame, digest) is not None:
                skipped += 1
            else:
                tasks.append((s, frame, str(out)))
    write_params(cache_dir, backend)
    # temporary files of a killed run; an hour's margin spares those of a run still going
    remove_orphans(cache_folder(cache_dir, backend), min_age_s=3600)
    t0 = time.perf_counter()
    bar = tqdm(
        total=len(tasks),
        unit="frame",
        desc=f"flow {backend.name}",
        disable=args.no_progress,
        file=sys.stderr,
    )
    busy, done = 0.0, 0
    try:
        if args.workers == 1 or len(tasks) <= 1:
            _init_worker(args.method, params)
            for task in tasks:
                busy += _compute(task)
                done += 1
                bar.update()
        else:
            # spawn, not fork: a forked child inherits OpenCV's and torch's thread pools in an
            # undefined state and can deadlock.
            ctx = mp.get_context("spawn")
            with ctx.Pool(args.workers, _init_worker, (args.method, params)) as pool:
                for seconds in pool.imap_unordered(_compute, tasks, chunksize=1):
                    busy += seconds
                    done += 1
                    bar.update()
    finally:
        bar.close()
        wall = time.perf_counter() - t0
        per = f", {1000 * busy / done:.1f} ms/frame per worker" if done else ""
        print(
            f"flowgru flow: {len(sequences)} sequences, computed {done} of {len(tasks)} "
            f"missing or stale flows, skipped {skipped} already cached, {wall:.1f} s{per} -> "
            f"{cache_folder(cache_dir, backend)}"
        )
    return 0
