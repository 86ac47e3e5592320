"""The options of an evaluation, in one object: ``EvalSettings``.

Everything that scores reads its options from one frozen ``EvalSettings``: the array
functions (``accuracy.scale_prediction``, ``accuracy.frame_accuracy``,
``scoring.score_frame``, ``scoring.pair_tdt``), the per-sequence scorer, the file walk
(``runner.evaluate``), the streaming ``sink.ScoreSink`` and ``flowgru evaluate``. Each of
them also takes the fields as keyword arguments (``frame_accuracy(pred, gt, cap=50.0)``),
turned into one object by ``as_settings``; a bad value is a one-line ``ConfigError``.

The fields are the ``settings`` object of the metrics JSON (``runner``, which adds the
derived descriptions and the folders).
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from flowgru.choices import CROPS, PROTOCOLS, TDT_FLOWS
from flowgru.errors import ConfigError
from flowgru.evaluate.formats import check_kind
from flowgru.evaluate.temporal import TDT_EPS, TDT_THRESHOLD

__all__ = [
    "ALIGNMENTS",
    "OPW_PROTOCOLS",
    "TAE_MODES",
    "TAE_PROTOCOLS",
    "VIDEO_ALIGNMENTS",
    "EvalSettings",
    "as_settings",
    "check_alignment",
]

FLOW_METHODS = TDT_FLOWS
ALIGNMENTS = ("median-frame", "scale-video", "scale-shift-video", "vda-clip", "none")
VIDEO_ALIGNMENTS = ("scale-video", "scale-shift-video", "vda-clip")
TAE_MODES = ("auto", "on", "off")
TAE_PROTOCOLS = ("flowgru", "vda")
OPW_PROTOCOLS = ("flowgru", "nvds")
ACCURACY_MEANS = ("frames", "clips")
GROUND_TRUTHS = ("auto", "annotated", "velodyne")  # KITTI: the depth maps scored against


def check_alignment(align: str) -> str:
    if align not in ALIGNMENTS:
        raise ConfigError(f"align must be one of {', '.join(ALIGNMENTS)}, got {align!r}")
    return align


def _one_of(what: str, value: object, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(f"{what} must be one of {', '.join(allowed)}, got {value!r}")


def _finite(name: str, value: object) -> None:
    real = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if not real or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class EvalSettings:
    """Every option of an evaluation.

    Depth range and crop (accuracy and TDT): ``min_depth`` < gt < ``cap`` (metres) inside
    ``crop`` (``choices.CROPS``). Scaling: ``median_scaling`` (False sets ``align`` to
    ``none``) and ``align`` (``ALIGNMENTS``: ``median-frame`` scales each frame by its median
    ratio, the video alignments fit each video once). ``protocol``: ``paper`` (eqs. 14-15)
    or ``official`` (the authors' scripts; per-frame scaling only).

    TDT: ``tdt`` on or off, its flow ``tdt_flow`` (``farneback``, ``dis``, ``gt`` or a folder
    of ``.flo`` files), the confidence ``tdt_eps`` and ``tdt_threshold`` (eq. 15), and
    ``tdt_borrow_scale`` (a frame without ground truth takes its pair's ratio).
    ``pairs_in_selection``: pair a frame only with a selected previous frame (a clip).

    Inputs: ``split`` (file or shipped name), ``allow_missing`` (skip frames without a
    prediction), ``pred_kind`` (``depth``, ``disparity``, ``inverse-depth``), ``png_scale``
    (PNG value per unit), ``layout`` and ``layout_options`` (``data.benchmarks``; ``auto``
    detects KITTI, synthetic and Cityscapes), ``clip_start`` / ``clip_frames`` (the selected
    frames ``[start : start + frames]`` of each sequence), ``benchmark`` (its name, recorded),
    ``ground_truth`` (KITTI roots: ``auto``, a drive's depth annotations where it has them,
    else its projected Velodyne sweeps; ``annotated`` or ``velodyne`` only).

    Other metrics: ``tae`` (``auto``: where poses exist, ``on``, ``off``), ``opw``, their
    protocols ``tae_protocol`` and ``opw_protocol``; ``accuracy_mean``: ``frames`` (the mean
    over frames) or ``clips`` (the mean of each video's mean, VDA's ``eval.py``).
    ``label``: the method's name in the tables.
    """

    cap: float = 80.0
    min_depth: float = 1e-3
    crop: str = "garg"
    median_scaling: bool = True
    protocol: str = "paper"
    tdt_flow: str = "farneback"
    tdt: bool = True
    split: str | os.PathLike | None = None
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
    accuracy_mean: str = "frames"
    ground_truth: str = "auto"

    def __post_init__(self) -> None:
        if not self.median_scaling:
            object.__setattr__(self, "align", "none")
        check_kind(self.pred_kind)
        check_alignment(self.align)
        _one_of("tae", self.tae, TAE_MODES)
        _finite("png scale", self.png_scale)
        if not self.png_scale > 0:
            raise ConfigError(f"png scale must be positive, got {self.png_scale}")
        _one_of("tae protocol", self.tae_protocol, TAE_PROTOCOLS)
        _one_of("opw protocol", self.opw_protocol, OPW_PROTOCOLS)
        if self.protocol == "official" and self.align in VIDEO_ALIGNMENTS:
            raise ConfigError("--protocol official scales per frame: use --align median-frame")
        _one_of("accuracy_mean", self.accuracy_mean, ACCURACY_MEANS)
        _one_of("ground truth", self.ground_truth, GROUND_TRUTHS)
        self._check_clip()
        _one_of("crop", self.crop, CROPS)
        _one_of("protocol", self.protocol, PROTOCOLS)
        self._check_depths()
        self._check_flow()

    def _check_clip(self) -> None:
        start, count = self.clip_start, self.clip_frames
        ints = isinstance(start, numbers.Integral) and (
            count is None or isinstance(count, numbers.Integral)
        )
        if not ints or start < 0 or (count is not None and count < 1):
            raise ConfigError(
                f"need clip_start >= 0 and clip_frames >= 1, got {start}, {self.clip_frames}"
            )

    def _check_depths(self) -> None:
        for name in ("min_depth", "cap", "tdt_eps", "tdt_threshold"):
            _finite(name, getattr(self, name))
        if not (self.cap > self.min_depth >= 0):
            raise ConfigError(
                f"need cap > min_depth >= 0, got min_depth={self.min_depth}, cap={self.cap}"
            )

    def _check_flow(self) -> None:
        flow = self.tdt_flow
        if self.tdt and flow not in FLOW_METHODS and not Path(flow).is_dir():
            raise ConfigError(
                f"tdt_flow must be one of {', '.join(FLOW_METHODS)} or a folder of .flo files; "
                f"{flow!r} is neither"
            )

    @property
    def official(self) -> bool:
        """The authors' scripts' protocol (``protocol == "official"``)."""
        return self.protocol == "official"

    @property
    def frame_median(self) -> bool:
        """Each frame is median-scaled to its ground truth (``align == "median-frame"``)."""
        return self.align == "median-frame"


DEFAULT = EvalSettings()


def as_settings(
    settings: EvalSettings | None = None, options: Mapping[str, object] | None = None
) -> EvalSettings:
    """``settings`` with ``options`` (``EvalSettings`` field names) replaced; the defaults
    when both are empty. The one place keyword options become settings."""
    if settings is None:
        return EvalSettings(**options) if options else DEFAULT
    if not isinstance(settings, EvalSettings):
        raise ConfigError(f"settings must be an EvalSettings, got {type(settings).__name__}")
    return replace(settings, **options) if options else settings
