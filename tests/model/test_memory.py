"""Flow-guided memory: confidence (eq. 6), gates (eqs. 2-5), ablation modes."""

import numpy as np
import torch

from flowgru.model.config import ModelConfig
from flowgru.model.memory import FlowGuidedMemory, matching_confidence
from flowgru.ops.warp import backward_warp


def test_confidence_is_one_for_a_frame_on_itself():
    frame = torch.randn(2, 3, 8, 10, generator=torch.Generator().manual_seed(0))
    warped = backward_warp(frame, torch.zeros(2, 2, 8, 10))
    assert torch.allclose(matching_confidence(frame, warped), torch.ones(2, 1, 8, 10))


def test_confidence_is_near_zero_for_unrelated_frames():
    # Standardised frames, as the model feeds them: per channel |a − b| = |X|, X ~ N(0, 2), and
    # E[exp(−|X|/c)] = 2 exp(σ²/2c²) Φ(−σ/c); channels are independent, so the expectation of
    # the confidence is that to the power 3 (c = 1 for the paper's sum, c = 3 for the mean).
    from scipy.stats import norm

    g = torch.Generator().manual_seed(1)
    a = torch.randn(1, 3, 64, 64, generator=g)
    b = torch.randn(1, 3, 64, 64, generator=g)
    sigma = 2**0.5
    for reduce, c in (("sum", 1), ("mean", 3)):
        expected = (2 * np.exp(sigma**2 / (2 * c * c)) * norm.cdf(-sigma / c)) ** 3
        measured = matching_confidence(a, b, 1.0, reduce).mean().item()
        assert abs(measured - expected) < 0.02
    assert matching_confidence(a, b, 1.0, "sum").mean() < 0.1


def test_confidence_formula_mean_and_sum():
    a = torch.zeros(1, 3, 1, 1)
    b = torch.tensor([0.3, 0.6, 0.9]).view(1, 3, 1, 1)
    assert torch.isclose(matching_confidence(a, b, 2.0, "mean"), torch.tensor(torch.e**-1.2))
    assert torch.isclose(matching_confidence(a, b, 1.0, "sum"), torch.tensor(torch.e**-1.8))


def _memory(**kw):
    config = ModelConfig(width=0.25, **kw)
    hidden = config.channels(64)
    memory = FlowGuidedMemory(
        32,
        hidden,
        config.memory,
        confidence=config.confidence,
        epsilon=config.epsilon,
        reduce=config.confidence_reduce,
    )
    return memory, hidden


def test_update_gate_zero_passes_the_warped_state_through():
    memory, hidden_ch = _memory(confidence=False)
    with torch.no_grad():  # force z = sigmoid(-inf) = 0
        memory.x_update.weight.zero_()
        memory.x_update.bias.fill_(-1e4)
    g = torch.Generator().manual_seed(2)
    x = torch.randn(1, 32, 6, 8, generator=g)
    hidden = torch.randn(1, hidden_ch, 6, 8, generator=g)
    flow = torch.zeros(1, 2, 6, 8)
    flow[:, 0] = 1.0
    frame = torch.randn(1, 3, 6, 8, generator=g)
    new_hidden, _ = memory(x, hidden, flow, frame, frame)
    assert torch.allclose(new_hidden, backward_warp(hidden, flow), atol=1e-6)


def test_warped_state_is_weighted_by_confidence():
    memory, hidden_ch = _memory()
    g = torch.Generator().manual_seed(3)
    hidden = torch.randn(1, hidden_ch, 6, 8, generator=g)
    frame, prev = torch.randn(2, 1, 3, 6, 8, generator=g)
    flow = torch.zeros(1, 2, 6, 8)
    aligned, conf = memory.align(hidden, flow, frame, prev)
    assert torch.allclose(conf, torch.exp(-(frame - prev).abs().mean(1, keepdim=True)))
    assert torch.allclose(aligned, conf * hidden, atol=1e-5)


def test_ablation_modes():
    g = torch.Generator().manual_seed(4)
    hidden = torch.randn(1, 16, 6, 8, generator=g)
    frame, prev = torch.randn(2, 1, 3, 6, 8, generator=g)
    flow = torch.ones(1, 2, 6, 8)
    conv, _ = _memory(memory="convgru")
    none, _ = _memory(memory="none")
    assert torch.equal(conv.align(hidden, flow, frame, prev)[0], hidden)
    assert torch.equal(none.align(hidden, flow, frame, prev)[0], torch.zeros_like(hidden))
