"""Losses against eq. 8 on hand-made values, an independent SSIM, and closed forms."""

import math

import numpy as np
import pytest
import torch
from scipy.ndimage import uniform_filter

from flowgru.losses import (
    edge_aware_smoothness,
    flowgru_loss,
    photometric_loss,
    release_smoothness,
    scale_invariant_loss,
    smoothness,
)
from flowgru.ops.image import ssim


def test_scale_invariant_equals_eq8_by_hand():
    depth = torch.tensor([[[[2.0, 4.0], [1.0, 8.0]]]])
    gt = torch.tensor([[[[1.0, 4.0], [2.0, 0.0]]]])  # last pixel invalid
    s = [math.log(2.0), 0.0, math.log(0.5)]
    n = 3
    expected = sum(v * v for v in s) / n - 0.5 * sum(s) ** 2 / n**2
    assert scale_invariant_loss(depth, gt, alpha=0.5).item() == pytest.approx(expected, rel=1e-6)


def test_scale_invariant_ignores_invalid_pixels():
    g = torch.Generator().manual_seed(0)
    depth = torch.rand(2, 1, 5, 6, generator=g) + 0.5
    gt = torch.rand(2, 1, 5, 6, generator=g) + 0.5
    gt[:, :, :2] = 0
    changed = depth.clone()
    changed[:, :, :2] = 123.0  # predictions where GT is invalid do not matter
    assert torch.allclose(scale_invariant_loss(depth, gt), scale_invariant_loss(changed, gt))


def test_scale_invariant_is_invariant_to_global_scale_at_alpha_one():
    g = torch.Generator().manual_seed(1)
    depth = torch.rand(1, 1, 4, 4, generator=g) + 0.5
    gt = torch.rand(1, 1, 4, 4, generator=g) + 0.5
    a = scale_invariant_loss(depth, gt, alpha=1.0)
    b = scale_invariant_loss(depth * 7.5, gt, alpha=1.0)
    assert torch.allclose(a, b, atol=1e-6)


def test_scale_invariant_zero_and_negative_predictions_become_1e3():
    depth = torch.tensor([[[[-1.0, 0.0]]]])
    gt = torch.tensor([[[[1e-3, 1e-3]]]])
    assert scale_invariant_loss(depth, gt).item() == pytest.approx(0.0, abs=1e-9)


def test_scale_invariant_without_valid_pixels_is_zero_with_gradient():
    depth = torch.rand(1, 1, 3, 3, requires_grad=True)
    loss = scale_invariant_loss(depth, torch.zeros(1, 1, 3, 3))
    loss.backward()
    assert loss.item() == 0.0


def _ssim_reference(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """SSIM map with scipy box filters (valid region), float64, one channel."""
    c1, c2 = 0.01**2, 0.03**2

    def box(a):
        return uniform_filter(a, size=3, mode="constant")[1:-1, 1:-1]

    mx, my = box(x), box(y)
    vx, vy = box(x * x) - mx**2, box(y * y) - my**2
    cxy = box(x * y) - mx * my
    return ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))


def test_ssim_matches_an_independent_implementation():
    rng = np.random.default_rng(2)
    x = rng.random((2, 3, 12, 15))
    y = np.clip(x + 0.1 * rng.standard_normal(x.shape), 0, 1)
    ours = ssim(torch.from_numpy(x).float(), torch.from_numpy(y).float()).numpy()
    for n in range(2):
        for c in range(3):
            ref = _ssim_reference(x[n, c], y[n, c])
            assert np.abs(ours[n, c] - ref).max() < 1e-4


def test_ssim_of_identical_images_is_one():
    x = torch.rand(1, 3, 8, 8, generator=torch.Generator().manual_seed(3))
    assert torch.allclose(ssim(x, x), torch.ones(1, 3, 6, 6), atol=1e-5)


def test_photometric_loss_is_zero_for_identical_and_l1_for_constant_images():
    x = torch.rand(1, 3, 8, 8, generator=torch.Generator().manual_seed(4))
    assert photometric_loss(x, x).item() == pytest.approx(0.0, abs=1e-6)
    a, b = torch.full((1, 3, 6, 6), 0.2), torch.full((1, 3, 6, 6), 0.5)
    # constant images: SSIM = (2ab + C1) / (a² + b² + C1) (no structure term difference)
    c1 = 0.01**2
    s = (2 * 0.2 * 0.5 + c1) / (0.2**2 + 0.5**2 + c1)
    expected = 0.85 * (1 - s) / 2 + 0.15 * 0.3
    assert photometric_loss(a, b).item() == pytest.approx(expected, rel=1e-4)


def test_edge_aware_smoothness_closed_form():
    # field = x² along columns: second difference 2 everywhere in x, 0 in y; flat image
    field = (torch.arange(6.0) ** 2).view(1, 1, 1, 6).expand(1, 1, 4, 6)
    image = torch.zeros(1, 3, 4, 6)
    assert edge_aware_smoothness(field, image, gamma=10).item() == pytest.approx(2.0)
    # an image edge of second difference 1 in every channel weights it by exp(-10)
    image = (torch.arange(6.0) ** 2 / 2).view(1, 1, 1, 6).expand(1, 3, 4, 6)
    assert edge_aware_smoothness(field, image, gamma=10).item() == pytest.approx(
        2.0 * math.exp(-10.0), rel=1e-5
    )


def test_total_uses_the_paper_weights():
    g = torch.Generator().manual_seed(5)
    depth = torch.rand(1, 1, 16, 16, generator=g) + 1
    gt = torch.rand(1, 1, 16, 16, generator=g) + 1
    images = [torch.rand(1, 3, s, s, generator=g) for s in (16, 8, 4)]
    prev = [torch.rand(1, 3, s, s, generator=g) for s in (16, 8, 4)]
    flows = [torch.randn(1, 2, s, s, generator=g) for s in (16, 8, 4)]
    t = flowgru_loss(depth, gt, {"images": images, "prev_images": prev, "flows": flows})
    flow_part = sum(t[f"photo_{i}"] + 0.1 * t[f"flow_smooth_{i}"] for i in (1, 2, 3))
    expected = t["si"] + 0.1 * t["depth_smooth"] + 0.05 * flow_part
    assert torch.allclose(t["total"], expected)


def _release_smoothness_loops(field: np.ndarray, image: np.ndarray, gamma: float) -> float:
    """NOTES.md's release form written out with explicit loops (an independent check)."""

    def gx(a):
        return a[:, :, :-1] - a[:, :, 1:]

    def gy(a):
        return a[:, :-1, :] - a[:, 1:, :]

    def s(d, i):
        total = 0.0
        for g in (gx, gy):
            gd, gi = g(d), g(i)
            _, h, w = gd.shape
            acc = 0.0
            for y in range(h):
                for x in range(w):
                    weight = math.exp(-gamma * np.mean(np.abs(gi[:, y, x])))
                    acc += np.mean(np.abs(gd[:, y, x])) * weight
            total += 0.5 * acc / (h * w)
        return total

    return 0.5 * (s(gx(field), gx(image)) + s(gy(field), gy(image)))


def test_release_smoothness_matches_an_independent_loop_implementation():
    g = torch.Generator().manual_seed(3)
    field = torch.rand(1, 1, 7, 9, generator=g)
    image = torch.rand(1, 3, 7, 9, generator=g) * 0.2
    want = _release_smoothness_loops(field[0].numpy(), image[0].numpy(), 10.0)
    assert release_smoothness(field, image, 10.0).item() == pytest.approx(want, rel=1e-5)


def test_release_smoothness_closed_forms_and_the_mixed_term():
    flat = torch.zeros(1, 3, 5, 6)
    y, x = torch.meshgrid(torch.arange(5.0), torch.arange(6.0), indexing="ij")
    # x²: ∂xx = 2 only; weight ¼ → ½ · (½ · 2) = 0.5 (second_order form: 2)
    quad = (x**2)[None, None]
    assert release_smoothness(quad, flat).item() == pytest.approx(0.5)
    assert smoothness(quad, flat, form="second_order").item() == pytest.approx(2.0)
    # x·y: only the mixed derivative (= 1), counted twice with ¼ each → 0.5 (second_order: 0)
    mixed = (x * y)[None, None]
    assert release_smoothness(mixed, flat).item() == pytest.approx(0.5)
    assert smoothness(mixed, flat, form="second_order").item() == pytest.approx(0.0)
    with pytest.raises(ValueError, match="smoothness form"):
        smoothness(mixed, flat, form="laplacian")


def test_presets_pick_the_smoothness_form():
    from flowgru.model.config import ModelConfig

    assert ModelConfig(variant="official").smoothness == "release"
    assert ModelConfig(variant="paper").smoothness == "second_order"
