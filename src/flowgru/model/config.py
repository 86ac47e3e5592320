"""Model configuration: a preset (``variant``), a width, ablation switches and the
architecture settings in which the paper and the authors' release differ.

``variant`` names a preset that fills in every setting left as ``None``:

=====================  =================================  ==================================
setting                ``paper`` (Table I / text)         ``official`` (release)
=====================  =================================  ==================================
``padding``            ``symmetric`` (1 each side)        ``tf_same`` (stride 2: bottom/right)
``decoder_kernel``     5                                  3
``output_kernel``      5                                  1
``refine_difference``  False: 8-ch input O, I^t, I^{t-1}  True: 11 ch, + (I^t − I^{t-1})
``rescale_refined``    True: down(R1), down(R2) × 1/2     False: not rescaled
``confidence_reduce``  ``sum`` (L1 norm, eq. 6)           ``mean`` over channels
``downsample``         ``average`` (bilinear, half-pixel  ``subsample`` (TF 1.4 resize: every
                       centres = 2×2 mean at 1/2)         2nd / 4th pixel from the top-left)
``standardise_range``  255 (frames standardised on        255
                       [0, 255], var + 1e-4)
``recurrence``         ``paper``                          ``paper``
``smoothness``         ``second_order`` (∂xx, ∂yy)        ``release`` (+ mixed term twice,
                                                          each ¼; ``flowgru.losses``)
=====================  =================================  ==================================

``recurrence`` is how a step pairs its inputs (``docs/model.md``): ``paper`` is eqs. 1-5
(h^t = GRU(x^t, M ⊙ W(h^{t-1}))), which in the forward pass is also the release's training
graph (``release_train`` is the same forward pass, named for imported weights);
``release_test`` is the release's test.py pairing, which produced the published numbers.
``standardise_range`` 1 is this project's earlier form (frames standardised on [0, 1], var +
1e-4): the bundled models were trained with it and their files say so.

Both presets use: the reset gate applied to h̄ before the h-path conv (Table I), 5×5 gates
with bias on the x-path only, ReLU everywhere but the heads, a linear output regressing metres.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from flowgru.errors import ConfigError

Variant = Literal["paper", "official"]
Memory = Literal["flowgru", "convgru", "none"]
Padding = Literal["tf_same", "symmetric"]
Downsample = Literal["subsample", "average"]
Reduce = Literal["mean", "sum"]
Recurrence = Literal["paper", "release_train", "release_test"]

VARIANTS = ("paper", "official")
MEMORIES = ("flowgru", "convgru", "none")
RECURRENCES = ("paper", "release_train", "release_test")

# The settings each preset fills in (see the table above).
PRESETS: dict[str, dict[str, Any]] = {
    "official": dict(
        padding="tf_same",
        decoder_kernel=3,
        output_kernel=1,
        refine_difference=True,
        rescale_refined=False,
        confidence_reduce="mean",
        downsample="subsample",
        standardise_range=255.0,
        recurrence="paper",
        smoothness="release",
    ),
    "paper": dict(
        padding="symmetric",
        decoder_kernel=5,
        output_kernel=5,
        refine_difference=False,
        rescale_refined=True,
        confidence_reduce="sum",
        downsample="average",
        standardise_range=255.0,
        recurrence="paper",
        smoothness="second_order",
    ),
}
SETTINGS = tuple(PRESETS["official"])
_CHOICES = {
    "padding": ("tf_same", "symmetric"),
    "decoder_kernel": (1, 3, 5),
    "output_kernel": (1, 3, 5),
    "confidence_reduce": ("mean", "sum"),
    "downsample": ("subsample", "average"),
    "standardise_range": (1.0, 255.0),
    "recurrence": RECURRENCES,
    "smoothness": ("release", "second_order"),
}


def _is_number(value: Any) -> bool:
    """A finite int or float, not a bool (``true`` is no width)."""
    import math

    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def channels(base: int, width: float) -> int:
    """A channel count of Table I scaled by ``width`` (at least 1)."""
    return max(1, int(round(base * width)))


MAX_WIDTH = 4  # the largest channel multiplier a config may ask
# the smallest: Table I's narrowest layers (16 channels) keep one channel; below it every layer
# is clamped to one channel, a network of no width
MIN_WIDTH = 1 / 32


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
    padding: Padding | None = None
    decoder_kernel: int | None = None
    output_kernel: int | None = None
    refine_difference: bool | None = None
    rescale_refined: bool | None = None
    confidence_reduce: Reduce | None = None
    downsample: Downsample | None = None
    standardise_range: float | None = None
    recurrence: Recurrence | None = None
    smoothness: Literal["release", "second_order"] | None = None

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ConfigError(f"model.variant must be 'paper' or 'official', got {self.variant!r}")
        if self.memory not in MEMORIES:
            raise ConfigError(
                f"model.memory must be 'flowgru', 'convgru' or 'none', got {self.memory!r}"
            )
        if not _is_number(self.width) or not MIN_WIDTH <= float(self.width) <= MAX_WIDTH:
            raise ConfigError(
                f"model.width must be a number in [{MIN_WIDTH:g}, {MAX_WIDTH}] (below "
                f"{MIN_WIDTH:g} every layer has one channel), got {self.width!r}"
            )
        for name in ("confidence", "refine"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"model.{name} must be true or false")
        if self.output_bias is not None and not _is_number(self.output_bias):
            raise ConfigError(f"model.output_bias must be null or metres, got {self.output_bias!r}")
        if not isinstance(self.init, str) or self.init not in ("release", "residual"):
            raise ConfigError(f"model.init must be 'release' or 'residual', got {self.init!r}")
        if not _is_number(self.epsilon) or not self.epsilon > 0:
            raise ConfigError(f"model.epsilon must be a positive number, got {self.epsilon!r}")
        for name, preset in PRESETS[self.variant].items():
            value = getattr(self, name)
            if value is None:
                object.__setattr__(self, name, preset)  # frozen: resolve once, here
            elif isinstance(preset, bool) and not isinstance(value, bool):
                raise ConfigError(f"model.{name} must be true or false, got {value!r}")
            elif type(preset) is int and type(value) is not int:  # 3.0 is no kernel size
                raise ConfigError(f"model.{name} must be an integer, got {value!r}")
            elif type(preset) is float and not _is_number(value):
                raise ConfigError(f"model.{name} must be a number, got {value!r}")
            elif isinstance(preset, str) and not isinstance(value, str):
                raise ConfigError(f"model.{name} must be a name, got {value!r}")
            elif name in _CHOICES and value not in _CHOICES[name]:
                choices = ", ".join(repr(c) for c in _CHOICES[name])
                raise ConfigError(f"model.{name} must be one of {choices}, got {value!r}")
        object.__setattr__(self, "standardise_range", float(self.standardise_range))

    def settings(self) -> dict[str, Any]:
        """The resolved architecture settings (the preset's, or overridden)."""
        return {name: getattr(self, name) for name in SETTINGS}

    def replace(self, **changes: Any) -> ModelConfig:
        """A copy with ``changes``; a new ``variant`` re-fills the settings not given."""
        data = self.to_dict()
        if changes.get("variant", self.variant) != self.variant:
            for name in SETTINGS:
                data[name] = None
        data.update(changes)
        return ModelConfig.from_dict(data)

    def channels(self, base: int) -> int:
        """Scale a channel count of Table I by ``width`` (at least 1)."""
        return channels(base, self.width)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        if not isinstance(data, dict) or not all(isinstance(k, str) for k in data):
            raise ConfigError("a model config must be a mapping of setting names to values")
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"unknown model config key(s) {unknown}; valid keys: {sorted(names)}")
        return cls(**data)
