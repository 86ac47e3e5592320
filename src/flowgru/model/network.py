"""FlowGRU (Fig. 2): two-stream encoder → flow-guided memory → decoder, with the flow refine
network supplying R_1..R_3 for the memory's warp and the photometric losses.

Frames are N×3×H×W float32 RGB in [0, 1]; flows N×2×H×W backward (frame t into t−1) in
pixels; depth N×1×H×W in metres. Any H×W works: inputs are padded (replicate, bottom/right)
to a multiple of 4 and the outputs cropped back.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F

from flowgru.errors import InputError
from flowgru.model.config import ModelConfig
from flowgru.model.decoder import Decoder
from flowgru.model.encoder import TwoStreamEncoder
from flowgru.model.layers import Conv, UpConv
from flowgru.model.memory import FlowGuidedMemory
from flowgru.model.refine import FlowRefineNet
from flowgru.ops.pyramid import halve


def standardise(frame: torch.Tensor, value_range: float = 255.0, eps: float = 1e-4) -> torch.Tensor:
    """Per-frame standardisation of ``frame · value_range`` (frames are RGB in [0, 1]):
    (I − mean) / sqrt(var + 1e-4), mean and var over all pixels and channels.

    The release standardises I in [0, 255] (``value_range=255``); with ``value_range=1`` the
    1e-4 weighs 255² times more (the form the bundled models were trained with).

    Both moments are summed row by row, then over the rows: a row's sum is one thread's work
    and the rows' sum is small enough to stay on one, so the result does not depend on the
    number of threads (one reduction over the whole frame is split between them, and its
    rounding with it). bf16 and int8 inference rely on this: their outputs are the same bytes
    whatever the thread count (``tests/fast/test_fast_path.py``; in fp32 oneDNN's output
    conv still rounds differently on 1 and 2 threads, by ~1e-5 m).
    """
    frame = frame * value_range if value_range != 1 else frame
    n, count = frame.shape[0], frame[0].numel()

    def mean(x: torch.Tensor) -> torch.Tensor:
        # each row's sum over W, taken on the N×H×W×C view: the same sums as
        # x.sum(dim=-1), split between the threads by rows (2.3x faster on 2 threads for a
        # channels-last frame, where the N×C×H view splits them worse)
        rows = x.permute(0, 2, 3, 1).sum(dim=2).transpose(1, 2)  # N×C×H
        return (rows.reshape(n, -1).sum(dim=1) / count).reshape(n, 1, 1, 1)

    centred = frame - mean(frame)
    return centred / torch.sqrt(mean(centred * centred) + eps)


@dataclass
class StepInputs:
    """One step's inputs as :meth:`FlowGRU.network` takes them: padded to a multiple of 4."""

    frame: torch.Tensor
    prev_frame: torch.Tensor  # the frame itself where it is its own previous
    flow: torch.Tensor
    state: torch.Tensor
    size: tuple[int, int]  # (H, W) before padding
    self_previous: bool  # the frame is its own previous frame (first frame, release_test)


@dataclass
class Window:
    """Outputs of one truncated-BPTT window of ``FlowGRU.iter_windows``."""

    start: int
    depths: list[torch.Tensor]
    extras: list[dict] = field(default_factory=list)
    state: torch.Tensor | None = None


class FlowGRU(nn.Module):
    """The FlowGRU network of Eom, Park and Ham (IEEE T-ITS).

    Args:
        config: a :class:`ModelConfig`; keyword overrides (``width=0.25``, ``memory="none"``)
            are applied on top of it.
    """

    def __init__(self, config: ModelConfig | None = None, **overrides) -> None:
        super().__init__()
        config = config or ModelConfig()
        if overrides:
            config = config.replace(**overrides)
        self.config = config
        same = config.padding == "tf_same"
        self.encoder = TwoStreamEncoder(config.width, same_padding=same)
        self.refine = None
        if config.refine:
            self.refine = FlowRefineNet(
                config.width,
                same_padding=same,
                with_difference=config.refine_difference,
                rescale_refined=config.rescale_refined,
                downsample=config.downsample,
            )
        self.memory = FlowGuidedMemory(
            self.encoder.out_channels,
            config.channels(64),
            config.memory,
            confidence=config.confidence,
            epsilon=config.epsilon,
            reduce=config.confidence_reduce,
        )
        self.decoder = Decoder(
            self.memory.hidden_channels,
            self.encoder.skip_channels,
            config.width,
            config.decoder_kernel,
            config.output_kernel,
            same_padding=same,
            output_bias=config.output_bias is not None,
        )
        self.check_inputs = True
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """The release's initialisation: Glorot normal weights, zero biases, k = 0.5.

        With ``config.init == "residual"`` the convs followed by a ReLU get He-normal weights
        and the flow refine network starts as the identity on its input flow.
        """
        relu_convs = {
            id(m.conv) for m in self.modules() if isinstance(m, (Conv, UpConv)) and m.relu
        }
        for module in self.modules():
            if isinstance(module, (nn.Conv2d, nn.ConvTranspose2d)):
                if self.config.init == "residual" and id(module) in relu_convs:
                    fan_mode = "fan_out" if isinstance(module, nn.ConvTranspose2d) else "fan_in"
                    nn.init.kaiming_normal_(module.weight, mode=fan_mode, nonlinearity="relu")
                else:
                    nn.init.xavier_normal_(module.weight)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
        with torch.no_grad():
            self.encoder.k.fill_(0.5)
            if self.config.init == "residual" and self.refine is not None:
                self.refine.start_as_identity()
            if self.config.output_bias is not None:
                self.decoder.output.bias.fill_(self.config.output_bias)

    # -- helpers ---------------------------------------------------------------------------
    def downsample(self, x: torch.Tensor) -> torch.Tensor:
        """Halve a map the way ``config.downsample`` says (``flowgru.ops.pyramid.halve``)."""
        return halve(x, self.config.downsample)

    def state_shape(self, batch: int, height: int, width: int) -> tuple[int, int, int, int]:
        return (batch, self.memory.hidden_channels, -(-height // 4), -(-width // 4))

    def init_state(
        self,
        batch: int,
        height: int,
        width: int,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """Zero hidden state for frames of ``height``×``width`` (at 1/4 resolution)."""
        for name, value in (("batch", batch), ("height", height), ("width", width)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise InputError(f"init_state: {name} must be a positive integer, got {value!r}")
        device = device if device is not None else next(self.parameters()).device
        return torch.zeros(self.state_shape(batch, height, width), device=device, dtype=dtype)

    def _validate(self, frame, prev_frame, flow, state, finite: bool) -> None:
        named = (("frame", frame), ("prev_frame", prev_frame), ("flow", flow), ("state", state))
        for name, tensor in named:
            if tensor is not None and not isinstance(tensor, torch.Tensor):
                raise InputError(f"{name} must be a torch.Tensor, got {type(tensor).__name__}")
        if frame.dim() != 4 or frame.shape[1] != 3 or min(frame.shape) < 1:
            raise InputError(f"frame must be N×3×H×W (RGB in [0, 1]), got {tuple(frame.shape)}")
        n, _, h, w = frame.shape
        weights = next(self.parameters())
        device = weights.device
        checks = [("frame", frame, 3), ("prev_frame", prev_frame, 3), ("flow", flow, 2)]
        for name, tensor, channels in checks:
            if tensor is None:
                continue
            if tensor.shape != (n, channels, h, w):
                raise InputError(
                    f"{name} must be {n}×{channels}×{h}×{w} to match the frame, got "
                    f"{tuple(tensor.shape)}"
                )
            if tensor.device != device:
                raise InputError(f"{name} is on {tensor.device}, the model on {device}")
            if not tensor.is_floating_point():
                raise InputError(f"{name} must be a floating-point tensor, got {tensor.dtype}")
            if tensor.dtype == torch.float64 != weights.dtype:  # conv: "Input type (double)..."
                raise InputError(
                    f"{name} is float64, the model's weights {weights.dtype}: .float()"
                )
            if finite and not bool(torch.isfinite(tensor).all()):  # a host sync
                raise InputError(f"{name} contains NaN or Inf values")
        if state is not None and tuple(state.shape) != self.state_shape(n, h, w):
            raise InputError(
                f"state must be {self.state_shape(n, h, w)} for {h}×{w} frames "
                f"(width {self.config.width}), got {tuple(state.shape)}"
            )

    # -- one time step ---------------------------------------------------------------------
    def step(
        self,
        frame: torch.Tensor,
        prev_frame: torch.Tensor | None = None,
        flow: torch.Tensor | None = None,
        state: torch.Tensor | None = None,
        *,
        check_finite: bool | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """Predict depth for frame t and carry the memory.

        Args:
            frame: I^t, N×3×H×W RGB in [0, 1].
            prev_frame: I^{t−1}; ``None`` for the first frame (the frame is its own previous).
                The ``release_test`` recurrence ignores it (see below).
            flow: O^t, backward flow N×2×H×W in pixels; ``None`` means zero flow.
            state: what the previous step returned; ``None`` means zeros.
            check_finite: look for NaN/Inf in the inputs (``None``: ``self.check_inputs``).
                The look reads a value back from the device, a host sync per input: the
                trainer checks each batch on the CPU once and steps with it off, the
                streamer checks a sequence's first frame, traced and compiled graphs never.

        Returns:
            ``(depth, state, extras)``: depth N×1×H×W in metres (the raw regression), the
            state to pass to the next step, and ``extras`` with ``flows`` [R1, R2, R3],
            ``confidence`` M^t (1/4), ``hidden`` h^t (the state the depth is decoded from),
            ``aligned`` M^t ⊙ W(·; R3^t), the RGB pyramids ``images``/``prev_images``, and
            ``standardised``, the standardised frame t as the step used it (padded to a
            multiple of 4).

        ``config.recurrence`` decides what is carried:

        - ``paper`` / ``release_train``: h̄ = M ⊙ W(h^{t−1}; R3) (eq. 1), h^t = GRU(x^t, h̄)
          (eqs. 2-5); returns h^t as the state.
        - ``release_test``: the release's test-time pairing. The "previous" inputs are the
          frame itself and its own flow, so h̄ = GRU(x^t, c) with c the carried state,
          a = M ⊙ W(h̄; R3) with M comparing the frame with itself warped, h^t = GRU(x^t, a);
          returns a as the state.
        """
        inputs = self.padded_inputs(frame, prev_frame, flow, state, check_finite)
        std = standardise(inputs.frame, self.config.standardise_range)
        if inputs.self_previous:
            prev_std = std
        else:
            prev_std = standardise(inputs.prev_frame, self.config.standardise_range)
        return self.network(inputs, std, prev_std)

    def padded_inputs(
        self,
        frame: torch.Tensor,
        prev_frame: torch.Tensor | None,
        flow: torch.Tensor | None,
        state: torch.Tensor | None,
        check_finite: bool | None = None,
    ) -> StepInputs:
        """The step's inputs validated, with their defaults (zero flow and state, the frame as
        its own previous) and padded (replicate, bottom/right) to a multiple of 4."""
        finite = self.check_inputs if check_finite is None else check_finite
        self._validate(frame, prev_frame, flow, state, finite)
        n, _, h, w = frame.shape
        self_previous = (
            prev_frame is None or self.config.recurrence == "release_test" or prev_frame is frame
        )
        if flow is None:
            flow = frame.new_zeros(n, 2, h, w)
        pad_h, pad_w = (-h) % 4, (-w) % 4
        if pad_h or pad_w:
            pad = (0, pad_w, 0, pad_h)
            frame, flow = (F.pad(t, pad, mode="replicate") for t in (frame, flow))
            if not self_previous:
                prev_frame = F.pad(prev_frame, pad, mode="replicate")
        if self_previous:  # the frame is its own previous: padded and standardised once
            prev_frame = frame
        if state is None:
            state = self.init_state(n, h, w, frame.device, frame.dtype)
        return StepInputs(frame, prev_frame, flow, state, (h, w), self_previous)

    def network(
        self, inputs: StepInputs, std: torch.Tensor, prev_std: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """Fig. 2 on padded inputs and their standardised frames: refine, encode, remember,
        decode. Returns what :meth:`step` returns."""
        test_pairing = self.config.recurrence == "release_test"
        frame, h, w = inputs.frame, *inputs.size
        flows = [inputs.flow]
        images, prev_images = [frame], [inputs.prev_frame]
        for _ in range(2):  # D(O)/2 and D(D(O))/4, with the frames at the same sizes
            flows.append(self.downsample(flows[-1]) * 0.5)
            images.append(self.downsample(images[-1]))
            prev_images.append(self.downsample(prev_images[-1]))
        if self.refine is not None:
            flows = self.refine(std, prev_std, flows)

        x, skips = self.encoder(std, inputs.flow)
        std_quarter = self.downsample(self.downsample(std))
        prev_std_quarter = self.downsample(self.downsample(prev_std))
        previous = self.memory.gates(x, inputs.state) if test_pairing else inputs.state
        aligned, confidence = self.memory.align(previous, flows[2], std_quarter, prev_std_quarter)
        hidden = self.memory.gates(x, aligned)
        depth = self.decoder(hidden, skips, frame.shape[-2:])[..., :h, :w]

        def crop(maps: list[torch.Tensor | None]) -> list[torch.Tensor | None]:  # the padding
            return [
                None if m is None else m[..., : -(-h // 2**i), : -(-w // 2**i)]
                for i, m in enumerate(maps)
            ]

        quarter = (slice(None), slice(None), slice(0, -(-h // 4)), slice(0, -(-w // 4)))
        extras = {
            "flows": crop(flows),
            "images": crop(images),
            "prev_images": crop(prev_images),
            "confidence": confidence[quarter],
            "hidden": hidden[quarter],
            "aligned": aligned[quarter],
            "standardised": std,
        }
        return depth, (aligned if test_pairing else hidden), extras

    forward = step

    # -- sequences -------------------------------------------------------------------------
    def iter_windows(
        self,
        frames: torch.Tensor,
        flows: torch.Tensor,
        state: torch.Tensor | None = None,
        bptt: int = 1,
    ) -> Iterator[Window]:
        """Run a clip frame by frame, yielding windows of ``bptt`` frames.

        ``frames`` N×T×3×H×W, ``flows`` N×T×2×H×W (``flows[:, t]`` is O^t, frame t into
        t−1). When ``state`` is ``None`` frame 0 starts a sequence: zero state, zero flow and
        the frame as its own previous frame (``flows[:, 0]`` is then ignored). The state enters
        each window detached, so gradients flow through at most ``bptt`` frames (truncated
        BPTT; ``bptt=1`` is the release's scheme). The caller may take an optimiser step after
        each window: the next window is computed lazily, with the updated weights.
        """
        if frames.dim() != 5 or flows.dim() != 5 or frames.shape[:2] != flows.shape[:2]:
            raise InputError(
                f"frames must be N×T×3×H×W and flows N×T×2×H×W with the same N, T; got "
                f"{tuple(frames.shape)} and {tuple(flows.shape)}"
            )
        if bptt < 1:
            raise InputError(f"bptt must be >= 1, got {bptt}")
        first_is_start = state is None
        length = frames.shape[1]
        for start in range(0, length, bptt):
            window = Window(start=start, depths=[])
            state = None if state is None else state.detach()
            for t in range(start, min(start + bptt, length)):
                if t == 0 and first_is_start:
                    prev, flow = None, None
                else:
                    prev, flow = frames[:, t - 1] if t > 0 else None, flows[:, t]
                    if prev is None:
                        raise InputError("a carried state needs the frame before frames[:, 0]")
                depth, state, extras = self.step(frames[:, t], prev, flow, state)
                window.depths.append(depth)
                window.extras.append(extras)
            window.state = state
            yield window

    def forward_sequence(
        self,
        frames: torch.Tensor,
        flows: torch.Tensor,
        state: torch.Tensor | None = None,
        bptt: int | None = None,
    ) -> tuple[torch.Tensor, list[dict], torch.Tensor]:
        """Run a whole clip; returns depths N×T×1×H×W, per-frame extras and the last state.

        ``bptt=K`` detaches the state every K frames (``None``: back-propagate through all).
        """
        depths, extras = [], []
        for window in self.iter_windows(frames, flows, state, bptt or frames.shape[1]):
            depths += window.depths
            extras += window.extras
            state = window.state
        return torch.stack(depths, dim=1), extras, state


class StepGraph(nn.Module):
    """``model.step`` with every input explicit and (depth, state) as the only outputs, and no
    NaN/Inf look (a host read: a graph break and a sync per frame): the form that TorchScript,
    ``torch.compile`` and the ONNX export trace."""

    def __init__(self, model: FlowGRU) -> None:
        super().__init__()
        self.model = model

    def forward(self, frame, prev_frame, flow, state) -> tuple[torch.Tensor, torch.Tensor]:
        depth, new_state, _ = self.model.step(frame, prev_frame, flow, state, check_finite=False)
        return depth, new_state
