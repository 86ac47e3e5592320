"""Video files and image folders as lazy frame streams."""

from __future__ import annotations

import imageio_ffmpeg
import numpy as np
import pytest
from data_helpers import write_rgb

from flowgru.data.video import open_frames
from flowgru.errors import DataError


def _frames(n=7, h=64, w=96):
    y, x = np.mgrid[0:h, 0:w]
    return [
        np.stack([(x * 2 + 10 * i) % 256, y * 3, np.full_like(x, 128)], -1).astype(np.uint8)
        for i in range(n)
    ]


def test_mp4_round_trip(tmp_path):
    frames = _frames()
    path = tmp_path / "clip.mp4"
    writer = imageio_ffmpeg.write_frames(str(path), (96, 64), fps=10, macro_block_size=1, quality=9)
    writer.send(None)
    for f in frames:
        writer.send(f)
    writer.close()
    src = open_frames(path)
    assert src.size == (64, 96) and src.frame_count == 7 and src.fps == pytest.approx(10)
    decoded = list(src)
    assert len(decoded) == 7
    assert all(d.shape == (64, 96, 3) and d.dtype == np.uint8 for d in decoded)
    # lossy codec: close to the source, and frame order kept
    errs = [[np.abs(d.astype(int) - f.astype(int)).mean() for f in frames] for d in decoded]
    assert [int(np.argmin(row)) for row in errs] == list(range(7))
    assert max(row[i] for i, row in enumerate(errs)) < 8


def test_image_folder_is_lazy_and_sorted(tmp_path):
    frames = _frames(4, 8, 12)
    for i, f in enumerate(frames):
        write_rgb(tmp_path / f"frame_{i:03d}.png", f)
    src = open_frames(tmp_path)
    assert src.frame_count == 4 and src.size == (8, 12)
    it = iter(src)
    np.testing.assert_array_equal(next(it), frames[0])
    (tmp_path / "frame_003.png").write_bytes(b"not a png")
    assert len([next(it), next(it)]) == 2
    with pytest.raises(DataError, match="frame_003.png"):
        next(it)


def test_unreadable_inputs(tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00garbage" * 64)
    with pytest.raises(DataError, match="broken.mp4"):
        open_frames(bad)
    with pytest.raises(DataError, match="missing.avi"):
        open_frames(tmp_path / "missing.avi")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(DataError, match="notes.txt"):
        open_frames(tmp_path / "notes.txt")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match="no images"):
        open_frames(empty)


def test_the_reading_size_note_of_a_rotated_video_is_not_said(caplog):
    """A video with rotation metadata decodes rotated; imageio-ffmpeg then warned twice that
    the reading size differs from the stream's (a review's note). That line is dropped, its
    other warnings are not."""
    import logging

    import flowgru.data.video  # noqa: F401  (installs the filter)

    log = logging.getLogger("imageio_ffmpeg")
    log.warning("The frame size for reading (160, 320) is different from the source frame size")
    log.warning("No frames have been written; the written video is invalid.")
    said = [r.getMessage() for r in caplog.records if r.name == "imageio_ffmpeg"]
    assert said == ["No frames have been written; the written video is invalid."]
