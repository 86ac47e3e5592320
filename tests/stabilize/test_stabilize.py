"""``flowgru stabilize`` (issue 12): the filter on cases with known answers, the streaming
runner's formats and the bad inputs (one line, no partial output)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from flowgru.cli import main
from flowgru.data.synthetic.frames import synthetic_frames
from flowgru.engine.sinks import H264Writer
from flowgru.errors import DataError
from flowgru.io.depth_png import read_depth_png
from flowgru.stabilize import DepthStabilizer, StabilizerParams, stabilize

W, H, N = 96, 64, 8


def test_filter_static_scene_averages_noise_and_keeps_scale():
    rng = np.random.default_rng(0)
    rgb = np.full((H, W, 3), 120, np.uint8)
    truth = np.linspace(5, 20, W, dtype=np.float32)[None].repeat(H, 0)
    zero = np.zeros((H, W, 2), np.float32)
    f = DepthStabilizer(StabilizerParams(w_max=0.9, sigma_depth=0.5))
    first = truth * (1 + 0.05 * rng.standard_normal((H, W)).astype(np.float32))
    np.testing.assert_array_equal(f.step(first, rgb, None), first)  # first frame: as is
    out = None
    for _ in range(30):
        noisy = truth * (1 + 0.05 * rng.standard_normal((H, W)).astype(np.float32))
        out = f.step(noisy, rgb, zero)
    err_in = np.abs(noisy / truth - 1).mean()
    assert np.abs(out / truth - 1).mean() < 0.5 * err_in  # noise averaged along trajectories
    # a global scale change of the input: the output follows it (no drift, no lag)
    out = f.step(truth * 2.0, rgb, zero)
    assert np.median(out / truth) == pytest.approx(2.0, rel=0.02)
    # a new shot (flow None) restarts: output = input
    np.testing.assert_array_equal(f.step(truth, rgb, None), truth)


def test_filter_trusts_the_new_frame_where_colours_disagree():
    rgb = np.full((H, W, 3), 100, np.uint8)
    zero = np.zeros((H, W, 2), np.float32)
    f = DepthStabilizer()
    f.step(np.full((H, W), 10.0, np.float32), rgb, None)
    changed = rgb.copy()
    changed[:, : W // 2] = 250  # left half: another surface
    new = np.full((H, W), 10.0, np.float32)
    new[:, : W // 2] = 12.0
    out = f.step(new, changed, zero)
    assert np.allclose(out[:, : W // 2], 12.0, atol=1e-3)


def _sequence(tmp_path: Path, n: int = N) -> tuple[Path, Path, list[np.ndarray]]:
    frames = tmp_path / "frames"
    frames.mkdir()
    images = list(synthetic_frames(n, W, H, seed=1))
    for i, rgb in enumerate(images):
        cv2.imwrite(str(frames / f"{i:04d}.png"), rgb[..., ::-1])
    rng = np.random.default_rng(0)
    preds = tmp_path / "pred"
    preds.mkdir()
    for i in range(n):
        np.save(preds / f"{i:04d}.npy", (10 + rng.random((H, W))).astype(np.float32))
    return frames, preds, images


def test_stabilize_writes_predict_formats(tmp_path):
    frames, preds, _ = _sequence(tmp_path)
    out = tmp_path / "out"
    rc = main(
        [
            "stabilize",
            "--pred",
            str(preds),
            "--frames",
            str(frames),
            "--out",
            str(out),
            "--npy",
            "--quiet",
        ]
    )
    assert rc == 0
    pngs = sorted((out / "depth").glob("*.png"))
    assert [p.name for p in pngs] == [f"{i:010d}.png" for i in range(N)]
    assert len(list((out / "depth").glob("*.npy"))) == N
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == N and summary["cuts"]["found"] == [] and summary["size"] == [W, H]
    first = np.load(preds / "0000.npy")
    np.testing.assert_allclose(read_depth_png(pngs[0]), first, atol=1 / 256)
    assert not (out / ".stabilize.partial").exists()
    # the same from one array per video (Video Depth Anything's layout), as disparity
    stack = np.stack([np.load(p) for p in sorted(preds.glob("*.npy"))])
    np.savez_compressed(tmp_path / "v_depths.npz", depths=1.0 / stack)
    summary = stabilize(tmp_path / "v_depths.npz", frames, tmp_path / "out2", pred_kind="disparity")
    assert summary["frames"] == N
    np.testing.assert_array_equal(
        read_depth_png(out / "depth" / f"{N - 1:010d}.png"),
        read_depth_png(tmp_path / "out2" / "depth" / f"{N - 1:010d}.png"),
    )
    # predict's output folder (depth/*.png) is read as it is
    again = stabilize(out, frames, tmp_path / "out3", cuts="off")
    assert again["frames"] == N


def _fails(argv, capsys, *needles):
    assert main(argv) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err


def test_bad_inputs_one_line_and_no_partial_output(tmp_path, capsys):
    frames, preds, images = _sequence(tmp_path)
    out = tmp_path / "out"
    argv = [
        "stabilize",
        "--pred",
        str(preds),
        "--frames",
        str(frames),
        "--out",
        str(out),
        "--quiet",
    ]
    np.save(preds / "0005.npy", np.ones((H, W - 2), np.float32))
    _fails(argv, capsys, "0005.npy", "mixed sizes")
    assert not (out / "depth").exists() and not (out / ".stabilize.partial").exists()
    bad = np.ones((H, W), np.float32)
    bad[3, 3] = np.nan
    np.save(preds / "0005.npy", bad)
    _fails(argv, capsys, "0005.npy", "NaN")
    assert not (out / "depth").exists()
    np.save(preds / "0005.npy", np.ones((H, W), np.float32))
    (frames / "0007.png").unlink()
    _fails(argv, capsys, str(frames), "7 frames", "8 predictions")
    # a video file: its length is known only at its end
    video = tmp_path / "short.mp4"
    writer = H264Writer(video, W, H, 10.0, 8)
    for rgb in images[:5]:
        writer.send(np.ascontiguousarray(rgb).tobytes())
    writer.close()
    argv[4] = str(video)
    _fails(argv, capsys, "short.mp4", "has 5 frames", "8 predictions")
    assert not out.exists() or not any(out.iterdir())
    with pytest.raises(DataError, match="single-channel uint16 PNG"):
        stabilize(tmp_path / "frames", frames, tmp_path / "o")  # RGB frames are no depth maps
    assert not (tmp_path / "o").exists()  # created by the failed run: removed again
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="holds no predictions"):
        stabilize(tmp_path / "empty", frames, tmp_path / "o")


def test_stabilize_restarts_at_a_shot_cut(tmp_path):
    """Two unrelated textures one after the other: the cut is found and the filter restarts
    there (the output is the input map), and is listed in the summary."""
    images = list(synthetic_frames(4, W, H, seed=1)) + list(synthetic_frames(4, W, H, seed=7))
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, rgb in enumerate(images):
        cv2.imwrite(str(frames / f"{i:04d}.png"), rgb[..., ::-1])
    rng = np.random.default_rng(0)
    maps = (10 + rng.random((8, H, W))).astype(np.float32)
    np.save(tmp_path / "maps.npy", maps)
    summary = stabilize(tmp_path / "maps.npy", frames, tmp_path / "out", npy=True)
    assert summary["cuts"]["found"] == [4]
    np.testing.assert_array_equal(np.load(tmp_path / "out" / "depth" / f"{4:010d}.npy"), maps[4])
    assert not np.array_equal(np.load(tmp_path / "out" / "depth" / f"{3:010d}.npy"), maps[3])
    off = stabilize(tmp_path / "maps.npy", frames, tmp_path / "off", npy=True, cuts="off")
    assert off["cuts"]["found"] == []


def _maps(folder: Path) -> list[tuple[str, bytes, bytes]]:
    """Each output map of ``folder/depth``: its stem, PNG pixels and .npy bytes."""
    pngs = sorted((folder / "depth").glob("*.png"))
    return [(p.stem, read_depth_png(p).tobytes(), p.with_suffix(".npy").read_bytes()) for p in pngs]


def test_maps_keep_their_frames_numbers_and_only_the_names_change(tmp_path):
    """As ``flowgru predict`` names an image folder's maps, stabilize names the map of a frame
    by the frame's number (frames 0, 5, 10 -> maps 0000000000, 0000000005, 0000000010): the
    frames' names first, else the prediction files' names (predict's depth/0000000005.png),
    else the position. The stabilised values are those of the run numbered by position."""
    frames, preds, images = _sequence(tmp_path)  # 0000.png.. and 0000.npy..: numbers 0..7
    base = stabilize(preds, frames, tmp_path / "base", npy=True)
    assert base["map_names"] == "frames"
    want = _maps(tmp_path / "base")
    assert [stem for stem, _, _ in want] == [f"{i:010d}" for i in range(N)]
    fives = [f"{5 * i:010d}" for i in range(N)]
    # every 5th frame, unpadded (0.png, 5.png, .., 35.png: natural order), the maps by position
    thinned = tmp_path / "thinned"
    thinned.mkdir()
    for i, path in enumerate(sorted(frames.glob("*.png"))):
        (thinned / f"{5 * i}.png").write_bytes(path.read_bytes())
    summary = stabilize(preds, thinned, tmp_path / "o1", npy=True)
    got = _maps(tmp_path / "o1")
    assert summary["map_names"] == "frames" and [stem for stem, _, _ in got] == fives
    assert [m[1:] for m in got] == [m[1:] for m in want]  # the same maps, other names
    # frames without one numbering: the prediction files' numbers (predict's depth/ layout)
    letters = tmp_path / "letters"
    letters.mkdir()
    for i, path in enumerate(sorted(frames.glob("*.png"))):
        (letters / f"f{chr(97 + i)}.png").write_bytes(path.read_bytes())
    numbered = tmp_path / "numbered" / "depth"
    numbered.mkdir(parents=True)
    for i, path in enumerate(sorted(preds.glob("*.npy"))):
        (numbered / f"{5 * i:010d}.npy").write_bytes(path.read_bytes())
    summary = stabilize(numbered.parent, letters, tmp_path / "o2", npy=True)
    got = _maps(tmp_path / "o2")
    assert summary["map_names"] == "pred" and [stem for stem, _, _ in got] == fives
    assert [m[1:] for m in got] == [m[1:] for m in want]
    # neither numbered (a video array, lettered frames): by position from 0
    np.save(tmp_path / "maps.npy", np.stack([np.load(p) for p in sorted(preds.glob("*.npy"))]))
    summary = stabilize(tmp_path / "maps.npy", letters, tmp_path / "o3", npy=True)
    assert summary["map_names"] == "position" and _maps(tmp_path / "o3") == want
    # a video array with the thinned folder: the frames' numbers again
    summary = stabilize(tmp_path / "maps.npy", thinned, tmp_path / "o4", npy=True)
    assert summary["map_names"] == "frames" and _maps(tmp_path / "o4") == got


def test_filter_keeps_pixels_without_depth_at_zero():
    """A pixel without depth (0) in the new map stays 0 out of the blend, also where the
    history had none either (a 1e-6 floor once made it a positive, nearest depth there)."""
    rgb = np.full((H, W, 3), 100, np.uint8)
    zero = np.zeros((H, W, 2), np.float32)
    f = DepthStabilizer()
    first = np.full((H, W), 10.0, np.float32)
    first[:8] = 0.0  # the sky: no depth
    np.testing.assert_array_equal(f.step(first, rgb, None), first)
    second = first.copy()
    second[8:16] = 0.0  # more sky: no depth where the history has some
    out = f.step(second, rgb, zero)
    assert np.count_nonzero(out[:16]) == 0
    np.testing.assert_allclose(out[16:], 10.0, rtol=1e-6)  # the rest: the scale kept


def _run_maps(tmp_path: Path, maps: np.ndarray, *extra: str):
    """stabilize over ``maps`` (T×H×W .npy per frame) and ``_sequence``'s frames: the exit
    status, stderr, the summary and the output PNGs (metres)."""
    frames, _, _ = _sequence(tmp_path, len(maps))
    pred = tmp_path / "maps"
    pred.mkdir()
    for i, m in enumerate(maps):
        np.save(pred / f"{i:04d}.npy", m.astype(np.float32))
    out = tmp_path / "out"
    argv = ["stabilize", "--pred", str(pred), "--frames", str(frames), "--out", str(out)]
    rc = main(argv + ["--quiet", *extra])
    if rc:
        return rc, None, None
    summary = json.loads((out / "summary.json").read_text())
    pngs = [read_depth_png(p) for p in sorted((out / "depth").glob("*.png"))]
    return rc, summary, pngs


def test_zero_disparity_is_no_depth_and_is_said(tmp_path, capsys):
    """Disparity 0 (the sky of a relative model) is written as PNG 0, "no depth" (it was
    1/256 m, the nearest depth), counted in summary.json and said in one warning line."""
    disp = np.full((3, H, W), 0.1, np.float32)
    disp[:, :10] = 0.0  # 10 rows of sky in each map
    disp[1, 10:12] = -0.01  # and 2 rows of a negative disparity in one: no depth too
    rc, summary, pngs = _run_maps(tmp_path, disp, "--pred-kind", "disparity")
    assert rc == 0
    for i, png in enumerate(pngs):
        rows = 12 if i == 1 else 10
        assert np.count_nonzero(png[:rows]) == 0
        np.testing.assert_allclose(png[rows:], 10.0, atol=1 / 256)
    assert summary["no_depth"] == {"pixels": (3 * 10 + 2) * W, "maps": 3}
    assert summary["depth_png_clipped"] == {"pixels": 0, "maps": 0}
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{(3 * 10 + 2) * W:,} pixel(s) in 3 map(s)" in err[0], err
    assert "disparity <= 0" in err[0] and err[0].startswith("flowgru stabilize: warning: ")


def test_far_pixels_are_clipped_counted_and_said(tmp_path, capsys):
    """A few pixels beyond the 255.996 m of a PNG (sky at 400 m) are written as 65535,
    counted and said; the rest of the map is kept."""
    depth = np.full((3, H, W), 10.0, np.float32)
    depth[:, :4] = 400.0
    rc, summary, pngs = _run_maps(tmp_path, depth)
    assert rc == 0
    top = np.float32(65535 / 256)
    for png in pngs:  # the filter blends the edge of the sky along the motion: rows 4-7
        assert (png[:4] == top).all() and (png[8:] == 10.0).all()
    clipped = sum(int((png == top).sum()) for png in pngs)
    assert 3 * 4 * W <= clipped < 3 * 8 * W
    assert summary["depth_png_clipped"] == {"pixels": clipped, "maps": 3}
    assert summary["no_depth"] == {"pixels": 0, "maps": 0}
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{clipped:,} pixel(s) in 3 depth map(s)" in err[0], err
    assert "written as 255.996 m (65535)" in err[0]


def test_all_zero_maps_are_refused_in_stabilize_s_words(tmp_path, capsys):
    rc, _, _ = _run_maps(tmp_path, np.zeros((3, H, W)))
    err = capsys.readouterr().err.strip()
    assert rc == 1 and "prediction is all zero; no depth to stabilise" in err, err
    assert "evaluate" not in err  # evaluate's words ("nothing to evaluate") were said here
