"""The runner's hooks for other methods' outputs: kinds, video alignment, TAE and OPW.

``Extras(settings, plan)`` is built before any frame is scored (so that a fit that cannot
be made, or a sequence without poses for TAE, fails before any output): it fits the
per-video alignment (``align``) with one pass over each sequence's frames with ground truth
and reads each sequence's camera geometry when TAE is on. During the walk, ``depth`` turns
a raw prediction into the depth every metric sees and ``pair`` adds TAE and OPW to the
record of a TDT pair.
"""

from __future__ import annotations

import numpy as np

from flowgru.errors import ConfigError, DataError
from flowgru.evaluate.accuracy import check_prediction, resize_depth, valid_mask
from flowgru.evaluate.align import (
    VIDEO_ALIGNMENTS,
    DisparityFit,
    apply_disparity_fit,
    check_alignment,
)
from flowgru.evaluate.formats import check_kind, to_depth
from flowgru.evaluate.opw import frame_opw
from flowgru.evaluate.tae import frame_tae

TAE_MODES = ("auto", "on", "off")
EXTRA_KEYS = ("tae", "tae_frames", "opw", "opw_frames")


def check_settings(s) -> None:
    check_kind(s.pred_kind)
    check_alignment(s.align)
    if s.tae not in TAE_MODES:
        raise ConfigError(f"tae must be one of {', '.join(TAE_MODES)}, got {s.tae!r}")
    if not s.png_scale > 0:
        raise ConfigError(f"png scale must be positive, got {s.png_scale}")
    if s.protocol == "official" and s.align in VIDEO_ALIGNMENTS:
        raise ConfigError("--protocol official scales per frame: use --align median-frame")


class Extras:
    def __init__(self, s, plan) -> None:
        self.s = s
        self.fits: dict[str, tuple[float, float]] = {}
        self.geometry: dict[str, tuple[np.ndarray, dict[int, np.ndarray]]] = {}
        self.tae_skipped: str | None = None
        if s.align in VIDEO_ALIGNMENTS:
            for seq, frames, exists, preds in plan:
                self.fits[seq.key] = self._fit(seq, frames, exists, preds)
        self.tae = s.tdt and s.tae != "off"
        if self.tae:
            from flowgru.data.poses import camera_geometry

            try:
                for seq, *_ in plan:
                    self.geometry[seq.key] = camera_geometry(seq)
            except DataError as exc:
                if s.tae == "on":
                    raise
                self.tae, self.geometry, self.tae_skipped = False, {}, str(exc)

    def _fit(self, seq, frames, exists, preds) -> tuple[float, float]:
        fit = DisparityFit()
        for frame in frames:
            if exists[frame] and seq.has_ground_truth(frame):
                raw = check_prediction(preds.read(frame), preds.name(frame))
                gt = seq.ground_truth(frame)
                fit.add_frame(
                    raw,
                    gt,
                    self.s.pred_kind,
                    min_depth=self.s.min_depth,
                    cap=self.s.cap,
                    crop=self.s.crop,
                )
        return fit.solve(self.s.align == "scale-shift-video", where=f"{seq.key} ({preds.format})")

    def depth(self, seq, raw: np.ndarray) -> np.ndarray:
        """The depth map the metrics see: the raw output converted (``pred_kind``), and for
        the video alignments scaled (and shifted) in disparity and clamped."""
        if seq.key in self.fits:
            scale, shift = self.fits[seq.key]
            return apply_disparity_fit(
                raw, self.s.pred_kind, scale, shift, min_depth=self.s.min_depth, cap=self.s.cap
            )
        if self.s.pred_kind == "depth":
            return raw
        depth = to_depth(raw, self.s.pred_kind)
        if not np.any(depth > 0):
            return raw  # check_prediction names it
        return depth

    def _mask(self, seq, frame: int) -> np.ndarray | None:
        if not seq.has_ground_truth(frame):
            return None
        gt = seq.ground_truth(frame)
        return valid_mask(gt, min_depth=self.s.min_depth, cap=self.s.cap, crop="none")

    def pair(self, seq, frame, prev, depth, prev_depth, image, prev_image, flow) -> dict:
        """``opw`` and ``tae`` of the pair (prev, frame) (as the metrics see the depths)."""
        out: dict = {}
        if self.s.opw:
            out["opw"] = frame_opw(
                depth,
                prev_depth,
                image,
                prev_image,
                flow,
                eps=self.s.tdt_eps,
                th=self.s.tdt_threshold,
            )
        if self.tae:
            K, poses = self.geometry[seq.key]
            h, w = seq.size
            out["tae"] = frame_tae(
                resize_depth(depth, h, w),
                resize_depth(prev_depth, h, w),
                K,
                poses[frame],
                poses[prev],
                self._mask(seq, frame),
                self._mask(seq, prev),
            )
        return out

    def settings(self) -> dict:
        align = self.s.align
        out = {
            "pred_kind": self.s.pred_kind,
            "png_scale": self.s.png_scale,
            "align": align,
            "alignment": {
                "accuracy": align,
                "tdt": align,
                "tae": align if self.tae else None,
                "opw": "per-frame min-max of disparity (alignment-free)" if self.s.opw else None,
            },
            "tae_poses": "synthetic poses / KITTI OXTS" if self.tae else None,
        }
        if self.tae_skipped:
            out["tae_skipped"] = self.tae_skipped
        if self.fits:
            out["video_fits"] = {key: {"scale": s, "shift": t} for key, (s, t) in self.fits.items()}
        return out


def summary_keys(records: list[dict]) -> dict:
    """``tae``, ``opw`` (means over the frames that have them) and their frame counts."""
    out: dict = {}
    for key in ("tae", "opw"):
        values = [float(r[key]) for r in records if r.get(key) is not None]
        values = [v for v in values if np.isfinite(v)]
        out[key] = float(np.mean(values)) if values else None
        out[f"{key}_frames"] = len(values)
    return out
