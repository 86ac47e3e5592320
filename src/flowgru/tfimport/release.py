"""The authors' TensorFlow release → the ``official`` FlowGRU, variable by variable.

The release names its variables as docs/release.md ("Variable names") lists; filters are
NHWC ``[kh, kw, in, out]`` and transposed-conv filters ``[kh, kw, out, in]``, both of which
become PyTorch's layouts by the same permutation (3, 2, 0, 1). Optimizer slots (``…/Adam``,
``…/Adam_1``, ``beta1_power``, ``beta2_power``) and the step counter are skipped; any other
name is refused, as is a missing variable or a wrong shape.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import torch

from flowgru.errors import CheckpointError
from flowgru.model.config import ModelConfig
from flowgru.model.network import FlowGRU
from flowgru.tfimport.bundle import TFCheckpoint

# Encoder layers in order: (our layer name, the release's weight and bias suffixes).
_STREAM = [
    ("conv1a", "W1_1", "b1_1"),
    ("conv1b", "W1_2", "b1_2"),
    ("conv2a", "W2_1", "b2_1"),
    ("conv2b", "W2_2", "b2_2"),
    ("conv3a", "W3_1", "b3_1"),
    ("conv3b", "W3_2", "b3_2"),
    ("conv4a", "W4_1", "b4_1"),
    ("conv4b", "W4_2", "b4_2"),
    ("conv5a", "W5_1", "b5_1"),
    ("conv5b", "W5_2", "b5_2"),
    ("conv6a", "W6_1", "b6_1"),
    ("conv6b", "W6_2", "b6_2"),
    ("conv7a", "W7_1", "b7_1"),
    ("conv7b", "W7_2", "b7_2"),
    ("conv8a", "W8", "b8_1"),
    ("conv8b", "Wout", "bout"),
]


def release_names() -> dict[str, str]:
    """Release variable name → parameter name of ``FlowGRU(ModelConfig(variant="official"))``."""
    names = {"k": "encoder.k"}
    for stream, weight_prefix, bias_prefix in (("rgb", "appr_", "a_"), ("flow", "tmpr_", "t_")):
        for layer, weight, bias in _STREAM:
            names[weight_prefix + weight] = f"encoder.{stream}.{layer}.conv.weight"
            names[bias_prefix + bias] = f"encoder.{stream}.{layer}.conv.bias"
    for i in range(3):  # W: features F_{i+1}a, C: residual head, F: conv over [residual, flow]
        for kind, module in (("W", "feat"), ("C", "residual"), ("F", "out")):
            names[f"frn_{kind}{i}"] = f"refine.{module}{i + 1}.conv.weight"
            names[f"frn_{kind}b{i}"] = f"refine.{module}{i + 1}.conv.bias"
    for gate, module in (("z", "update"), ("r", "reset"), ("h_", "candidate")):
        names[f"W_x{gate}"] = f"memory.x_{module}.weight"
        names[f"W_h{gate}"] = f"memory.h_{module}.weight"
        names[f"b_{gate.rstrip('_')}"] = f"memory.x_{module}.bias"
    decoder = [("W2_1", "b2_1", "up1"), ("W2_2", "b2_2", "conv1")]
    decoder += [("W1_1", "b1_1", "up2"), ("W1_2", "b1_2", "conv2")]
    for weight, bias, module in decoder:
        names[f"dec_{weight}"] = f"decoder.{module}.conv.weight"
        names[f"d_{bias}"] = f"decoder.{module}.conv.bias"
    names["dec_Wout"] = "decoder.output.weight"
    return names


# Optimizer state and counters that a training checkpoint holds beside the model.
_SKIPPED = re.compile(r".+/(Adam|Adam_1)|beta1_power|beta2_power|global_step")


def _to_torch(array: np.ndarray) -> torch.Tensor:
    if array.ndim == 4:  # [kh, kw, in, out] (conv) or [kh, kw, out, in] (transposed conv)
        array = array.transpose(3, 2, 0, 1)
    return torch.from_numpy(np.array(array, dtype=np.float32, order="C"))


def release_config(recurrence: str = "release_test") -> ModelConfig:
    """The config of an imported release model: the ``official`` preset at width 1."""
    return ModelConfig(variant="official", recurrence=recurrence)


def read_release_state(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], list[str]]:
    """The official model's state dict from a release checkpoint, and the skipped names."""
    ckpt = TFCheckpoint(path)
    names = release_names()
    unknown = sorted(n for n in ckpt.entries if n not in names and not _SKIPPED.fullmatch(n))
    if unknown:
        more = f" and {len(unknown) - 5} more" if len(unknown) > 5 else ""
        raise CheckpointError(
            f"{ckpt.index_path}: variables that are not the FlowGRU release's: "
            f"{', '.join(unknown[:5])}{more}"
        )
    missing = sorted(n for n in names if n not in ckpt.entries)
    if missing:
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise CheckpointError(
            f"{ckpt.index_path}: missing release variable(s) {', '.join(missing[:5])}{more}"
        )
    expected = FlowGRU(release_config()).state_dict()
    state = {}
    for tf_name, name in names.items():
        entry = ckpt.entries[tf_name]
        want = tuple(expected[name].shape)
        if len(want) == 4:
            want_tf = (want[2], want[3], want[1], want[0])
        else:
            want_tf = want
        if tuple(entry.shape) != want_tf:
            raise CheckpointError(
                f"{ckpt.index_path}: {tf_name} has shape {list(entry.shape)}, the release's "
                f"is {list(want_tf)} (a checkpoint of another network or width?)"
            )
        array = ckpt.read(tf_name)
        if not np.isfinite(array).all():
            raise CheckpointError(f"{ckpt.shard_path(entry.shard)}: {tf_name} holds NaN or Inf")
        state[name] = _to_torch(array)
    skipped = sorted(n for n in ckpt.entries if n not in names)
    return state, skipped


def load_release(path: str | os.PathLike, recurrence: str = "release_test") -> FlowGRU:
    """An eval-mode official FlowGRU with the weights of a release checkpoint."""
    state, _ = read_release_state(path)
    model = FlowGRU(release_config(recurrence))
    model.load_state_dict(state, strict=True)
    return model.eval()


def is_tf_checkpoint(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a TF checkpoint prefix, its ``.index``, or a folder holding one."""
    path = Path(path)
    if path.is_dir():
        return (path / "checkpoint").is_file() or any(path.glob("*.index"))
    if path.suffix == ".index":
        return path.is_file()
    return Path(f"{path}.index").is_file()
