"""Evaluate a folder of predictions against a data root: accuracy (Table II) and TDT (Table III).

``evaluate(pred_dir, data_root, **settings)`` returns the metrics JSON object;
``evaluate_detailed`` also returns one record per frame. Per-frame array functions
(``score_frame``, ``frame_accuracy``, ``frame_tdt``) serve training validation, which holds
its maps in memory.

Which frames count:

- accuracy: every frame of every sequence (restricted by ``split``) that has ground truth;
  its prediction must exist (``PRED/<seq.relative_path(frame)>``) unless ``allow_missing``;
- TDT: every selected frame t whose predictions at t and t-1 both exist (t-1 need not be in
  the split: it only supplies D^{t-1}, I^{t-1}). Each prediction is first median-scaled
  against its own frame's ground truth and clamped to [min_depth, cap], exactly as for
  accuracy. A frame without ground truth (or without a valid pixel) takes the ratio of the
  other frame of its pair (``tdt_borrow_scale``, default), so that a pair is never compared
  across two scales (one raw, one scaled: Cityscapes has depth for one frame in 30, the
  KITTI annotation maps skip the first and last 5 frames); with ``tdt_borrow_scale=False``, or
  when neither frame has ground truth, predictions are used raw.
- ``protocol="official"`` is the authors' scripts: accuracy median-scales over all GT pixels
  of the frame and clamps to [1e-3, 80] (``accuracy.scale_prediction``); TDT scales each
  prediction by ``temporal.official_tdt_ratio`` without a clamp, resizes with INTER_AREA to
  1242×376 and scores only frames 2..N-2 of each sequence (positions in its frame list).

The flow for TDT (``tdt_flow``): ``farneback`` or ``dis`` (computed from the frames with
``flowgru.flow.backends``), ``gt`` (a synthetic root's ``flow_gt``), or a folder of ``.flo``
files laid out like the predictions (``DIR/DATE/DRIVE/image_0X/NNNNNNNNNN.flo``, the backward
flow of frame N into N-1), e.g. PWC-Net or RAFT flows computed elsewhere.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from flowgru.choices import TDT_FLOWS
from flowgru.errors import ConfigError, DataError
from flowgru.evaluate import consistency
from flowgru.evaluate.accuracy import (
    ACCURACY_KEYS,
    CROPS,
    check_prediction,
    frame_accuracy,
    mean_metrics,
)
from flowgru.evaluate.report import result_dict
from flowgru.evaluate.temporal import (
    PROTOCOLS,
    TDT_EPS,
    TDT_KEYS,
    TDT_THRESHOLD,
    frame_tdt,
    official_tdt_ratio,
    tdt_from_error_map,
)

__all__ = [
    "EvalSettings",
    "Evaluation",
    "evaluate",
    "evaluate_detailed",
    "score_frame",
    "tdt_depth",
    "pair_ratios",
    "pair_tdt",
    "frame_accuracy",
    "frame_tdt",
    "aggregate",
    "tdt_from_error_map",
]

log = logging.getLogger(__name__)

FLOW_METHODS = TDT_FLOWS
_MISSING_SHOWN = 5


@dataclass
class EvalSettings:
    """Every option of an evaluation (the ``settings`` object of the metrics JSON)."""

    cap: float = 80.0
    min_depth: float = 1e-3
    crop: str = "garg"
    median_scaling: bool = True
    protocol: str = "paper"
    tdt_flow: str = "farneback"
    tdt: bool = True
    split: str | None = None
    allow_missing: bool = False
    tdt_eps: float = TDT_EPS
    tdt_threshold: float = TDT_THRESHOLD
    tdt_borrow_scale: bool = True
    label: str = "Ours"
    pred_kind: str = "depth"
    png_scale: float = 256.0
    align: str = "median-frame"
    tae: str = "auto"
    opw: bool = True
    tae_protocol: str = "flowgru"
    opw_protocol: str = "flowgru"
    pairs_in_selection: bool = False
    layout: str = "auto"
    layout_options: dict = field(default_factory=dict)
    benchmark: str | None = None
    clip_start: int = 0
    clip_frames: int | None = None
    accuracy_mean: str = "frames"  # or "clips": the mean of each video's mean (VDA's eval.py)

    def validate(self) -> EvalSettings:
        if not self.median_scaling:
            self.align = "none"
        consistency.check_settings(self)
        if self.accuracy_mean not in ("frames", "clips"):
            raise ConfigError(f"accuracy_mean must be frames or clips, got {self.accuracy_mean!r}")
        if self.clip_start < 0 or (self.clip_frames is not None and self.clip_frames < 1):
            raise ConfigError(
                f"need clip_start >= 0 and clip_frames >= 1, got {self.clip_start}, "
                f"{self.clip_frames}"
            )
        if self.crop not in CROPS:
            raise ConfigError(f"crop must be one of {', '.join(CROPS)}, got {self.crop!r}")
        if self.protocol not in PROTOCOLS:
            raise ConfigError(
                f"protocol must be one of {', '.join(PROTOCOLS)}, got {self.protocol!r}"
            )
        if not (self.cap > self.min_depth >= 0):
            raise ConfigError(
                f"need cap > min_depth >= 0, got min_depth={self.min_depth}, cap={self.cap}"
            )
        if self.tdt and self.tdt_flow not in FLOW_METHODS and not Path(self.tdt_flow).is_dir():
            raise ConfigError(
                f"tdt_flow must be one of {', '.join(FLOW_METHODS)} or a folder of .flo files; "
                f"{self.tdt_flow!r} is neither"
            )
        return self


@dataclass
class Evaluation:
    summary: dict
    records: list[dict] = field(default_factory=list)


def score_frame(
    pred: np.ndarray,
    gt: np.ndarray | None,
    *,
    min_depth: float = 1e-3,
    cap: float = 80.0,
    crop: str = "garg",
    median_scaling: bool = True,
    name: str = "prediction",
    protocol: str = "paper",
) -> tuple[dict[str, float] | None, float | None]:
    """Accuracy of one frame and the scale to apply to it for TDT.

    Returns ``(metrics, ratio)``: ``metrics`` as ``frame_accuracy`` and ``ratio`` the median
    ratio (1.0 with median scaling off), both None without ground truth or without a valid
    pixel. Raises DataError for a NaN or all-zero prediction. With ``protocol="official"``
    the TDT ratio is the script's (``official_tdt_ratio``), not the accuracy's.
    """
    pred = check_prediction(pred, name)
    if gt is None:
        return None, None
    metrics = frame_accuracy(
        pred,
        gt,
        min_depth=min_depth,
        cap=cap,
        crop=crop,
        median_scaling=median_scaling,
        name=name,
        protocol=protocol,
    )
    if protocol == "official" and median_scaling:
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


def pair_tdt(
    pred: np.ndarray,
    ratio: float | None,
    prev_pred: np.ndarray,
    prev_ratio: float | None,
    image: np.ndarray,
    prev_image: np.ndarray,
    flow: np.ndarray,
    *,
    min_depth: float = 1e-3,
    cap: float = 80.0,
    clamp: bool = True,
    borrow: bool = True,
    protocol: str = "paper",
    eps: float = TDT_EPS,
    th: float = TDT_THRESHOLD,
) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    """TDT of frame t against t-1 as ``flowgru evaluate`` scores it: both predictions on one
    scale (``pair_ratios``), scaled (``tdt_depth``), then ``frame_tdt``. Returns the metrics
    and the two depth maps compared."""
    r_t, r_prev = pair_ratios(ratio, prev_ratio, borrow)
    limits = dict(min_depth=min_depth, cap=cap, clamp=clamp)
    d_t, d_prev = tdt_depth(pred, r_t, **limits), tdt_depth(prev_pred, r_prev, **limits)
    metrics = frame_tdt(d_t, d_prev, image, prev_image, flow, protocol=protocol, eps=eps, th=th)
    return metrics, d_t, d_prev


def official_tdt_frames(frames: list[int]) -> set[int]:
    """Frames the authors' TDT script scores: positions 2..N-2 of a sequence's frame list."""
    return set(frames[2 : len(frames) - 1])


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


# --------------------------------------------------------------------------- data access


def _list_sequences(data_root: Path, s: EvalSettings | None = None):
    """The sequences of ``data_root``: auto-detected (KITTI, synthetic, Cityscapes), or read
    as ``s.layout`` (``flowgru.data.benchmarks``)."""
    if s is not None and s.layout != "auto":
        from flowgru.data.benchmarks import list_layout

        return list_layout(s.layout, data_root, **s.layout_options)
    from flowgru.data.groundtruth import list_sequences

    return list_sequences(data_root)


def _split_selector(split: str | os.PathLike | None) -> Callable[[object, int], bool]:
    """Predicate ``(sequence, frame) -> bool`` for the frames a split file selects."""
    if split is None:
        return lambda seq, frame: True
    from flowgru.data.splits import read_split

    parsed = read_split(split)
    # (date, drive) -> [(camera or None, frame or None)]; None matches anything. A
    # train_video split's chunk index is ignored: its rows select whole sequences.
    index: dict[tuple[str, str], list[tuple[str | None, int | None]]] = {}
    for e in parsed.entries:
        index.setdefault((e.date, e.drive), []).append((e.camera, e.frame))

    def selected(seq, frame: int) -> bool:
        parts = str(seq.key).strip("/").split("/")
        if len(parts) < 3:
            return False
        date, drive, camera = parts[-3:]
        return any(
            c in (None, camera) and f in (None, frame) for c, f in index.get((date, drive), ())
        )

    return selected


def _flow_backend(tdt_flow: str):
    """The ``flowgru.flow.backends`` backend for ``tdt_flow`` (used via ``frame_flow``)."""
    from flowgru.flow.backends import get_backend

    if tdt_flow in ("farneback", "dis"):
        return get_backend(tdt_flow)
    if tdt_flow == "gt":
        return get_backend("file")
    return get_backend("file", folder=Path(tdt_flow))


def _version() -> str:
    try:
        from flowgru import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "unknown"


def _settings_dict(s: EvalSettings, pred_dir: Path, data_root: Path) -> dict:
    d = asdict(s)
    d["split"] = str(s.split) if s.split is not None else None
    d["tdt_flow"] = s.tdt_flow if s.tdt_flow in FLOW_METHODS else str(Path(s.tdt_flow))
    d["tdt_confidence"] = (
        "channel sum (paper)" if s.protocol == "paper" else "channel mean (official)"
    )
    d["tdt_normalisation"] = "all pixels" if s.protocol == "paper" else "confident pixels"
    d["tdt_size"] = "frame size" if s.protocol == "paper" else "1242x376 (INTER_AREA)"
    d["resize"] = "bilinear prediction -> ground-truth size"
    if s.protocol == "official":
        d["accuracy_scaling"] = "all GT pixels of the frame; clamp [1e-3, 80]"
        d["tdt_scaling"] = "median(GT valid) / median(all prediction pixels); no clamp"
        d["tdt_frame_range"] = "2..N-2"
    d["pred"] = str(pred_dir)
    d["data"] = str(data_root)
    d["version"] = _version()
    return d


# --------------------------------------------------------------------------- the walk


def _plan(sequences, pred_dir: Path, selector, png_scale: float = 256.0, clip=(0, None)):
    """Per sequence, the selected frames and their predictions (``formats``); plus
    missing-prediction paths of GT frames. ``clip = (start, count)`` keeps the selected
    frames ``[start : start + count]`` of each sequence (a benchmark's clip)."""
    from flowgru.evaluate.formats import open_predictions

    plan = []
    missing: list[Path] = []
    found = 0
    for seq in sequences:
        frames = [f for f in seq.frames if selector(seq, f)]
        start, count = clip
        frames = frames[start:] if count is None else frames[start : start + count]
        if not frames:
            continue
        preds = open_predictions(pred_dir, seq, png_scale)
        exists = {}
        for f in frames:
            exists[f] = preds.exists(f)
            found += exists[f]
            if not exists[f] and seq.has_ground_truth(f):
                missing.append(preds.path(f))
        plan.append((seq, frames, exists, preds))
    return plan, missing, found


def _absent_split_entries(split: str | os.PathLike | None, sequences) -> list[str]:
    """Split entries that name a drive, camera or frame the data does not have."""
    if split is None:
        return []
    from flowgru.data.splits import read_split

    frames: dict[tuple[str, str], dict[str, set[int]]] = {}
    for seq in sequences:
        parts = str(seq.key).strip("/").split("/")
        if len(parts) >= 3:
            frames.setdefault((parts[-3], parts[-2]), {})[parts[-1]] = set(seq.frames)
    absent = []
    for e in read_split(split).entries:
        cams = frames.get((e.date, e.drive), {})
        chosen = [f for c, f in cams.items() if e.camera in (None, c)]
        if not chosen or (e.frame is not None and not any(e.frame in f for f in chosen)):
            where = "/".join(str(v) for v in (e.date, e.drive, e.camera, e.frame) if v is not None)
            absent.append(where)
    return absent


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


def _check_scored(records: list[dict], with_gt: int, pred_dir: Path, data_root: Path) -> None:
    """DataError when the evaluation scored no frame, or ground truth was all invalid."""
    accuracy = sum(r.get("abs_rel") is not None for r in records)
    tdt = sum(r.get("tdt") is not None for r in records)
    if with_gt and not accuracy:
        raise DataError(
            f"{data_root}: the ground truth of all {with_gt} frame(s) with a prediction in "
            f"{pred_dir} has no valid pixel in the crop (depth range or crop wrong?); no frame "
            "was scored"
        )
    if not accuracy and not tdt:
        raise DataError(
            f"{pred_dir}: no frame was scored (no ground truth for the predicted frames of "
            f"{data_root}, and no consecutive pair for TDT)"
        )


def _check_plan(s: EvalSettings, plan, missing, found, absent, pred_dir, data_root) -> None:
    """One clear error for a split or a prediction folder that does not match the data."""
    if not plan:
        if s.split is None:
            raise DataError(f"{data_root}: no sequence has a frame in the clip")
        raise DataError(f"{s.split}: the split selects no frame of {data_root}")
    if absent and not s.allow_missing:
        what = "entry names a frame" if len(absent) == 1 else "entries name frames"
        raise DataError(
            f"{s.split}: {len(absent)} {what} that {data_root} does not have (first: "
            f"{absent[0]}); pass --allow-missing to score the rest"
        )
    if found == 0:
        seq, frames, _, _ = plan[0]
        raise DataError(
            f"{pred_dir}: no prediction matches a frame of {data_root} (expected files like "
            f"{pred_dir / seq.relative_path(frames[0], '.png')} or .npy/.tif, or one "
            f"{pred_dir / seq.rel_dir}.npz per video)"
        )
    if missing and not s.allow_missing:
        shown = ", ".join(str(p) for p in missing[:_MISSING_SHOWN])
        more = f", ... and {len(missing) - _MISSING_SHOWN} more" if len(missing) > 5 else ""
        raise DataError(
            f"{len(missing)} frame(s) with ground truth have no prediction under {pred_dir} "
            f"(pass --allow-missing to skip them): {shown}{more}"
        )


class _SequenceScorer:
    """The records of one sequence's prediction files: accuracy per frame, TDT (and the
    other consistency metrics) per pair of consecutive predicted frames."""

    def __init__(self, s: EvalSettings, seq, preds, backend, extra, frames=()) -> None:
        self.s, self.seq, self.preds, self.backend, self.extra = s, seq, preds, backend, extra
        self.selected = set(frames)
        self.official = s.protocol == "official"
        self.tdt_frames = official_tdt_frames(seq.frames) if self.official else None
        # frame -> (depth as the metrics see it, its ratio or None, RGB image, raw prediction)
        self.cache: dict[int, tuple] = {}
        self.no_valid: list[str] = []

    def load(self, frame: int):
        """(prediction, metrics or None, ratio or None, has ground truth, raw prediction)."""
        s, seq, preds = self.s, self.seq, self.preds
        name = preds.name(frame)
        raw = check_prediction(preds.read(frame), name)
        gt = seq.ground_truth(frame) if seq.has_ground_truth(frame) else None
        if gt is not None:
            check_aspect(raw, gt, preds.path(frame))
        pred = self.extra.depth(seq, raw)  # kind converted; video alignment applied
        metrics, ratio = score_frame(
            pred,
            gt,
            min_depth=s.min_depth,
            cap=s.cap,
            crop=s.crop,
            median_scaling=s.align == "median-frame",
            name=name,
            protocol=s.protocol,
        )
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
            pred,
            ratio,
            prev_pred,
            prev_ratio,
            image,
            prev_image,
            flow,
            min_depth=s.min_depth,
            cap=s.cap,
            clamp=not self.official,
            borrow=s.tdt_borrow_scale,
            protocol=s.protocol,
            eps=s.tdt_eps,
            th=s.tdt_threshold,
        )
        out.update(
            self.extra.pair(seq, frame, prev, d_t, d_prev, image, prev_image, flow, raw, prev_raw)
        )
        return out


def evaluate_detailed(
    pred_dir: str | os.PathLike,
    data_root: str | os.PathLike,
    *,
    progress: bool = False,
    **settings,
) -> Evaluation:
    """Evaluate ``pred_dir`` against ``data_root``; keyword options as ``EvalSettings``."""
    s = EvalSettings(**settings).validate()
    pred_dir = Path(pred_dir)
    data_root = Path(data_root)
    if not pred_dir.is_dir():
        raise DataError(f"{pred_dir}: prediction folder not found")
    sequences = _list_sequences(data_root, s)
    if not sequences:
        raise DataError(
            f"{data_root}: no sequences found (expected a KITTI, synthetic or Cityscapes root)"
        )
    clip = (s.clip_start, s.clip_frames)
    plan, missing, found = _plan(sequences, pred_dir, _split_selector(s.split), s.png_scale, clip)
    absent = _absent_split_entries(s.split, sequences) if plan else []
    _check_plan(s, plan, missing, found, absent, pred_dir, data_root)
    backend = _flow_backend(s.tdt_flow) if s.tdt else None
    extra = consistency.Extras(s, plan)  # alignment fits, TAE geometry: checked before scoring

    bar = _progress(sum(sum(ex.values()) for _, _, ex, _ in plan), progress)
    records: list[dict] = []
    no_valid: list[str] = []
    try:
        for seq, frames, exists, preds in plan:
            scorer = _SequenceScorer(s, seq, preds, backend, extra, frames)
            for frame in frames:
                if not exists[frame]:
                    scorer.cache.clear()
                    continue
                records.append(scorer.frame(frame))
                bar.update(1)
            no_valid += scorer.no_valid
            preds.release()
    finally:
        bar.close()
    with_gt = sum(
        1 for seq, frames, ex, _ in plan for f in frames if ex[f] and seq.has_ground_truth(f)
    )
    _check_scored(records, with_gt, pred_dir, data_root)
    if no_valid:
        log.warning(
            "%d frame(s) with ground truth have no valid pixel in the crop and were skipped "
            "(first: %s)",
            len(no_valid),
            no_valid[0],
        )
    settings_out = _settings_dict(s, pred_dir, data_root)
    if backend is not None:
        settings_out["tdt_flow_params"] = dict(backend.params)
    settings_out.update(extra.settings())
    summary = result_dict(aggregate(records), settings_out)
    vda = extra.finish(plan)
    summary.update(consistency.summary_keys(records, s, vda, settings_out.get("opw_flow")))
    consistency.scene_accuracy(summary, records, ACCURACY_KEYS, clips=s.accuracy_mean == "clips")
    summary["settings"]["missing_predictions"] = len(missing)
    summary["settings"]["absent_split_entries"] = len(absent)
    return Evaluation(summary=summary, records=records)


def evaluate(pred_dir: str | os.PathLike, data_root: str | os.PathLike, **settings) -> dict:
    """The metrics JSON object (keys ``report.RESULT_KEYS`` plus ``settings``)."""
    return evaluate_detailed(pred_dir, data_root, **settings).summary


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool):
    if not enabled:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return _NoBar()
    return tqdm(total=total, unit="frame", desc="evaluate", file=sys.stderr, leave=False)
