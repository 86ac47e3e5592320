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


def test_official_resize_keeps_flow_vectors_unscaled():
    # The authors' script resizes the flow to 1242x376 with INTER_AREA and does not rescale
    # its vectors: a uniform 4 px flow at 320x960 stays 4 px (bilinear rescaling: 5.175 px).
    from flowgru.evaluate.temporal import _prepare

    flow = np.zeros((320, 960, 2))
    flow[..., 0] = 4.0
    depth = np.ones((320, 960))
    image = np.zeros((320, 960, 3))
    *_, f = _prepare(depth, depth, image, image, flow, "official")
    assert tuple(f.shape[-2:]) == OFFICIAL_SIZE
    assert float(f[0, 0].min()) == pytest.approx(4.0) and float(f[0, 0].max()) == pytest.approx(4)
    *_, f_paper = _prepare(depth, depth, image, image, flow, "paper")
    assert float(f_paper[0, 0].mean()) == pytest.approx(4.0)  # paper: same size, untouched


def test_official_area_resize_is_cv2_inter_area():
    import cv2

    from flowgru.evaluate.temporal import _prepare

    rng = np.random.default_rng(5)
    depth = rng.uniform(1, 50, (200, 600))
    image = rng.uniform(0, 255, (200, 600, 3))
    d, _, i, _, _ = _prepare(depth, depth, image, image, np.zeros((200, 600, 2)), "official")
    want = cv2.resize(depth, (1242, 376), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(d[0, 0].numpy(), want, rtol=0, atol=1e-9)
    want_i = cv2.resize(image, (1242, 376), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(i[0].permute(1, 2, 0).numpy(), want_i, rtol=0, atol=1e-9)


def test_official_tdt_ratio_uses_all_prediction_pixels():
    from flowgru.evaluate.temporal import official_tdt_ratio

    gt = np.zeros((4, 4))
    gt[0, :3] = [10.0, 20.0, 30.0]  # median 20 over the valid pixels only
    pred = np.arange(1, 17, dtype=np.float64).reshape(4, 4)  # median of all 16: 8.5
    assert official_tdt_ratio(pred, gt) == pytest.approx(20.0 / 8.5)
    assert official_tdt_ratio(pred, np.zeros((4, 4))) is None
