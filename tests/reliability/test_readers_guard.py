"""Readers check headers and kinds before use (``flowgru.arrays``); what they still accept."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest

from flowgru.arrays import load_npy, load_npz_member, to_rgb8
from flowgru.data.sequence import read_rgb
from flowgru.errors import DataError


def test_float32_tiff_frame_is_read_not_called_corrupt(tmp_path):
    gray = np.linspace(0, 1, 20 * 30, dtype=np.float32).reshape(20, 30)
    cv2.imwrite(str(tmp_path / "f.tif"), gray)
    rgb = read_rgb(tmp_path / "f.tif")
    assert rgb.shape == (20, 30, 3) and rgb.dtype == np.uint8
    assert rgb[0, 0, 0] == 0 and rgb[-1, -1, 0] == 255  # [0, 1] floats scaled to 0..255


def test_sixteen_bit_and_alpha_images_become_rgb8(tmp_path):
    image = np.zeros((4, 5, 4), np.uint16)
    image[..., 2] = 65535  # red in BGR(A)
    rgb = to_rgb8(image, tmp_path / "x.png")
    assert rgb.shape == (4, 5, 3) and (rgb[..., 0] == 255).all() and (rgb[..., 2] == 0).all()
    with pytest.raises(DataError, match="NaN"):
        to_rgb8(np.full((2, 2), np.nan, np.float32), tmp_path / "n.tif")


@pytest.mark.parametrize("array", [np.ones((3, 3), bool), np.array(["1.0", "2.0"])])
def test_npy_of_no_real_numbers_is_refused(tmp_path, array):
    np.save(tmp_path / "a.npy", array)
    with pytest.raises(DataError, match="expected real numbers"):
        load_npy(tmp_path / "a.npy")


def test_truncated_npy_is_named_before_reading(tmp_path):
    np.save(tmp_path / "a.npy", np.ones((10, 10), np.float32))
    data = (tmp_path / "a.npy").read_bytes()
    (tmp_path / "a.npy").write_bytes(data[:-40])
    with pytest.raises(DataError, match=r"claims shape \(10, 10\) \(400 bytes"):
        load_npy(tmp_path / "a.npy", mmap=True)


def test_npz_member_too_big_for_memory(tmp_path, monkeypatch):
    np.savez(tmp_path / "v.npz", depths=np.ones((2, 8, 8), np.float32))
    import flowgru.arrays

    monkeypatch.setattr(flowgru.arrays, "available_memory", lambda: 600)
    with pytest.raises(DataError, match="needs 0.0 GiB, more than half"):
        load_npz_member(tmp_path / "v.npz", ("depths",))
    monkeypatch.setattr(flowgru.arrays, "available_memory", lambda: None)
    assert load_npz_member(tmp_path / "v.npz", ("depths",)).shape == (2, 8, 8)


def test_tf_index_offset_beyond_the_shard_is_one_clear_error():
    import dataclasses
    import os
    from pathlib import Path

    from flowgru.errors import CheckpointError
    from flowgru.tfimport.bundle import TFCheckpoint

    shared = (
        os.environ.get("FLOWGRU_SHARED") or Path(__file__).resolve().parents[2] / ".." / "shared"
    )
    prefix = Path(shared) / "reference" / "release_tf" / "model.ckpt"
    if not prefix.with_suffix(".ckpt.index").is_file():
        pytest.skip("release reference not found")
    ckpt = TFCheckpoint(prefix)
    name = next(iter(ckpt.entries))
    ckpt.entries[name] = dataclasses.replace(ckpt.entries[name], offset=2**64 - 1)
    with pytest.raises(CheckpointError, match="damaged index"):
        ckpt.read(name)


def _frames(folder, ext, count=3):
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(count):
        image = rng.integers(0, 256, (32, 64, 3), np.uint8)
        assert cv2.imwrite(str(folder / f"{i:010d}{ext}"), image)
    return folder


@pytest.mark.parametrize("ext,kind", [(".jpg", "truncated JPEG"), (".png", "truncated PNG")])
def test_truncated_frame_is_refused_in_one_line_naming_it(tmp_path, capfd, ext, kind):
    """A JPEG cut to half its bytes decoded as half grey (libjpeg only warned on stderr) and
    predict wrote its depth; a cut PNG was refused, with stray libpng lines on stderr."""
    from reliability_helpers import snapshot

    from flowgru.cli import main

    frames = _frames(tmp_path / "f", ext)
    cut = frames / f"0000000001{ext}"
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 2])
    with pytest.raises(DataError, match=kind) as err:
        read_rgb(cut)
    assert str(cut) in str(err.value)
    before = snapshot(tmp_path)
    capfd.readouterr()
    argv = ["predict", str(frames), "--out", str(tmp_path / "o"), "--size", "64x32"]
    assert main(argv + ["--quiet", "--no-video", "--device", "cpu"]) == 1
    err = capfd.readouterr().err  # the file descriptor: OpenCV's own lines would show here
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and str(cut) in lines[0] and kind in lines[0], err
    assert snapshot(tmp_path) == before  # no depth written, no --out left behind


def test_jpeg_padded_after_its_end_marker_is_read(tmp_path):
    frames = _frames(tmp_path / "f", ".jpg", count=1)
    path = frames / "0000000000.jpg"
    whole = read_rgb(path)
    path.write_bytes(path.read_bytes() + b"\x00" * 7 + b"\xff" * 3)
    np.testing.assert_array_equal(read_rgb(path), whole)
    path.write_bytes(path.read_bytes() + b"trailer")  # anything else after it is refused
    with pytest.raises(DataError, match="end-of-image marker FF D9"):
        read_rgb(path)


def _damage_png(path, at=100):
    data = bytearray(path.read_bytes())
    data[data.index(b"IDAT") + at] ^= 0xFF  # inside the image data: its chunk's CRC fails
    path.write_bytes(bytes(data))


def test_damaged_png_is_one_line_without_libpng_lines(tmp_path, capfd):
    """A review's case: a complete PNG with damaged bytes was refused after two 'libpng error:
    IDAT: CRC error' lines on stderr. The chunks' CRCs are checked before decoding: one line
    naming the file, for a frame and for a depth map."""
    from flowgru.cli import main
    from flowgru.io.depth_png import read_depth_png, write_depth_png

    frames = _frames(tmp_path / "f", ".png")
    bad = frames / "0000000001.png"
    _damage_png(bad)
    with pytest.raises(DataError, match="corrupt PNG \\(chunk IDAT at byte 33 fails its CRC"):
        read_rgb(bad)
    capfd.readouterr()
    argv = ["predict", str(frames), "--out", str(tmp_path / "o"), "--size", "64x32"]
    assert main(argv + ["--quiet", "--no-video", "--device", "cpu"]) == 1
    lines = [line for line in capfd.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and str(bad) in lines[0] and "fails its CRC" in lines[0], lines
    depth = tmp_path / "d.png"
    write_depth_png(depth, np.full((32, 64), 10.0, np.float32))
    _damage_png(depth, at=8)
    with pytest.raises(DataError, match="not a readable PNG: corrupt PNG") as err:
        read_depth_png(depth)
    assert str(depth) in str(err.value)
    assert "libpng" not in capfd.readouterr().err
    cut = tmp_path / "cut.png"
    write_depth_png(cut, np.full((32, 64), 10.0, np.float32))
    cut.write_bytes(cut.read_bytes()[:-20])
    with pytest.raises(DataError, match="truncated PNG"):
        read_depth_png(cut)


@pytest.mark.parametrize("content,said", [(b"", "empty"), (b"notpng\n", "no image format")])
def test_empty_or_non_image_frame_is_refused_before_any_work(tmp_path, capfd, content, said):
    """A review's case: an empty or non-image file among the frames was refused only when the
    stream reached it, after --out and the maps before it were written."""
    from reliability_helpers import snapshot

    from flowgru.cli import main

    frames = _frames(tmp_path / "f", ".png", count=4)
    (frames / "0000000003.png").write_bytes(content)
    before = snapshot(tmp_path)
    capfd.readouterr()
    argv = ["predict", str(frames), "--out", str(tmp_path / "o"), "--size", "64x32"]
    assert main(argv + ["--quiet", "--no-video", "--device", "cpu"]) == 1
    lines = [line for line in capfd.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and "0000000003.png" in lines[0] and said in lines[0], lines
    assert snapshot(tmp_path) == before  # nothing written, no --out


def test_a_frame_that_is_a_dangling_symlink_is_named(tmp_path, capsys):
    """A review's case: a dangling (or looping) symbolic link among the frames was left out of
    the video without a word."""
    import os

    from flowgru.cli import main

    frames = _frames(tmp_path / "f", ".png", count=3)
    link = frames / "0000000003.png"
    os.symlink(tmp_path / "nowhere.png", link)
    argv = ["predict", str(frames), "--out", str(tmp_path / "o"), "--quiet", "--no-video"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{link}: frame is a symbolic link to" in err
    assert not (tmp_path / "o").exists()
    link.unlink()
    os.symlink(link.name, link)  # a loop: the link names itself
    assert main(argv) == 1 and "a loop of links" in capsys.readouterr().err


@pytest.mark.skipif(sys.platform != "linux", reason="file names of arbitrary bytes")
def test_a_folder_name_that_is_not_utf8_is_predicted(tmp_path, capsys):
    """A review's case: a byte like 0xff in the input folder's name ended in a
    UnicodeEncodeError traceback (the progress marker's digest and name)."""
    import os

    from flowgru.cli import main

    frames = tmp_path / os.fsdecode(b"bad\xffname")  # written by bytes: cv2.imwrite crashes
    frames.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        ok, png = cv2.imencode(".png", rng.integers(0, 256, (32, 64, 3), np.uint8))
        (frames / f"{i:010d}.png").write_bytes(png.tobytes())
    argv = ["predict", str(frames), "--out", str(tmp_path / "o"), "--quiet", "--no-video"]
    assert main(argv) == 0
    assert sorted(p.name for p in (tmp_path / "o" / "depth").iterdir()) == [
        f"{i:010d}.png" for i in range(3)
    ]
    assert main(argv) == 0  # the re-run finds its marker
    assert "3 frames of 1 sequence skipped" not in capsys.readouterr().err  # --quiet: silent
