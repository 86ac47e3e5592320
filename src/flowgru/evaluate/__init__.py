"""Evaluation as in the paper: Eigen accuracy metrics (Table II) and TDT (Table III).

- ``accuracy``: crops, median scaling, Eigen metrics on arrays (``frame_accuracy``).
- ``temporal``: TDT and TDT<k of one frame on arrays (``frame_tdt``), both protocols.
- ``settings``: every option of an evaluation in one frozen ``EvalSettings``.
- ``scoring``: a frame's accuracy and ratio, a pair's TDT, a sequence's records, the means
  (``score_frame``, ``pair_tdt``, ``SequenceScorer``, ``aggregate``); shared by the file walk
  and by ``sink.ScoreSink`` (training validation).
- ``formats``: reading other methods' prediction files (per frame or one array per video).
- ``report``: metrics JSON, paper-style Markdown tables, per-frame CSV, TDT-over-time plot.
- ``runner``: walks a data root and a prediction folder (``evaluate``, ``evaluate_detailed``).
"""

from __future__ import annotations

from flowgru.evaluate.accuracy import (
    ACCURACY_KEYS,
    CROPS,
    compute_errors,
    crop_bounds,
    crop_mask,
    frame_accuracy,
    median_scale_ratio,
    valid_mask,
)
from flowgru.evaluate.report import RESULT_KEYS, markdown_report, result_dict
from flowgru.evaluate.runner import Evaluation, evaluate, evaluate_detailed
from flowgru.evaluate.scoring import aggregate, score_frame
from flowgru.evaluate.settings import EvalSettings
from flowgru.evaluate.temporal import (
    PROTOCOLS,
    TDT_KEYS,
    confidence_mask,
    frame_tdt,
    tdt_error_map,
    tdt_from_error_map,
)

__all__ = [
    "ACCURACY_KEYS",
    "CROPS",
    "PROTOCOLS",
    "RESULT_KEYS",
    "TDT_KEYS",
    "EvalSettings",
    "Evaluation",
    "aggregate",
    "compute_errors",
    "confidence_mask",
    "crop_bounds",
    "crop_mask",
    "evaluate",
    "evaluate_detailed",
    "frame_accuracy",
    "frame_tdt",
    "markdown_report",
    "median_scale_ratio",
    "result_dict",
    "score_frame",
    "tdt_error_map",
    "tdt_from_error_map",
    "valid_mask",
]
