"""Distributed data parallel set-up from torchrun's environment, and small helpers.

``flowgru train`` under ``torchrun --nproc_per_node N`` reads ``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``; without them it runs as one process and
none of this touches ``torch.distributed``. The backend is NCCL on CUDA devices, gloo on CPU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

from flowgru.errors import ConfigError


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    backend: str | None = None
    device_reason: str = "requested"  # what train.device auto chose, and why

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def env_world() -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from torchrun's variables (0, 1, 0 without them)."""
    rank = env_int("RANK", 0, low=0)
    world = env_int("WORLD_SIZE", 1, low=1)
    local = env_int("LOCAL_RANK", rank, low=0)
    if rank >= world:
        raise ConfigError(f"RANK={rank} is not below WORLD_SIZE={world} (set by torchrun)")
    return rank, world, local


def env_int(name: str, default: int, low: int) -> int:
    """The integer environment variable ``name`` (torchrun's), ``default`` when unset; a
    one-line ConfigError naming it when it is no integer or below ``low``."""
    text = os.environ.get(name)
    if text is None:
        return default
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(
            f"{name}={text!r}: not an integer (torchrun sets it; unset it to train in one process)"
        ) from None
    if value < low:
        raise ConfigError(f"{name}={value}: must be >= {low} (torchrun sets it)")
    return value


def local_world_size(local_rank: int = 0) -> int:
    """The processes torchrun started on this machine (``LOCAL_WORLD_SIZE``; without it, at
    least ``local_rank + 1``)."""
    return env_int("LOCAL_WORLD_SIZE", local_rank + 1, low=1)


def pick_device(device: str, local_rank: int = 0) -> torch.device:
    """``auto``: the local CUDA device when there is one, else CPU. On CUDA each local process
    gets a GPU of its own (``cuda:LOCAL_RANK``): more local processes than visible GPUs is a
    ``ConfigError`` on every rank (NCCL refuses two ranks on one GPU), before any joins."""
    from flowgru.errors import ConfigError

    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("train.device is 'cuda' but no CUDA device is available")
        count = torch.cuda.device_count()
        local = max(local_world_size(local_rank), local_rank + 1)
        if local > count:
            raise ConfigError(
                f"{local} processes on this machine but {count} visible CUDA "
                f"device{'s' if count != 1 else ''}: NCCL needs one GPU per process; use "
                f"torchrun --nproc_per_node {count} (or less), or train.device cpu"
            )
        torch.cuda.set_device(local_rank)
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def init_distributed(device: str = "auto") -> DistInfo:
    """Join the process group when launched by torchrun; a single-process DistInfo otherwise."""
    rank, world, local = env_world()
    dev = pick_device(device, local)
    reason = "requested" if device != "auto" else _auto_reason(dev)
    if world <= 1:
        return DistInfo(0, 1, 0, dev, None, reason)
    backend = "nccl" if dev.type == "cuda" else "gloo"
    if not dist.is_initialized():
        kwargs: dict[str, Any] = {}
        if dev.type == "cuda":
            kwargs["device_id"] = dev
        dist.init_process_group(
            backend, init_method="env://", rank=rank, world_size=world, **kwargs
        )
    return DistInfo(rank, world, local, dev, backend, reason)


def _auto_reason(device: torch.device) -> str:
    from flowgru.fast import capability

    if device.type == "cuda":
        return f"auto: {capability.describe_cuda(capability.cuda_device(device))}"
    return f"auto: the CPU, as {capability.cuda_unavailable_reason()}"


def cleanup() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier(info: DistInfo) -> None:
    if info.distributed:
        dist.barrier()


def all_reduce_mean(tensor: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """The mean of ``tensor`` over processes (a copy; the input is untouched)."""
    out = tensor.detach().clone()
    if info.distributed:
        dist.all_reduce(out, op=dist.ReduceOp.SUM)
        out /= info.world_size
    return out


def all_reduce_dict(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    """Means over processes of a dict of floats (same keys on every rank)."""
    if not values or not info.distributed:
        return dict(values)
    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64, device=info.device)
    t = all_reduce_mean(t, info)
    return {k: float(v) for k, v in zip(keys, t.tolist())}


def all_gather_object(obj: Any, info: DistInfo) -> list[Any]:
    """Every rank's ``obj``, in rank order (``[obj]`` in a single process)."""
    if not info.distributed:
        return [obj]
    out: list[Any] = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(obj: Any, info: DistInfo) -> Any:
    """Rank 0's ``obj`` on every rank."""
    if not info.distributed:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]
