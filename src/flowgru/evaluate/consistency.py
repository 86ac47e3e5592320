"""The runner's hooks for other methods' outputs: kinds, video alignment, TAE and OPW.

``Extras(settings, plan)`` is built before any frame is scored (so that a fit that cannot
be made, or a sequence without poses for TAE, fails before any output): it fits the
per-video alignment (``align``) with one pass over each sequence's frames with ground truth
and reads each sequence's camera geometry when TAE is on. During the walk, ``depth`` turns
a raw prediction into the depth every metric sees and ``pair`` adds TAE and OPW to the
record of a TDT pair.

Two protocols each (``tae_protocol``, ``opw_protocol``; docs/evaluation.md):

- TAE ``flowgru`` (``tae.frame_tae`` on the depths TDT compares, mean over pairs) or ``vda``
  (Video Depth Anything's release: one scale and shift per clip fitted here, in ``__init__``,
  on the cropped frames; the pairs scored after the walk by ``finish``; × 100; per clip, then
  the mean over clips);
- OPW ``flowgru`` (``opw.frame_opw``, mean over pairs) or ``nvds`` (NVDS's release:
  ``opw.nvds_pair_opw`` on the raw prediction as disparity at the frames' size, then
  Σ pairs / N frames per video, the mean over videos).
"""

from __future__ import annotations

import logging

import numpy as np

from flowgru.errors import DataError
from flowgru.evaluate.accuracy import check_prediction, crop_mask, resize_depth, valid_mask
from flowgru.evaluate.align import DisparityFit, apply_disparity_fit
from flowgru.evaluate.formats import to_depth, to_disparity
from flowgru.evaluate.opw import frame_opw, nvds_pair_opw, nvds_video_opw
from flowgru.evaluate.settings import VIDEO_ALIGNMENTS, EvalSettings
from flowgru.evaluate.tae import (
    VDA_CROP,
    VdaClipFit,
    frame_tae,
    vda_clip_tae,
    vda_crop,
    vda_depth,
    vda_pair,
    vda_prediction,
)

log = logging.getLogger(__name__)

EXTRA_KEYS = ("tae", "tae_frames", "opw", "opw_frames")


class Extras:
    def __init__(self, s: EvalSettings, plan) -> None:
        self.s = s
        self.fits: dict[str, tuple[float, float]] = {}
        self.fit_sizes: dict[str, tuple[int, int]] = {}  # vda-clip: the GT size fitted at
        self.geometry: dict[str, tuple[np.ndarray, dict[int, np.ndarray]]] = {}
        self.tae_skipped: str | None = None
        if s.align in VIDEO_ALIGNMENTS:
            for seq, frames, exists, preds in plan:
                self.fits[seq.key] = self._fit(seq, frames, exists, preds)
                preds.release()
        # VDA's TAE is scored apart from the walk (``finish``): it does not need TDT's pairs
        self.tae = (s.tdt or s.tae_protocol == "vda") and s.tae != "off"
        if self.tae:
            from flowgru.data.poses import NoPoses, camera_geometry

            try:
                for seq, *_ in plan:
                    self.geometry[seq.key] = camera_geometry(seq)
            except DataError as exc:
                if s.tae == "on":
                    raise
                if not isinstance(exc, NoPoses):  # poses there, but unusable: said
                    log.warning("TAE skipped: %s (--no-tae skips it without a word)", exc)
                self.tae, self.geometry, self.tae_skipped = False, {}, str(exc)
        self.vda = self.tae and s.tae_protocol == "vda"
        self.vda_fits: dict[str, tuple[float, float, tuple[int, int]]] = {}
        if self.vda:
            for seq, frames, exists, preds in plan:
                self.vda_fits[seq.key] = self._vda_fit(seq, frames, exists, preds)
                preds.release()

    def _vda_fit(self, seq, frames, exists, preds) -> tuple[float, float, tuple[int, int]]:
        """VDA's clip fit over the frames with a prediction; and the cropped GT size."""
        fit, size = VdaClipFit(self.s.cap), None
        for frame in frames:
            if exists[frame] and seq.has_ground_truth(frame):
                gt = np.asarray(seq.ground_truth(frame), dtype=np.float64)
                if gt.shape[0] <= 16 or gt.shape[1] <= 22:
                    raise DataError(
                        f"{seq.key}: frame {frame}'s ground truth is {gt.shape[1]}x{gt.shape[0]}"
                        ", too small for VDA's crop of 8 rows and 11 columns off each side"
                    )
                gt = vda_crop(gt, VDA_CROP)
                size = size or gt.shape
                raw = check_prediction(preds.read(frame), preds.name(frame))
                fit.add(vda_prediction(to_disparity(raw, self.s.pred_kind), size), gt)
        scale, shift = fit.solve(where=f"{seq.key} (TAE, vda protocol)")
        return scale, shift, size

    def finish(self, plan) -> dict[str, dict]:
        """VDA TAE per sequence (``{key: {"tae": value, "tae_frames": pairs}}``): pairs of
        consecutive frames with a prediction (a missing one is skipped, its neighbours pair
        up), K of the pair's first frame for both directions."""
        out: dict[str, dict] = {}
        if not self.vda:
            return out
        for seq, frames, exists, preds in plan:
            scale, shift, size = self.vda_fits[seq.key]
            K, poses = self.geometry[seq.key]
            previous, pairs = None, []
            for frame in (f for f in frames if exists[f]):
                raw = check_prediction(preds.read(frame), preds.name(frame))
                disp = vda_prediction(to_disparity(raw, self.s.pred_kind), size)
                depth = vda_depth(disp, scale, shift, self.s.cap)
                if previous is not None:
                    p_frame, p_depth = previous
                    pairs.append(vda_pair(p_depth, depth, K, poses[p_frame], poses[frame]))
                previous = (frame, depth)
            out[seq.key] = {"tae": vda_clip_tae(pairs), "tae_frames": len(pairs)}
            preds.release()
        return out

    def _fit(self, seq, frames, exists, preds) -> tuple[float, float]:
        if self.s.align == "vda-clip":
            return self._vda_accuracy_fit(seq, frames, exists, preds)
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

    def _vda_accuracy_fit(self, seq, frames, exists, preds) -> tuple[float, float]:
        """VDA's accuracy fit: valid GT pixels inside the crop, prediction resized to the GT."""
        fit = VdaClipFit(self.s.cap)
        for frame in frames:
            if exists[frame] and seq.has_ground_truth(frame):
                raw = check_prediction(preds.read(frame), preds.name(frame))
                gt = np.asarray(seq.ground_truth(frame), dtype=np.float64)
                disp = resize_depth(to_disparity(raw, self.s.pred_kind), *gt.shape)
                inside = crop_mask(gt.shape[0], gt.shape[1], self.s.crop)
                fit.add(disp, gt, inside)
                self.fit_sizes[seq.key] = gt.shape
        return fit.solve(where=f"{seq.key} ({preds.format})")

    def depth(self, seq, raw: np.ndarray) -> np.ndarray:
        """The depth map the metrics see: the raw output converted (``pred_kind``), and for
        the video alignments scaled (and shifted) in disparity and clamped."""
        if seq.key in self.fits and self.s.align == "vda-clip":
            scale, shift = self.fits[seq.key]
            disp = resize_depth(to_disparity(raw, self.s.pred_kind), *self.fit_sizes[seq.key])
            depth = vda_depth(disp, scale, shift, self.s.cap)
            return np.clip(depth, self.s.min_depth, self.s.cap).astype(np.float32)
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

    def pair(
        self, seq, frame, prev, depth, prev_depth, image, prev_image, flow, raw=None, prev_raw=None
    ) -> dict:
        """``opw`` and ``tae`` of the pair (prev, frame): the flowgru protocols on the depths
        TDT compares, NVDS's OPW on the raw predictions (``raw``, ``prev_raw``)."""
        out: dict = {}
        if self.s.opw and self.s.opw_protocol == "nvds":
            out["opw"] = self._nvds(raw, prev_raw, image, prev_image, flow)
        elif self.s.opw:
            out["opw"] = frame_opw(
                depth,
                prev_depth,
                image,
                prev_image,
                flow,
                eps=self.s.tdt_eps,
                th=self.s.tdt_threshold,
            )
        if self.tae and not self.vda:
            K, poses = self.geometry[seq.key]
            h, w = seq.camera.size if seq.camera is not None else seq.size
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

    def _nvds(self, raw, prev_raw, image, prev_image, flow) -> float:
        h, w = np.asarray(image).shape[:2]
        disp = [to_disparity(x, self.s.pred_kind) for x in (raw, prev_raw)]
        disp = [resize_depth(d, h, w) if d.shape != (h, w) else d for d in disp]
        return nvds_pair_opw(disp[0], disp[1], image, prev_image, flow)

    def settings(self) -> dict:
        align = self.s.align
        tae = align if self.tae else None
        if self.vda:
            tae = (
                f"vda: one scale and shift per clip in disparity, GT cropped {VDA_CROP} "
                f"(top, bottom, left, right), depth in [1e-3, {self.s.cap:g}]"
            )
        opw = "per-frame min-max of disparity (alignment-free)" if self.s.opw else None
        if self.s.opw and self.s.opw_protocol == "nvds":
            opw = "nvds: per-frame lower median and mean absolute deviation of the raw disparity"
        out = {
            "pred_kind": self.s.pred_kind,
            "png_scale": self.s.png_scale,
            "align": align,
            "alignment": {
                "accuracy": align,
                "tdt": align,
                "tae": tae,
                "opw": opw,
            },
            "tae_poses": "the sequences' poses (synthetic, KITTI OXTS, benchmark files)"
            if self.tae
            else None,
            "tae_protocol": self.s.tae_protocol if self.tae else None,
            "opw_protocol": self.s.opw_protocol if self.s.opw else None,
            "opw_flow": self.s.tdt_flow if self.s.opw else None,
        }
        if self.tae_skipped:
            out["tae_skipped"] = self.tae_skipped
        if self.fits:
            out["video_fits"] = {key: {"scale": s, "shift": t} for key, (s, t) in self.fits.items()}
        return out


def _finite(records: list[dict], key: str) -> list[float]:
    values = [float(r[key]) for r in records if r.get(key) is not None]
    return [v for v in values if np.isfinite(v)]


def summary_keys(
    records: list[dict],
    s=None,
    vda: dict[str, dict] | None = None,
    opw_flow: str | None = None,
) -> dict:
    """``tae``, ``opw`` for the dataset and their pair counts (``*_frames``), the protocol
    names, and ``scenes``: the values of each sequence.

    flowgru protocols: the mean over all pairs (per scene: over its pairs). ``vda``: each
    clip's value (``vda``, from ``Extras.finish``), the dataset the mean over clips. ``nvds``:
    each video's Σ pairs / N (N its scored frames), the dataset the mean over videos.
    """
    tae_protocol = getattr(s, "tae_protocol", "flowgru")
    opw_protocol = getattr(s, "opw_protocol", "flowgru")
    by_scene: dict[str, list[dict]] = {}
    for r in records:
        by_scene.setdefault(str(r.get("sequence")), []).append(r)
    # a scene's "frames": those scored for accuracy, as the dataset's (a frame without ground
    # truth is predicted, not scored); "predicted_frames": every frame with a prediction
    scenes: dict[str, dict] = {
        key: {
            "frames": sum(r.get("abs_rel") is not None for r in rows),
            "predicted_frames": len(rows),
        }
        for key, rows in by_scene.items()
    }
    out: dict = {}
    for key, protocol in (("tae", tae_protocol), ("opw", opw_protocol)):
        if key == "tae" and protocol == "vda" and vda:
            for scene, value in vda.items():
                scenes.setdefault(scene, {"frames": 0}).update(value)
            values = [v["tae"] for v in vda.values() if v["tae"] is not None]
            out["tae"] = float(np.mean(values)) if values else None
            out["tae_frames"] = sum(v["tae_frames"] for v in vda.values())
            continue
        pairs = 0
        per_scene = []
        for scene, rows in by_scene.items():
            values = _finite(rows, key)
            pairs += len(values)
            if protocol == "nvds":
                value = nvds_video_opw(values, len(rows))
            else:
                value = float(np.mean(values)) if values else None
            if values:
                scenes[scene].update({key: value, f"{key}_frames": len(values)})
                per_scene.append(value)
        if protocol == "nvds":
            out[key] = float(np.mean(per_scene)) if per_scene else None
        else:
            values = _finite(records, key)
            out[key] = float(np.mean(values)) if values else None
        out[f"{key}_frames"] = pairs
    out["tae_protocol"] = tae_protocol if out.get("tae") is not None else None
    out["opw_protocol"] = opw_protocol if out.get("opw") is not None else None
    out["opw_flow"] = opw_flow if out.get("opw") is not None else None
    out["scenes"] = scenes
    return out


def scene_accuracy(summary: dict, records: list[dict], keys, *, clips: bool = False) -> None:
    """Each scene's mean accuracy (over its frames with a value) into ``summary["scenes"]``;
    with ``clips`` the dataset's accuracy becomes the mean over scenes of those means (VDA's
    ``eval.py``), instead of the mean over all frames."""
    scenes = summary.setdefault("scenes", {})
    per_scene: dict[str, dict[str, float]] = {}
    for key in keys:
        by_scene: dict[str, list[float]] = {}
        for r in records:
            if r.get(key) is not None and np.isfinite(float(r[key])):
                by_scene.setdefault(str(r.get("sequence")), []).append(float(r[key]))
        for scene, values in by_scene.items():
            per_scene.setdefault(scene, {})[key] = float(np.mean(values))
    for scene, values in per_scene.items():
        scenes.setdefault(scene, {}).update(values)
    if clips and per_scene:
        for key in keys:
            values = [v[key] for v in per_scene.values() if key in v]
            summary[key] = float(np.mean(values)) if values else None
        summary["settings"]["accuracy_mean"] = "clips"
