"""Peak memory is estimated before allocating (``flowgru.budget``): a run that cannot fit
is refused in one line with the estimate and what is available."""

from __future__ import annotations

import yaml
from reliability_helpers import snapshot

from flowgru import budget
from flowgru.cli import main

EIGHT_GIB = 8 << 30


def test_estimates_grow_with_size_width_and_batch():
    assert budget.predict_bytes(960, 320, 1.0) > budget.predict_bytes(960, 320, 0.25)
    assert budget.predict_bytes(16384, 16384, 0.125) > 50 << 30  # tens of GiB: no guess
    small = budget.train_bytes((320, 960), 4, 1, 1.0)
    assert budget.train_bytes((320, 960), 8, 1, 1.0) == 2 * small
    assert budget.train_bytes((320, 960), 4, 3, 1.0) == 3 * small


def test_predict_size_that_cannot_fit_is_refused_first(
    tmp_path, frames, tiny_checkpoint, capsys, monkeypatch
):
    monkeypatch.setattr(budget, "available_memory", lambda: EIGHT_GIB)
    before = snapshot(tmp_path)
    argv = ["predict", str(frames), "--out", str(tmp_path / "o"), "--quiet", "--device", "cpu"]
    argv += ["--checkpoint", str(tiny_checkpoint), "--size", "16384x16384"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--size 16384x16384" in err
    assert "GiB of memory, 8.0 GiB are available" in err and "smaller --size" in err
    assert snapshot(tmp_path) == before


def test_training_crop_that_cannot_fit_is_refused_first(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(budget, "available_memory", lambda: EIGHT_GIB)
    cfg = {
        "model": {"width": 0.125},
        "data": {"kind": "toy", "crop": [8192, 8192], "clip_length": 2, "chunk_size": 2},
        "train": {"batch_size": 4, "max_steps": 1, "progress": False, "device": "cpu"},
    }
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    before = snapshot(tmp_path)
    assert main(["train", "--config", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "r")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "data.crop 8192x8192" in err and "4 clip(s)" in err
    assert "8.0 GiB are available" in err
    assert snapshot(tmp_path) == before
