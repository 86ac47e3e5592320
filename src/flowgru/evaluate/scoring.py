"""Scoring frames and sequences: accuracy per frame, TDT (and TAE, OPW) per pair of frames.

One set of functions for every caller, each reading its options from one ``EvalSettings``
(or its fields as keywords): ``flowgru evaluate`` scores prediction files through
``SequenceScorer`` (``runner`` walks the folders), training validation scores the maps it
streams through ``sink.ScoreSink``; both call ``score_frame`` and ``pair_tdt`` and average
with ``aggregate``.

- accuracy: ``score_frame`` = ``accuracy.frame_accuracy`` plus the ratio TDT scales the
  frame by (the official protocol: ``temporal.official_tdt_ratio``);
- TDT: ``pair_tdt`` puts both predictions of a pair on one scale (``pair_ratios``: a frame
  without ground truth borrows its pair's ratio unless ``tdt_borrow_scale`` is off), scales
  and clamps them (``tdt_depth``; no clamp for the official protocol) and calls
  ``temporal.frame_tdt``. The official protocol scores only frames 2..N-2 of a sequence
  (``official_tdt_frames``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from flowgru.errors import DataError
from flowgru.evaluate.accuracy import (
    ACCURACY_KEYS,
    check_prediction,
    foreign_crop_note,
    frame_accuracy,
    mean_metrics,
)
from flowgru.evaluate.settings import EvalSettings, as_settings
from flowgru.evaluate.temporal import TDT_KEYS, frame_tdt, official_tdt_ratio

__all__ = [
    "SequenceScorer",
    "aggregate",
    "UPSAMPLING_WARNING",
    "check_aspect",
    "official_tdt_frames",
    "pair_ratios",
    "pair_tdt",
    "score_frame",
    "tdt_depth",
]


def score_frame(
    pred: np.ndarray,
    gt: np.ndarray | None,
    settings: EvalSettings | None = None,
    *,
    name: str = "prediction",
    **options,
) -> tuple[dict[str, float] | None, float | None]:
    """Accuracy of one frame and the scale to apply to it for TDT.

    Returns ``(metrics, ratio)``: ``metrics`` as ``frame_accuracy`` and ``ratio`` the median
    ratio (1.0 without per-frame median scaling), both None without ground truth or without
    a valid pixel. Raises DataError for a NaN or all-zero prediction. With
    ``protocol="official"`` the TDT ratio is the script's (``official_tdt_ratio``), not the
    accuracy's. ``settings`` or its fields as keywords (``cap=50.0``).
    """
    s = as_settings(settings, options)
    pred = check_prediction(pred, name)
    if gt is None:
        return None, None
    metrics = frame_accuracy(pred, gt, s, name=name)
    if s.official and s.frame_median:
        return metrics, official_tdt_ratio(pred, gt)
    return (None, None) if metrics is None else (metrics, metrics["scale"])


def tdt_depth(
    pred: np.ndarray,
    ratio: float | None,
    *,
    min_depth: float = 1e-3,
    cap: float = 80.0,
    clamp: bool = True,
) -> np.ndarray:
    """The prediction as TDT sees it: ``clip(pred · ratio, min_depth, cap)``, raw if no ratio;
    ``clamp=False`` (the official protocol) scales without the clip."""
    if ratio is None:
        return np.asarray(pred, dtype=np.float32)
    scaled = np.asarray(pred, dtype=np.float32) * np.float32(ratio)
    return np.clip(scaled, min_depth, cap).astype(np.float32) if clamp else scaled


def pair_ratios(
    ratio: float | None, prev_ratio: float | None, borrow: bool = True
) -> tuple[float | None, float | None]:
    """Scales for the frames t and t-1 of a TDT pair.

    With ``borrow``, a frame without ground truth takes the ratio of the other frame, so that
    both maps of a pair are on one scale (e.g. Cityscapes, where one frame in 30 has depth);
    without it (or when neither frame has ground truth) such a frame stays raw.
    """
    if not borrow:
        return ratio, prev_ratio
    return (
        ratio if ratio is not None else prev_ratio,
        prev_ratio if prev_ratio is not None else ratio,
    )


def pair_tdt(
    pred: np.ndarray,
    ratio: float | None,
    prev_pred: np.ndarray,
    prev_ratio: float | None,
    image: np.ndarray,
    prev_image: np.ndarray,
    flow: np.ndarray,
    settings: EvalSettings | None = None,
    **options,
) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    """TDT of frame t against t-1 as ``flowgru evaluate`` scores it: both predictions on one
    scale (``pair_ratios`` with ``tdt_borrow_scale``), scaled (``tdt_depth``, clamped to
    [min_depth, cap] except for the official protocol), then ``frame_tdt`` with ``protocol``,
    ``tdt_eps`` and ``tdt_threshold``. Returns the metrics and the two depth maps compared."""
    s = as_settings(settings, options)
    r_t, r_prev = pair_ratios(ratio, prev_ratio, s.tdt_borrow_scale)
    limits = dict(min_depth=s.min_depth, cap=s.cap, clamp=not s.official)
    d_t, d_prev = tdt_depth(pred, r_t, **limits), tdt_depth(prev_pred, r_prev, **limits)
    metrics = frame_tdt(
        d_t, d_prev, image, prev_image, flow, protocol=s.protocol, eps=s.tdt_eps, th=s.tdt_threshold
    )
    return metrics, d_t, d_prev


def official_tdt_frames(frames: list[int]) -> set[int]:
    """Frames the authors' TDT script scores: positions 2..N-2 of a sequence's frame list."""
    return set(frames[2 : len(frames) - 1])


def aggregate(records: Iterable[Mapping[str, object]]) -> dict[str, float | int | None]:
    """Mean of each metric over the frames that have it, plus ``frames`` and ``tdt_frames``."""
    records = list(records)
    acc = [r for r in records if r.get("abs_rel") is not None]
    tdt = [r for r in records if r.get("tdt") is not None and np.isfinite(float(r["tdt"]))]
    out: dict[str, float | int | None] = {}
    out.update(mean_metrics(acc, ACCURACY_KEYS))
    out.update(mean_metrics(tdt, TDT_KEYS))
    out["frames"] = len(acc)
    out["tdt_frames"] = len(tdt)
    return out


UPSAMPLING_WARNING = 4  # a prediction this many times smaller than its ground truth is said


def check_aspect(pred: np.ndarray, gt: np.ndarray, path: Path, tolerance: float = 0.01) -> None:
    """DataError when a prediction's aspect ratio differs from the ground truth's by more
    than ``tolerance`` (resizing it would then distort it, not just rescale it)."""
    (ph, pw), (gh, gw) = pred.shape[:2], gt.shape[:2]
    ratio, expected = pw / ph, gw / gh
    if abs(ratio - expected) > tolerance * expected:
        raise DataError(
            f"{path}: prediction is {pw}x{ph} (aspect {ratio:.3f}), the ground truth is "
            f"{gw}x{gh} (aspect {expected:.3f}); predict at the frames' aspect ratio"
        )


class SequenceScorer:
    """The records of one sequence's prediction files: accuracy per frame, TDT (and the
    other consistency metrics) per pair of consecutive predicted frames.

    ``preds``: the sequence's ``formats.SequencePredictions``; ``backend``: the flow backend
    for TDT (``frame_flow``); ``extra``: ``consistency.Extras`` (kinds, video alignment, TAE,
    OPW); ``frames``: the selected frames (a pair needs both in it with
    ``pairs_in_selection``).
    """

    def __init__(self, s: EvalSettings, seq, preds, backend, extra, frames=()) -> None:
        self.s, self.seq, self.preds, self.backend, self.extra = s, seq, preds, backend, extra
        self.selected = set(frames)
        self.tdt_frames = official_tdt_frames(seq.frames) if s.official else None
        # frame -> (depth as the metrics see it, its ratio or None, RGB image, raw prediction)
        self.cache: dict[int, tuple] = {}
        self.no_valid: list[str] = []
        self.upsampled: list[str] = []  # predictions far smaller than their ground truth
        self.notes: set[str] = set()  # a pixel crop on ground truth of another size

    def load(self, frame: int):
        """(prediction, metrics or None, ratio or None, has ground truth, raw prediction)."""
        seq, preds = self.seq, self.preds
        name = preds.name(frame)
        raw = check_prediction(preds.read(frame), name)
        gt = seq.ground_truth(frame) if seq.has_ground_truth(frame) else None
        if gt is not None:
            check_aspect(raw, gt, preds.path(frame))
            note = foreign_crop_note(self.s.crop, *gt.shape[:2])
            if note is not None:
                self.notes.add(note)
            (ph, pw), (gh, gw) = raw.shape[:2], gt.shape[:2]
            if ph * UPSAMPLING_WARNING < gh or pw * UPSAMPLING_WARNING < gw:
                self.upsampled.append(f"{name}, {pw}x{ph} against {gw}x{gh}")
        pred = self.extra.depth(seq, raw)  # kind converted; video alignment applied
        metrics, ratio = score_frame(pred, gt, self.s, name=name)
        return pred, metrics, ratio, gt is not None, raw

    def frame(self, frame: int) -> dict:
        pred, metrics, ratio, has_gt, raw = self.load(frame)
        record: dict = {"sequence": self.seq.key, "frame": frame}
        if metrics is not None:
            record.update(metrics)
        elif has_gt:
            self.no_valid.append(f"{self.seq.key}:{frame}")
        if self.s.tdt:
            image = self.seq.read_image(frame)
            record.update(self.pair(frame, pred, ratio, image, raw))
            self.cache.clear()
            self.cache[frame] = (pred, ratio, image, raw)
        return record

    def pair(self, frame: int, pred, ratio, image, raw=None) -> dict:
        """TDT and the other consistency metrics of ``frame`` against the frame before it."""
        s, seq = self.s, self.seq
        prev = seq.previous(frame)  # frame - 1, or None for the first frame
        if s.pairs_in_selection and prev not in self.selected:
            return {}  # a benchmark's clip: its first frame has no pair
        if prev is not None and prev not in self.cache and self.preds.exists(prev):
            p_pred, _, p_ratio, _, p_raw = self.load(prev)
            self.cache[prev] = (p_pred, p_ratio, seq.read_image(prev), p_raw)
        scored = self.tdt_frames is None or frame in self.tdt_frames
        if prev is None or prev not in self.cache or not scored:
            return {}
        prev_pred, prev_ratio, prev_image, prev_raw = self.cache[prev]
        flow = self.backend.frame_flow(seq, frame, prev_image, image)
        out, d_t, d_prev = pair_tdt(
            pred, ratio, prev_pred, prev_ratio, image, prev_image, flow, self.s
        )
        out.update(
            self.extra.pair(seq, frame, prev, d_t, d_prev, image, prev_image, flow, raw, prev_raw)
        )
        if s.align == "median-frame" and ratio is None and prev_ratio is None:
            out["tdt_unscaled"] = True  # neither frame has ground truth: compared raw
        return out
