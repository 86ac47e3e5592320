"""TDT (eqs. 14-15) on sequences whose answer is known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from flowgru.evaluate.temporal import (
    OFFICIAL_SIZE,
    confidence_mask,
    frame_tdt,
    tdt_error_map,
    tdt_from_error_map,
)


def shift_by_flow(source: np.ndarray, u: int, v: int) -> np.ndarray:
    """``out(y, x) = source(clamp(y + v), clamp(x + u))``: exactly consistent with flow (u, v)."""
    h, w = source.shape[:2]
    ys = np.clip(np.arange(h) + v, 0, h - 1)
    xs = np.clip(np.arange(w) + u, 0, w - 1)
    return source[ys][:, xs]


def make_pair(h: int, w: int, u: int, v: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    prev_depth = rng.uniform(2.0, 60.0, size=(h, w))
    prev_image = rng.uniform(0.0, 255.0, size=(h, w, 3))
    flow = np.zeros((h, w, 2), np.float32)
    flow[..., 0], flow[..., 1] = u, v
    return prev_depth, prev_image, flow


@pytest.mark.parametrize("protocol", ["paper", "official"])
def test_consistent_sequence_scores_zero(protocol):
    h, w = OFFICIAL_SIZE if protocol == "official" else (40, 64)
    prev_depth, prev_image, flow = make_pair(h, w, u=3, v=-2)
    depth = shift_by_flow(prev_depth, 3, -2)
    image = shift_by_flow(prev_image, 3, -2)
    m = frame_tdt(depth, prev_depth, image, prev_image, flow, protocol=protocol)
    assert m["tdt"] == pytest.approx(0.0, abs=1e-9)
    assert m["tdt_lt1"] == m["tdt_lt2"] == m["tdt_lt3"] == 1.0
    assert m["confident"] == 1.0


def test_consistent_on_interior_pixels_only():
    # D^t defined only by the interior shift: the border columns/rows are different, but the
    # interior (where p + flow lies inside the frame) has zero error.
    h, w, u, v = 30, 50, 4, 2
    prev_depth, prev_image, flow = make_pair(h, w, u, v, seed=1)
    depth = np.full((h, w), 100.0)
    depth[: h - v, : w - u] = prev_depth[v:, u:]
    image = shift_by_flow(prev_image, u, v)
    err, conf = tdt_error_map(depth, prev_depth, image, prev_image, flow)
    assert np.abs(err[: h - v, : w - u]).max() < 1e-9
    assert conf.all()
    assert (err[h - v :, :] > 1).all() and (err[:, w - u :] > 1).all()


@pytest.mark.parametrize("protocol", ["paper", "official"])
def test_known_perturbation_closed_form(protocol):
    # D^t = D̄^t + c everywhere; I^t = Ī^t except a block brightened by 100 grey levels, which is
    # not confident. With N pixels and K confident ones:
    #   paper:    TDT = c·K/N     official: TDT = c
    #   TDT<1 = (N - K)/N (c = 1.5 >= 1), TDT<2 = TDT<3 = 1.
    h, w = OFFICIAL_SIZE if protocol == "official" else (48, 80)
    c = 1.5
    prev_depth, prev_image, flow = make_pair(h, w, u=-5, v=1, seed=2)
    depth = shift_by_flow(prev_depth, -5, 1) + c
    image = shift_by_flow(prev_image, -5, 1)
    image[5:20, 10:40] += 100.0
    n = h * w
    k = n - 15 * 30
    m = frame_tdt(depth, prev_depth, image, prev_image, flow, protocol=protocol)
    expected = c * k / n if protocol == "paper" else c
    assert m["tdt"] == pytest.approx(expected, rel=1e-9)
    assert m["tdt_lt1"] == pytest.approx((n - k) / n)
    assert m["tdt_lt2"] == 1.0 and m["tdt_lt3"] == 1.0
    assert m["confident"] == pytest.approx(k / n)


def test_official_resizes_to_1242x376():
    # A constant offset survives bilinear resizing: official TDT = c at any input size.
    h, w, c = 30, 90, 2.5
    prev_depth, prev_image, flow = make_pair(h, w, 0, 0, seed=3)
    err, conf = tdt_error_map(
        prev_depth + c, prev_depth, prev_image, prev_image, flow, protocol="official"
    )
    assert err.shape == OFFICIAL_SIZE
    m = tdt_from_error_map(err, conf, protocol="official")
    assert m["tdt"] == pytest.approx(c)
    assert m["tdt_lt1"] == 0.0 and m["tdt_lt2"] == 0.0 and m["tdt_lt3"] == 1.0


def test_depth_resized_to_image_size_in_paper_protocol():
    h, w = 20, 30
    prev_depth = np.full((10, 15), 7.0)
    _, image, flow = make_pair(h, w, 0, 0)
    m = frame_tdt(prev_depth + 0.5, prev_depth, image, image, flow)
    assert m["tdt"] == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("diff", "paper", "official"),
    [
        # paper: exp(-0.5 * sum) > 0.05  <=>  sum < 2 ln 20 = 5.9915
        # official: exp(-0.5 * mean) > 0.05  <=>  mean < 5.9915
        ((0.0, 0.0, 0.0), True, True),
        ((2.0, 2.0, 1.9), True, True),  # sum 5.9
        ((2.0, 2.0, 2.0), False, True),  # sum 6, mean 2
        ((5.9, 5.9, 5.9), False, True),  # mean 5.9
        ((6.0, 6.0, 6.0), False, False),  # mean 6
        ((-3.0, 3.0, 0.0), False, True),  # |.| per channel: sum 6, mean 2
    ],
)
def test_confidence_threshold_formula(diff, paper, official):
    image = torch.full((1, 3, 1, 1), 100.0, dtype=torch.float64)
    warped = image - torch.tensor(diff, dtype=torch.float64).view(1, 3, 1, 1)
    assert bool(confidence_mask(image, warped, protocol="paper")[0, 0, 0]) is paper
    assert bool(confidence_mask(image, warped, protocol="official")[0, 0, 0]) is official
    l1 = sum(abs(d) for d in diff)
    assert paper == (math.exp(-0.5 * l1) > 0.05)
    assert official == (math.exp(-0.5 * l1 / 3) > 0.05)


def test_confidence_parameters():
    image = torch.zeros((1, 3, 1, 1), dtype=torch.float64)
    warped = torch.ones((1, 3, 1, 1), dtype=torch.float64)  # L1 = 3
    assert not confidence_mask(image, warped, eps=1.0, th=0.05)[0, 0, 0]  # e^-3 = .0498
    assert confidence_mask(image, warped, eps=1.0, th=0.04)[0, 0, 0]


def test_official_no_confident_pixel_is_nan():
    err = np.zeros((4, 4))
    conf = np.zeros((4, 4), bool)
    assert math.isnan(tdt_from_error_map(err, conf, protocol="official")["tdt"])
    assert tdt_from_error_map(err, conf, protocol="paper")["tdt"] == 0.0


def test_unknown_protocol():
    with pytest.raises(ValueError, match="protocol"):
        tdt_from_error_map(np.zeros((2, 2)), np.zeros((2, 2), bool), protocol="x")
