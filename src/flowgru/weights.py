"""Model weights as data: safetensors files whose metadata carry the model config.

``save_weights`` / ``load_weights`` handle ``.safetensors`` (bundled models, exports of
trained ones, imports of the authors' TensorFlow weights); ``load_model`` also reads the
trainer's ``.pt`` checkpoints (a dict with ``model`` and ``config``), the names of bundled
models (``flowgru``, ``per_frame``) and TensorFlow checkpoints of the authors' release
(converted on the fly; ``flowgru import-tf`` converts once). A checkpoint of another variant,
width or ablation setting is refused with a clear message.

Configs stored before the architecture settings existed were trained with frames
standardised on [0, 1] and the second-order smoothness: keys they lack are read as
``LEGACY_SETTINGS``.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, safe_open, save_file

from flowgru.atomic import atomic_path
from flowgru.errors import CheckpointError, ConfigError
from flowgru.model.config import ModelConfig
from flowgru.model.network import FlowGRU
from flowgru.safeload import load_torch_file
from flowgru.tfimport.bundle import TFCheckpoint
from flowgru.tfimport.release import is_tf_checkpoint, read_release_state, release_config

CONFIG_KEY = "flowgru_config"
# what configs stored before these settings existed were trained with
LEGACY_SETTINGS = {"standardise_range": 1.0, "smoothness": "second_order"}
ASSETS = Path(__file__).resolve().parent / "assets"


def bundled_models() -> dict[str, Path]:
    """Names of the models shipped inside the package and their files."""
    return {p.name.removesuffix(".safetensors"): p for p in sorted(ASSETS.glob("*.safetensors"))}


def resolve_checkpoint(name_or_path: str | os.PathLike | None) -> Path:
    """A bundled model's name (``None`` = the default, ``flowgru``) or a file path. A name
    that is also a file or TensorFlow checkpoint here is refused as ambiguous (``./NAME``
    is the file; the bundled model wins nowhere silently)."""
    name = "flowgru" if name_or_path is None else str(name_or_path)
    bundled = bundled_models()
    path = Path(name)
    if name in bundled:
        if name_or_path is not None and (path.is_file() or is_tf_checkpoint(path)):
            raise CheckpointError(
                f"{name}: is both a bundled model and a checkpoint file here: write "
                f"./{name} for the file, or move it to use the bundled model"
            )
        return bundled[name]
    if path.is_file() or is_tf_checkpoint(path):
        return path
    if name_or_path is None:
        raise CheckpointError(
            "no bundled default model is installed in this build "
            f"(looked in {ASSETS}); pass --checkpoint FILE"
        )
    if path.is_dir():
        raise CheckpointError(
            f"{name}: is a folder, and holds no TensorFlow checkpoint (no *.index or "
            "'checkpoint' file); give a weights file (.safetensors, .pt), a TensorFlow "
            "checkpoint prefix or a folder holding one"
        )
    from flowgru.atomic import special_file

    special = special_file(path)
    if special is not None:  # /dev/null, a FIFO: exists, but is no file to read weights from
        raise CheckpointError(f"{name}: is {special}, not a checkpoint file")
    known = ", ".join(bundled) or "none"
    raise CheckpointError(f"{name}: no such checkpoint file or bundled model (bundled: {known})")


def checkpoint_digest(path: str | os.PathLike) -> str:
    """A short SHA-256 of a checkpoint's bytes (all files of a TensorFlow checkpoint)."""
    path = Path(path)
    if is_tf_checkpoint(path):
        ckpt = TFCheckpoint(path)
        files = [ckpt.index_path] + [ckpt.shard_path(i) for i in range(ckpt.num_shards)]
    else:
        files = [path]
    h = hashlib.sha256()
    for file in files:
        with open(file, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()[:16]


def save_weights(
    path: str | os.PathLike, model: FlowGRU, extra: dict[str, Any] | None = None
) -> None:
    """Write the model's weights and config (plus optional ``extra`` metadata) atomically."""
    metadata = {CONFIG_KEY: json.dumps(model.config.to_dict())}
    for key, value in (extra or {}).items():
        metadata[key] = value if isinstance(value, str) else json.dumps(value)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_path(path, suffix=".safetensors") as tmp:
        save_file(tensors, str(tmp), metadata=metadata)


def read_metadata(path: str | os.PathLike) -> dict[str, str]:
    try:
        with safe_open(str(path), framework="pt") as f:
            return dict(f.metadata() or {})
    except Exception as exc:  # safetensors raises its own error type, OSError, ...
        raise CheckpointError(f"{path}: not a readable safetensors file ({exc})") from None


def stored_config(data: dict[str, Any], source: str | os.PathLike = "checkpoint") -> ModelConfig:
    """A model config as a checkpoint stores it (older ones lack the settings); a bad one is a
    CheckpointError naming ``source``."""
    if not isinstance(data, dict):
        raise CheckpointError(f"{source}: the stored model config is not a mapping")
    data = dict(data)
    for key, value in LEGACY_SETTINGS.items():
        data.setdefault(key, value)
    try:
        return ModelConfig.from_dict(data)
    except (ConfigError, TypeError) as exc:
        raise CheckpointError(f"{source}: bad stored model config: {exc}") from None


def _read(path: Path) -> tuple[ModelConfig, dict[str, torch.Tensor]]:
    if is_tf_checkpoint(path):
        state, _ = read_release_state(path)
        return release_config(), state
    if path.suffix == ".safetensors":
        metadata = read_metadata(path)
        if CONFIG_KEY not in metadata:
            raise CheckpointError(f"{path}: no '{CONFIG_KEY}' in its metadata")
        try:
            stored = json.loads(metadata[CONFIG_KEY])
        except json.JSONDecodeError as exc:
            raise CheckpointError(f"{path}: '{CONFIG_KEY}' is not JSON ({exc})") from None
        return stored_config(stored, path), load_file(str(path))
    data = load_torch_file(path)  # weights_only=True: no code in the file can run
    if not isinstance(data, dict) or "model" not in data or "config" not in data:
        raise CheckpointError(f"{path}: expected a dict with 'model' and 'config' keys")
    config = data["config"]
    model_cfg = config.get("model", config) if isinstance(config, dict) else config
    if not isinstance(data["model"], dict):
        raise CheckpointError(
            f"{path}: its 'model' is a {type(data['model']).__name__}, not a mapping of tensor "
            "names to tensors"
        )
    return stored_config(model_cfg, path), data["model"]


def load_state(model: FlowGRU, state: dict[str, torch.Tensor], source: str, config) -> None:
    """Load ``state`` into ``model``, refusing a checkpoint built with another config."""
    if config is not None and config != model.config:
        diff = {
            k: (v, model.config.to_dict()[k])
            for k, v in config.to_dict().items()
            if model.config.to_dict()[k] != v
        }
        raise CheckpointError(
            f"{source}: checkpoint was trained with a different model config; "
            + ", ".join(f"{k}={a!r} (model expects {b!r})" for k, (a, b) in diff.items())
        )
    check_state(model, state, source)  # before load_state_dict, which copies and casts
    model.load_state_dict(state, strict=True)


def check_state(model: FlowGRU, state: Any, source: str) -> None:
    """CheckpointError naming ``source`` unless ``state`` holds exactly the network's tensors:
    the same names, shapes and kinds (floating point where the network has floats; bool or
    complex weights would be cast silently), every value finite."""
    if not isinstance(state, dict):
        raise CheckpointError(
            f"{source}: the weights are a {type(state).__name__}, not a mapping of tensor "
            "names to tensors"
        )
    odd = next((k for k, v in state.items() if not isinstance(v, torch.Tensor)), None)
    if odd is not None:
        raise CheckpointError(
            f"{source}: weight {str(odd)[:80]!r} is a {type(state[odd]).__name__}, not a tensor"
        )
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(str(k) for k in set(state) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"{source}: weights do not match the network of its config (missing {missing[:3]}, "
            f"unexpected {unexpected[:3]})"
        )
    shapes = []
    for name, ref in expected.items():
        value = state[name]
        if ref.is_floating_point() != value.is_floating_point() or value.is_complex():
            raise CheckpointError(
                f"{source}: weight {name} is {str(value.dtype).removeprefix('torch.')}, the "
                f"network needs {str(ref.dtype).removeprefix('torch.')}"
            )
        if tuple(value.shape) != tuple(ref.shape):
            shapes.append(f"{name} {list(value.shape)} (expected {list(ref.shape)})")
    if shapes:
        raise CheckpointError(
            f"{source}: tensor shapes differ from the network of its stored config "
            f"(width {model.config.width}, variant {model.config.variant}): "
            + "; ".join(shapes[:3])
        )
    bad = next((k for k, v in state.items() if v.is_floating_point() and not _finite(v)), None)
    if bad is not None:
        raise CheckpointError(f"{source}: weight {bad} holds NaN or infinite values")


def _finite(tensor: torch.Tensor) -> bool:
    return bool(torch.isfinite(tensor).all()) if tensor.numel() else True


def load_model(
    name_or_path: str | os.PathLike | None = None,
    expect: ModelConfig | None = None,
    map_location: str | torch.device = "cpu",
    recurrence: str | None = None,
) -> FlowGRU:
    """An eval-mode FlowGRU from a checkpoint: a bundled name (``None``: ``flowgru``), a
    ``.safetensors`` or trainer ``.pt`` file, or a TensorFlow checkpoint of the release.

    ``recurrence`` (``paper``, ``release_train``, ``release_test``) overrides the one the
    checkpoint records (imports of the release record ``release_test``); ``expect`` checks
    the stored config.
    """
    path = resolve_checkpoint(name_or_path)
    config, state = _read(path)
    if recurrence is not None:
        config = config.replace(recurrence=recurrence)
    if expect is not None and expect != config:
        raise CheckpointError(
            f"{path}: checkpoint config {config.to_dict()} differs from the expected "
            f"{expect.to_dict()}"
        )
    model = FlowGRU(config)
    load_state(model, state, str(path), None)
    return model.to(map_location).eval()
