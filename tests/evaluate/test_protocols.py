"""The published protocols: VDA's TAE and NVDS's OPW, one hand-computed case per rule.

Every expected value is worked out by hand in the docstring or computed independently in the
test (a per-pixel loop for the whole VDA clip), never by calling the function under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flowgru.errors import DataError
from flowgru.evaluate.opw import (
    nvds_normalise,
    nvds_pair_opw,
    nvds_video_opw,
    nvds_warp,
    nvds_weight,
)
from flowgru.evaluate.tae import (
    VdaClipFit,
    vda_clip_tae,
    vda_crop,
    vda_depth,
    vda_direction_error,
    vda_fit,
    vda_pair,
    vda_prediction,
    vda_reproject,
    vda_tae,
)


def _K(fx, fy, cx, cy):
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def _pose(tx=0.0, ty=0.0, tz=0.0):
    T = np.eye(4)
    T[:3, 3] = (tx, ty, tz)
    return T


# -- TAE (VDA) ------------------------------------------------------------------------------
def test_crop_is_8_8_11_11_pixels_at_each_maps_own_resolution():
    a = np.arange(20 * 26).reshape(20, 26)
    c = vda_crop(a)
    assert c.shape == (4, 4) and c[0, 0] == a[8, 11] and c[-1, -1] == a[11, 14]
    # a prediction at twice the GT's size loses 8/11 pixels (not 16/22), then is resized
    pred = np.zeros((40, 52), np.float32)
    pred[8:32, 11:41] = 1.0  # exactly the region kept by the crop
    out = vda_prediction(pred, (4, 4))
    assert out.shape == (4, 4) and np.all(out == 1.0)
    with pytest.raises(DataError, match="too small"):
        vda_crop(np.zeros((16, 30)))


def test_scale_shift_per_clip_in_disparity_with_prediction_floor():
    """Two frames, one fit: (p, 1/gt) = (1, 0.5), (3, 1.5) give s = 0.5, t = 0. A third valid
    pixel predicted -5 is floored to 1e-3, and its gt makes 1/gt = 0.5e-3: still on the line.
    Pixels with gt = 0 or gt >= max_depth are ignored whatever their prediction."""
    big = 1e4
    preds = np.array([[[1.0, 99.0, -5.0]], [[3.0, 7.0, 42.0]]])
    gts = np.array([[[1 / 0.5 - 1e-8, 0.0, 1 / 0.5e-3 - 1e-8]], [[1 / 1.5 - 1e-8, big, 0.0]]])
    s, t = vda_fit(preds, gts, max_depth=big)
    assert s == pytest.approx(0.5, abs=1e-12) and t == pytest.approx(0.0, abs=1e-12)
    fit = VdaClipFit(big)
    for p, g in zip(preds, gts, strict=True):
        fit.add(p, g)
    assert fit.solve() == (pytest.approx(s, abs=1e-12), pytest.approx(t, abs=1e-12))
    # aligned depth: 1/max(s p + t, 1e-3) clipped to [1e-3, max_depth]
    depth = vda_depth(np.array([1.0, -5.0, 4.0]), 0.5, -1.0, max_depth=10.0)
    np.testing.assert_allclose(depth, [10.0, 10.0, 1.0])  # 1/1e-3 = 1000 -> 10; 1/1 = 1
    with pytest.raises(DataError, match="no valid ground-truth"):
        VdaClipFit(10.0).solve("scene0")


def test_reprojection_uses_k_as_given_on_the_integer_grid():
    """Forward motion 1 m towards a plane at 2 m, fx = fy = 1, cx = 2, cy = 1: pixel (x, y)
    lands at (2x − cx, 2y − cy) = (2x − 2, 2y − 1) with z' = 1: x = 1, 2, 3 -> 0, 2, 4 on
    row 1; everything else is outside."""
    depth = np.full((3, 5), 2.0)
    out = vda_reproject(depth, _K(1, 1, 2, 1), _pose(tz=-1.0))
    expected = np.zeros((3, 5))
    expected[1, [0, 2, 4]] = 1.0
    np.testing.assert_array_equal(out, expected)


def test_rounding_is_half_to_even():
    """A shift of exactly +0.5 pixel (fx = 1, z = 2, tx = 1): x + 0.5 rounds to the even
    neighbour: 0.5 -> 0, 1.5 -> 2, 2.5 -> 2, 3.5 -> 4, 4.5 -> 4 (half-up would give
    [0, 2, 2, 2, 2])."""
    out = vda_reproject(np.full((1, 5), 2.0), _K(1, 1, 0, 0), _pose(tx=1.0))
    np.testing.assert_array_equal(out[0], [2.0, 0.0, 2.0, 0.0, 2.0])


def test_no_z_buffer_last_write_in_row_major_order_wins():
    """x = 0 at 0.5 m shifts by 1/0.5 = 2 px, x = 1 at 1 m by 1 px: both land on column 2.
    The later source pixel (x = 1, the farther) survives: 1.0, not the z-buffer's 0.5.
    (x = 2, 3 at 0.1 m shift by 10 px, out of the image.)"""
    depth = np.array([[0.5, 1.0, 0.1, 0.1]])
    out = vda_reproject(depth, _K(1, 1, 0, 0), _pose(tx=1.0))
    assert out[0, 2] == 1.0


def test_no_positive_depth_test_a_point_behind_overwrites_then_is_discarded():
    """cx = 1, camera moves forward 3 m. Pixel 1 (on the axis) at 5 m lands on pixel 1 with
    z' = 2. Pixel 2 at 0.5 m gets z' = −2.5 and u = 0.5/(−2.5) + 1 = 0.8 -> 1: it lands on
    pixel 1 too, later, and overwrites it. Pixel 0 at 5 m: u = −5/2 + 1 = −1.5, outside.
    The target has no pixel with a positive projected depth: the direction scores 0."""
    depth = np.array([[5.0, 5.0, 0.5]])
    K, T = _K(1, 1, 1, 0), _pose(tz=-3.0)
    np.testing.assert_array_equal(vda_reproject(depth, K, T)[0], [0.0, -2.5, 0.0])
    assert vda_direction_error(depth, np.ones((1, 3)), K, T) == 0.0


def test_direction_error_divides_by_the_target_depth():
    """Identity pose: source 2 m, target 4 m: |4 − 2| / 4 = 0.5 (the source would give 1)."""
    K = _K(1, 1, 0, 0)
    assert vda_direction_error(np.full((2, 2), 2.0), np.full((2, 2), 4.0), K, np.eye(4)) == 0.5
    f, b = vda_pair(np.full((2, 2), 2.0), np.full((2, 2), 4.0), K, np.eye(4), np.eye(4))
    assert (f, b) == (0.5, 1.0)  # backward: |2 − 4| / 2


def test_clip_reduction_counts_empty_pairs_and_multiplies_by_100():
    """Pairs (0.2, 0.1) and an empty pair (0, 0): 100 · 0.3 / (2 · 2) = 7.5."""
    assert vda_clip_tae([(0.2, 0.1), (0.0, 0.0)]) == pytest.approx(7.5)
    assert vda_clip_tae([]) is None


def _reference_tae(preds, gts, K, poses, max_depth):
    """An independent per-pixel transcription of the protocol (loops, a dict for the splat)."""
    gts = gts[:, 8:-8, 11:-11]
    preds = preds[:, 8:-8, 11:-11]  # same size here: no resize
    ps, ys = [], []
    for p, g in zip(preds, gts, strict=True):
        for pv, gv in zip(p.ravel(), g.ravel(), strict=True):
            if 1e-3 < gv < max_depth:
                ps.append(max(pv, 1e-3))
                ys.append(1 / (gv + 1e-8))
    A = np.array([[p, 1.0] for p in ps])
    s, t = np.linalg.lstsq(A, np.array(ys), rcond=None)[0]
    depth = [
        [[min(max(1 / max(s * max(v, 1e-3) + t, 1e-3), 1e-3), max_depth) for v in row] for row in p]
        for p in preds
    ]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

    def direction(src, dst, T):
        h, w = len(src), len(src[0])
        splat = {}
        for y in range(h):
            for x in range(w):
                z = src[y][x]
                X = np.array([(x - cx) * z / fx, (y - cy) * z / fy, z, 1.0])
                Xd = T @ X
                with np.errstate(divide="ignore", invalid="ignore"):
                    u, v = Xd[0] * fx / Xd[2] + cx, Xd[1] * fy / Xd[2] + cy
                if not (math.isfinite(u) and math.isfinite(v)):
                    continue
                u, v = round(u), round(v)  # Python's round: half to even
                if 0 <= u < w and 0 <= v < h:
                    splat[(v, u)] = Xd[2]  # later writes replace earlier ones
        errs = [
            abs(dst[v][u] - z) / dst[v][u] for (v, u), z in splat.items() if z > 0 and dst[v][u] > 0
        ]
        return sum(errs) / len(errs) if errs else 0.0

    total = 0.0
    for i in range(len(depth) - 1):
        T = np.linalg.inv(poses[i + 1]) @ poses[i]
        total += direction(depth[i], depth[i + 1], T) + direction(
            depth[i + 1], depth[i], np.linalg.inv(T)
        )
    return 100 * total / (2 * (len(depth) - 1))


def test_whole_clip_matches_an_independent_transcription():
    """Four frames, rotation and translation, noisy disparity: crop, fit, splat, reduction."""
    rng = np.random.default_rng(1)
    h, w = 26, 32  # cropped to 10 x 10
    gts = rng.uniform(1.0, 8.0, (4, h, w))
    preds = (2.0 / gts + 0.1 + rng.normal(0, 0.01, gts.shape)).astype(np.float32)  # as .npy
    gts[0, 9, 12] = 0.0  # invalid GT pixels: out of the fit
    gts[1, 10, 13] = 12.0
    K = _K(20.0, 21.0, 16.0, 13.0)  # principal point of the uncropped map, not shifted
    poses = []
    for i in range(4):
        a = 0.02 * i
        T = _pose(0.05 * i, -0.02 * i, 0.1 * i)
        T[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
        poses.append(T)
    expected = _reference_tae(preds, gts, K, poses, 10.0)
    got = vda_tae(preds, gts, K, poses, max_depth=10.0)
    assert got > 0 and got == pytest.approx(expected, rel=1e-9)  # random depths: large
    shifted = K.copy()
    shifted[0, 2] -= 11
    shifted[1, 2] -= 8
    assert vda_tae(preds, gts, shifted, poses, max_depth=10.0) != pytest.approx(got, rel=1e-6)


# -- OPW (NVDS) -----------------------------------------------------------------------------
def test_lower_median_and_mad():
    """[1, 2, 3, 4]: lower median 2 (not 2.5), centred [−1, 0, 1, 2], mean |.| = 1."""
    np.testing.assert_allclose(
        nvds_normalise(np.array([[1.0, 2.0], [3.0, 4.0]])), [[-1.0, 0.0], [1.0, 2.0]]
    )


def test_mad_floor():
    """[0, 1e-8]: median 0, mean |.| = 5e-9 < 1e-6, so divided by 1e-6: [0, 0.01]."""
    np.testing.assert_allclose(nvds_normalise(np.array([0.0, 1e-8])), [0.0, 0.01], rtol=1e-9)
    np.testing.assert_array_equal(nvds_normalise(np.full((2, 2), 3.0)), np.zeros((2, 2)))


def test_weight_is_a_channel_sum_of_exp_minus_50_d2_on_0_255():
    """Δ = 0: 3; Δ = 0.1 in every channel: 3 e^−0.5; Δ = 1 in one channel: 2 + e^−50."""
    image = np.full((1, 3, 3), 100.0)
    warped = image.copy()
    warped[0, 1] += 0.1
    warped[0, 2, 0] += 1.0
    np.testing.assert_allclose(
        nvds_weight(image, warped)[0], [3.0, 3 * math.exp(-0.5), 2 + math.exp(-50.0)], rtol=1e-12
    )


def test_warp_is_bilinear_with_zero_padding():
    """u = +0.5: each pixel averages itself and its right neighbour; the last column's right
    tap is outside and reads 0. u = +5: every tap outside, all 0."""
    values = np.array([[2.0, 4.0, 8.0], [1.0, 1.0, 1.0]])
    flow = np.zeros((2, 3, 2))
    flow[..., 0] = 0.5
    np.testing.assert_allclose(nvds_warp(values, flow), [[3.0, 6.0, 4.0], [1.0, 1.0, 0.5]])
    flow[..., 0] = 5.0
    np.testing.assert_array_equal(nvds_warp(values, flow), np.zeros((2, 3)))


def test_pair_value_is_10_times_the_mean_over_all_pixels():
    """Zero flow, equal images (weight 3). D_t = [1, 2, 3, 4] -> [−1, 0, 1, 2];
    D_{t−1} = [1, 1, 1, 5]: lower median 1, centred [0, 0, 0, 4], mean |.| 1 -> [0, 0, 0, 4];
    |Δ| = [1, 0, 1, 2], mean 1: pair = 10 · 3 · 1 = 30. A scaled and shifted copy scores 0."""
    image = np.full((2, 2, 3), 50.0)
    flow = np.zeros((2, 2, 2))
    d_t = np.array([[1.0, 2.0], [3.0, 4.0]])
    prev = np.array([[1.0, 1.0], [1.0, 5.0]])
    assert nvds_pair_opw(d_t, prev, image, image, flow) == pytest.approx(30.0)
    assert nvds_pair_opw(d_t, 3 * d_t + 7, image, image, flow) == pytest.approx(0.0, abs=1e-12)
    # out-of-view pixels are not masked: shifting by +1 px zero-pads the last column
    flow[..., 0] = 1.0
    # warped D_{t-1} of 2 d_t: [[4, 0], [8, 0]]: median 0, centred same, mad 3 -> [4/3, 0, 8/3, 0]
    # warped RGB: [[50, 0], [50, 0]] -> weight [3, 0; 3, 0]
    # |Δ| at the weighted pixels: |4/3 + 1| and |8/3 − 1|; mean over 4 pixels, × 3 × 10
    expected = 10 * 3 * (abs(4 / 3 + 1) + abs(8 / 3 - 1)) / 4
    assert nvds_pair_opw(d_t, 2 * d_t, image, image, flow) == pytest.approx(expected)


def test_video_value_divides_by_frames_not_pairs():
    """Demo 000423 (DPT) of NVDS: Σ = 19.946683272719383 over 124 frames = 0.160860..."""
    assert nvds_video_opw([0.3, 0.6], 3) == pytest.approx(0.3)
    assert nvds_video_opw([19.946683272719383], 124) == pytest.approx(0.16086034897354343)
    assert nvds_video_opw([], 5) is None


# -- end to end: the runner gives the array functions' values --------------------------------
@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from flowgru.data.synthetic import render, writer

    out = tmp_path_factory.mktemp("synth25")
    intr = render.Intrinsics.kitti(96, 40)
    writer.write_calib(out, intr)
    writer.write_drive(out, 4, 4, intr)
    return out


def test_runner_vda_tae_and_nvds_opw_equal_the_protocols(drive, tmp_path):
    """A noisy disparity prediction of a synthetic drive (exact poses, exact flow): the
    runner's ``tae`` is VDA's clip value and ``opw`` NVDS's Σ pairs / N, with the flow the
    evaluator used (``gt``); the JSON names both protocols and the flow."""
    from flowgru.data.groundtruth import list_sequences
    from flowgru.data.poses import camera_geometry
    from flowgru.evaluate.runner import evaluate
    from flowgru.io.flo import read_flo

    (seq,) = list_sequences(drive)
    gts = np.stack([seq.ground_truth(f) for f in seq.frames])
    rng = np.random.default_rng(2)
    disp = np.where(gts > 0, 1.0 / np.maximum(gts, 1e-3), 0.01)
    disp = (3.0 * disp + 0.05 + rng.normal(0, 0.002, disp.shape)).astype(np.float32)
    pred = tmp_path / "pred" / (str(seq.rel_dir) + ".npy")
    pred.parent.mkdir(parents=True)
    np.save(pred, disp)
    out = evaluate(
        tmp_path / "pred",
        drive,
        crop="none",
        tdt_flow="gt",
        pred_kind="disparity",
        tae_protocol="vda",
        opw_protocol="nvds",
    )
    K, poses = camera_geometry(seq)
    expected_tae = vda_tae(disp, gts, K, [poses[f] for f in seq.frames], max_depth=80.0)
    assert out["tae"] == pytest.approx(expected_tae, rel=1e-9)
    assert out["tae_frames"] == 3
    pairs = []
    for f in seq.frames[1:]:
        flow = read_flo(seq.flow_gt_path(f))
        image, prev = seq.read_image(f), seq.read_image(f - 1)
        pairs.append(nvds_pair_opw(disp[f], disp[f - 1], image, prev, flow))
    assert out["opw"] == pytest.approx(sum(pairs) / 4, rel=1e-9)
    assert (out["tae_protocol"], out["opw_protocol"], out["opw_flow"]) == ("vda", "nvds", "gt")
    scene = out["scenes"][seq.key]
    assert scene["tae"] == out["tae"] and scene["opw_frames"] == 3 and scene["frames"] == 4
    assert out["settings"]["alignment"]["tae"].startswith("vda")
    from flowgru.evaluate.report import markdown_report

    table = markdown_report(out)
    assert "protocol vda" in table and "protocol nvds" in table and "flow gt" in table
    # the command line: the same values in m.json
    import json

    from flowgru.cli import main

    m = tmp_path / "m.json"
    args = ["evaluate", "--pred", str(tmp_path / "pred"), "--data", str(drive), "--crop", "none"]
    args += ["--pred-kind", "disparity", "--opw-protocol", "nvds", "--tae-protocol", "vda"]
    assert main([*args, "--tdt-flow", "gt", "--quiet", "--out", str(m)]) == 0
    saved = json.loads(m.read_text())
    assert saved["opw"] == pytest.approx(out["opw"], rel=1e-12)
    assert saved["tae"] == pytest.approx(expected_tae, rel=1e-9)
    # the project's definitions stay the default, and are named so
    default = evaluate(tmp_path / "pred", drive, crop="none", tdt_flow="gt", pred_kind="disparity")
    assert (default["tae_protocol"], default["opw_protocol"]) == ("flowgru", "flowgru")
    assert default["tae"] != pytest.approx(out["tae"], rel=1e-3)


def test_accuracy_mean_over_clips_and_the_vda_accuracy_fit():
    """Scene a: Abs Rel 0.1, 0.3; scene b: 0.5. Over frames 0.3, over clips (0.2 + 0.5)/2."""
    from flowgru.evaluate.consistency import scene_accuracy

    records = [
        {"sequence": "a", "abs_rel": 0.1},
        {"sequence": "a", "abs_rel": 0.3},
        {"sequence": "b", "abs_rel": 0.5},
        {"sequence": "b", "abs_rel": None},
    ]
    summary = {"abs_rel": 0.3, "settings": {}}
    scene_accuracy(summary, records, ("abs_rel",), clips=True)
    assert summary["abs_rel"] == pytest.approx(0.35)
    assert summary["scenes"]["a"]["abs_rel"] == pytest.approx(0.2)
    # the fit sees only pixels inside the crop's mask: an outlier outside changes nothing
    fit = VdaClipFit(10.0)
    gt = np.full((1, 3), 2.0)
    pred = np.array([[0.5, 0.5, 99.0]])
    fit.add(pred, gt, np.array([[True, True, False]]))
    gt2, pred2 = np.array([[4.0]]), np.array([[0.25]])
    fit.add(pred2, gt2)
    s, t = fit.solve()
    assert s == pytest.approx(1.0, rel=1e-6) and t == pytest.approx(0.0, abs=1e-7)


def test_runner_vda_clip_alignment_recovers_an_affine_disparity(drive):
    """Disparity 3/gt + 0.05 on a synthetic drive: the vda-clip fit undoes it (Abs Rel ~ 0)."""
    from flowgru.data.groundtruth import list_sequences
    from flowgru.evaluate.runner import evaluate

    (seq,) = list_sequences(drive)
    gts = np.stack([seq.ground_truth(f) for f in seq.frames])
    disp = np.where(gts > 0, 3.0 / np.maximum(gts, 1e-3) + 0.05, 0.06).astype(np.float32)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        pred = Path(tmp) / (str(seq.rel_dir) + ".npy")
        pred.parent.mkdir(parents=True)
        np.save(pred, disp)
        out = evaluate(
            Path(tmp),
            drive,
            crop="none",
            pred_kind="disparity",
            align="vda-clip",
            tdt=False,
            accuracy_mean="clips",
        )
    assert out["abs_rel"] < 1e-4 and out["settings"]["align"] == "vda-clip"


def test_too_small_maps_are_one_line_errors():
    with pytest.raises(DataError, match="at least 2x2"):
        nvds_warp(np.zeros((1, 4)), np.zeros((1, 4, 2)))
    with pytest.raises(DataError, match="too small"):
        vda_tae(np.ones((2, 16, 30)), np.ones((2, 16, 30)), np.eye(3), [np.eye(4)] * 2)
