"""Shared helpers of the trainer tests: tiny configs and subprocess launches."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import yaml
from safetensors.torch import load_file


def tiny_config(**sections) -> dict:
    """A config dict for a width-0.125 model on 32×64 toy clips; ``sections`` update it."""
    cfg = {
        "model": {"width": 0.125},
        "data": {
            "kind": "toy",
            "crop": [32, 64],
            "clip_length": 3,
            "chunk_size": 3,
            "samples": 8,
            "workers": 0,
        },
        "optim": {"lr": 1e-3},
        "train": {
            "epochs": 1,
            "batch_size": 4,
            "bptt": 1,
            "log_every": 1,
            "ckpt_every": 1000,
            "progress": False,
            "tensorboard": False,
            "seed": 3,
            "device": "cpu",  # the same suite on a GPU machine: gloo, CPU numerics
        },
    }
    for name, values in sections.items():
        cfg.setdefault(name, {}).update(values)
    return cfg


def write_config(path: Path, cfg: dict) -> Path:
    path.write_text(yaml.safe_dump(cfg), encoding="utf-8")
    return path


def env() -> dict:
    out = dict(os.environ)
    out.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        out.pop(key, None)
    return out


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def train_cmd(config: Path, out: Path, *extra: str, nproc: int = 1) -> list[str]:
    args = ["-m", "flowgru", "train", "--config", str(config), "--out", str(out), *extra]
    if nproc == 1:
        return [sys.executable, *args]
    return [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        str(nproc),
        "--master_addr",
        "127.0.0.1",
        "--master_port",
        str(free_port()),
        *args,
    ]


def run_train(config: Path, out: Path, *extra: str, nproc: int = 1, timeout: float = 120):
    result = subprocess.run(
        train_cmd(config, out, *extra, nproc=nproc),
        env=env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return result


def weights(out: Path) -> dict:
    return load_file(str(out / "model.safetensors"))
