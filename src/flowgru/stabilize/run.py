"""``stabilize``: stream a per-frame method's depth through ``DepthStabilizer`` into files.

Predictions (``pred``): a folder of per-frame maps (``.png`` uint16 at ``png_scale``, ``.npy``,
float ``.tif``) in natural name order, or ``flowgru predict``'s output folder (its ``depth/``;
with ``--npy``, its ``.npy`` maps, as ``evaluate`` reads them: ``formats.pick_format``),
or one T×H×W ``.npz`` / ``.npy`` array per video (Video Depth Anything's ``NAME_depths.npz``).
Frames (``frames``): the video file or image folder the predictions were made from, one frame
per prediction. The flow (DIS) is computed from the frames at the predictions' size.

Outputs, as ``flowgru predict`` writes them: ``OUT/depth/NNNNNNNNNN.png`` (uint16, metres ×
256), optionally ``OUT/depth/NNNNNNNNNN.npy`` and ``OUT/depth.mp4``, and ``OUT/summary.json``
(frames, cuts, timings, parameters). The map of a frame keeps that frame's number
(:func:`map_names`): the number in the frame's file name where ``frames`` is an image folder
with one numbering (as ``flowgru predict`` names its maps), else the number in the prediction
file's name (predict's ``depth/0000000005.png``), else the position from 0. Everything is
written into a staging folder inside OUT and moved into place only when the whole sequence
succeeded, so a bad input (mixed sizes, a NaN map, fewer or more frames than predictions)
leaves no partial output.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from flowgru.arrays import load_npy
from flowgru.data.naming import check_unique_frames, natural_sorted
from flowgru.data.video import frame_numbers
from flowgru.errors import ConfigError, DataError, FlowGRUError
from flowgru.evaluate.formats import (
    FRAME_EXTENSIONS,
    pick_format,
    read_map,
    read_video_array,
    to_depth,
)
from flowgru.io.depth_png import DEPTH_SCALE, MAX_DEPTH_PNG, pixels_beyond_png
from flowgru.stabilize.filter import DepthStabilizer, StabilizerParams

STAGING = ".stabilize.partial"
OUTPUTS = (STAGING, "depth", "summary.json", "depth.mp4")  # what a run writes in OUT


def _legacy_output(folder: Path) -> bool:
    """An OUT written by a flowgru stabilize from before ``.flowgru_outputs.json``."""
    import json

    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(summary, dict) and {"pred", "frames_input", "params"} <= summary.keys()


@dataclass
class PredictionList:
    """The predictions of one sequence: ``len``, ``name(i)``, ``read(i)`` (raw float32)."""

    source: Path
    files: list[Path] | None = None
    array: Any = None
    png_scale: float = 256.0

    def __len__(self) -> int:
        return len(self.files) if self.files is not None else int(self.array.shape[0])

    def name(self, i: int) -> str:
        return str(self.files[i]) if self.files is not None else f"{self.source} [map {i}]"

    def read(self, i: int) -> np.ndarray:
        if self.files is not None:
            return read_map(self.files[i], self.png_scale)
        return np.asarray(self.array[i], dtype=np.float32)


def list_predictions(
    pred: str | os.PathLike, png_scale: float = 256.0, check_shape: Any = None, kind="depth"
) -> PredictionList:
    """The maps of ``pred``; ``check_shape(shape)`` is given a per-video array's shape from
    its header, before an ``.npz`` member is inflated (DataError to refuse it)."""
    pred = Path(pred)
    if pred.is_file():
        if pred.suffix.lower() not in (".npz", ".npy"):
            raise DataError(f"{pred}: a prediction file must be a T×H×W .npz or .npy array")
        return PredictionList(pred, array=read_video_array(pred, check_shape, kind))
    if not pred.is_dir():
        raise DataError(f"{pred}: predictions not found")
    folder = pred / "depth" if (pred / "depth").is_dir() else pred
    found: dict[str, list[Path]] = {}
    for p in natural_sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in FRAME_EXTENSIONS:
            found.setdefault(p.suffix.lower(), []).append(p)
    # predict --npy's folder holds .png and .npy of the same maps: the exact .npy; other mixes
    files = found[pick_format(found, png_scale, "its frames")] if found else []
    check_unique_frames(files)
    arrays = [p for p in folder.iterdir() if p.suffix.lower() == ".npz"]
    if not files and len(arrays) == 1:
        return PredictionList(arrays[0], array=read_video_array(arrays[0], check_shape, kind))
    if len(files) == 1 and files[0].suffix.lower() == ".npy":
        array = load_npy(files[0], mmap=True)
        if array.ndim == 3 and array.shape[0] > 1:
            return PredictionList(files[0], array=array)
    if not files:
        deeper = next((p.parent for p in sorted(folder.rglob("*.png"))), None)
        hint = (
            f"; stabilize takes one sequence: give the folder of its maps, e.g. {deeper}"
            if deeper is not None
            else ""
        )
        raise DataError(
            f"{folder}: holds no predictions ({', '.join(FRAME_EXTENSIONS)} per frame, or one "
            f".npz/.npy per video){hint}"
        )
    return PredictionList(folder, files=files, png_scale=png_scale)


def map_names(preds: PredictionList, source: Any) -> tuple[list[str], str]:
    """The file stem of each stabilised map (position ``i`` -> ``names[i]``) and where the
    numbers come from (``frames`` | ``pred`` | ``position``): the frames' own numbers when
    ``source`` is an image folder whose names carry one numbering (``frame_numbers``: what
    ``flowgru predict`` names its maps by), else the numbers of per-frame prediction files
    (predict's ``depth/0000000005.png``), else the position from 0 (a video's frames with a
    video array or unnumbered maps). Only names: the maps are paired by position either way."""
    count = len(preds)
    numbers = getattr(source, "numbers", None)
    if numbers and len(numbers) == count:
        return [f"{n:010d}" for n in numbers], "frames"
    numbers = frame_numbers(preds.files) if preds.files else None
    if numbers and len(numbers) == count:
        return [f"{n:010d}" for n in numbers], "pred"
    return [f"{i:010d}" for i in range(count)], "position"


def numbering_warning(preds: PredictionList, source: Any) -> str | None:
    """The warning when the maps and the frames both carry numbers and they differ (maps
    1..6 beside frames 0..5): they are paired by position, so map i is filtered with frame
    i's flow and named after it; right for maps numbered by position, wrong for maps of
    other frames, which only the user can tell."""
    numbers = getattr(source, "numbers", None)
    own = frame_numbers(preds.files) if preds.files else None
    if not numbers or not own or len(numbers) != len(own) or list(numbers) == list(own):
        return None
    i = next(i for i, (a, b) in enumerate(zip(numbers, own)) if a != b)
    return (
        f"{preds.name(i)}: the maps and the frames are numbered differently (map {own[i]} "
        f"beside frame {numbers[i]}, {source.files[i].name}); they are paired by position and "
        "the maps named after the frames: give the predictions of these very frames"
    )


def _move_into(staging: Path, out: Path) -> None:
    for entry in staging.iterdir():
        target = out / entry.name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        os.replace(entry, target)
    staging.rmdir()


def _open_inputs(pred, frames, out: Path, png_scale: float, pred_kind: str = "depth"):
    """The predictions and the frames, checked against each other and against ``out``."""
    from flowgru.data.video import open_frames
    from flowgru.outputs import check_disjoint

    outputs = [("--out", out)] + [(f"--out's {name}", out / name) for name in OUTPUTS]
    check_disjoint(outputs, [("--pred", Path(pred)), ("--frames", Path(frames))])
    source = open_frames(frames)
    known = source.frame_count if source.path.is_dir() else None  # a video's is a guess

    def check_count(where, count: int) -> None:
        if known is not None and known != count:
            raise DataError(
                f"{source.path}: holds {known} frames, {where} {count} predictions; they "
                "must match one to one"
            )

    def check_shape(shape: tuple[int, ...]) -> None:  # a video array's header, before data
        if len(shape) in (3, 4):
            check_count(pred, int(shape[0]))

    preds = list_predictions(pred, png_scale, check_shape, pred_kind)
    check_count(preds.source, len(preds))
    return preds, source


def _sinks(staging: Path, npy: bool, video: bool, fps: float | None) -> list[Any]:
    from flowgru.engine.sinks import DepthPngSink, NpySink, VideoSink

    sinks: list[Any] = [DepthPngSink(staging, keep_no_depth=True)]  # 0: "no depth", as read
    if npy:
        sinks.append(NpySink(staging))
    if video:
        sinks.append(VideoSink(lambda job: staging / "depth.mp4", fps=fps or 10.0))
    return sinks


@dataclass
class _Prepared:
    """A frame ready for the filter: at the maps' size, with its map and backward flow."""

    rgb: np.ndarray
    depth: np.ndarray
    flow: np.ndarray | None
    cut: bool = False


class Stabilizing:
    """The stabiliser as the engine's per-frame processor
    (:class:`flowgru.engine.stream.FrameProcessor`): stage 1 reads map ``i``, resizes frame
    ``i`` to the maps' size and computes its backward flow (none after a shot cut); stage 2
    filters the map (:class:`DepthStabilizer`)."""

    def __init__(self, preds: PredictionList, frames_path: Path, pred_kind: str, flow, params):
        from flowgru.engine.streamer import StageTimes

        self.preds, self.frames_path, self.pred_kind = preds, frames_path, pred_kind
        self.flow = flow
        self.stabilizer = DepthStabilizer(params)
        self.times = StageTimes()
        self.shape: tuple[int, int] | None = None
        self.no_depth_pixels = self.no_depth_maps = 0  # 0 in (or disparity <= 0): 0 out
        self.reset()

    def reset(self, cuts: Any = None) -> None:
        self._cuts, self._prev = cuts, None
        self._index = 0
        self.stabilizer.reset()

    def depth(self, index: int) -> np.ndarray:
        preds = self.preds
        depth = input_depth(preds.read(index), preds.name(index), self.pred_kind)
        no_depth = int(np.count_nonzero(depth == 0))
        if no_depth:
            self.no_depth_pixels += no_depth
            self.no_depth_maps += 1
        if self.shape is None:
            self.shape = depth.shape
        elif depth.shape != self.shape:
            h, w = self.shape
            raise DataError(
                f"{preds.name(index)}: map is {depth.shape[1]}x{depth.shape[0]}, the first "
                f"is {w}x{h} (mixed sizes)"
            )
        return depth

    def check_aspect(self, frame: tuple[int, int], depth: tuple[int, int]) -> None:
        """DataError when frames and maps differ in aspect ratio by more than 1 % (as in
        ``evaluate``): the frames would be distorted to the maps' size, not rescaled."""
        (fh, fw), (dh, dw) = frame, depth
        if abs((fw / fh) / (dw / dh) - 1.0) > 0.01:
            raise DataError(
                f"{self.frames_path}: frames are {fw}x{fh}, the maps of {self.preds.source} "
                f"{dw}x{dh}; their aspect ratios differ by more than 1 %: these maps were not "
                "made from these frames"
            )

    def prepare(self, rgb: np.ndarray, flow: np.ndarray | None = None) -> _Prepared:
        t0 = time.perf_counter()
        index = self._index
        depth = self.depth(index)
        small = rgb
        if index == 0:
            self.check_aspect(rgb.shape[:2], depth.shape)
        if rgb.shape[:2] != depth.shape:
            small = cv2.resize(rgb, depth.shape[::-1], interpolation=cv2.INTER_AREA)
        prev, cut = self._prev, False
        flow = None if prev is None else self.flow(prev, small)
        if flow is not None and self._cuts is not None:
            cut = self._cuts.check(index, prev, small, flow)
            flow = None if cut else flow
        self._prev, self._index = small, index + 1
        self.times.flow_s += time.perf_counter() - t0
        return _Prepared(small, depth, flow, cut)

    def infer(self, prepared: _Prepared) -> np.ndarray:
        t0 = time.perf_counter()
        if prepared.cut:
            self.stabilizer.reset()
        result = self.stabilizer.step(prepared.depth, prepared.rgb, prepared.flow)
        self.times.frames += 1
        self.times.network_s += time.perf_counter() - t0
        return result


def input_depth(raw: np.ndarray, name: str, kind: str) -> np.ndarray:
    """The depth of one input map, checked: finite; no negative depth (``depth``); some
    depth at all; most of it within the 255.996 m the output PNGs hold. 0, and a disparity
    or inverse depth <= 0, is "no depth" (0). DataError naming the map otherwise."""
    values = np.asarray(raw, dtype=np.float32)
    if not np.isfinite(values).all():
        bad = int(np.count_nonzero(~np.isfinite(values)))
        raise DataError(f"{name}: prediction contains {bad} NaN/Inf values")
    if kind == "depth" and (values < 0).any():
        negative = int(np.count_nonzero(values < 0))
        raise DataError(
            f"{name}: {negative:,} of {values.size:,} pixels hold a negative depth (smallest "
            f"{float(values.min()):g}); depth is metres >= 0 (0 marks no depth)"
        )
    if not (values > 0).any():
        what = "zero" if kind == "depth" else "zero or negative"
        raise DataError(f"{name}: prediction is all {what}; no depth to stabilise")
    with np.errstate(over="ignore"):  # said below, in one line
        depth = to_depth(values, kind)
    if not np.isfinite(depth).all():  # 1/x of a disparity below float32's smallest normal
        bad = int(np.count_nonzero(~np.isfinite(depth)))
        raise DataError(f"{name}: {bad} {kind} value(s) so small that 1/{kind} is infinite")
    beyond = pixels_beyond_png(depth)
    with_depth = int(np.count_nonzero(depth > 0))
    if 2 * beyond > with_depth:
        unit = "depth" if kind == "depth" else f"depth (1/{kind})"
        hint = "millimetres? stabilize reads depth in metres (PNG maps: value / --png-scale)"
        if kind != "depth":
            hint = f"stabilize writes 1/{kind} as metres: scale the {kind}"
        raise DataError(
            f"{name}: {beyond:,} of the {with_depth:,} pixels with depth are beyond the "
            f"{MAX_DEPTH_PNG:.3f} m a depth PNG holds (0..65535 at {DEPTH_SCALE:g} per metre; "
            f"largest {unit} {float(depth.max()):g}): {hint}"
        )
    return depth


def _one_to_one(source, preds: PredictionList):
    """The frames of ``source``; DataError when they do not match the maps one to one."""
    count, seen = len(preds), 0
    for rgb in source:
        if seen >= count:
            raise DataError(
                f"{source.path}: has more frames than the {count} predictions of "
                f"{preds.source}; they must match one to one"
            )
        seen += 1
        yield rgb
    if seen < count:
        raise DataError(
            f"{source.path}: has {seen} frames, {preds.source} {count} predictions; the video "
            "ends before the predictions do"
        )


def stabilize(
    pred: str | os.PathLike,
    frames: str | os.PathLike,
    out: str | os.PathLike,
    *,
    pred_kind: str = "depth",
    png_scale: float = 256.0,
    dis_preset: str = "fast",
    cuts: str = "auto",
    npy: bool = False,
    video: bool = False,
    params: StabilizerParams | None = None,
    progress: Any = None,
    warnings: list[str] | None = None,
) -> dict:
    """Stabilise ``pred`` (one sequence) with ``frames`` into ``out``; returns the summary.
    ``warnings``: what the caller found of the inputs before (``--cuts`` entries that apply to
    no frame), recorded in ``summary.json`` with the run's own."""

    from flowgru.data.groundtruth import check_not_a_data_root
    from flowgru.flow.backends import check_dis_size
    from flowgru.outputs import OutputFolder, check_disjoint

    out = Path(out)
    if cuts not in ("auto", "off", None):
        check_disjoint([("--out", out)], [("--cuts file", Path(cuts))])
    preds, source = _open_inputs(pred, frames, out, png_scale, pred_kind)
    if png_scale != 256.0 and not any(Path(f).suffix.lower() == ".png" for f in preds.files or []):
        raise ConfigError(
            f"--png-scale {png_scale:g} applies to PNG maps, and {preds.source} holds none "
            "(.npy, .tif or a video array are read as they are): drop it"
        )
    first = getattr(source, "files", None) or [source.path]
    check_dis_size(*source.size, what=f"{first[0]}: frames", other_flow=False)  # before work
    check_not_a_data_root(out)
    owned = OutputFolder(out, "--out", "stabilize", legacy=_legacy_output)
    owned.claim([STAGING, "depth", "summary.json"] + (["depth.mp4"] if video else []))
    try:
        return _stabilize(
            preds,
            source,
            out,
            owned,
            pred_kind,
            dis_preset,
            cuts,
            npy,
            video,
            params,
            progress,
            list(warnings or []),
        )
    except BaseException as exc:
        owned.rollback()
        raise _as_output_error(exc, out / STAGING, out) from None


def _as_output_error(exc: BaseException, staging: Path, out: Path) -> BaseException:
    """``exc`` naming the output (``OUT/depth.mp4``) where it names its file in the hidden
    staging folder (a full disk: ``OUT/.stabilize.partial/depth.mp4``)."""
    inside = str(staging) + os.sep
    if isinstance(exc, OSError) and str(exc.filename or "").startswith(inside):
        named = str(out / Path(exc.filename).relative_to(staging))
        return OSError(exc.errno, exc.strerror or str(exc), named)
    if isinstance(exc, FlowGRUError) and inside in str(exc):
        return type(exc)(str(exc).replace(inside, str(out) + os.sep))
    return exc


def _stabilize(
    preds, source, out, owned, pred_kind, dis_preset, cuts, npy, video, params, progress, said
) -> dict:
    from flowgru.engine.cuts import Cuts
    from flowgru.engine.sinks import write_summary
    from flowgru.engine.stream import StreamJob, stream
    from flowgru.flow.backends import get_backend

    count = len(preds)
    owned.remove_orphans()
    policy = Cuts.from_option(cuts)
    staging = out / STAGING
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    names, numbered_by = map_names(preds, source)
    job = StreamJob(
        key=source.name,
        frames=lambda: _one_to_one(source, preds),
        rel_path=lambda i: Path("depth") / f"{names[i]}.png",  # a frame's number
        count=count,
        fps=source.fps,
    )
    processor = Stabilizing(
        preds, source.path, pred_kind, get_backend("dis", preset=dis_preset), params
    )
    sinks = _sinks(staging, npy, video, source.fps)
    try:  # one frame at a time, in order: the filter's state carries from frame to frame
        times = stream(processor, job, sinks, progress=progress, overlap=False, cuts=policy)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    shape = processor.shape
    png = sinks[0]
    warnings = said + ([png.clipped_warning()] if png.clipped_warning() else [])
    mismatch = numbering_warning(preds, source)
    if mismatch:
        warnings.append(mismatch)
    if processor.no_depth_pixels:
        zero = "0" if pred_kind == "depth" else f"{pred_kind} <= 0"
        warnings.append(
            f"{processor.no_depth_pixels:,} pixel(s) in {processor.no_depth_maps} map(s) of "
            f"{preds.source} had no depth ({zero}) and were written as 0 (no depth)"
        )
    seconds = {"read": times.read_s, "flow": times.flow_s, "filter": times.network_s}
    seconds["write"] = times.write_s
    summary = {
        "pred": str(preds.source),
        "frames_input": str(source.path),
        "frames": count,
        "map_names": numbered_by,  # frames | pred | position: where the maps' numbers came from
        "size": [int(shape[1]), int(shape[0])],
        "pred_kind": pred_kind,
        "cuts": {"mode": cuts, "found": policy.end() if policy is not None else []},
        "flow": {"method": "dis", "preset": dis_preset},
        "params": (params or StabilizerParams()).to_dict(),
        "ms_per_frame": {k: round(1000 * v / count, 3) for k, v in seconds.items()},
        "outputs": {"depth_png": True, "npy": npy, "video": "depth.mp4" if video else None},
        "no_depth": {"pixels": processor.no_depth_pixels, "maps": processor.no_depth_maps},
        "depth_png_clipped": {"pixels": png.clipped_pixels, "maps": png.clipped_maps},
        "warnings": warnings,
    }
    write_summary(staging / "summary.json", summary)
    _move_into(staging, out)
    old_video = out / "depth.mp4"  # an earlier run's, of maps this run replaced
    if not video and old_video.is_file() and not old_video.is_symlink() and owned.owns("depth.mp4"):
        old_video.unlink()
    return summary
