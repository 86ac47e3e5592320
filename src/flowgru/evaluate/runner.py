"""Evaluate a folder of predictions against a data root: accuracy (Table II) and TDT (Table III).

The file walk: which sequences, frames and prediction files there are, and in which order
they are scored. ``evaluate(pred_dir, data_root, settings)`` returns the metrics JSON object;
``evaluate_detailed`` also returns one record per frame. The options are one
``settings.EvalSettings`` (or its fields as keyword arguments). The scoring itself (per
frame, per pair, per sequence) is ``flowgru.evaluate.scoring``, shared with the streaming
``sink.ScoreSink`` of training validation; its names are importable from here too.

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
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from flowgru.data import groundtruth
from flowgru.errors import ConfigError, DataError
from flowgru.evaluate import consistency, notices
from flowgru.evaluate.accuracy import ACCURACY_KEYS, frame_accuracy
from flowgru.evaluate.report import result_dict
from flowgru.evaluate.scoring import (
    UPSAMPLING_WARNING,
    SequenceScorer,
    aggregate,
    pair_ratios,
    pair_tdt,
    score_frame,
    tdt_depth,
)
from flowgru.evaluate.settings import FLOW_METHODS, EvalSettings, as_settings
from flowgru.evaluate.temporal import frame_tdt, tdt_from_error_map

__all__ = [
    "EvalSettings",
    "Evaluation",
    "evaluate",
    "evaluate_detailed",
    # the scoring functions, importable from here as before (``flowgru.evaluate.scoring``)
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

_MISSING_SHOWN = 5


@dataclass
class Evaluation:
    summary: dict
    records: list[dict] = field(default_factory=list)


# --------------------------------------------------------------------------- data access


def _list_sequences(data_root: Path, s: EvalSettings | None = None):
    """The sequences of ``data_root``: auto-detected (KITTI, synthetic, Cityscapes), or read
    as ``s.layout`` (``flowgru.data.benchmarks``)."""
    if s is not None and s.layout != "auto":
        from flowgru.data.benchmarks import list_layout

        return list_layout(s.layout, data_root, **s.layout_options)
    from flowgru.data.groundtruth import list_sequences

    return list_sequences(data_root, gt=s.ground_truth if s is not None else "auto")


def _key_parts(seq) -> tuple[str, str, str] | None:
    """``(date, drive, camera)``: the last three parts of a sequence's key, as a split file
    names them; None for a key of fewer parts."""
    parts = str(seq.key).strip("/").split("/")
    return None if len(parts) < 3 else (parts[-3], parts[-2], parts[-1])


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
        parts = _key_parts(seq)
        if parts is None:
            return False
        date, drive, camera = parts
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


def _plan(
    sequences, pred_dir: Path, selector, png_scale: float = 256.0, clip=(0, None), kind="depth"
):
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
        preds = open_predictions(pred_dir, seq, png_scale, kind)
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
        parts = _key_parts(seq)
        if parts is not None:
            frames.setdefault(parts[:2], {})[parts[2]] = set(seq.frames)
    absent = []
    parsed = read_split(split)
    chunks = parsed.chunks or [None] * len(parsed.entries)
    rows = list(zip(parsed.entries, chunks))
    repeated = len(rows) - len(set(rows))
    if repeated:  # a frame is scored once however often it is listed
        log.warning(
            "%s: %d entr%s repeat an earlier one; each frame is scored once",
            split,
            repeated,
            "y" if repeated == 1 else "ies",
        )
    for e, chunk in zip(parsed.entries, chunks):
        cams = frames.get((e.date, e.drive), {})
        chosen = [f for c, f in cams.items() if e.camera in (None, c)]
        if not chosen or (e.frame is not None and not any(e.frame in f for f in chosen)):
            where = "/".join(str(v) for v in (e.date, e.drive, e.camera, e.frame) if v is not None)
            absent.append(where)
        elif chunk is not None and not any(chunk * CHUNK_FRAMES < len(f) for f in chosen):
            # a train_video row selects its whole sequence; a chunk past its end names frames
            # the sequence does not have (chunk 7 = frames 350-399)
            absent.append(f"{e.date}/{e.drive}/{e.camera} chunk {chunk}")
    return absent


CHUNK_FRAMES = 50  # a train_video split's chunk: 50 frames (docs/release.md)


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


def _prepare(s: EvalSettings, pred_dir: Path, data_root: Path):
    """The plan of the walk (``_plan``), checked, with its missing predictions and absent
    split entries. Predictions of sequences the data lacks are said (never read)."""
    from flowgru.evaluate.formats import unread_folders

    if not pred_dir.is_dir():
        raise DataError(f"{pred_dir}: prediction folder not found")
    sequences = _list_sequences(data_root, s)
    if not sequences:
        raise DataError(
            f"{data_root}: no sequences found (expected a KITTI, synthetic or Cityscapes root)"
        )
    clip = (s.clip_start, s.clip_frames)
    selector = _split_selector(s.split)
    plan, missing, found = _plan(sequences, pred_dir, selector, s.png_scale, clip, s.pred_kind)
    absent = _absent_split_entries(s.split, sequences) if plan else []
    _check_plan(s, plan, missing, found, absent, pred_dir, data_root)
    if missing:  # frames without a prediction: are the maps there numbered otherwise?
        notices.warn_unmatched(plan)
    if s.png_scale != 256.0 and not any(p.video is None and p.ext == ".png" for *_, p in plan):
        raise ConfigError(
            f"--png-scale {s.png_scale:g} applies to PNG predictions, and {pred_dir} holds "
            "none (.npy, .tif or per-video arrays are read as they are): drop it"
        )
    notices.warn_mixed_ground_truth(plan)
    notices.warn_mixed_predictions(pred_dir)
    unread = unread_folders(pred_dir, sequences)
    if unread:
        log.warning(
            "predictions in %d folder(s) under %s belong to no sequence of %s and were not "
            "read (first: %s)",
            len(unread),
            pred_dir,
            data_root,
            pred_dir / unread[0],
        )
    return plan, missing, absent


def _score(s: EvalSettings, plan, backend, extra, progress: bool) -> tuple[list, list[str]]:
    """Every planned frame's record (``scoring.SequenceScorer``), one sequence at a time;
    and the frames with ground truth but no valid pixel. Predictions far smaller than their
    ground truth (2x4 maps against 128x64) are said once: they are upsampled, not refused."""
    bar = _progress(sum(sum(ex.values()) for _, _, ex, _ in plan), progress)
    records: list[dict] = []
    no_valid: list[str] = []
    upsampled: list[str] = []
    notes: set[str] = set()
    try:
        for seq, frames, exists, preds in plan:
            scorer = SequenceScorer(s, seq, preds, backend, extra, frames)
            for frame in frames:
                if not exists[frame]:
                    scorer.cache.clear()
                    continue
                records.append(scorer.frame(frame))
                bar.update(1)
            no_valid += scorer.no_valid
            upsampled += scorer.upsampled
            for note in sorted(scorer.notes - notes):  # each said once, when first met
                log.warning("%s", note)
            notes |= scorer.notes
            preds.release()
    finally:
        bar.close()
    if upsampled:
        log.warning(
            "%d prediction(s) are over %dx smaller than their ground truth in width or height "
            "and were upsampled bilinearly to it before scoring (first: %s)",
            len(upsampled),
            UPSAMPLING_WARNING,
            upsampled[0],
        )
    return records, no_valid


def evaluate_detailed(
    pred_dir: str | os.PathLike,
    data_root: str | os.PathLike,
    settings: EvalSettings | None = None,
    *,
    progress: bool = False,
    **options,
) -> Evaluation:
    """Evaluate ``pred_dir`` against ``data_root`` with ``settings`` (an ``EvalSettings``,
    or its fields as keyword options: ``evaluate_detailed(pred, data, cap=50.0)``)."""
    s = as_settings(settings, options)
    pred_dir, data_root = Path(pred_dir), Path(data_root)
    plan, missing, absent = _prepare(s, pred_dir, data_root)
    backend = _flow_backend(s.tdt_flow) if s.tdt else None
    extra = consistency.Extras(s, plan)  # alignment fits, TAE geometry: checked before scoring
    records, no_valid = _score(s, plan, backend, extra, progress)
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
    notices.warn_if_clamped(records, s, pred_dir)
    notices.warn_if_negative(records, pred_dir)
    settings_out = _settings_dict(s, pred_dir, data_root)
    if backend is not None:
        settings_out["tdt_flow_params"] = dict(backend.params)
    settings_out.update(extra.settings())
    settings_out["ground_truth_sources"] = groundtruth.ground_truth_sources(p[0] for p in plan)
    summary = result_dict(aggregate(records), settings_out)
    if s.tdt:
        notices.warn_if_unscaled_pairs(records, summary)
    vda = extra.finish(plan)
    summary.update(consistency.summary_keys(records, s, vda, settings_out.get("opw_flow")))
    consistency.scene_accuracy(summary, records, ACCURACY_KEYS, clips=s.accuracy_mean == "clips")
    summary["settings"]["missing_predictions"] = len(missing)
    summary["settings"]["absent_split_entries"] = len(absent)
    return Evaluation(summary=summary, records=records)


def evaluate(
    pred_dir: str | os.PathLike,
    data_root: str | os.PathLike,
    settings: EvalSettings | None = None,
    **options,
) -> dict:
    """The metrics JSON object (keys ``report.RESULT_KEYS`` plus ``settings``); arguments as
    ``evaluate_detailed``."""
    return evaluate_detailed(pred_dir, data_root, settings, **options).summary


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
