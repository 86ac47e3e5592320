"""A small model overfits one short synthetic sequence and learns to refine its input flow."""

import pytest
import torch
import torch.nn.functional as F

from flowgru import FlowGRU, ModelConfig
from flowgru.losses import flowgru_loss
from flowgru.ops.warp import backward_warp

SHIFT = 2.0  # pixels per frame: frame_t(p) = frame_{t−1}(p + SHIFT), backward flow (+2, 0)


def _sequence(frames=3, height=24, width=32, seed=0):
    """A textured plane sliding left; depth is a smooth field that moves with the texture."""
    g = torch.Generator().manual_seed(seed)
    full = width + int(SHIFT) * frames

    def field(cells: int) -> torch.Tensor:  # smooth random field, 1×C×height×full
        coarse = torch.rand(1, 4, height // cells + 2, full // cells + 2, generator=g)
        return F.interpolate(coarse, scale_factor=cells, mode="bicubic")[..., :height, :full]

    low, high = field(8), field(2)
    canvas = (0.6 * low[:, :3] + 0.4 * high[:, :3]).clamp(0, 1)
    depth_canvas = 1 + 4 * low[:, :1].clamp(0, 1) ** 2  # visible through the colour
    s = int(SHIFT)
    images = torch.stack([canvas[0, :, :, s * t : s * t + width] for t in range(frames)])[None]
    depth = torch.stack([depth_canvas[0, :, :, s * t : s * t + width] for t in range(frames)])
    true_flow = torch.zeros(1, frames, 2, height, width)
    true_flow[:, :, 0] = SHIFT
    noisy = true_flow + torch.randn(true_flow.shape, generator=g) * 1.5
    return images, depth[None], true_flow, noisy


def _photometric_error(images, flow):
    return (
        (
            images[:, 1:]
            - backward_warp(images[:, :-1].flatten(0, 1), flow.flatten(0, 1)).view_as(images[:, 1:])
        )
        .abs()[..., 4:-4, 4:-4]
        .mean()
    )


@pytest.fixture
def one_thread():
    """24×32 maps gain nothing from a second thread, and a team of two loses a time slice at
    every barrier when another process holds a core: 200 steps took 10 s alone and 254 s (of
    CPU, spinning) beside a second job on 2 cores. One thread makes the time the same either
    way."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_small_model_overfits_and_refines_its_flow(one_thread):
    torch.manual_seed(0)
    images, depth, true_flow, noisy = _sequence()
    model = FlowGRU(ModelConfig(width=0.125, init="residual"))
    optimiser = torch.optim.Adam(model.parameters(), lr=5e-3)

    def sequence_loss():
        depths, extras, _ = model.forward_sequence(images, noisy, bptt=3)
        totals = [flowgru_loss(depths[:, t], depth[:, t], extras[t])["total"] for t in range(1, 3)]
        return torch.stack(totals).mean(), extras

    first, _ = sequence_loss()
    for _ in range(200):
        optimiser.zero_grad()
        loss, _ = sequence_loss()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        last, extras = sequence_loss()
    assert last.item() < 0.1 * first.item()

    refined = torch.stack([extras[t]["flows"][0] for t in range(1, 3)], dim=1)
    assert _photometric_error(images, refined) < 0.8 * _photometric_error(images, noisy[:, 1:])
    assert _photometric_error(images, true_flow[:, 1:]) < _photometric_error(images, noisy[:, 1:])
