"""Constant-memory streaming inference: frame → backward flow → ``model.step`` → depth → sinks.

The only things carried from one frame to the next are the previous frame (as read, for the
flow, and as the model-size tensor) and the hidden state: memory does not grow with the length
of the stream. Per frame:

1. backward flow of the frame into the previous one at the frame's own size (DIS ``medium`` by
   default, the authors' choice); none for the first frame of a sequence (zero flow, the frame
   is its own previous one, zero state — as in training);
2. frame and flow resized (area) to the model size, flow vectors rescaled (the authors'
   test-time protocol, NOTES.md); without a model size the frame's own size is used (the
   network pads to a multiple of 4 internally);
3. ``model.step`` under ``torch.inference_mode()``, optionally in bfloat16 autocast with
   channels-last weights; the state is carried in float32;
4. depth resized (bilinear) back to the frame's size and clamped to at least ``min_depth``
   (the network regresses metres with a linear head, so a raw value can be ≤ 0).

``DepthStreamer`` does one frame at a time; ``stream(streamer, job, sinks)`` runs a whole
sequence through it into sinks (``flowgru.infer.sinks``) and returns its timings.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
import torch

from flowgru.data.clips import resize_for_model, resize_prediction
from flowgru.errors import ConfigError, DataError
from flowgru.flow.backends import FlowBackend, get_backend

PRECISIONS = ("fp32", "bf16")


def parse_size(text: str | None) -> tuple[int, int] | None:
    """``"960x320"`` → (960, 320) (width, height); ``None``/``""``/``"input"`` → None."""
    if text is None or str(text).strip().lower() in ("", "input", "native", "none"):
        return None
    parts = str(text).lower().replace("×", "x").split("x")
    try:
        width, height = (int(p) for p in parts)
    except ValueError:
        raise ConfigError(f"size must be WIDTHxHEIGHT (e.g. 960x320), got {text!r}") from None
    if width < 4 or height < 4:
        raise ConfigError(f"size must be at least 4x4, got {text!r}")
    return width, height


def resolve_device(name: str | None) -> torch.device:
    """``auto`` (CUDA when available), ``cpu``, ``cuda`` or ``cuda:N``."""
    name = (name or "auto").lower()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r} requested but CUDA is not available")
    try:
        return torch.device(name)
    except RuntimeError:
        raise ConfigError(f"unknown device {name!r}; use cpu, cuda or auto") from None


# -- test-time resizing: the authors' protocol, ``flowgru.data.clips`` --------------------
def to_model_size(
    rgb: np.ndarray, flow: np.ndarray | None, width: int, height: int
) -> tuple[np.ndarray, np.ndarray | None]:
    """Frame and flow area-resized to ``width``×``height``, flow vectors rescaled; unchanged
    when the size already matches."""
    if rgb.shape[:2] == (height, width):
        return rgb, flow
    return resize_for_model(rgb, flow, height=height, width=width)


def to_frame_size(depth: np.ndarray, width: int, height: int) -> np.ndarray:
    """Depth resized (bilinear) back to the frame's size; unchanged when it matches."""
    if depth.shape[:2] == (height, width):
        return depth
    return resize_prediction(depth, height, width)


@dataclass
class StageTimes:
    """Accumulated wall-clock seconds per stage (scalars only: nothing grows per frame)."""

    frames: int = 0
    read_s: float = 0.0
    flow_s: float = 0.0
    network_s: float = 0.0
    write_s: float = 0.0

    def add(self, other: StageTimes) -> None:
        self.frames += other.frames
        self.read_s += other.read_s
        self.flow_s += other.flow_s
        self.network_s += other.network_s
        self.write_s += other.write_s

    def ms_per_frame(self, stage: str) -> float | None:
        if not self.frames:
            return None
        return 1000.0 * getattr(self, f"{stage}_s") / self.frames


class DepthStreamer:
    """Depth for a stream of frames, one frame at a time, carrying the FlowGRU state.

    Args:
        model: a FlowGRU (moved to ``device`` and put in eval mode; with ``channels_last``
            its weights are converted to the channels-last memory format in place).
        flow: a flow backend name (``dis``, ``farneback``) or a ``FlowBackend`` instance.
        flow_params: parameters of a named backend (``{"preset": "fast"}``).
        size: (width, height) the model runs at; ``None`` = each frame's own size.
        precision: ``fp32`` or ``bf16`` (autocast; the state stays float32).
        device: a torch device or name (``auto``, ``cpu``, ``cuda``).
        channels_last: channels-last memory format; default: on for ``bf16``.
        min_depth: lower clamp of the output depth, metres.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        flow: str | FlowBackend = "dis",
        flow_params: dict[str, Any] | None = None,
        size: tuple[int, int] | None = None,
        precision: str = "fp32",
        device: str | torch.device | None = "cpu",
        channels_last: bool | None = None,
        min_depth: float = 1e-3,
    ) -> None:
        if precision not in PRECISIONS:
            raise ConfigError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        self.device = device if isinstance(device, torch.device) else resolve_device(device)
        self.precision = precision
        self.channels_last = (precision == "bf16") if channels_last is None else channels_last
        self.size = size
        self.min_depth = float(min_depth)
        self.backend = get_backend(flow, **(flow_params or {})) if isinstance(flow, str) else flow
        if not getattr(self.backend, "needs_images", True):
            raise ConfigError(
                f"flow backend {self.backend.name!r} reads files; streaming needs a backend that "
                "computes flow from the frames (dis, farneback)"
            )
        self.model = model.to(self.device).eval()
        if self.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.times = StageTimes()
        self.cuts: Any = None  # a flowgru.infer.cuts.Cuts: resets the state at shot cuts
        self.reset()

    # -- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        """Start a new sequence: forget the previous frame and the hidden state."""
        self._prev_rgb: np.ndarray | None = None
        self._prev_frame: torch.Tensor | None = None
        self._state: torch.Tensor | None = None
        self._index = 0

    @property
    def state(self) -> torch.Tensor | None:
        return self._state

    def model_size(self, frame_size: tuple[int, int]) -> tuple[int, int]:
        """(width, height) the model runs at for a frame of (height, width)."""
        return self.size if self.size is not None else (frame_size[1], frame_size[0])

    # -- one frame ------------------------------------------------------------------------
    def _tensor(self, array: np.ndarray, scale: float | None) -> torch.Tensor:
        t = torch.from_numpy(np.ascontiguousarray(array)).to(self.device, non_blocking=True)
        t = t.permute(2, 0, 1).unsqueeze(0).float()
        if scale is not None:
            t = t * scale
        if self.channels_last:
            t = t.contiguous(memory_format=torch.channels_last)
        return t

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def _autocast(self):
        if self.precision == "bf16":
            return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def step(self, rgb: np.ndarray) -> np.ndarray:
        """Depth (H×W float32 metres, ≥ ``min_depth``) of the next frame (H×W×3 uint8 RGB)."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise DataError(f"frames must be H×W×3 uint8 RGB, got {rgb.dtype} {rgb.shape}")
        h, w = rgb.shape[:2]
        if self._prev_rgb is not None and self._prev_rgb.shape != rgb.shape:
            ph, pw = self._prev_rgb.shape[:2]
            raise DataError(f"frame size changed within a sequence: {pw}x{ph} then {w}x{h}")
        mw, mh = self.model_size((h, w))

        t0 = time.perf_counter()
        flow = None if self._prev_rgb is None else self.backend(self._prev_rgb, rgb)
        if flow is not None and self.cuts is not None:
            if self.cuts.check(self._index, self._prev_rgb, rgb, flow):  # a new shot
                flow, self._prev_frame, self._state = None, None, None
        self._index += 1
        t1 = time.perf_counter()

        small, flow = to_model_size(rgb, flow, mw, mh)
        frame = self._tensor(small, 1.0 / 255.0)
        flow_t = None if flow is None else self._tensor(flow, None)
        with torch.inference_mode(), self._autocast():
            depth, state, _ = self.model.step(frame, self._prev_frame, flow_t, self._state)
        state = state.float()
        depth = depth.float()[0, 0].clamp_min(self.min_depth).cpu().numpy()
        self._sync()
        t2 = time.perf_counter()

        self._prev_rgb, self._prev_frame, self._state = rgb, frame, state
        self.times.frames += 1
        self.times.flow_s += t1 - t0
        self.times.network_s += t2 - t1
        return np.ascontiguousarray(to_frame_size(depth, w, h), dtype=np.float32)

    __call__ = step


# -- sequences and sinks --------------------------------------------------------------------
@dataclass
class StreamJob:
    """One sequence to stream: frames (lazy) and where each frame's outputs go.

    ``frames`` is a callable returning a fresh iterator of H×W×3 uint8 RGB frames;
    ``rel_path(i)`` is the output path of frame ``i`` (0-based) relative to the output root,
    with ``.png`` (sinks swap the suffix); ``count`` the number of frames where known.
    """

    key: str
    frames: Callable[[], Iterable[np.ndarray]]
    rel_path: Callable[[int], Path]
    count: int | None = None
    fps: float | None = None
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class FrameResult:
    job: StreamJob
    index: int
    rgb: np.ndarray
    depth: np.ndarray

    @property
    def rel_path(self) -> Path:
        return self.job.rel_path(self.index)


class Sink(Protocol):
    def begin(self, job: StreamJob) -> None: ...

    def write(self, result: FrameResult) -> None: ...

    def end(self, job: StreamJob, completed: bool) -> None: ...


def stream(
    streamer: DepthStreamer,
    job: StreamJob,
    sinks: Sequence[Sink] = (),
    progress: Any = None,
    on_frame: Callable[[int], None] | None = None,
) -> StageTimes:
    """Run one sequence through ``streamer`` (state reset first) into ``sinks``.

    ``progress``: an object with ``update(n)`` (a tqdm bar); ``on_frame(i)`` is called after
    each frame (benchmarks hook memory probes there). Sinks see ``end(completed=False)`` when
    the stream fails or is interrupted, so they can discard partial files. Returns the timings
    of this sequence (also accumulated in ``streamer.times``).
    """
    streamer.reset()
    before = StageTimes(**vars(streamer.times))
    times = StageTimes()
    for sink in sinks:
        sink.begin(job)
    completed = False
    try:
        frames: Iterator[np.ndarray] = iter(job.frames())
        index = 0
        while True:
            t0 = time.perf_counter()
            try:
                rgb = next(frames)
            except StopIteration:
                break
            times.read_s += time.perf_counter() - t0
            depth = streamer.step(rgb)
            t1 = time.perf_counter()
            result = FrameResult(job, index, rgb, depth)
            for sink in sinks:
                sink.write(result)
            times.write_s += time.perf_counter() - t1
            del result, depth
            index += 1
            if progress is not None:
                progress.update(1)
            if on_frame is not None:
                on_frame(index)
        if index == 0:
            raise DataError(f"{job.key}: the input holds no frames")
        completed = True
    finally:
        for sink in sinks:
            sink.end(job, completed)
        streamer.reset()
    times.frames = streamer.times.frames - before.frames
    times.flow_s = streamer.times.flow_s - before.flow_s
    times.network_s = streamer.times.network_s - before.network_s
    streamer.times.read_s += times.read_s
    streamer.times.write_s += times.write_s
    return times


def synthetic_frames(
    count: int, width: int, height: int, seed: int = 0, speed: float = 2.0
) -> Iterator[np.ndarray]:
    """A camera panning over a random texture: ``count`` H×W×3 uint8 frames, made on the fly.

    For benchmarks and tests: deterministic, constant memory (one texture, one frame at a time).
    """
    rng = np.random.default_rng(seed)
    big_h, big_w = height + 64, width * 3
    noise = rng.random((big_h // 8 + 1, big_w // 8 + 1, 3), dtype=np.float32)
    texture = cv2.resize(noise, (big_w, big_h), interpolation=cv2.INTER_CUBIC)
    texture = (np.clip(texture, 0, 1) * 255).astype(np.uint8)
    span = big_w - width
    for i in range(count):
        pos = (i * speed) % (2 * span)
        x = int(pos if pos <= span else 2 * span - pos)
        y = int(16 + 8 * np.sin(i / 25.0))
        yield np.ascontiguousarray(texture[y : y + height, x : x + width])
