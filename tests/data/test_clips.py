"""Training clip sampling (chunks, offset, clamping, one crop per clip) and test-time resize."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from data_helpers import make_kitti_root

from flowgru.data.clips import ClipDataset, cityscapes_clips, resize_for_model, resize_prediction
from flowgru.data.groundtruth import list_sequences
from flowgru.errors import ConfigError, DataError

H, W = 16, 40


class StubFlow:
    """flow(p) = (x of p, frame number): lets the test see which frame and crop it got."""

    def __init__(self):
        self.calls = []

    def flow(self, sequence, frame):
        self.calls.append(frame)
        if sequence.previous(frame) is None:
            return np.zeros((H, W, 2), np.float32)
        x = np.tile(np.arange(W, dtype=np.float32), (H, 1))
        return np.stack([x, np.full_like(x, frame)], -1)


@pytest.fixture
def seq(tmp_path):
    return list_sequences(make_kitti_root(tmp_path, frames=60, height=H, width=W, annotated=True))[
        0
    ]


def test_clip_contents_and_single_crop(seq):
    ds = ClipDataset([seq], StubFlow(), length=20, crop=(24, 8), seed=3)
    assert len(ds) == 1  # ceil((60 - 10) / 50)
    item, spec = ds[0], ds.spec(0)
    x0, y0, w, h = spec.crop
    assert (w, h) == (24, 8) and 0 <= x0 <= W - 24 and 0 <= y0 <= H - 8
    f = spec.frames
    assert f == list(range(f[0], f[0] + 20)) and 5 <= f[0] <= 35
    assert item["frames"].shape == (20, 3, 8, 24) and item["frames"].dtype == torch.float32
    pix = (item["frames"] * 255).round().long()
    xs, ys = torch.arange(x0, x0 + w), torch.arange(y0, y0 + h)
    for i, frame in enumerate(f):  # same crop in every frame, flow and depth map
        assert torch.equal(pix[i, 0], xs.expand(h, w))
        assert torch.equal(pix[i, 1], ys[:, None].expand(h, w))
        assert torch.all(pix[i, 2] == frame)
        assert torch.equal(item["flows"][i, 0], xs.float().expand(h, w))
        assert torch.all(item["flows"][i, 1] == frame)
        expected = 1 + frame + xs.double() / 100
        assert torch.allclose(item["depth"][i, 0].double(), expected.expand(h, w), atol=1 / 256)
    assert item["valid"].all() and item["has_prev"]
    assert torch.all((item["prev_frame"][2] * 255).round() == f[0] - 1)
    assert item["frame_ids"].tolist() == f


def test_same_seed_and_epoch_same_clip(seq):
    a = ClipDataset([seq], StubFlow(), rows=[(seq.key, 0)] * 8, crop=(24, 8), seed=7)
    b = ClipDataset([seq], StubFlow(), rows=[(seq.key, 0)] * 8, crop=(24, 8), seed=7)
    assert [a.spec(i) for i in range(8)] == [b.spec(i) for i in range(8)]
    for key in ("frames", "flows", "depth"):
        assert torch.equal(a[5][key], b[5][key])
    before = [a.spec(i) for i in range(8)]
    a.set_epoch(1)
    assert [a.spec(i) for i in range(8)] != before
    a.set_epoch(0)
    assert [a.spec(i) for i in range(8)] == before
    c = ClipDataset([seq], StubFlow(), rows=[(seq.key, 0)] * 8, crop=(24, 8), seed=8)
    assert [c.spec(i) for i in range(8)] != before


def test_start_is_clamped(seq, tmp_path):
    ds = ClipDataset([seq], StubFlow(), rows=[(seq.key, 4)], crop=None)
    assert ds.spec(0).frames == list(range(35, 55))  # ends offset=5 frames before the end
    short = list_sequences(make_kitti_root(tmp_path / "s", frames=22, height=H, width=W))[0]
    assert ClipDataset([short], StubFlow(), crop=None).spec(0).frames == list(range(2, 22))
    with pytest.raises(DataError, match="fewer than the clip length"):
        ClipDataset([short], StubFlow(), length=30)
    with pytest.raises(ConfigError, match="crop"):
        ClipDataset([seq], StubFlow(), crop=(960, 320))
    with pytest.raises(DataError, match="not in the data"):
        ClipDataset([seq], StubFlow(), rows=[("x/y/image_02", 0)])


def test_first_frame_of_sequence_has_zero_flow(seq):
    ds = ClipDataset([seq], StubFlow(), length=5, chunk=1, offset=0, crop=None)
    item = ds[0]
    assert ds.spec(0).frames == [0, 1, 2, 3, 4]
    assert not item["has_prev"] and torch.all(item["flows"][0] == 0)
    assert torch.equal(item["prev_frame"], item["frames"][0])
    assert torch.all(item["flows"][1, 1] == 1)


def test_cityscapes_clip_rows(seq):
    ds = cityscapes_clips([seq], StubFlow(), crop=None, seed=1)
    assert len(ds) == 1 and len(ds.spec(0).frames) == 5 and ds.spec(0).frames[0] <= 29


def test_resize_for_model_rescales_flow():
    frame = np.random.default_rng(0).integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    flow = np.empty((375, 1242, 2), np.float32)
    flow[..., 0], flow[..., 1] = 4.0, 2.0
    out, f = resize_for_model(frame, flow, 320, 960)
    assert out.shape == (320, 960, 3) and out.dtype == np.uint8 and f.shape == (320, 960, 2)
    np.testing.assert_allclose(f[..., 0], 4.0 * 960 / 1242, rtol=1e-5)
    np.testing.assert_allclose(f[..., 1], 2.0 * 320 / 375, rtol=1e-5)
    # area resize by an integer factor is the block mean; vectors halve with the size
    img = np.random.default_rng(1).random((8, 12, 3)).astype(np.float32)
    block = img.reshape(4, 2, 6, 2, 3).mean(axis=(1, 3))
    small, small_flow = resize_for_model(img, flow[:8, :12], 4, 6)
    np.testing.assert_allclose(small, block, atol=1e-6)
    np.testing.assert_allclose(small_flow[..., 0], 2.0)
    np.testing.assert_allclose(small_flow[..., 1], 1.0)


def test_resize_prediction_back():
    pred = np.full((320, 960), 7.5, np.float32)
    back = resize_prediction(pred, 375, 1242)
    assert back.shape == (375, 1242)
    np.testing.assert_allclose(back, 7.5)
    ramp = np.tile(np.arange(4, dtype=np.float32), (2, 1))  # half-pixel centres: 0.25 .. 2.75
    np.testing.assert_allclose(resize_prediction(ramp, 2, 8)[0, 1:7], np.arange(1, 7) * 0.5 - 0.25)
