"""Build the training clip dataset of a ``data`` config section.

``kitti`` / ``synthetic``: the sequences of ``data.root`` (``flowgru.data.groundtruth``),
rows from a ``train_video`` split file (``DATE/DRIVE/image_0X CHUNK``) or every chunk of every
sequence when ``split`` is null; ``cityscapes``: one row per snippet of the Cityscapes splits
named in ``split`` (comma-separated, default ``train``); ``toy``: :class:`ToyClips`.
Flow comes from ``flowgru.flow`` (DIS / Farnebäck computed once and cached on disk, or the
ground-truth ``flow_gt`` of synthetic drives for ``gt``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from torch.utils.data import Dataset

from flowgru.errors import ConfigError
from flowgru.train.config import DataConfig
from flowgru.train.toy import ToyClips


def flow_provider(root: str, method: str, cache_dir: str | None, option: str | None = None):
    """``option`` names the setting of ``cache_dir`` when the cache cannot be written there
    (refused before any work); None (validation: ``val.root`` has no such setting) computes
    the flows without caching them there."""
    from flowgru.flow.backends import get_backend
    from flowgru.flow.cache import FlowProvider

    backend = get_backend("file") if method == "gt" else get_backend(method)
    return FlowProvider(root, backend, cache_dir, option)


def check_flow_gt(sequences, key: str, root) -> None:
    """A ConfigError naming ``key`` (``data.flow``, ``val.flow``) when it is ``gt`` and a
    sequence of ``root`` has no ``flow_gt`` folder (refused before any training; validation
    found it only after the first epoch)."""
    missing = [s.key for s in sequences if getattr(s, "flow_gt_dir", None) is None]
    if missing:
        raise ConfigError(
            f"{key} is gt, but {missing[0]} of {root} has no flow_gt folder (ground-truth "
            f"flow: synthetic drives only); set {key} to dis or farneback"
        )


def check_val_flow(cfg) -> None:
    """``val.flow`` (or the training data's flow) of ``gt`` checked against ``val.root``."""
    v = cfg.val
    if v.root and (v.flow or cfg.data.flow) == "gt":
        from flowgru.data.groundtruth import list_sequences

        check_flow_gt(list_sequences(v.root), "val.flow" if v.flow else "data.flow", v.root)


def build_dataset(cfg: DataConfig, seed: int = 0) -> Dataset:
    height, width = cfg.crop
    if cfg.kind == "toy":
        return ToyClips(
            cfg.samples, cfg.clip_length, (height, width), seed=seed, with_depth=cfg.gt != "none"
        )
    from flowgru.data.clips import ClipDataset, cityscapes_clips

    flow = flow_provider(cfg.root, cfg.flow, cfg.flow_cache, "data.flow_cache")
    if cfg.kind == "cityscapes":
        from flowgru.data.cityscapes import list_cityscapes_sequences

        names = tuple((cfg.split or "train").split(","))
        sequences = list_cityscapes_sequences(cfg.root, splits=names)
        return cityscapes_clips(
            sequences,
            flow,
            length=cfg.clip_length,
            snippet=cfg.chunk_size,
            crop=(width, height),
            seed=seed,
        )
    from flowgru.data.groundtruth import detect_layout, ground_truth_sources, list_sequences

    if detect_layout(cfg.root) != "kitti":
        raise ConfigError(f"data.kind is {cfg.kind!r} but {cfg.root} is not a KITTI raw layout")
    if cfg.gt_root is not None and not Path(cfg.gt_root).is_dir():  # a typo: Velodyne, or none
        raise ConfigError(f"data.gt_root: {cfg.gt_root} is not a folder")
    sequences = list_sequences(cfg.root, gt_root=cfg.gt_root, gt=cfg.gt)
    if cfg.flow == "gt":
        check_flow_gt(sequences, "data.flow", cfg.root)
    if cfg.gt == "annotated" and not ground_truth_sources(sequences).get("annotated"):
        raise ConfigError(
            f"data.gt is annotated, but no sequence of {cfg.root} has depth annotations "
            f"(proj_depth/groundtruth{' or data.gt_root' if cfg.gt_root else ''}): the run "
            "would train without a depth loss"
        )
    rows = None
    if cfg.split is not None:
        from flowgru.data.splits import read_split

        rows = read_split(cfg.split).train_rows()
    return ClipDataset(
        sequences,
        flow,
        rows,
        length=cfg.clip_length,
        chunk=cfg.chunk_size,
        offset=cfg.frame_offset,
        crop=(width, height),
        seed=seed,
    )


def clip_list(dataset: Dataset) -> dict[str, Any]:
    """What decides the clip behind each index of an epoch, for a resume to compare (a resumed
    run goes on at the batch it stopped at, so the same index must still be the same clip):
    the clip count and a SHA-256 of, for a ``ClipDataset``, the clip length, chunk size and
    offset, every row (sequence key, chunk) in order and each of those sequences' frame
    numbers; for ``ToyClips``, the count and the clip length. Where the data lives is not in
    it (a root moved elsewhere gives the same list); the seed is compared by name."""
    from flowgru.data.clips import ClipDataset

    if isinstance(dataset, ClipDataset):
        keys = sorted({key for key, _ in dataset.rows})
        what = {
            "length": dataset.length,
            "chunk": dataset.chunk,
            "offset": dataset.offset,
            "rows": [[key, int(chunk)] for key, chunk in dataset.rows],
            "frames": {key: [int(f) for f in dataset.sequences[key].frames] for key in keys},
        }
    elif isinstance(dataset, ToyClips):
        what = {"toy": len(dataset), "length": dataset.clip_length}
    else:  # pragma: no cover - every kind above; a new one is compared by its count
        what = {"count": len(dataset)}
    digest = hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()
    return {"count": len(dataset), "sha256": digest}
