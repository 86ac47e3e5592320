"""Fixtures of the reliability tests: a tiny model and a small folder of frames."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from reliability_helpers import write_frames

from flowgru.model import FlowGRU, ModelConfig
from flowgru.weights import save_weights


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.safetensors"
    save_weights(path, FlowGRU(ModelConfig(width=0.125, output_bias=8.0)))
    return path


@pytest.fixture
def frames(tmp_path) -> Path:
    return write_frames(tmp_path / "frames")
