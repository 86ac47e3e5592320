"""2-process gloo DDP under torchrun equals 1 process over the same global batch."""

from __future__ import annotations

import json

import torch
from train_helpers import run_train, tiny_config, weights, write_config

from flowgru.model import FlowGRU, ModelConfig


def test_two_process_gloo_matches_one_process(tmp_path):
    # Two numerical traps make a float-tolerance comparison meaningless, so this config
    # avoids both: (1) the SI loss takes log(relu(d)) with exact zeros set to 1e-3, so a
    # rounding-level change that lifts an output from 0 to 1e-7 changes its gradient by
    # ~1e7; the toy clips carry no depth here (data.gt: none), leaving the smoothness and
    # photometric terms. (2) Adam's step is ~lr * sign(g) where |g| >> eps, so elements with
    # rounding-level gradients would take whole steps either way; with eps far above |g| the
    # step is lr/eps * m, linear in the gradient, and rounding stays rounding.
    cfg = tiny_config(
        data={"gt": "none"},
        train={"max_steps": 3, "batch_size": 4, "epochs": 2, "ckpt_every": 2},
        optim={"lr": 1.0, "eps": 10.0},
    )
    config = write_config(tmp_path / "tiny.yaml", cfg)
    run_train(config, tmp_path / "ddp", nproc=2)
    run_train(config, tmp_path / "single", nproc=1)

    ddp, single = weights(tmp_path / "ddp"), weights(tmp_path / "single")
    torch.manual_seed(cfg["train"]["seed"])
    init = FlowGRU(ModelConfig(width=0.125)).state_dict()
    moved = max(float((single[k] - init[k]).abs().max()) for k in init)
    diff = max(float((ddp[k] - single[k]).abs().max()) for k in init)
    assert moved > 1e-4  # 3 steps x 3 updates actually changed the weights
    assert diff < 1e-3 * moved, (diff, moved)

    records = [json.loads(line) for line in open(tmp_path / "ddp" / "log.jsonl")]
    start = records[0]
    assert start["event"] == "start" and start["world_size"] == 2
    assert [r["step"] for r in records if r["event"] == "train"] == [1, 2, 3]  # rank 0 only
    ckpts = sorted(p.name for p in (tmp_path / "ddp" / "checkpoints").iterdir())
    assert ckpts == ["ckpt_00000002.pt", "ckpt_00000003.pt"]
    state = torch.load(tmp_path / "ddp" / "checkpoints" / ckpts[-1], weights_only=True)
    assert len(state["rng"]) == 2 and state["world_size"] == 2  # per-rank RNG states
