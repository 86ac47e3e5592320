"""A run killed with SIGKILL mid-epoch and resumed ends with the same weights as an
uninterrupted one; checkpoints are atomic, pruned and discoverable."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import torch
from train_helpers import env, run_train, tiny_config, train_cmd, weights, write_config

from flowgru.train.checkpoint import latest_checkpoint, list_checkpoints
from flowgru.weights import load_model


def test_sigkill_mid_epoch_then_resume_matches_uninterrupted(tmp_path):
    # 8 clips / batch 2 = 4 steps per epoch, 2 epochs; checkpoints at steps 3, 4, 6, 8
    cfg = tiny_config(train={"epochs": 2, "batch_size": 2, "ckpt_every": 3, "keep_last": 2})
    config = write_config(tmp_path / "tiny.yaml", cfg)
    run_train(config, tmp_path / "full")

    out = tmp_path / "killed"
    proc = subprocess.Popen(
        train_cmd(config, out), env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 90
        while latest_checkpoint(out / "checkpoints") is None:
            assert proc.poll() is None, "the run ended before its first checkpoint"
            assert time.monotonic() < deadline
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "model.safetensors").exists()  # it really died before the end
    done = [step for step, _ in list_checkpoints(out / "checkpoints")]
    assert done and max(done) < 8

    run_train(config, out, "--resume")
    records = [json.loads(line) for line in open(out / "log.jsonl", encoding="utf-8")]
    starts = [r for r in records if r["event"] == "start"]
    assert len(starts) == 2 and starts[1]["resumed_from"].endswith(f"ckpt_{max(done):08d}.pt")
    assert starts[1]["step"] == max(done)

    full, resumed = weights(tmp_path / "full"), weights(out)
    assert full.keys() == resumed.keys()
    for key in full:
        assert torch.equal(full[key], resumed[key]), key
    # keep_last = 2; the final checkpoint holds the whole state and loads as a model
    kept = [step for step, _ in list_checkpoints(out / "checkpoints")]
    assert kept == [6, 8]
    final = torch.load(latest_checkpoint(out / "checkpoints"), weights_only=True)
    assert final["position"] == {"epoch": 2, "batch": 4, "step": 8, "updates": 24}
    assert {"python", "numpy", "torch"} <= set(final["rng"][0])
    model = load_model(latest_checkpoint(out / "checkpoints"))
    assert model.config.width == 0.125
    assert not list((out / "checkpoints").glob(".*part*"))  # no temporary files left


def test_resume_without_checkpoint_starts_fresh(tmp_path):
    cfg = tiny_config(train={"max_steps": 1, "batch_size": 4})
    config = write_config(tmp_path / "tiny.yaml", cfg)
    result = run_train(config, tmp_path / "a", "--resume")
    assert "--resume found no checkpoint" in result.stderr  # said, not silent
    run_train(config, tmp_path / "b")
    a, b = weights(tmp_path / "a"), weights(tmp_path / "b")
    assert all(torch.equal(a[k], b[k]) for k in a)
