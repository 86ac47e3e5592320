"""``EvalSettings``: one frozen, validated object for every option of an evaluation, read by
the array functions, the file walk and the streaming ``ScoreSink`` alike."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from flowgru.errors import ConfigError
from flowgru.evaluate.accuracy import frame_accuracy, scale_prediction
from flowgru.evaluate.scoring import pair_tdt, score_frame
from flowgru.evaluate.settings import EvalSettings, as_settings
from flowgru.evaluate.sink import ScoreSink


def test_frozen_with_the_paper_defaults():
    s = EvalSettings()
    assert (s.cap, s.min_depth, s.crop, s.protocol, s.align) == (
        80.0,
        1e-3,
        "garg",
        "paper",
        "median-frame",
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.cap = 50.0  # type: ignore[misc]
    assert as_settings() == s and as_settings(s) is s


def test_no_median_scaling_means_no_alignment():
    s = EvalSettings(median_scaling=False)
    assert s.align == "none" and not s.frame_median


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (dict(cap=1.0, min_depth=5.0), "need cap > min_depth >= 0"),
        (dict(cap=float("inf")), "cap must be a finite number"),
        (dict(min_depth=float("nan")), "min_depth must be a finite number"),
        (dict(cap="80"), "cap must be a finite number"),
        (dict(crop="center"), "crop must be one of"),
        (dict(protocol="script"), "protocol must be one of"),
        (dict(align="per-clip"), "align must be one of"),
        (dict(pred_kind="normals"), "pred kind must be one of"),
        (dict(tae="maybe"), "tae must be one of"),
        (dict(png_scale=0.0), "png scale must be positive"),
        (dict(clip_start=-1), "need clip_start >= 0"),
        (dict(clip_frames=0), "clip_frames >= 1"),
        (dict(accuracy_mean="scenes"), "accuracy_mean must be"),
        (dict(tdt_flow="/no/such/flows"), "tdt_flow must be one of"),
        (dict(protocol="official", align="scale-video"), "--protocol official"),
    ],
)
def test_bad_values_are_one_line_config_errors(options, message):
    with pytest.raises(ConfigError, match=message) as info:
        EvalSettings(**options)
    assert "\n" not in str(info.value)


def test_replacing_a_field_validates_again():
    s = EvalSettings(cap=50.0, min_depth=1.0)
    assert as_settings(s, {"crop": "none"}) == EvalSettings(cap=50.0, min_depth=1.0, crop="none")
    with pytest.raises(ConfigError, match="cap > min_depth"):
        as_settings(s, {"min_depth": 60.0})


def test_keywords_and_settings_object_score_the_same():
    rng = np.random.default_rng(1)
    gt = rng.uniform(2, 60, (30, 40)).astype(np.float32)
    pred = (gt * rng.uniform(0.5, 2.0, gt.shape)).astype(np.float32)
    kw = dict(cap=50.0, min_depth=1.0, crop="none")
    assert frame_accuracy(pred, gt, EvalSettings(**kw)) == frame_accuracy(pred, gt, **kw)
    a, b = scale_prediction(pred, gt, **kw), scale_prediction(pred, gt, EvalSettings(**kw))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert score_frame(pred, gt, crop="none") == score_frame(pred, gt, EvalSettings(crop="none"))


def test_video_alignment_turns_the_per_frame_median_off():
    gt = np.full((4, 4), 10.0, np.float32)
    assert frame_accuracy(gt * 3, gt, crop="none")["scale"] == pytest.approx(1 / 3)
    s = EvalSettings(crop="none", align="scale-video")
    assert frame_accuracy(gt * 3, gt, s)["scale"] == 1.0


def test_pair_tdt_clamps_for_the_paper_not_for_the_official_protocol():
    """Constant maps of 100 m and 90 m, zero flow, equal frames: every pixel is confident.
    paper: both clamped to the 80 m cap, TDT 0; official: no clamp, ΣE/ΣC = |100 - 90|."""
    d_t, d_prev = np.full((8, 8), 100.0, np.float32), np.full((8, 8), 90.0, np.float32)
    image, flow = np.full((8, 8, 3), 100, np.uint8), np.zeros((8, 8, 2))
    args = (d_t, 1.0, d_prev, 1.0, image, image, flow)
    paper, *_ = pair_tdt(*args)
    official, *_ = pair_tdt(*args, EvalSettings(protocol="official"))
    assert paper["tdt"] == 0.0
    assert official["tdt"] == pytest.approx(10.0)


class _Sequence:
    """Two frames of 10 m ground truth (the ``Sequence`` calls ``ScoreSink`` makes)."""

    key, frames = "a/b/image_02", [0, 1]

    def has_ground_truth(self, frame):
        return True

    def ground_truth(self, frame):
        return np.full((6, 8), 10.0, np.float32)

    def previous(self, frame):
        return frame - 1 if frame else None


def _stream(sink: ScoreSink) -> list[dict]:
    """Predictions 20 m then 30 m (ratios 1/2, 1/3) of one grey frame, zero flow."""
    rgb = np.full((6, 8, 3), 90, np.uint8)
    for i, depth in enumerate((20.0, 30.0)):
        sink.write(SimpleNamespace(index=i, depth=np.full((6, 8), depth, np.float32), rgb=rgb))
    return sink.records


def test_score_sink_reads_the_same_settings():
    flow = lambda f, a, b: np.zeros((6, 8, 2))  # noqa: E731
    scaled = _stream(ScoreSink(_Sequence(), flow, crop="none"))
    assert scaled[0]["scale"] == pytest.approx(0.5) and scaled[1]["tdt"] == pytest.approx(0.0)
    raw = _stream(ScoreSink(_Sequence(), flow, EvalSettings(crop="none", median_scaling=False)))
    assert raw[1]["tdt"] == pytest.approx(10.0)  # |30 - 20| at every (confident) pixel
    keywords = _stream(ScoreSink(_Sequence(), flow, crop="none", median_scaling=False))
    assert keywords == raw
