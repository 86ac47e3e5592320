"""Flow-guided memory (Sec. III-A-3, eqs. 1-6, Fig. 4, Table I "Flow-guided memory").

    h̄^t = M^t ⊙ W(h^{t-1}; R_3^t)                                  (1)
    z^t = σ(W_xz * x^t + W_h̄z * h̄^t + b_z)                           (2)
    r^t = σ(W_xr * x^t + W_h̄r * h̄^t + b_r)                           (3)
    h̃^t = tanh(W_xh̃ * x^t + W_h̄h̃ * (r^t ⊙ h̄^t) + b_h̃)                (4, as in Table I)
    h^t = (1 − z^t) ⊙ h̄^t + z^t ⊙ h̃^t                                (5)
    M^t(p) = exp(−ε ‖I_3^t(p) − W(I_3^{t-1}; R_3^t)(p)‖)              (6)

The reset gate multiplies h̄ before its convolution, as Table I (and the release) do; eq. 4 in
the text writes r ⊙ (W * h̄). Gates are 5×5 convs with the bias on the x-path only.
``memory="convgru"`` uses h̄ = h^{t-1} (no warp, no confidence); ``memory="none"`` uses h̄ = 0.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from flowgru.ops.warp import backward_warp


def matching_confidence(
    frame: torch.Tensor, warped_prev: torch.Tensor, epsilon: float = 1.0, reduce: str = "mean"
) -> torch.Tensor:
    """Eq. 6: exp(−ε · |I − W(I_prev)|) reduced over channels (``"mean"`` or ``"sum"``)."""
    diff = (frame - warped_prev).abs()
    dist = diff.mean(dim=1, keepdim=True) if reduce == "mean" else diff.sum(dim=1, keepdim=True)
    return torch.exp(-epsilon * dist)  # eq. 6


class FlowGuidedMemory(nn.Module):
    """The flow-guided ConvGRU.

    Args:
        in_channels: channels of x^t (both streams).
        hidden_channels: channels of h (64 at width 1).
        mode: ``"flowgru"``, ``"convgru"`` (h̄ = h^{t-1}) or ``"none"`` (h̄ = 0).
        confidence: weight the warped state by M (eq. 1); only with ``"flowgru"``.
        epsilon: ε of eq. 6.
        reduce: ``"mean"`` (release) or ``"sum"`` (the L1 norm of eq. 6) over channels.
    """

    def __init__(
        self,
        in_channels: int,
        hidden_channels: int,
        mode: str = "flowgru",
        *,
        confidence: bool = True,
        epsilon: float = 1.0,
        reduce: str = "mean",
    ) -> None:
        super().__init__()
        hidden = hidden_channels
        self.hidden_channels = hidden
        self.mode = mode
        self.use_confidence = confidence and mode == "flowgru"
        self.epsilon = epsilon
        self.reduce = reduce
        # x-paths carry the biases b_z, b_r, b_h̃; h-paths have none (as in the release).
        self.x_update = nn.Conv2d(in_channels, hidden, 5, padding=2)  # Gxz
        self.x_reset = nn.Conv2d(in_channels, hidden, 5, padding=2)  # Gxr
        self.x_candidate = nn.Conv2d(in_channels, hidden, 5, padding=2)  # Gxh
        self.h_update = nn.Conv2d(hidden, hidden, 5, padding=2, bias=False)  # Ghz
        self.h_reset = nn.Conv2d(hidden, hidden, 5, padding=2, bias=False)  # Ghr
        self.h_candidate = nn.Conv2d(hidden, hidden, 5, padding=2, bias=False)  # Ghh

    def align(
        self,
        hidden: torch.Tensor,
        flow: torch.Tensor,
        frame: torch.Tensor,
        prev_frame: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 1 and 6: the previous state aligned to frame t, and the confidence M^t.

        ``flow`` is R_3^t; ``frame``/``prev_frame`` are I_3^t, I_3^{t-1} (standardised, 1/4).
        """
        ones = torch.ones_like(hidden[:, :1])
        if self.mode == "none":
            return torch.zeros_like(hidden), ones
        if self.mode == "convgru":
            return hidden, ones
        if not self.use_confidence:
            return backward_warp(hidden, flow), ones
        confidence = matching_confidence(
            frame, backward_warp(prev_frame, flow), self.epsilon, self.reduce
        )
        return confidence * backward_warp(hidden, flow), confidence  # eq. 1

    def gates(self, x: torch.Tensor, aligned: torch.Tensor) -> torch.Tensor:
        """Eqs. 2-5 given x^t and h̄^t."""
        update = torch.sigmoid(self.x_update(x) + self.h_update(aligned))  # z^t, eq. 2
        reset = torch.sigmoid(self.x_reset(x) + self.h_reset(aligned))  # r^t, eq. 3
        candidate = torch.tanh(self.x_candidate(x) + self.h_candidate(reset * aligned))  # eq. 4
        return (1 - update) * aligned + update * candidate  # h^t, eq. 5

    def forward(
        self,
        x: torch.Tensor,
        hidden: torch.Tensor,
        flow: torch.Tensor,
        frame: torch.Tensor,
        prev_frame: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        aligned, confidence = self.align(hidden, flow, frame, prev_frame)
        return self.gates(x, aligned), confidence
