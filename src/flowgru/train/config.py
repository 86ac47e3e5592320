"""The training configuration: typed defaults for every key, YAML loading and validation.

A config is a YAML mapping with the sections ``model``, ``data``, ``optim``, ``loss``,
``train`` and ``val``; every key has a typed default below, so a file only states what
differs. An unknown or mistyped key is a :class:`~flowgru.errors.ConfigError` naming the key
and listing the valid ones. ``--set section.key=value`` overrides are parsed with YAML typing
(``--set train.bptt=3``, ``--set optim.milestones=[10,20]``, ``--set val.root=null``).

Config names resolve to the configs shipped inside the package (``flowgru/configs/NAME.yaml``,
the one copy), so ``flowgru train --config synthetic_cpu_small`` works from the repository and
after ``pip install`` alike.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import reprlib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

import yaml

from flowgru.choices import PRECISIONS
from flowgru.errors import ConfigError
from flowgru.losses import LossWeights
from flowgru.model.config import ModelConfig
from flowgru.yamlfile import load_yaml, yaml_problem

PACKAGE_CONFIGS = Path(__file__).resolve().parents[1] / "configs"

DATA_KINDS = ("kitti", "cityscapes", "synthetic", "toy")
FLOW_SOURCES = ("dis", "farneback", "gt")
DEVICES = ("auto", "cpu", "cuda")


@dataclass
class DataConfig:
    """Training clips.

    ``kind``: ``kitti`` (KITTI raw + depth annotations), ``cityscapes``, ``synthetic``
    (``flowgru synth`` output) or ``toy`` (a procedural moving texture generated in memory,
    for tests and benchmarks; ``root`` unused). ``split``: a split file (``eigen_train_video``
    rows ``DATE/DRIVE/image_0X CHUNK``) or null for every sequence of ``root``. ``crop``:
    [height, width] of the random crop (one per clip). ``clip_length`` consecutive frames are
    drawn from chunks of ``chunk_size`` frames, skipping the first ``frame_offset`` frames of
    a sequence. ``flow``: ``dis`` | ``farneback`` | ``gt`` (synthetic ``flow_gt``), cached in
    ``flow_cache`` (null: ``ROOT/flow_cache``). ``samples``: clips per epoch for ``toy``.
    """

    kind: str = "kitti"
    root: str = "data/kitti_raw"
    split: str | None = None
    gt: str = "auto"
    gt_root: str | None = None
    crop: list[int] = field(default_factory=lambda: [320, 960])
    clip_length: int = 20
    chunk_size: int = 50
    frame_offset: int = 5
    flow: str = "dis"
    flow_cache: str | None = None
    workers: int = 2
    samples: int = 64


@dataclass
class OptimConfig:
    """Adam with the release's step schedule: ``lr`` for epochs 1..milestones[0]-1, then
    multiplied by ``gamma`` at each milestone (1-based epoch numbers)."""

    lr: float = 1e-4
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    eps: float = 1e-8
    weight_decay: float = 0.0
    milestones: list[int] = field(default_factory=lambda: [100, 140, 170])
    gamma: float = 0.5
    grad_clip: float | None = None


LossConfig = dataclasses.make_dataclass(
    "LossConfig",
    [(f.name, float, field(default=f.default)) for f in dataclasses.fields(LossWeights)],
)
LossConfig.__doc__ = "The loss weights of eqs. 7-13 (``flowgru.losses.LossWeights``)."


@dataclass
class TrainConfig:
    """The run. ``batch_size`` is global (split evenly over processes). ``bptt`` = K: an
    optimiser step every K frames, the state carried detached (K = 1: the release). Steps
    count batches of clips. ``log_every``/``image_every``/``ckpt_every`` are in steps;
    ``keep_last`` checkpoints are kept. ``init_from``: a checkpoint (trainer ``.pt`` or
    ``.safetensors``) whose weights start the run (fine-tuning), ignored when resuming.
    ``progress``: a tqdm bar on stderr; ``tensorboard``: write ``OUT/tb``; ``channels_last``:
    the network's weights in the channels-last memory format (oneDNN's native layout on CPUs;
    faster in fp32 and bf16, docs/performance.md). ``deterministic``: ``auto`` (on on the CPU,
    off with cuDNN autotuning on CUDA, where grid_sample's backward is nondeterministic
    anyway), true or false (docs/training.md). ``tf32``: CUDA's fp32 convs and matmuls as
    TF32 (``auto``: off for fp32, on for bf16)."""

    epochs: int = 200
    batch_size: int = 16
    bptt: int = 1
    precision: str = "fp32"
    seed: int = 0
    device: str = "auto"
    log_every: int = 10
    image_every: int = 200
    ckpt_every: int = 500
    keep_last: int = 3
    max_steps: int | None = None
    init_from: str | None = None
    deterministic: bool | str = "auto"
    tf32: bool | str = "auto"
    progress: bool = True
    tensorboard: bool = True
    channels_last: bool = True


@dataclass
class ValConfig:
    """Validation after every ``every`` epochs on ``root`` (null: none): Eigen metrics and
    TDT of the first ``frames`` frames of each sequence (at most ``sequences`` of them, those
    of ``split`` when given), the input resized to ``size`` [h, w] when set."""

    root: str | None = None
    split: str | None = None
    every: int = 1
    frames: int = 30
    sequences: int = 4
    size: list[int] | None = None
    flow: str | None = None
    cap: float = 80.0
    crop: str = "garg"


@dataclass
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)  # type: ignore[valid-type]
    train: TrainConfig = field(default_factory=TrainConfig)
    val: ValConfig = field(default_factory=ValConfig)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: dataclasses.asdict(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def loss_weights(self) -> LossWeights:
        return LossWeights(**dataclasses.asdict(self.loss))


SECTIONS = {
    "model": ModelConfig,
    "data": DataConfig,
    "optim": OptimConfig,
    "loss": LossConfig,
    "train": TrainConfig,
    "val": ValConfig,
}


# ------------------------------------------------------------------------------ validation
def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check ``value`` against the annotation ``tp``; ints are accepted for floats."""
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as exc:
                errors.append(exc)
        raise errors[0]
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            choices = list(typing.get_args(tp))
            raise ConfigError(f"{key} must be one of {choices}, got {_show(value)}")
        return value
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list, got {_show(value)}")
        (item,) = typing.get_args(tp)[:1] or (Any,)
        return [_coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {_show(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {_show(value)}")
        return value
    if tp is float:
        if isinstance(value, str) and _EXPONENT.match(value.strip()):
            value = float(value)  # YAML 1.1 reads 1e-3 (no '.') as text
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number, got {_show(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"{key} must be a finite number, got {_show(value)}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {_show(value)}")
        return value
    raise ConfigError(f"{key}: unsupported type {_type_name(tp)}")  # pragma: no cover


# a number in exponent notation without a '.', which YAML 1.1 reads as a string ('1e-3')
_EXPONENT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")
_REPR = reprlib.Repr()  # keyword arguments need Python 3.12
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict, _REPR.maxstring, _REPR.maxother = 3, 6, 6, 60, 60


def _show(value: Any) -> str:
    """``repr`` of a config value, shortened (a value may be large: lists of lists)."""
    return _REPR.repr(value)


def _build_section(name: str, cls: type, values: Any) -> Any:
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise ConfigError(f"config section '{name}' must be a mapping, got {_show(values)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown config key {', '.join(f'{name}.{k}' for k in unknown)}; valid keys in "
            f"'{name}': {', '.join(sorted(fields))}"
        )
    typed = {k: _coerce(v, hints[k], f"{name}.{k}") for k, v in values.items()}
    return cls(**typed)


def _check(cfg: Config) -> None:
    d, o, t, v = cfg.data, cfg.optim, cfg.train, cfg.val
    if d.kind not in DATA_KINDS:
        raise ConfigError(f"data.kind must be one of {list(DATA_KINDS)}, got {d.kind!r}")
    if d.flow not in FLOW_SOURCES:
        raise ConfigError(f"data.flow must be one of {list(FLOW_SOURCES)}, got {d.flow!r}")
    if v.flow is not None and v.flow not in FLOW_SOURCES:
        raise ConfigError(f"val.flow must be null or one of {list(FLOW_SOURCES)}, got {v.flow!r}")
    for key, size in (("data.crop", d.crop), ("val.size", v.size)):
        if size is not None and (len(size) != 2 or min(size) < 8):
            raise ConfigError(f"{key} must be [height, width] with both >= 8, got {size}")
    if d.clip_length < 1 or d.chunk_size < d.clip_length:
        raise ConfigError(
            f"data.clip_length must be >= 1 and <= data.chunk_size, got {d.clip_length} and "
            f"{d.chunk_size}"
        )
    if len(o.betas) != 2 or not all(0 <= b < 1 for b in o.betas):
        raise ConfigError(f"optim.betas must be two numbers in [0, 1), got {o.betas}")
    if o.lr <= 0 or o.gamma <= 0:
        raise ConfigError("optim.lr and optim.gamma must be positive")
    if o.lr > 1e3:  # finite, but Adam's float32 step overflows (a traceback at step 1)
        raise ConfigError(f"optim.lr must be at most 1000, got {o.lr:g}")
    if not o.eps > 0 or o.weight_decay < 0:
        raise ConfigError(
            f"optim.eps must be > 0 and optim.weight_decay >= 0, got {o.eps:g} and "
            f"{o.weight_decay:g}"
        )
    if o.grad_clip is not None and not o.grad_clip > 0:  # negative: gradient ascent
        raise ConfigError(f"optim.grad_clip must be null or > 0, got {o.grad_clip:g}")
    if list(o.milestones) != sorted(o.milestones) or any(m < 1 for m in o.milestones):
        raise ConfigError(f"optim.milestones must be ascending epochs >= 1, got {o.milestones}")
    if t.precision not in PRECISIONS:
        raise ConfigError(f"train.precision must be one of {list(PRECISIONS)}, got {t.precision!r}")
    for key in ("deterministic", "tf32"):
        if getattr(t, key) not in (True, False, "auto"):
            raise ConfigError(f"train.{key} must be auto, true or false, got {getattr(t, key)!r}")
    if t.device not in DEVICES:
        raise ConfigError(f"train.device must be one of {list(DEVICES)}, got {t.device!r}")
    for key in ("epochs", "batch_size", "bptt", "log_every", "image_every", "ckpt_every"):
        if getattr(t, key) < 1:
            raise ConfigError(f"train.{key} must be >= 1, got {getattr(t, key)}")
    if t.keep_last < 1:
        raise ConfigError(f"train.keep_last must be >= 1, got {t.keep_last}")
    if t.max_steps is not None and t.max_steps < 1:
        raise ConfigError(f"train.max_steps must be null or >= 1, got {t.max_steps}")
    for key, value, low, high in (
        ("data.workers", d.workers, 0, 256),
        ("data.samples", d.samples, 1, None),
        ("data.frame_offset", d.frame_offset, 0, None),
        ("val.every", v.every, 1, None),
        ("val.frames", v.frames, 1, None),
        ("val.sequences", v.sequences, 1, None),
        ("train.seed", t.seed, 0, 2**32 - 1),  # NumPy's seeds
    ):
        if value < low or (high is not None and value > high):
            bound = f"in [{low}, {high}]" if high is not None else f">= {low}"
            raise ConfigError(f"{key} must be {bound}, got {value}")
    for key, size in (("data.crop", d.crop), ("val.size", v.size)):
        if size is not None and max(size) > 16384:
            raise ConfigError(f"{key} must be at most 16384 pixels a side, got {size}")


def config_from_dict(data: dict[str, Any] | None) -> Config:
    """Validate a nested mapping against the typed defaults and build a :class:`Config`."""
    data = dict(data or {})
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ConfigError(
            f"unknown config section(s) {unknown}; valid sections: {', '.join(SECTIONS)}"
        )
    sections = {}
    for name, cls in SECTIONS.items():
        if name == "model":
            values = data.get(name) or {}
            if not isinstance(values, dict):
                raise ConfigError(f"config section 'model' must be a mapping, got {_show(values)}")
            hints = typing.get_type_hints(ModelConfig)
            valid = sorted(hints)
            bad = sorted(set(values) - set(valid))
            if bad:
                raise ConfigError(
                    f"unknown config key {', '.join(f'model.{k}' for k in bad)}; valid keys "
                    f"in 'model': {', '.join(valid)}"
                )
            typed = {
                k: _coerce(v, float if k in ("width", "epsilon") else hints[k], f"model.{k}")
                for k, v in values.items()
            }
            sections[name] = ModelConfig.from_dict(typed)
        else:
            sections[name] = _build_section(name, cls, data.get(name))
    cfg = Config(**sections)
    _check(cfg)
    return cfg


# --------------------------------------------------------------------------- overrides, files
def parse_override(text: str) -> tuple[list[str], Any]:
    """``"train.bptt=3"`` → (["train", "bptt"], 3), the value typed as YAML."""
    if "=" not in text:
        raise ConfigError(f"--set expects key.sub=value, got {text!r}")
    key, raw = text.split("=", 1)
    path = [p for p in key.strip().split(".") if p]
    if len(path) != 2:
        raise ConfigError(f"--set key must be section.key (e.g. train.bptt), got {key!r}")
    try:
        value = load_yaml(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(
            f"--set {key}: value {raw!r} is not valid YAML ({yaml_problem(exc)})"
        ) from None
    except RecursionError:
        raise ConfigError(f"--set {key}: value nested too deeply") from None
    return path, value


def apply_overrides(data: dict[str, Any], overrides: list[str] | None) -> dict[str, Any]:
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in (data or {}).items()}
    for text in overrides or []:
        (section, key), value = parse_override(text)
        if section not in SECTIONS:
            raise ConfigError(
                f"--set {section}.{key}: unknown section {section!r}; valid sections: "
                f"{', '.join(SECTIONS)}"
            )
        current = data.get(section)
        data[section] = dict(current) if isinstance(current, dict) else {}
        data[section][key] = value
    return data


def available_configs() -> list[str]:
    return sorted(p.stem for p in PACKAGE_CONFIGS.glob("*.yaml"))


def resolve_config(name_or_path: str | os.PathLike) -> Path:
    """A YAML file path, or a shipped config's name (``synthetic_cpu_small``)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    stem = path.name.removesuffix(".yaml").removesuffix(".yml")
    if path.parent == Path("."):
        candidate = PACKAGE_CONFIGS / f"{stem}.yaml"
        if candidate.is_file():
            return candidate  # a shipped name, even beside a folder of that name (a run's --out)
    if path.is_dir():
        raise ConfigError(f"{name_or_path}: is a folder, not a config file (a .yaml file)")
    raise ConfigError(
        f"{name_or_path}: no such config file or shipped config (shipped: "
        f"{', '.join(available_configs()) or 'none'})"
    )


def load_config(
    name_or_path: str | os.PathLike | None = None, overrides: list[str] | None = None
) -> Config:
    """Read a YAML config (file or shipped name; None = all defaults) and apply overrides."""
    data: Any = {}
    if name_or_path is not None:
        path = resolve_config(name_or_path)
        try:
            data = load_yaml(path.read_text(encoding="utf-8"))
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML ({yaml_problem(exc)})") from None
        except RecursionError:
            raise ConfigError(f"{path}: not a config: nested too deeply") from None
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{path}: not a UTF-8 text file ({exc.reason})") from None
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: a config must be a mapping of sections")
        try:  # the file alone first, so that its own errors name it
            config_from_dict(data)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
    return config_from_dict(apply_overrides(data, overrides))


def dump_config(cfg: Config) -> str:
    return yaml.safe_dump(cfg.to_dict(), sort_keys=False)
