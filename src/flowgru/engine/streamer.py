"""One frame at a time through the network: ``DepthStreamer`` (frame → backward flow →
``model.step`` → depth), the precision it runs in and the test-time resizing.

The only things carried from one frame to the next are the previous frame (as read, for the
flow, and as the model-size tensor), its standardised copy and the hidden state: memory does
not grow with the length of the stream. Per frame:

1. backward flow of the frame into the previous one at the frame's own size (DIS ``medium`` by
   default, the authors' choice); none for the first frame of a sequence (zero flow, the frame
   is its own previous one, zero state — as in training);
2. frame and flow resized (area) to the model size, flow vectors rescaled (the authors'
   test-time protocol, docs/release.md, section 6); without a model size the frame's own
   size is used (the network pads to a multiple of 4 internally);
3. ``model.step`` under ``torch.inference_mode()``, optionally in bfloat16 autocast, with
   channels-last weights and inputs; the state is carried in float32 (in bf16 on a copy whose
   conv weights are cast once, with conv + ReLU fused: ``flowgru.fast.fuse``, the same
   numbers). The inputs are checked (shapes, NaN/Inf) on the first frame of each sequence
   only: later frames come from the same source at the same size, and the per-step host
   checks cost ~9 % of a small model's step;
4. depth resized (bilinear) back to the frame's size and clamped to at least ``min_depth``
   (the network regresses metres with a linear head, so a raw value can be ≤ 0).

Steps 1-2 are ``DepthStreamer.prepare``, 3-4 ``DepthStreamer.infer``; ``step`` does both.
Whole sequences into sinks: :func:`flowgru.engine.stream.stream`.

Backends of the network stage: ``eager`` (the module, or its fused bf16 copy), ``jit``
(``torch.jit.trace`` of one step per input size, frozen and optimised for inference: oneDNN
fuses conv + ReLU and prepacks the weights), ``compile`` (``torch.compile`` with inductor
weight freezing; a long first-frame warm-up). ``flowgru bench`` measures which wins; see
docs/performance.md.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from flowgru.choices import BACKENDS, PRECISION_CHOICES
from flowgru.data.clips import resize_for_model, resize_prediction
from flowgru.errors import ConfigError, DataError
from flowgru.fast import capability, streaming_copy
from flowgru.fast.network import FastFlowGRU
from flowgru.flow.backends import FlowBackend, get_backend
from flowgru.model.network import StepGraph


def resolve_device(name: str | None) -> torch.device:
    """``auto`` (CUDA when available), ``cpu``, ``cuda`` or ``cuda:N``."""
    return resolve_device_with_reason(name)[0]


def resolve_device_with_reason(name: str | torch.device | None) -> tuple[torch.device, str]:
    """(:func:`resolve_device`, why: what ``auto`` chose and why, or ``"requested"``)."""
    if isinstance(name, torch.device):
        return name, "requested"
    name = (name or "auto").lower()
    if name == "auto":
        return capability.auto_device()
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"unknown device {name!r}; use cpu, cuda, cuda:N or auto") from None
    if device.type == "cuda":
        gpus = capability.cuda_devices()
        if not gpus:
            raise ConfigError(
                f"device {name!r} requested but {capability.cuda_unavailable_reason()}"
            )
        if device.index is not None and device.index >= len(gpus):
            raise ConfigError(
                f"device {name!r} requested but only {len(gpus)} CUDA device"
                f"{'s are' if len(gpus) != 1 else ' is'} visible (cuda:0"
                f"{f'..cuda:{len(gpus) - 1}' if len(gpus) > 1 else ''})"
            )
    elif device.type != "cpu":
        raise ConfigError(f"unknown device {name!r}; use cpu, cuda, cuda:N or auto")
    return device, "requested"


def configure_cuda(device: torch.device, precision: str, tf32: bool | None = None) -> bool:
    """The process-wide CUDA settings of a stream on ``device``: TF32 explicitly
    (:func:`flowgru.fast.capability.tf32_default` unless ``tf32`` says), and cuDNN's autotuner on
    (a stream's frames keep one size: each new size is tuned once). Returns whether fp32 work
    runs as TF32 there (False on the CPU)."""
    if device.type != "cuda":
        return False
    capability.set_tf32(capability.tf32_default(precision) if tf32 is None else tf32)
    torch.backends.cudnn.benchmark = True
    return capability.tf32_in_use(device)


# -- precision -------------------------------------------------------------------------------
def resolve_precision(precision: str, device: torch.device) -> str:
    """The precision a stream runs in: ``auto`` as :func:`flowgru.fast.capability.choose_precision`
    picks it (bf16 where it is fast, else fp32; never int8), the others as named. A precision
    this machine cannot run (:func:`flowgru.fast.capability.precision_refusal`) raises a one-line
    ``ConfigError`` naming what it lacks and what to use instead."""
    return resolve_precision_with_reason(precision, device)[0]


def resolve_precision_with_reason(precision: str, device: torch.device) -> tuple[str, str]:
    """(:func:`resolve_precision`, why: the reason ``auto`` gave, or ``"requested"``)."""
    if precision not in PRECISION_CHOICES:
        raise ConfigError(f"precision must be one of {PRECISION_CHOICES}, got {precision!r}")
    if precision == "auto":
        choice = capability.choose_precision(device)
        return choice.precision, choice.reason
    refusal = capability.precision_refusal(precision, device)
    if refusal is not None:
        raise ConfigError(refusal)
    if precision == "bf16" and device.type == "cpu" and not capability.fast_bf16():
        return precision, "requested; bf16 is emulated on this CPU, slower than fp32"
    return precision, "requested"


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
    """Accumulated wall-clock seconds per stage (scalars only: nothing grows per frame).

    ``wall_s`` is the elapsed time of whole sequences; with overlapped stages it is less than
    the sum of the stages.
    """

    frames: int = 0
    read_s: float = 0.0
    flow_s: float = 0.0
    network_s: float = 0.0
    write_s: float = 0.0
    wall_s: float = 0.0
    network_threads: int = 0  # torch threads of the network at the end (flowgru.fast.cores)
    stages_gated: bool = False  # the overlapped stages took turns at the end (fast.cores)

    def add(self, other: StageTimes) -> None:
        self.frames += other.frames
        self.read_s += other.read_s
        self.flow_s += other.flow_s
        self.network_s += other.network_s
        self.write_s += other.write_s
        self.wall_s += other.wall_s
        self.network_threads = other.network_threads or self.network_threads
        self.stages_gated = other.stages_gated

    def ms_per_frame(self, stage: str) -> float | None:
        if not self.frames:
            return None
        return 1000.0 * getattr(self, f"{stage}_s") / self.frames

    @property
    def fps(self) -> float | None:
        """Frames per second of wall time (end to end)."""
        return self.frames / self.wall_s if self.frames and self.wall_s > 0 else None


@dataclass
class Prepared:
    """A frame ready for the network: as read, at the model size, with its flow (or None)."""

    rgb: np.ndarray
    small: np.ndarray
    flow: np.ndarray | None
    cut: bool = False  # a shot cut before this frame: infer starts from a zero state


class DepthStreamer:
    """Depth for a stream of frames, one frame at a time, carrying the FlowGRU state.

    Args:
        model: a FlowGRU (moved to ``device`` and put in eval mode; with ``channels_last``
            its weights are converted to the channels-last memory format in place). The
            eager step runs ``self.net``, the inference copy for the precision made here
            (:func:`flowgru.fast.streaming_copy`; the same outputs): build a new streamer
            after changing the model's weights.
        flow: a flow backend name (``dis``, ``farneback``), a ``FlowBackend`` instance, or
            ``None`` when every frame comes with its backward flow (``prepare(rgb, flow)``;
            a job's frames are then ``(rgb, flow)`` pairs, flow ``None`` for the first).
        flow_params: parameters of a named backend (``{"preset": "fast"}``).
        size: (width, height) the model runs at; ``None`` = each frame's own size.
        precision: ``fp32``, ``bf16`` (autocast; the state stays float32), ``int8`` (an
            AMX-INT8 encoder calibrated on a synthetic drive, the rest bf16; CPU) or ``auto``
            (:func:`resolve_precision`); ``self.precision`` holds the resolved one.
        device: a torch device or name (``auto``, ``cpu``, ``cuda``, ``cuda:N``);
            ``self.device_reason`` says what ``auto`` chose and why.
        channels_last: channels-last memory format (default on: faster for every width and
            precision on CPU, where oneDNN's convolutions are NHWC-native).
        min_depth: lower clamp of the output depth, metres.
        backend: ``eager``, ``jit`` or ``compile`` (module docstring).
        tf32: on CUDA, fp32 convs and matmuls as TF32 (``None``: only for bf16; fp32 stays
            IEEE fp32); ``self.tf32`` says whether fp32 work runs as TF32. The setting, and
            cuDNN's autotuner (on for CUDA streams), are process-wide: ``tf32="keep"``
            leaves both as the caller set them (the trainer's validation).
    """

    def __init__(
        self,
        model: torch.nn.Module,
        flow: str | FlowBackend | None = "dis",
        flow_params: dict[str, Any] | None = None,
        size: tuple[int, int] | None = None,
        precision: str = "fp32",
        device: str | torch.device | None = "cpu",
        channels_last: bool | None = None,
        min_depth: float = 1e-3,
        backend: str = "eager",
        tf32: bool | str | None = None,
    ) -> None:
        if precision not in PRECISION_CHOICES:
            raise ConfigError(f"precision must be one of {PRECISION_CHOICES}, got {precision!r}")
        if backend not in BACKENDS:
            raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if precision == "int8" and backend != "eager":  # said before what the CPU lacks
            raise ConfigError(f"precision int8 runs on the eager backend, not {backend!r}")
        self.device, self.device_reason = resolve_device_with_reason(device)
        self.precision, self.precision_reason = resolve_precision_with_reason(
            precision, self.device
        )
        if tf32 == "keep":
            self.tf32 = self.device.type == "cuda" and capability.tf32_in_use(self.device)
        else:
            self.tf32 = configure_cuda(self.device, self.precision, tf32)
        self.channels_last = True if channels_last is None else bool(channels_last)
        self.backend_name = backend
        self.size = size
        self.min_depth = float(min_depth)
        self.backend = get_backend(flow, **(flow_params or {})) if isinstance(flow, str) else flow
        if self.backend is not None and not getattr(self.backend, "needs_images", True):
            raise ConfigError(
                f"flow backend {self.backend.name!r} reads files; streaming needs a backend that "
                "computes flow from the frames (dis, farneback)"
            )
        self.model = model.to(self.device).eval()
        if self.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        # what the eager step runs: the inference copy of the model for this precision (the
        # same numbers, flowgru.fast); the jit and compile backends trace the model itself
        self.net = streaming_copy(self.model, self.precision) if backend == "eager" else None
        self._graphs: dict[tuple, Callable] = {}
        self._frame_buffers: list[torch.Tensor | None] = [None, None]
        self._flow_buffer: torch.Tensor | None = None
        self.times = StageTimes()
        self.reset()

    # -- state ----------------------------------------------------------------------------
    def reset(self, cuts: Any = None) -> None:
        """Start a new sequence: forget the previous frame and the hidden state. ``cuts``: the
        sequence's shot-cut policy (a :class:`flowgru.engine.cuts.Cuts`, begun for it), which
        resets the state at each cut; ``None``: no cuts."""
        self._cuts = cuts
        self._prev_rgb: np.ndarray | None = None
        self._prev_frame: torch.Tensor | None = None
        self._prev_standardised: torch.Tensor | None = None  # of _prev_frame, eager only
        self._state: torch.Tensor | None = None
        self._flip = 0
        self._index = 0

    @property
    def state(self) -> torch.Tensor | None:
        return self._state

    def model_size(self, frame_size: tuple[int, int]) -> tuple[int, int]:
        """(width, height) the model runs at for a frame of (height, width)."""
        return self.size if self.size is not None else (frame_size[1], frame_size[0])

    # -- tensors --------------------------------------------------------------------------
    def _empty(self, channels: int, height: int, width: int) -> torch.Tensor:
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        t = torch.empty(1, channels, height, width, device=self.device)
        return t.contiguous(memory_format=fmt)

    def _into(self, buffer: torch.Tensor | None, array: np.ndarray) -> torch.Tensor:
        """``array`` (H×W×C) into a reused 1×C×H×W float32 buffer (reallocated on a new size)."""
        h, w, c = array.shape
        if buffer is None or tuple(buffer.shape) != (1, c, h, w):
            buffer = self._empty(c, h, w)
        source = torch.from_numpy(np.ascontiguousarray(array)).permute(2, 0, 1).unsqueeze(0)
        buffer.copy_(source, non_blocking=self.device.type == "cuda")
        return buffer

    def _zeros_like_flow(self, frame: torch.Tensor) -> torch.Tensor:
        n, _, h, w = frame.shape
        buffer = self._flow_buffer
        if buffer is None or tuple(buffer.shape) != (n, 2, h, w):
            buffer = self._empty(2, h, w)
        return buffer.zero_()

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def _autocast(self):
        if self.precision in ("bf16", "int8"):  # int8: the rest of the network in bf16
            return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _graph(self, frame: torch.Tensor) -> Callable:
        """The step function of the backend for inputs shaped like ``frame`` (cached)."""
        key = tuple(frame.shape)
        graph = self._graphs.get(key)
        if graph is not None:
            return graph
        module = StepGraph(self.model).eval()
        if self.backend_name == "compile":  # inductor options: weights frozen as constants
            graph = torch.compile(module, dynamic=False, options={"freezing": True})
        else:  # jit: traced for this size, frozen, oneDNN-optimised (conv + ReLU fused)
            n, _, h, w = frame.shape
            example = (
                frame,
                frame,
                self._empty(2, h, w).zero_(),
                self._empty(*self.model.state_shape(n, h, w)[1:]).zero_(),
            )
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                traced = torch.jit.trace(module, example, check_trace=False)
                graph = torch.jit.optimize_for_inference(torch.jit.freeze(traced))
        self._graphs[key] = graph
        return graph

    # -- one frame, in two stages -----------------------------------------------------------
    def prepare(self, rgb: np.ndarray, flow: np.ndarray | None = None) -> Prepared:
        """Stage 1: validate the frame, backward flow into the previous one (``flow`` when
        given: H×W×2 at the frame's size), resize both to the model size. Carries only the
        previous frame as read."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise DataError(f"frames must be H×W×3 uint8 RGB, got {rgb.dtype} {rgb.shape}")
        h, w = rgb.shape[:2]
        if self._prev_rgb is not None and self._prev_rgb.shape != rgb.shape:
            ph, pw = self._prev_rgb.shape[:2]
            raise DataError(f"frame size changed within a sequence: {pw}x{ph} then {w}x{h}")
        mw, mh = self.model_size((h, w))
        t0 = time.perf_counter()
        if self._prev_rgb is None:
            flow = None
        elif flow is None:
            if self.backend is None:
                raise DataError(f"frame {w}x{h}: no flow given and no flow backend to compute it")
            flow = self.backend(self._prev_rgb, rgb)
        elif np.shape(flow) != (h, w, 2):
            raise DataError(f"flow of shape {np.shape(flow)} for a {w}x{h} frame")
        cut = False
        if flow is not None and self._cuts is not None:
            cut = self._cuts.check(self._index, self._prev_rgb, rgb, flow)  # a new shot
            flow = None if cut else flow
        self._index += 1
        small, flow = to_model_size(rgb, flow, mw, mh)
        self.times.flow_s += time.perf_counter() - t0
        self._prev_rgb = rgb
        return Prepared(rgb, small, flow, cut)

    def infer(self, prepared: Prepared) -> np.ndarray:
        """Stage 2: the network on a prepared frame; depth at the frame's size (H×W float32
        metres, ≥ ``min_depth``). Carries the model-size previous frame and the state."""
        h, w = prepared.rgb.shape[:2]
        t1 = time.perf_counter()
        if prepared.cut:
            self._prev_frame, self._state, self._prev_standardised = None, None, None
        # two frame buffers in turn: the previous frame stays valid while the next is filled
        buffer = self._into(self._frame_buffers[self._flip], prepared.small)
        self._frame_buffers[self._flip] = buffer
        self._flip ^= 1
        frame = buffer.mul_(1.0 / 255.0)
        flow_t = None
        if prepared.flow is not None:
            flow_t = self._flow_buffer = self._into(self._flow_buffer, prepared.flow)
        first = self._state is None
        with torch.inference_mode(), self._autocast():
            if self.backend_name == "eager":
                net = self.net
                checks = getattr(net, "check_inputs", None)
                if checks is not None:  # validate once per sequence, on its first frame
                    net.check_inputs = first
                # the inference copy takes frame t−1's standardised form back (a reference
                # model, as the bit-equality tests run, standardises it again)
                reuse = {"prev_standardised": self._prev_standardised}
                reuse = reuse if isinstance(net, FastFlowGRU) else {}
                try:
                    depth, state, extras = net.step(
                        frame, self._prev_frame, flow_t, self._state, **reuse
                    )
                    self._prev_standardised = extras["standardised"]  # reused next step
                finally:
                    if checks is not None:
                        net.check_inputs = checks
            else:
                if first:  # the eager step checks the inputs and gives the same first output
                    depth, state, _ = self.model.step(frame, None, None, None)
                else:
                    if flow_t is None:  # the graph has no optional inputs
                        flow_t = self._flow_buffer = self._zeros_like_flow(frame)
                    depth, state = self._graph(frame)(frame, self._prev_frame, flow_t, self._state)
        state = state.float()
        depth = depth.float()[0, 0].clamp_min(self.min_depth).cpu().numpy()
        self._sync()
        self._prev_frame, self._state = frame, state
        out = np.ascontiguousarray(to_frame_size(depth, w, h), dtype=np.float32)
        self.times.frames += 1
        self.times.network_s += time.perf_counter() - t1
        return out

    def step(self, rgb: np.ndarray, flow: np.ndarray | None = None) -> np.ndarray:
        """Depth (H×W float32 metres, ≥ ``min_depth``) of the next frame (H×W×3 uint8 RGB)."""
        return self.infer(self.prepare(rgb, flow))

    __call__ = step
