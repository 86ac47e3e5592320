"""Where streamed depth goes: PNG16 maps, ``.npy`` arrays, a side-by-side video, a summary.

Every file appears atomically (``flowgru.atomic``): an interrupted run leaves whole files or
none, so a re-run can trust every file that exists. Sinks follow the ``Sink`` protocol of
``flowgru.engine.stream``: ``begin(job)``, ``write(result)`` per frame, ``end(job, completed)``.
"""

from __future__ import annotations

import io
import json
import os
import re
import subprocess
import tempfile
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from flowgru.atomic import atomic_path, write_bytes, write_text
from flowgru.choices import DEFAULT_X264_PRESET, X264_PRESETS
from flowgru.engine.stream import FrameResult, StreamJob
from flowgru.errors import ConfigError, DataError
from flowgru.io.depth_png import DEPTH_SCALE, MAX_DEPTH_PNG, write_depth_png
from flowgru.viz import DepthColouriser

# the smallest positive depth a PNG holds: a prediction is never written as 0 (= "no depth")
MIN_PNG_DEPTH = 1.0 / DEPTH_SCALE


class DepthPngSink:
    """``ROOT/<rel_path>``: uint16 PNG, metres × 256, at the frame's size (KITTI convention).

    Depths below 1/256 m are written as 1/256 m so that every pixel stays a valid prediction;
    with ``keep_no_depth`` a depth of 0 (or less) stays 0, "no depth" (``stabilize``: pixels
    its input had no depth at). Depths beyond the 255.996 m a PNG holds are written as 65535
    and counted (``clipped_pixels``, ``clipped_maps``, ``clipped_warning``); a map mostly
    beyond is refused (``write_depth_png``).
    """

    def __init__(self, root: str | os.PathLike, keep_no_depth: bool = False) -> None:
        self.root = Path(root)
        self.keep_no_depth = keep_no_depth
        self.clipped_pixels = self.clipped_maps = 0

    def begin(self, job: StreamJob) -> None:
        pass

    def write(self, result: FrameResult) -> None:
        depth = np.maximum(result.depth, MIN_PNG_DEPTH)
        if self.keep_no_depth:  # NaN is no "<= 0": it stays NaN, and is refused
            depth = np.where(result.depth <= 0, np.float32(0), depth)
        beyond = write_depth_png(self.root / result.rel_path, depth)
        if beyond:
            self.clipped_pixels += beyond
            self.clipped_maps += 1

    def clipped_warning(self) -> str | None:
        """What was clipped, in words (None when nothing was)."""
        if not self.clipped_pixels:
            return None
        return (
            f"{self.clipped_pixels:,} pixel(s) in {self.clipped_maps} depth map(s) lay beyond "
            f"{MAX_DEPTH_PNG:.3f} m, the most a depth PNG holds, and were written as "
            f"{MAX_DEPTH_PNG:.3f} m (65535)"
        )

    def end(self, job: StreamJob, completed: bool) -> None:
        pass


class NpySink:
    """``ROOT/<rel_path>.npy``: the float32 depth in metres, unquantised."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    def begin(self, job: StreamJob) -> None:
        pass

    def write(self, result: FrameResult) -> None:
        buf = io.BytesIO()
        np.save(buf, np.asarray(result.depth, dtype=np.float32), allow_pickle=False)
        write_bytes((self.root / result.rel_path).with_suffix(".npy"), buf.getvalue())

    def end(self, job: StreamJob, completed: bool) -> None:
        pass


def pad_even(frame: np.ndarray) -> np.ndarray:
    """Pad (edge) an H×W×3 frame to even width and height, as H.264 needs."""
    h, w = frame.shape[:2]
    if h % 2 or w % 2:
        frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return np.ascontiguousarray(frame)


def side_by_side(rgb: np.ndarray, coloured: np.ndarray) -> np.ndarray:
    """Input | colourised depth, padded to even width and height for H.264."""
    return pad_even(np.concatenate([rgb, coloured], axis=1))


def check_x264_preset(preset: str) -> str:
    """``preset`` if x264 knows it. ffmpeg's default (medium) cost ~85 ms of CPU per 1280×272
    frame of noise here, veryfast 24 ms, ultrafast 7 ms: on a 2-core machine medium takes more
    than the bundled model's network, in a process whose time the stage timings do not see."""
    if preset not in X264_PRESETS:
        raise ConfigError(f"x264 preset must be one of {X264_PRESETS}, got {preset!r}")
    return preset


class H264Writer:
    """ffmpeg encoding rgb24 frames of ``width``×``height`` to H.264 at ``path``:
    ``send(bytes)`` per frame, then ``close()``. ``preset`` is x264's speed/compression
    trade-off (:data:`X264_PRESETS`); ``name`` the file the messages name (the final path of a
    temporary ``path``).

    The command is imageio-ffmpeg's ``write_frames`` one for these settings (its ffmpeg
    binary, ``-crf`` from ``quality``, yuv420p), run here so that ffmpeg's stderr goes to a
    private log of its own, not this process's (a stream stopped by another error, a full
    disk, shows that one line alone), and its exit is checked: ``send``/``close`` raise a
    DataError quoting ffmpeg's first message (imageio-ffmpeg's writer does not check the
    exit, so a video whose trailer could not be written was renamed into place)."""

    def __init__(
        self,
        path: str | os.PathLike,
        width: int,
        height: int,
        fps: float,
        quality: float,
        preset: str = DEFAULT_X264_PRESET,
        name: str | os.PathLike | None = None,
    ) -> None:
        import imageio_ffmpeg

        check_x264_preset(preset)
        self.name = Path(name if name is not None else path)
        self._log = tempfile.TemporaryFile()
        self._message = ""  # ffmpeg's first message, read at close
        rate = str(Fraction(fps).limit_denominator())
        crf = str(int((1 - quality / 10.0) * 51))
        cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-f", "rawvideo", "-vcodec", "rawvideo"]
        cmd += ["-s", f"{width}x{height}", "-pix_fmt", "rgb24", "-r", rate, "-i", "-", "-an"]
        cmd += ["-vcodec", "libx264", "-pix_fmt", "yuv420p", "-crf", crf, "-v", "error"]
        cmd += ["-preset", preset, str(path)]
        self._process: Any = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self._log
        )

    def send(self, rgb: bytes) -> None:
        try:
            self._process.stdin.write(rgb)
        except OSError:  # ffmpeg has exited
            self.close()  # raises the error quoting ffmpeg's message where it left one
            raise self._failure("ffmpeg exited") from None

    def close(self) -> None:
        """Finish the file (idempotent); a DataError where ffmpeg failed or reported an
        error."""
        if self._process is None:
            return
        process, self._process = self._process, None
        try:
            process.stdin.close()
        except OSError:  # ffmpeg is gone already: its exit and log say why
            pass
        code = process.wait()
        self._log.seek(0)
        lines = [ln.strip() for ln in self._log.read().decode(errors="replace").splitlines()]
        self._log.close()
        self._message = next((ln for ln in lines if ln), "")
        if self._message or code != 0:
            raise self._failure(f"exit status {code}")

    def _failure(self, fallback: str = "") -> DataError:
        message = self._message or fallback
        message = re.sub(r"^\[[^]]* @ 0x[0-9a-f]+\] ", "", message)  # ffmpeg's "[mp4 @ 0x..] "
        return DataError(f"{self.name}: writing the video failed (ffmpeg: {message})")


class VideoSink:
    """A colourised side-by-side H.264 video (input | depth), streamed through ffmpeg.

    ``path`` is a file or a callable ``job -> path`` (one video per sequence). The video is
    written to a temporary file and renamed into place when the sequence completes; an
    aborted sequence leaves no video.
    """

    def __init__(
        self,
        path: str | os.PathLike | Callable[[StreamJob], Path],
        fps: float = 10.0,
        quality: float = 7.0,
        colouriser: DepthColouriser | None = None,
        preset: str = DEFAULT_X264_PRESET,
    ) -> None:
        self.path = path
        self.fps = fps
        self.quality = quality
        self.preset = check_x264_preset(preset)  # refused here, before any frame is streamed
        self.colouriser = colouriser or DepthColouriser()
        self._writer: Any = None
        self._target: Any = None
        self._size: tuple[int, int] | None = None
        self.frames = 0

    def target(self, job: StreamJob) -> Path:
        return Path(self.path(job) if callable(self.path) else self.path)

    def begin(self, job: StreamJob) -> None:
        self.colouriser.reset()
        self._job_fps = job.fps or self.fps
        self._name = self.target(job)
        self._target = atomic_path(self._name, suffix=".mp4")
        self._tmp = self._target.__enter__()
        self._writer = None
        self._size = None
        self.frames = 0

    def _open(self, width: int, height: int) -> None:
        self._writer = H264Writer(
            self._tmp, width, height, self._job_fps, self.quality, self.preset, self._name
        )
        self._size = (width, height)

    def write(self, result: FrameResult) -> None:
        frame = side_by_side(result.rgb, self.colouriser(result.depth))
        h, w = frame.shape[:2]
        if self._writer is None:
            self._open(w, h)
        elif self._size != (w, h):
            raise DataError(
                f"{result.job.key}: frame size changed within the video "
                f"({self._size[0]}x{self._size[1]} then {w}x{h})"
            )
        self._writer.send(frame.tobytes())
        self.frames += 1

    def end(self, job: StreamJob, completed: bool) -> None:
        writer, target = self._writer, self._target
        self._writer = self._target = None
        if target is None:
            return
        error: BaseException | None = None
        try:
            if writer is not None:
                writer.close()
        except Exception as exc:  # ffmpeg failed to finalise the file (a DataError saying so)
            error = exc
        if completed and error is None and self.frames:
            target.__exit__(None, None, None)
            return
        aborted = error or RuntimeError("stream aborted")
        target.__exit__(type(aborted), aborted, None)  # removes the temporary file
        if completed and error is not None:
            if isinstance(error, DataError):
                raise error
            raise DataError(f"{self.target(job)}: writing the video failed ({error})") from None


def write_summary(path: str | os.PathLike, summary: dict[str, Any]) -> None:
    """``summary.json``, atomically, with sorted keys and a trailing newline."""
    write_text(path, json.dumps(summary, indent=2, sort_keys=True, default=str) + "\n")
