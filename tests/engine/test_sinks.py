"""The H.264 writer: ffmpeg's messages kept off the terminal, and its failures raised (imageio-
ffmpeg does not check ffmpeg's exit). A full disk is ``/dev/full`` behind a ``.mp4`` name."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from flowgru.engine.sinks import H264Writer
from flowgru.errors import DataError

needs_dev_full = pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")


def _rgb(seed: int) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, (32, 48, 3), dtype=np.uint8).tobytes()


@needs_dev_full
def test_a_video_that_cannot_be_written_is_an_error_naming_it(tmp_path, capfd):
    full = tmp_path / "full.mp4"
    full.symlink_to("/dev/full")
    with pytest.raises(DataError) as error:
        writer = H264Writer(full, 48, 32, 10.0, 7, name="out/depth.mp4")
        for k in range(12):
            writer.send(_rgb(k))
        writer.close()
    message = str(error.value)
    assert message.startswith("out/depth.mp4: writing the video failed (ffmpeg: ")
    assert "No space left on device" in message and "\n" not in message
    assert "@ 0x" not in message  # ffmpeg's "[mp4 @ 0x...]" prefix dropped
    assert capfd.readouterr().err == ""  # nothing of ffmpeg's on the terminal


def test_a_video_is_written_and_stderr_is_restored(tmp_path, capfd):
    path = tmp_path / "v.mp4"
    writer = H264Writer(path, 48, 32, 10.0, 7)
    os.write(2, b"after the start\n")  # this process's stderr is its own again
    for k in range(3):
        writer.send(_rgb(k))
    writer.close()
    writer.close()  # idempotent
    assert path.stat().st_size > 0
    assert capfd.readouterr().err == "after the start\n"
