"""The depth PNG writer and the sink predict and stabilize share: depths beyond the 255.996 m
a 16-bit PNG (metres x 256) holds are counted where a few are clipped, and a map that is
mostly beyond (millimetres written as metres) is refused before anything is written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flowgru.engine.sinks import DepthPngSink
from flowgru.engine.stream import FrameResult, StreamJob
from flowgru.io.depth_png import (
    DepthBeyondPng,
    pixels_beyond_png,
    read_depth_png,
    write_depth_png,
)


def test_pixels_beyond_png_are_those_written_with_more_than_rounding_error():
    depth = np.array([[255.996, 255.998046875, 255.999, 256.0, 1e4, 0.0]], np.float32)
    assert pixels_beyond_png(depth) == 3  # 65535.5 / 256 still rounds within half a step
    assert pixels_beyond_png(depth.astype(np.float64)) == 3


def test_a_few_far_pixels_are_clipped_and_counted(tmp_path):
    depth = np.full((8, 10), 20.0, np.float32)
    depth[0, :3] = 900.0  # sky
    assert write_depth_png(tmp_path / "d.png", depth) == 3
    back = read_depth_png(tmp_path / "d.png")
    assert (back[0, :3] == np.float32(65535 / 256)).all() and (back.ravel()[3:] == 20.0).all()


def test_a_map_mostly_beyond_the_png_is_refused_and_nothing_written(tmp_path):
    depth = np.linspace(1.6e3, 2.8e4, 80, dtype=np.float32).reshape(8, 10)  # millimetres
    depth[0, 0] = 0.0  # no depth: not counted among the pixels with depth
    with pytest.raises(DepthBeyondPng) as exc:
        write_depth_png(tmp_path / "d.png", depth)
    text = str(exc.value)
    assert str(tmp_path / "d.png") in text and "79 of the 79 pixels with depth" in text
    assert "255.996 m" in text and "largest 28000" in text and "metres?" in text
    assert list(tmp_path.iterdir()) == []


def _result(root: Path, depth: np.ndarray, index: int = 0) -> FrameResult:
    job = StreamJob("k", lambda: iter(()), lambda i: Path(f"{i:010d}.png"))
    return FrameResult(job, index, np.zeros((*depth.shape, 3), np.uint8), depth)


def test_sink_counts_clipped_pixels_and_keeps_no_depth_where_asked(tmp_path):
    depth = np.full((4, 6), 5.0, np.float32)
    depth[0, 0], depth[1, 1], depth[2, 2] = 0.0, 1e-4, 300.0
    predict = DepthPngSink(tmp_path / "p")  # predict: every pixel a prediction
    stab = DepthPngSink(tmp_path / "s", keep_no_depth=True)  # stabilize: 0 is no depth
    for sink in (predict, stab):
        assert sink.clipped_warning() is None
        sink.write(_result(sink.root, depth, 0))
        sink.write(_result(sink.root, np.full((4, 6), 5.0, np.float32), 1))
        assert (sink.clipped_pixels, sink.clipped_maps) == (1, 1)
        assert "1 pixel(s) in 1 depth map(s) lay beyond 255.996 m" in sink.clipped_warning()
    p = read_depth_png(tmp_path / "p" / "0000000000.png")
    s = read_depth_png(tmp_path / "s" / "0000000000.png")
    assert p[0, 0] == p[1, 1] == 1 / 256 and s[0, 0] == 0 and s[1, 1] == 1 / 256
    assert p[2, 2] == s[2, 2] == np.float32(65535 / 256)
    with pytest.raises(DepthBeyondPng):
        predict.write(_result(predict.root, np.full((4, 6), 5000.0, np.float32), 2))
    assert not (tmp_path / "p" / "0000000002.png").exists()
