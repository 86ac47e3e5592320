"""Backward warp against shifts, hand-computed bilinear interpolation, clamping, gradients."""

import pytest
import torch

from flowgru.ops.warp import backward_warp, backward_warp_in_bands, resize_flow


def _image(n=1, c=2, h=6, w=7, seed=0):
    return torch.rand(n, c, h, w, generator=torch.Generator().manual_seed(seed))


def test_integer_flow_is_a_shift():
    src = _image()
    flow = torch.zeros(1, 2, 6, 7)
    flow[:, 0] = 2.0  # sample 2 pixels to the right
    flow[:, 1] = -1.0  # and 1 pixel up
    out = backward_warp(src, flow)
    # out(y, x) = src(y - 1, x + 2) wherever that is inside the image
    assert torch.allclose(out[:, :, 1:, :-2], src[:, :, :-1, 2:])


def test_subpixel_flow_is_bilinear_by_hand():
    src = _image(c=1, seed=1)
    flow = torch.zeros(1, 2, 6, 7)
    flow[:, 0], flow[:, 1] = 0.25, 0.6
    out = backward_warp(src, flow)
    y, x = 2, 3
    s = src[0, 0]
    fx, fy = 0.25, 0.6
    expected = (1 - fy) * ((1 - fx) * s[y, x] + fx * s[y, x + 1]) + fy * (
        (1 - fx) * s[y + 1, x] + fx * s[y + 1, x + 1]
    )
    assert torch.allclose(out[0, 0, y, x], expected, atol=1e-6)


def test_border_coordinates_clamp():
    src = _image(c=1, seed=2)
    flow = torch.zeros(1, 2, 6, 7)
    flow[:, 0] = -100.0  # far left: every sample clamps to column 0
    flow[:, 1] = 100.0  # far down: row 5
    out = backward_warp(src, flow)
    assert torch.allclose(out[0, 0], src[0, 0, 5, 0].expand(6, 7))


def test_gradients_reach_the_flow():
    src = _image(c=1, seed=3)
    flow = torch.full((1, 2, 6, 7), 0.3, requires_grad=True)
    backward_warp(src, flow).sum().backward()
    assert flow.grad is not None and flow.grad.abs().sum() > 0


def test_resize_flow_rescales_vectors():
    flow = torch.ones(1, 2, 8, 12)
    flow[:, 1] = 2.0
    half = resize_flow(flow, 4, 6)
    assert torch.allclose(half[:, 0], torch.full((1, 4, 6), 0.5))
    assert torch.allclose(half[:, 1], torch.full((1, 4, 6), 1.0))


def test_warp_in_bands_is_the_warp_band_by_band():
    src = _image(c=5, h=12, w=9, seed=4).contiguous(memory_format=torch.channels_last)
    flow = 3 * torch.randn(1, 2, 12, 9, generator=torch.Generator().manual_seed(5))
    whole = backward_warp(src, flow)
    for bands in (1, 2, 3, 4, 6):
        out = backward_warp_in_bands(src, flow, bands)
        assert out.shape == (1, 5, bands, 12 // bands, 9)
        assert torch.equal(out.flatten(2, 3), whole)  # bilinear weights per pixel: same bits
    with pytest.raises(ValueError, match="divisible by 5"):
        backward_warp_in_bands(src, flow, 5)
    with pytest.raises(ValueError, match="1×C×H×W source"):
        backward_warp_in_bands(src.expand(2, -1, -1, -1), flow.expand(2, -1, -1, -1), 2)
