"""``flowgru predict`` and the streaming pipeline, on tiny random models and small frames."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from flowgru.cli import main
from flowgru.data.synthetic.frames import synthetic_frames
from flowgru.engine.stream import StreamJob, stream
from flowgru.engine.streamer import DepthStreamer, resolve_precision
from flowgru.errors import CheckpointError, DataError
from flowgru.fast import capability
from flowgru.flow.backends import get_backend
from flowgru.io.depth_png import read_depth_png
from flowgru.model import FlowGRU, ModelConfig
from flowgru.viz import DepthColouriser
from flowgru.weights import load_model, save_weights

SNIPPET_DRIVE = "2011_09_26/2011_09_26_drive_snippet_sync"


def _shared() -> Path:
    env = os.environ.get("FLOWGRU_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[3] / "shared"


def _tiny_model(seed: int = 0) -> FlowGRU:
    torch.manual_seed(seed)
    # the release's init regresses ~0 m with a negligible memory: He init makes the hidden
    # state matter, an output bias keeps most depths positive (unclamped)
    model = FlowGRU(ModelConfig(width=0.125, output_bias=8.0))
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
                torch.nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
    return model.eval()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ckpt") / "tiny.safetensors"
    save_weights(path, _tiny_model())
    return path


def _frames(count: int, width: int = 64, height: int = 40, seed: int = 1) -> list[np.ndarray]:
    return list(synthetic_frames(count, width, height, seed=seed, speed=3.0))


def _write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> None:
    import imageio_ffmpeg

    h, w = frames[0].shape[:2]
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (w, h),
        fps=fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        macro_block_size=1,
        quality=9,
        ffmpeg_log_level="error",
    )
    writer.send(None)
    for frame in frames:
        writer.send(np.ascontiguousarray(frame).tobytes())
    writer.close()


def _predict(*argv) -> int:
    return main(["predict", *map(str, argv), "--quiet", "--device", "cpu"])


def _pngs(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.png"))


# -- streaming equals a hand-written loop over model.step ------------------------------------
def test_stream_matches_model_step_loop(checkpoint):
    frames = _frames(5)
    model = load_model(checkpoint)
    flow = get_backend("dis", preset="medium")
    expected, per_frame = [], []
    with torch.inference_mode():
        prev_rgb, prev, state = None, None, None
        for rgb in frames:
            frame = torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255.0
            f = None
            if prev_rgb is not None:
                f = torch.from_numpy(flow(prev_rgb, rgb)).permute(2, 0, 1)[None]
            depth, state, _ = model.step(frame, prev, f, state)
            alone, _, _ = model.step(frame, prev, f, None)
            expected.append(depth[0, 0].clamp_min(1e-3).numpy())
            per_frame.append(alone[0, 0].numpy())
            prev_rgb, prev = rgb, frame

    streamer = DepthStreamer(load_model(checkpoint), flow="dis", precision="fp32")
    got = [streamer(rgb) for rgb in frames]
    for a, b in zip(got, expected):
        assert a.shape == (40, 64) and a.dtype == np.float32
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    assert all((e > 1e-3).mean() > 0.9 for e in expected)  # mostly real (unclamped) depths
    # the carried state matters: without it frame 4 would differ (so the check above can fail)
    assert np.abs(per_frame[-1] - expected[-1]).max() > 1e-3
    assert streamer.times.frames == 5 and streamer.times.network_s > 0


def test_stream_resizes_to_model_size_and_back(checkpoint):
    streamer = DepthStreamer(load_model(checkpoint), size=(32, 24))
    captured = []
    original = streamer.net.step

    def spy(frame, prev, flow, state, prev_standardised=None):
        captured.append((tuple(frame.shape), None if flow is None else tuple(flow.shape)))
        return original(frame, prev, flow, state, prev_standardised)

    streamer.net.step = spy
    depths = [streamer(rgb) for rgb in _frames(2, 50, 30)]
    assert captured == [((1, 3, 24, 32), None), ((1, 3, 24, 32), (1, 2, 24, 32))]
    assert all(d.shape == (30, 50) for d in depths)
    assert all(d.min() >= 1e-3 for d in depths)


def test_bf16_close_to_fp32(checkpoint):
    frames = _frames(3)
    fp32 = DepthStreamer(load_model(checkpoint), precision="fp32")
    bf16 = DepthStreamer(load_model(checkpoint), precision="bf16")
    assert bf16.channels_last and fp32.channels_last  # channels-last for every precision
    for rgb in frames:
        a, b = fp32(rgb), bf16(rgb)
        assert b.dtype == np.float32
        assert np.abs(a - b).mean() < 0.05 * np.abs(a).mean()
    assert bf16.state.dtype == torch.float32


def test_stream_sinks_see_abort(checkpoint, tmp_path):
    from flowgru.engine.sinks import DepthPngSink, VideoSink

    def frames():
        yield from _frames(2)
        raise DataError("broken frame")

    job = StreamJob("x", frames, lambda i: Path("depth", f"{i:010d}.png"))
    sinks = [DepthPngSink(tmp_path), VideoSink(tmp_path / "depth.mp4")]
    with pytest.raises(DataError, match="broken frame"):
        stream(DepthStreamer(load_model(checkpoint)), job, sinks)
    assert len(_pngs(tmp_path / "depth")) == 2  # whole frames written before the failure
    assert not (tmp_path / "depth.mp4").exists()  # the video of an aborted stream is dropped
    assert not [p for p in tmp_path.rglob("*") if ".part" in p.name]


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_a_video_whose_file_cannot_be_finished_is_an_error_not_a_broken_file(
    checkpoint, tmp_path, monkeypatch
):
    """A full disk while ffmpeg writes (``/dev/full`` behind the temporary name): the stream
    ends with one line naming depth.mp4, and no broken depth.mp4 is renamed into place
    (imageio-ffmpeg's close does not check ffmpeg's exit)."""
    from flowgru.engine import sinks

    full = tmp_path / "full.mp4"
    full.symlink_to("/dev/full")
    real = sinks.H264Writer
    monkeypatch.setattr(sinks, "H264Writer", lambda _tmp, *a: real(full, *a))
    job = StreamJob("x", lambda: iter(_frames(3)), lambda i: Path("depth", f"{i:010d}.png"))
    with pytest.raises(DataError) as error:
        stream(DepthStreamer(load_model(checkpoint)), job, [sinks.VideoSink(tmp_path / "d.mp4")])
    assert str(error.value).startswith(f"{tmp_path / 'd.mp4'}: writing the video failed (ffmpeg:")
    assert not (tmp_path / "d.mp4").exists()


def test_colouriser_range_follows_slowly():
    colour = DepthColouriser(momentum=0.9)
    near = np.full((8, 8), 2.0, np.float32)
    near[:4] = 4.0
    colour(near)
    first = colour.range
    colour(near * 4)  # the scene jumps 4x further: the range moves only 10 % of the way
    # inverse depth halves... quarters: the new frame's percentiles are first / 4
    assert colour.range == pytest.approx(
        (0.9 * first[0] + 0.1 * first[0] / 4, 0.9 * first[1] + 0.1 * first[1] / 4), rel=1e-6
    )
    out = colour(near)
    assert out.shape == (8, 8, 3) and out.dtype == np.uint8


# -- the command on a video, folders and the KITTI snippet -----------------------------------
def test_predict_video(checkpoint, tmp_path):
    frames = _frames(6, 66, 42)
    video = tmp_path / "clip.mp4"
    _write_video(video, frames)
    out = tmp_path / "out"
    assert _predict(video, "--out", out, "--checkpoint", checkpoint, "--npy") == 0
    pngs = _pngs(out / "depth")
    assert [p.name for p in pngs] == [f"{i:010d}.png" for i in range(6)]
    for png in pngs:
        depth = read_depth_png(png)
        assert depth.shape == (42, 66)
        assert depth.min() > 0  # every pixel is a valid prediction
        npy = np.maximum(np.load(png.with_suffix(".npy")), 1 / 256)  # the PNG's floor
        np.testing.assert_allclose(depth, npy, atol=0.5 / 256 + 1e-6)
    summary = json.loads((out / "summary.json").read_text())
    auto = resolve_precision("auto", torch.device("cpu"))  # the default: bf16 with AMX
    assert summary["frames"] == 6 and summary["precision"] == auto and summary["overlap"]
    assert summary["precision_reason"] == capability.choose_precision(torch.device("cpu")).reason
    assert summary["ms_per_frame_network"] > 0 and summary["ms_per_frame_flow"] > 0
    assert summary["model"]["config"]["width"] == 0.125
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(out / "depth.mp4"))
    meta = next(reader)
    n = sum(1 for _ in reader)
    assert tuple(meta["size"]) == (132, 42) and n == 6  # input | depth


def test_predict_one_frame_folder_and_resume(checkpoint, tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), _frames(1, 45, 31)[0][..., ::-1])
    out = tmp_path / "out"
    assert _predict(folder, "--out", out, "--checkpoint", checkpoint, "--no-video") == 0
    (png,) = _pngs(out / "depth")
    assert png.name == "0000000000.png" and read_depth_png(png).shape == (31, 45)
    assert not (out / "depth.mp4").exists()
    stamp = png.stat().st_mtime_ns
    assert _predict(folder, "--out", out, "--checkpoint", checkpoint, "--no-video") == 0
    assert png.stat().st_mtime_ns == stamp  # completed with the same settings: skipped
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 0 and summary["frames_skipped"] == 1
    assert (
        _predict(folder, "--out", out, "--checkpoint", checkpoint, "--no-video", "--size", "32x24")
        == 0
    )
    assert png.stat().st_mtime_ns != stamp  # other settings: recomputed
    png.unlink()
    assert (
        _predict(folder, "--out", out, "--checkpoint", checkpoint, "--no-video", "--size", "32x24")
        == 0
    )
    assert png.is_file()  # a missing output: the sequence is recomputed


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory) -> Path:
    source = _shared() / "data" / "kitti_raw_snippet"
    if not source.is_dir():
        pytest.skip(f"KITTI snippet not found at {source} (set FLOWGRU_SHARED)")
    root = tmp_path_factory.mktemp("kitti")
    drive = root / SNIPPET_DRIVE / "image_02" / "data"
    drive.mkdir(parents=True)
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt"):
        shutil.copy(source / "2011_09_26" / name, root / "2011_09_26" / name)
    for i in range(3):
        shutil.copy(source / SNIPPET_DRIVE / "image_02" / "data" / f"{i:010d}.png", drive)
    return root


def test_predict_kitti_root_layout(checkpoint, kitti_root, tmp_path):
    out = tmp_path / "pred"
    assert _predict(kitti_root, "--out", out, "--checkpoint", checkpoint, "--size", "160x48") == 0
    pngs = _pngs(out / SNIPPET_DRIVE / "image_02")
    assert [p.name for p in pngs] == [f"{i:010d}.png" for i in range(3)]
    assert all(read_depth_png(p).shape == (375, 1242) for p in pngs)
    assert (out / "depth.mp4").is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["input_kind"] == "kitti root" and summary["size"] == [160, 48]

    # one drive as input gives the same layout and the same depths
    drive_out = tmp_path / "drive"
    assert (
        _predict(
            kitti_root / SNIPPET_DRIVE,
            "--out",
            drive_out,
            "--checkpoint",
            checkpoint,
            "--size",
            "160x48",
            "--no-video",
        )
        == 0
    )
    for png in pngs:
        other = drive_out / png.relative_to(out)
        np.testing.assert_array_equal(read_depth_png(other), read_depth_png(png))


def test_predict_kitti_missing_camera(checkpoint, kitti_root, tmp_path):
    with pytest.raises(DataError, match="no sequences for cameras image_03"):
        from flowgru.engine.jobs import discover_jobs

        discover_jobs(kitti_root, ("image_03",))
    assert (
        _predict(kitti_root, "--out", tmp_path, "--checkpoint", checkpoint, "--cameras", "3") == 1
    )


# -- errors ----------------------------------------------------------------------------------
def test_bad_checkpoint_and_inputs(checkpoint, tmp_path, capsys):
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), _frames(1)[0])
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a checkpoint")
    assert _predict(folder, "--out", tmp_path / "o1", "--checkpoint", junk) == 1
    assert "not a readable safetensors file" in capsys.readouterr().err
    assert _predict(folder, "--out", tmp_path / "o2", "--checkpoint", tmp_path / "nope.pt") == 1
    assert "no such checkpoint" in capsys.readouterr().err

    fake = tmp_path / "broken.mp4"
    fake.write_bytes(b"\x00" * 100)
    assert _predict(fake, "--out", tmp_path / "o3", "--checkpoint", checkpoint) == 1
    assert "broken.mp4: not a readable video" in capsys.readouterr().err
    assert _predict(tmp_path / "missing", "--out", tmp_path / "o4", "--checkpoint", checkpoint) == 1
    assert "input not found" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _predict(empty, "--out", tmp_path / "o5", "--checkpoint", checkpoint) == 1
    assert "not a video, an image folder" in capsys.readouterr().err
    assert not (tmp_path / "o1").exists() and not (tmp_path / "o3").exists()


def test_default_checkpoint_message(tmp_path, capsys, monkeypatch):
    from flowgru import weights as ckpt

    monkeypatch.setattr(ckpt, "bundled_models", lambda: {})
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), _frames(1)[0])
    with pytest.raises(CheckpointError, match="no bundled default model"):
        ckpt.resolve_checkpoint(None)
    assert _predict(folder, "--out", tmp_path / "o") == 1
    assert "no bundled default model" in capsys.readouterr().err


def test_a_bundled_name_that_is_also_a_file_here_is_ambiguous(tmp_path, monkeypatch, checkpoint):
    """A review's case: with a file ``per_frame`` in the current folder, ``--checkpoint
    per_frame`` silently ran the bundled model. Now refused; ``./per_frame`` is the file."""
    from flowgru import weights

    monkeypatch.chdir(tmp_path)
    shutil.copy(checkpoint, tmp_path / "per_frame")
    with pytest.raises(CheckpointError, match="both a bundled model and a checkpoint file"):
        weights.resolve_checkpoint("per_frame")
    assert weights.resolve_checkpoint("./per_frame") == Path("per_frame")
    assert weights.resolve_checkpoint(None) == weights.bundled_models()["flowgru"]
    (tmp_path / "flowgru").mkdir()  # a folder of that name (a clone) is no checkpoint
    assert weights.resolve_checkpoint("flowgru") == weights.bundled_models()["flowgru"]


@pytest.mark.parametrize("preset", ["ultrafast", "medium"])
def test_video_sink_writes_a_readable_video_at_each_x264_preset(checkpoint, tmp_path, preset):
    import imageio_ffmpeg

    from flowgru.engine.sinks import VideoSink

    job = StreamJob("x", lambda: iter(_frames(3)), lambda i: Path(f"{i}.png"))
    stream(
        DepthStreamer(load_model(checkpoint)), job, [VideoSink(tmp_path / "v.mp4", preset=preset)]
    )
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "v.mp4"))
    meta = next(reader)
    assert sum(1 for _ in reader) == 3 and meta["size"][1] == _frames(1)[0].shape[0]


def test_an_unknown_x264_preset_is_refused(tmp_path):
    from flowgru.engine.sinks import VideoSink
    from flowgru.errors import ConfigError

    with pytest.raises(ConfigError, match="x264 preset"):
        VideoSink(tmp_path / "v.mp4", preset="warp9")
