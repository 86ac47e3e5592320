"""Eigen metrics, crops and median scaling against values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flowgru.errors import DataError
from flowgru.evaluate.accuracy import (
    compute_errors,
    crop_bounds,
    crop_mask,
    frame_accuracy,
    mean_metrics,
    valid_mask,
)

# A 2×3 example. gt 0 is invalid, so five pixels count (gt, pred):
#   (2, 1) (4, 4) (8, 6) (10, 6) (20, 30)
# gt - pred        : 1, 0, 2, 4, -10
# |gt-pred|/gt     : .5, 0, .25, .4, .5          -> abs_rel = 1.65 / 5 = 0.33
# (gt-pred)^2/gt   : .5, 0, .5, 1.6, 5           -> sq_rel  = 7.6 / 5  = 1.52
# (gt-pred)^2      : 1, 0, 4, 16, 100            -> rmse    = sqrt(121 / 5) = sqrt(24.2)
# ln gt - ln pred  : ln 2, 0, ln 4/3, ln 5/3, ln 2/3
# max(gt/p, p/gt)  : 2, 1, 1.333, 1.667, 1.5
#   < 1.25 -> 1 of 5; < 1.5625 -> 3 of 5; < 1.953125 -> 4 of 5
GT = np.array([[2.0, 4.0, 8.0], [10.0, 20.0, 0.0]], dtype=np.float32)
PRED = np.array([[1.0, 4.0, 6.0], [6.0, 30.0, 7.0]], dtype=np.float32)
EXPECTED = {
    "abs_rel": 0.33,
    "sq_rel": 1.52,
    "rmse": math.sqrt(24.2),
    "rmse_log": math.sqrt(
        (math.log(2) ** 2 + 0 + math.log(4 / 3) ** 2 + math.log(5 / 3) ** 2 + math.log(2 / 3) ** 2)
        / 5
    ),
    "a1": 0.2,
    "a2": 0.6,
    "a3": 0.8,
}


def test_hand_made_metrics():
    m = frame_accuracy(PRED, GT, crop="none", median_scaling=False)
    for key, value in EXPECTED.items():
        assert m[key] == pytest.approx(value, rel=1e-6), key
    assert m["pixels"] == 5
    assert m["scale"] == 1.0


def test_compute_errors_on_vectors():
    mask = GT > 0
    m = compute_errors(GT[mask], PRED[mask])
    for key, value in EXPECTED.items():
        assert m[key] == pytest.approx(value, rel=1e-6), key


def test_median_scaling_hand_example():
    # medians over valid pixels: gt {2,4,8,10,20} -> 8, pred {1,4,6,6,30} -> 6: ratio 4/3
    m = frame_accuracy(PRED, GT, crop="none")
    assert m["scale"] == pytest.approx(8 / 6)
    scaled = PRED[GT > 0] * (8 / 6)
    expected = compute_errors(GT[GT > 0], scaled)
    for key in EXPECTED:
        assert m[key] == pytest.approx(expected[key], rel=1e-5)


def test_prediction_three_times_gt_scores_perfectly():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1.0, 70.0, size=(375, 1242)).astype(np.float32)
    gt[rng.random(gt.shape) < 0.7] = 0  # sparse, like Velodyne
    pred = np.where(gt > 0, gt * 3, 5.0).astype(np.float32)
    m = frame_accuracy(pred, gt)
    assert m["scale"] == pytest.approx(1 / 3, rel=1e-6)
    assert m["abs_rel"] < 1e-6 and m["sq_rel"] < 1e-5 and m["rmse"] < 1e-4
    assert m["rmse_log"] < 1e-6
    assert m["a1"] == m["a2"] == m["a3"] == 1.0


def test_without_median_scaling_gt_times_three_is_wrong():
    gt = np.full((10, 10), 10.0, np.float32)
    m = frame_accuracy(gt * 3, gt, crop="none", median_scaling=False)
    assert m["abs_rel"] == pytest.approx(2.0)
    assert m["a3"] == 0.0


def test_clamping_to_cap_and_min_depth():
    gt = np.array([[10.0, 20.0]], np.float32)
    pred = np.array([[500.0, 0.0]], np.float32)  # -> clamped to 80 and to 1e-3
    m = frame_accuracy(pred, gt, crop="none", median_scaling=False)
    assert m["abs_rel"] == pytest.approx(((80 - 10) / 10 + (20 - 1e-3) / 20) / 2, rel=1e-6)


def test_prediction_resized_bilinear_to_gt_size():
    gt = np.full((376, 1241), 12.0, np.float32)
    pred = np.full((188, 620), 4.0, np.float32)
    m = frame_accuracy(pred, gt)
    assert m["scale"] == pytest.approx(3.0)
    assert m["abs_rel"] == pytest.approx(0.0, abs=1e-6)


def test_cap_1_to_50_setting():
    gt = np.array([[0.5, 1.0, 1.5, 49.0, 50.0, 60.0]], np.float32)
    mask = valid_mask(gt, min_depth=1.0, cap=50.0, crop="none")
    assert mask.tolist() == [[False, False, True, True, False, False]]
    mask = valid_mask(gt, crop="none")
    assert mask.tolist() == [[True, True, True, True, True, True]]


@pytest.mark.parametrize(
    ("crop", "size", "rows", "cols"),
    [
        # int(f * size) truncation, end exclusive: inclusive ranges below
        ("garg", (375, 1242), (153, 370), (44, 1196)),
        ("garg", (376, 1241), (153, 371), (44, 1195)),
        ("eigen", (375, 1242), (124, 341), (44, 1196)),
        ("eigen", (376, 1241), (124, 342), (44, 1195)),
        ("none", (376, 1241), (0, 375), (0, 1240)),
    ],
)
def test_crops_select_documented_rows_and_columns(crop, size, rows, cols):
    h, w = size
    mask = crop_mask(h, w, crop)
    kept_rows = np.flatnonzero(mask.any(axis=1))
    kept_cols = np.flatnonzero(mask.any(axis=0))
    assert (kept_rows[0], kept_rows[-1]) == rows
    assert (kept_cols[0], kept_cols[-1]) == cols
    assert len(kept_rows) == rows[1] - rows[0] + 1  # contiguous
    assert mask.sum() == len(kept_rows) * len(kept_cols)  # a rectangle
    top, bottom, left, right = crop_bounds(h, w, crop)
    assert (top, bottom - 1, left, right - 1) == (*rows, *cols)


def test_crop_excludes_pixels_from_metrics():
    gt = np.full((375, 1242), 10.0, np.float32)
    pred = gt.copy()
    pred[:153] = 1000.0  # above the Garg crop
    m = frame_accuracy(pred, gt, median_scaling=False)
    assert m["abs_rel"] == 0.0
    assert m["pixels"] == (371 - 153) * (1197 - 44)


def test_unknown_crop():
    with pytest.raises(ValueError, match="unknown crop"):
        crop_bounds(10, 10, "center")


@pytest.mark.parametrize(
    ("pred", "message"),
    [
        (np.full((4, 4), np.nan, np.float32), "NaN"),
        (np.zeros((4, 4), np.float32), "all zero"),
        (np.zeros((4, 4, 3), np.float32), "H×W"),
    ],
)
def test_bad_predictions_raise_data_error(pred, message):
    with pytest.raises(DataError, match=message) as info:
        frame_accuracy(pred, np.full((4, 4), 5.0, np.float32), name="some/file.png")
    assert "some/file.png" in str(info.value)


def test_zero_median_prediction_is_an_error():
    gt = np.full((2, 2), 5.0, np.float32)
    pred = np.array([[0.0, 0.0], [0.0, 1.0]], np.float32)
    with pytest.raises(DataError, match="median"):
        frame_accuracy(pred, gt, crop="none", name="p.png")


def test_no_valid_pixels_gives_none():
    gt = np.zeros((5, 5), np.float32)
    assert frame_accuracy(np.ones((5, 5), np.float32), gt, crop="none") is None


def test_mean_over_frames_is_unweighted():
    frames = [{"abs_rel": 0.1, "a1": 1.0}, {"abs_rel": 0.3, "a1": 0.5}]
    out = mean_metrics(frames, ("abs_rel", "a1", "rmse"))
    assert out == {"abs_rel": pytest.approx(0.2), "a1": pytest.approx(0.75), "rmse": None}


def test_official_protocol_scales_over_the_whole_frame_and_clamps_at_80():
    # GT: 10 m in the crop, 40 m in the top rows (outside the Garg crop). paper: the ratio is
    # taken inside the crop (10/1); official: over every GT pixel of the frame.
    h, w = 100, 200
    gt = np.full((h, w), 10.0)
    gt[:30] = 40.0
    pred = np.ones((h, w))
    paper = frame_accuracy(pred, gt, crop="garg")
    official = frame_accuracy(pred, gt, crop="garg", protocol="official")
    assert paper["scale"] == pytest.approx(10.0) and paper["abs_rel"] == pytest.approx(0.0)
    assert official["scale"] == pytest.approx(10.0)  # 70 % of pixels are 10 m: median 10
    gt[:60] = 40.0  # now most GT pixels of the frame are 40 m
    official = frame_accuracy(pred, gt, crop="garg", protocol="official")
    assert official["scale"] == pytest.approx(40.0)
    # clamp: [1e-3, 80] whatever min_depth and cap (paper: [min_depth, cap])
    from flowgru.evaluate.accuracy import scale_prediction

    pred = np.full((h, w), 100.0)
    pred[0, 0] = 1e-5
    kw = dict(cap=50.0, min_depth=1.0, median_scaling=False)
    scaled, _, _ = scale_prediction(pred, gt, protocol="official", **kw)
    assert scaled.max() == pytest.approx(80.0) and scaled.min() == pytest.approx(1e-3)
    scaled, _, _ = scale_prediction(pred, gt, **kw)
    assert scaled.max() == pytest.approx(50.0) and scaled.min() == pytest.approx(1.0)
