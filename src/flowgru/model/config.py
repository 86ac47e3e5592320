"""Model configuration: which variant of FlowGRU to build and how wide.

``variant="official"`` reproduces the authors' TensorFlow release (5,703,805 parameters at
width 1); ``variant="paper"`` follows Table I of the paper as written. The differences:

=================================  ================================  ==========================
part                               ``paper`` (Table I / text)         ``official`` (release)
=================================  ================================  ==========================
flow refine network input          8 ch: O, I^t, I^{t-1}             11 ch: + (I^t − I^{t-1})
decoder kernels                    5×5                               3×3
down(R1), down(R2) in the FRN      vectors rescaled by 1/2           not rescaled
matching confidence (eq. 6)        L1 norm (sum over channels)       mean over channels
stride-2 padding                   symmetric (1 each side)           TF 'SAME' (bottom/right)
1/2, 1/4 image resize              bilinear, half-pixel centres      every 2nd / 4th pixel
=================================  ================================  ==========================

Both use: reset gate applied to h̄ before the h-path conv (Table I), 5×5 gates with bias on
the x-path only, ReLU everywhere but the heads, a linear 1×1 output regressing metres.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from flowgru.errors import ConfigError

Variant = Literal["paper", "official"]
Memory = Literal["flowgru", "convgru", "none"]


@dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of a FlowGRU network.

    Args:
        variant: ``"official"`` (authors' release) or ``"paper"`` (Table I as written).
        width: channel multiplier; 1.0 is the paper's network, 0.25 a small CPU model.
        memory: ``"flowgru"`` (warped, confidence-weighted state, eqs. 1-6), ``"convgru"``
            (plain ConvGRU: the previous state is used unwarped) or ``"none"`` (per-frame:
            the state is reset to zero every frame; same layers, so parameters match).
        confidence: weight the warped state by the matching confidence M (eq. 1, 6).
        refine: use the flow refine network; ``False`` warps with the raw input flow.
        epsilon: bandwidth of the matching confidence (eq. 6), 1 in the paper.
        output_bias: ``None`` (the release: the linear output has no bias) or a depth in
            metres: the output conv gets a bias initialised to it. With the release's Glorot
            init the 16-layer encoder starts with tiny activations, so the output starts near
            0 m and needs many thousand steps to grow to street-scene depths; a bias near the
            data's median depth lets short (CPU) runs converge. One extra parameter.
        init: ``"release"`` (Glorot-normal weights everywhere, zero biases) or ``"residual"``
            for short runs: He-normal weights for the convs followed by a ReLU (activations no
            longer shrink through the 16-layer streams), and a flow refine network that starts
            as the identity (zero residual heads, R_i = O_i), as its residual design intends.
    """

    variant: Variant = "official"
    width: float = 1.0
    memory: Memory = "flowgru"
    confidence: bool = True
    refine: bool = True
    epsilon: float = 1.0
    output_bias: float | None = None
    init: Literal["release", "residual"] = "release"

    def __post_init__(self) -> None:
        if self.variant not in ("paper", "official"):
            raise ConfigError(f"model.variant must be 'paper' or 'official', got {self.variant!r}")
        if self.memory not in ("flowgru", "convgru", "none"):
            raise ConfigError(
                f"model.memory must be 'flowgru', 'convgru' or 'none', got {self.memory!r}"
            )
        if not isinstance(self.width, (int, float)) or not 0 < float(self.width) <= 4:
            raise ConfigError(f"model.width must be a number in (0, 4], got {self.width!r}")
        for name in ("confidence", "refine"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"model.{name} must be true or false")
        if self.output_bias is not None and not isinstance(self.output_bias, (int, float)):
            raise ConfigError(f"model.output_bias must be null or metres, got {self.output_bias!r}")
        if self.init not in ("release", "residual"):
            raise ConfigError(f"model.init must be 'release' or 'residual', got {self.init!r}")
        if not self.epsilon > 0:
            raise ConfigError(f"model.epsilon must be positive, got {self.epsilon!r}")

    def channels(self, base: int) -> int:
        """Scale a channel count of Table I by ``width`` (at least 1)."""
        return max(1, int(round(base * self.width)))

    @property
    def official(self) -> bool:
        return self.variant == "official"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"unknown model config key(s) {unknown}; valid keys: {sorted(names)}")
        return cls(**data)
