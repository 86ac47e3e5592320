"""Truncated BPTT: K = 1 and K = 3 both train, and K = 3 back-propagates through 3 frames."""

from __future__ import annotations

import json

import pytest
import torch
from train_helpers import tiny_config

from flowgru.losses import LossWeights
from flowgru.model import FlowGRU, ModelConfig
from flowgru.train.config import config_from_dict
from flowgru.train.loop import WindowRunner, _prepare_batch, train
from flowgru.train.toy import ToyClips


def _losses(out_dir) -> list[float]:
    with open(out_dir / "log.jsonl", encoding="utf-8") as f:
        records = [json.loads(line) for line in f]
    return [r["total"] for r in records if r["event"] == "train"]


@pytest.mark.parametrize("bptt", [1, 3])
def test_loss_falls_on_a_tiny_overfit(tmp_path, bptt):
    torch.set_num_threads(1)
    cfg = config_from_dict(
        tiny_config(data={"samples": 2}, train={"epochs": 14, "batch_size": 2, "bptt": bptt})
    )
    summary = train(cfg, tmp_path)
    assert summary["step"] == 14
    assert summary["updates"] == 14 * (3 if bptt == 1 else 1)  # one update per window
    losses = _losses(tmp_path)
    assert len(losses) == 14
    first, last = sum(losses[:3]) / 3, sum(losses[-3:]) / 3
    assert last < 0.85 * first, losses


def _encoder_outputs(net: FlowGRU) -> tuple[list[torch.Tensor], object]:
    captured: list[torch.Tensor] = []

    def hook(_module, _inputs, output):
        x = output[0]
        x.retain_grad()
        captured.append(x)

    return captured, net.encoder.register_forward_hook(hook)


def test_k3_backpropagates_through_three_frames_and_k1_does_not():
    torch.manual_seed(0)
    net = FlowGRU(ModelConfig(width=0.125))
    runner = WindowRunner(net, LossWeights())
    batch = _prepare_batch(
        torch.utils.data.default_collate([ToyClips(2, 3, (32, 64))[0]]), torch.device("cpu")
    )
    captured, handle = _encoder_outputs(net)

    # K = 3: the window's loss reaches frame 0's encoder also through frames 1 and 2.
    loss3, _, _, _ = runner(batch, 0, 3, None)
    loss3.backward()
    grad_k3 = captured[0].grad.clone()
    assert grad_k3.abs().sum() > 0
    # K = 1: frame 0's own window gives a different gradient (frame 0's loss only) ...
    net.zero_grad()
    captured.clear()
    loss1, _, state, _ = runner(batch, 0, 1, None)
    (loss1 / 3).backward()
    grad_own = captured[0].grad.clone()
    assert not torch.allclose(grad_own, grad_k3, rtol=1e-3, atol=1e-8)
    # ... and the next windows, entered with the detached state, give frame 0 none at all.
    for t in (1, 2):
        loss, _, state, _ = runner(batch, t, t + 1, state)
        loss.backward()
        assert captured[t].grad is not None and captured[t].grad.abs().sum() > 0
    assert torch.equal(captured[0].grad, grad_own)
    handle.remove()


def test_k3_gradient_reaches_first_frame_input_pixels():
    torch.manual_seed(0)
    net = FlowGRU(ModelConfig(width=0.125))
    runner = WindowRunner(net, LossWeights())
    batch = _prepare_batch(
        torch.utils.data.default_collate([ToyClips(2, 3, (32, 64))[1]]), torch.device("cpu")
    )
    # the loss of the last frame of a 3-frame window alone, as a function of frame 0's pixels
    frames = batch["frames"].clone().requires_grad_(True)
    last_only = dict(batch, frames=frames, depth=batch["depth"].clone())
    last_only["depth"][:, :2] = 0  # no depth targets on frames 0 and 1
    weights = LossWeights(depth_smoothness=0.0, flow=0.0)  # only the SI term of frame 2 counts
    runner.weights = weights
    loss, _, _, _ = runner(last_only, 0, 3, None)
    (g3,) = torch.autograd.grad(loss, frames)
    # the same through K = 1 windows: frame 2's window cannot see frame 0
    state = None
    for t in range(3):
        loss, _, state, _ = runner(last_only, t, t + 1, state)
    (g1,) = torch.autograd.grad(loss, frames, allow_unused=True)
    assert g3[:, 0].abs().sum() > 0
    assert g1 is None or g1[:, 0].abs().sum() == 0
