"""Fixtures of the TensorFlow-import tests: the shared reference and a TF checkpoint writer."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest


def shared_dir() -> Path:
    env = os.environ.get("FLOWGRU_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2] / ".." / "shared"


@pytest.fixture(scope="session")
def release_dir() -> Path:
    """The shared reference of the release graph (checkpoint + outputs); skipped if absent."""
    root = shared_dir() / "reference" / "release_tf"
    if not (root / "model.ckpt.index").is_file():
        pytest.skip(f"release reference not found at {root} (set FLOWGRU_SHARED)")
    return root


@pytest.fixture(scope="session")
def reference(release_dir: Path) -> dict[str, np.ndarray]:
    with np.load(release_dir / "reference.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="session")
def tf():
    """TensorFlow, to write checkpoints in its own format (a test extra, never a run-time need)."""
    return pytest.importorskip("tensorflow")


@pytest.fixture(scope="session")
def write_checkpoint(tf):
    """``write(prefix, {name: array})``: a V2 checkpoint written by TensorFlow's SaveV2 op."""

    def write(prefix: Path, arrays: dict[str, np.ndarray]) -> Path:
        prefix.parent.mkdir(parents=True, exist_ok=True)
        names = sorted(arrays)
        tf.raw_ops.SaveV2(
            prefix=str(prefix),
            tensor_names=names,
            shape_and_slices=[""] * len(names),
            tensors=[tf.constant(arrays[n]) for n in names],
        )
        return prefix

    return write
