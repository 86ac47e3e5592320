"""What ``flowgru evaluate`` says about its inputs without refusing them: a warning each, for
what would otherwise score quietly wrong (``runner`` calls them on its plan and records)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from flowgru.data import groundtruth
from flowgru.evaluate.settings import EvalSettings

log = logging.getLogger(__name__)


def warn_mixed_ground_truth(plan) -> None:
    """A warning when some drives are scored against depth annotations and others against
    Velodyne sweeps (``--gt auto`` takes each drive's best): one mean over two kinds of
    ground truth, which no paper reports."""
    sources = groundtruth.ground_truth_sources(seq for seq, _, _, _ in plan)
    if "annotated" in sources and "velodyne" in sources:
        log.warning(
            "the ground truth mixes sources: %d sequence(s) are scored against depth "
            "annotations, %d against projected Velodyne sweeps (their drives have no "
            "annotations); give --gt annotated or --gt velodyne to score one kind",
            sources["annotated"],
            sources["velodyne"],
        )


def warn_unmatched(plan) -> None:
    """A warning naming per-frame prediction files beside a sequence's that match none of its
    frames (maps numbered 1..6 for frames 0..5: --allow-missing scored each frame against
    nothing and left the others unread without a word)."""
    unmatched: list[Path] = []
    for seq, _, _, preds in plan:
        if preds.video is not None or not seq.frames:
            continue
        names = {preds.path(f).name for f in seq.frames}
        folder = preds.path(seq.frames[0]).parent
        if folder.is_dir():
            unmatched += sorted(
                p for p in folder.iterdir() if p.suffix == preds.ext and p.name not in names
            )
    if unmatched:
        log.warning(
            "%d prediction file(s) match no frame of the data and were not read (first: %s): "
            "are the maps numbered as the frames are?",
            len(unmatched),
            unmatched[0],
        )


CLAMPED_WARNING = 0.5  # the share of valid pixels held by the clamp that means another unit


def warn_if_clamped(records: list[dict], s: EvalSettings, pred_dir: Path) -> None:
    """A warning when the depth range's clamp holds most valid pixels of the frames: without
    per-frame median scaling, predictions in another unit than metres (millimetres: all at
    the cap) score without an error."""
    shares = [r["clamped"] for r in records if r.get("clamped") is not None]
    if not shares or float(np.mean(shares)) <= CLAMPED_WARNING:
        return
    log.warning(
        "%s: %.0f %% of the valid pixels lie at the depth range's clamp [%g, %g] m: are the "
        "predictions in metres (millimetres? disparity? see --pred-kind, --png-scale)?",
        pred_dir,
        100 * float(np.mean(shares)),
        s.min_depth,
        s.cap,
    )


def warn_if_negative(records: list[dict], pred_dir: Path) -> None:
    """A warning when some frames' predictions are negative at valid pixels: the clamp scores
    them as ``min_depth``, so a disparity, a signed output or a sign error would score quietly."""
    shares = [r["negative"] for r in records if r.get("negative")]
    if not shares:
        return
    log.warning(
        "%s: %d of %d frames hold negative depths (%.2g %% of their valid pixels), scored as "
        "--min-depth: are the predictions depths in metres (see --pred-kind)?",
        pred_dir,
        len(shares),
        len(records),
        100 * float(np.mean(shares)),
    )


def warn_if_unscaled_pairs(records: list[dict], summary: dict) -> None:
    """``summary["tdt_unscaled_pairs"]``: the TDT pairs neither of whose frames has ground
    truth, so per-frame median scaling had no ratio and the raw maps were compared, in the
    method's own units, and averaged with the scaled pairs (Cityscapes: one frame in 30 has
    depth). A warning names how many; a video alignment (``--align scale-video``) scales them."""
    unscaled = sum(1 for r in records if r.get("tdt_unscaled"))
    summary["tdt_unscaled_pairs"] = unscaled
    if unscaled:
        log.warning(
            "%d of %d TDT pairs have ground truth in neither frame and were compared unscaled "
            "(in the predictions' own units) beside the median-scaled ones; --align "
            "scale-video scales every frame of a video by one fit",
            unscaled,
            summary.get("tdt_frames") or unscaled,
        )


def warn_mixed_predictions(pred_dir: Path) -> None:
    """A warning when ``pred_dir`` is a ``flowgru predict`` output whose sequences were
    predicted with different models or settings (its progress markers say so): they would
    be scored as one method."""
    from flowgru.engine.resume import PROGRESS_DIR, mixed_runs

    if (pred_dir / PROGRESS_DIR).is_dir():
        mixed = mixed_runs(pred_dir)
        if mixed is not None:
            log.warning("%s", mixed)
