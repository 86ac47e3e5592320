"""``flowgru predict`` never writes over its input, and resumes only the same input."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
from reliability_helpers import snapshot, write_frames

from flowgru.cli import main


def _predict(*argv) -> int:
    return main(["predict", *map(str, argv), "--quiet", "--device", "cpu", "--no-video"])


def test_out_equal_to_input_is_refused(tmp_path, frames, tiny_checkpoint, capsys):
    before = snapshot(tmp_path)
    assert _predict(frames, "--out", frames, "--checkpoint", tiny_checkpoint) == 1
    err = capsys.readouterr().err
    assert str(frames) in err and "input folder" in err and err.count("\n") == 1
    assert snapshot(tmp_path) == before


def test_out_inside_input_is_refused(tmp_path, frames, tiny_checkpoint, capsys):
    before = snapshot(tmp_path)
    assert _predict(frames, "--out", frames / "pred", "--checkpoint", tiny_checkpoint) == 1
    assert "inside the input" in capsys.readouterr().err
    assert snapshot(tmp_path) == before


def test_resume_recomputes_for_another_input_with_the_same_names(tmp_path, frames, tiny_checkpoint):
    out = tmp_path / "out"
    assert _predict(frames, "--out", out, "--checkpoint", tiny_checkpoint) == 0
    first = snapshot(out / "depth")
    assert _predict(frames, "--out", out, "--checkpoint", tiny_checkpoint) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_skipped"] == 3  # same input: trusted
    write_frames(frames, seed=1)  # other pictures, same names and count
    assert _predict(frames, "--out", out, "--checkpoint", tiny_checkpoint) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_skipped"] == 0 and summary["frames"] == 3
    assert snapshot(out / "depth") != first


def test_resume_recomputes_after_two_frames_swap_with_equal_sizes_and_mtimes(
    tmp_path, tiny_checkpoint
):
    """A review's silent-wrong case: BMP frames (all one size) with one mtime, as unpacked
    from an archive; two middle frames swapped. The digest read names, sizes and mtimes, and
    only the first and last frames' bytes, so the re-run skipped with the wrong maps."""
    import os

    frames = tmp_path / "bmp"
    frames.mkdir()
    rng = np.random.default_rng(3)
    for i in range(5):
        cv2.imwrite(str(frames / f"{i:04d}.bmp"), rng.integers(0, 256, (32, 48, 3), np.uint8))
    for path in frames.iterdir():
        os.utime(path, ns=(1_700_000_000 * 10**9,) * 2)
    out = tmp_path / "out"
    assert _predict(frames, "--out", out, "--checkpoint", tiny_checkpoint) == 0
    a, b = frames / "0002.bmp", frames / "0003.bmp"
    data_a, data_b = a.read_bytes(), b.read_bytes()
    a.write_bytes(data_b), b.write_bytes(data_a)
    for path in (a, b):
        os.utime(path, ns=(1_700_000_000 * 10**9,) * 2)
    assert _predict(frames, "--out", out, "--checkpoint", tiny_checkpoint) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_skipped"] == 0 and summary["frames"] == 5
    fresh = tmp_path / "fresh"
    assert _predict(frames, "--out", fresh, "--checkpoint", tiny_checkpoint) == 0
    assert snapshot(out / "depth") == snapshot(fresh / "depth")


def test_a_rerun_removes_its_own_outputs_of_a_kind_it_no_longer_writes(
    tmp_path, frames, tiny_checkpoint
):
    """A review's case: ``--npy --min-depth 20``, then a rerun without ``--npy`` left the old
    .npy maps beside the new PNGs (summary: npy false). Only flowgru's own are removed."""
    out = tmp_path / "out"
    argv = [frames, "--out", out, "--checkpoint", tiny_checkpoint]
    base = ["predict", *map(str, argv), "--quiet", "--device", "cpu"]
    assert main([*base, "--npy", "--min-depth", "20"]) == 0
    npys = sorted((out / "depth").glob("*.npy"))
    videos = sorted(out.glob("*.mp4"))
    assert len(npys) == 3 and len(videos) == 1
    assert _predict(*argv) == 0  # other settings (the default --min-depth), no --npy or video
    assert not any(p.exists() for p in npys) and not any(p.exists() for p in videos)
    assert len(list((out / "depth").glob("*.png"))) == 3
    # the same settings again: the job is skipped and nothing is removed
    assert _predict(*argv, "--npy") == 0
    kept = snapshot(out / "depth")
    assert _predict(*argv, "--npy") == 0 and snapshot(out / "depth") == kept
    assert json.loads((out / "summary.json").read_text())["frames_skipped"] == 3


def test_a_size_that_stretches_the_frames_is_said(tmp_path, frames, tiny_checkpoint, capsys):
    """A review's case: ``--size 16x128`` on 64x32 frames ran without a word. A warning line
    (in summary.json), an error under --strict; the frames' own aspect says nothing."""
    argv = [frames, "--checkpoint", tiny_checkpoint]
    h, w = cv2.imread(str(sorted(frames.glob("*.png"))[0])).shape[:2]
    assert _predict(*argv, "--out", tmp_path / "a", "--size", f"{w // 2}x{h // 2}") == 0
    assert "stretches" not in capsys.readouterr().err
    assert _predict(*argv, "--out", tmp_path / "b", "--size", f"{w // 4}x{h}") == 0
    err = capsys.readouterr().err
    assert "stretches its" in err and "by 4.00x" in err and err.count("\n") == 1
    warnings = json.loads((tmp_path / "b" / "summary.json").read_text())["warnings"]
    assert any("stretches" in text for text in warnings)
    assert _predict(*argv, "--out", tmp_path / "c", "--size", f"{w // 4}x{h}", "--strict") == 1
    assert "(--strict)" in capsys.readouterr().err and not (tmp_path / "c").exists()


def test_orphaned_part_files_are_removed(tmp_path, frames, tiny_checkpoint):
    out = tmp_path / "out"
    assert _predict(frames, "--out", out, "--checkpoint", tiny_checkpoint) == 0
    # what a run killed while writing leaves, under names flowgru wrote there
    orphans = [
        out / ".summary.json.flowgru-k2j4h5g6.part",
        out / "depth" / ".0000000000.png.flowgru-abcdefgh.part",
    ]
    for path in orphans:
        path.write_bytes(b"")
    keep = out / "depth" / "notes.part"  # not a temporary name: left alone
    keep.write_text("mine")
    assert _predict(frames, "--out", out, "--checkpoint", tiny_checkpoint) == 0
    assert not any(p.exists() for p in orphans) and keep.read_text() == "mine"


def test_part_files_in_a_foreign_folder_are_left_alone(tmp_path, frames, tiny_checkpoint):
    """An --out flowgru did not create: it writes beside the files there, deletes none."""
    out = tmp_path / "out"
    (out / "depth").mkdir(parents=True)
    foreign = [
        out / ".notes.txt.flowgru-k2j4h5g6.part",
        out / "depth" / ".0.png.flowgru-abcdefgh.part",
    ]
    for path in foreign:
        path.write_bytes(b"theirs")
    assert _predict(frames, "--out", out, "--checkpoint", tiny_checkpoint) == 0
    assert all(p.read_bytes() == b"theirs" for p in foreign)
    assert len(list((out / "depth").glob("*.png"))) == 3


def test_files_named_like_temporary_files_without_flowgru_s_tag_are_the_user_s(
    tmp_path, frames, tiny_checkpoint
):
    """Only ``.NAME.flowgru-XXXXXXXX.part`` is flowgru's; ``.summary.json.abcdefgh.part`` in a
    folder it writes into (first run or later) is a user's file and stays."""
    out = tmp_path / "out"
    out.mkdir()
    theirs = [out / ".summary.json.abcdefgh.part", out / ".depth.mp4.zzzzzzzz.part.mp4"]
    for path in theirs:
        path.write_bytes(b"precious")
    for _ in range(2):
        assert _predict(frames, "--out", out, "--checkpoint", tiny_checkpoint) == 0
        assert all(p.read_bytes() == b"precious" for p in theirs)


def test_frames_too_small_for_dis(tmp_path, tiny_checkpoint, capsys):
    small = write_frames(tmp_path / "small", size=(10, 40))
    out = tmp_path / "out"
    assert _predict(small, "--out", out, "--checkpoint", tiny_checkpoint) == 1
    err = capsys.readouterr().err
    assert str(small / "0.png") in err and "smaller than the 12x12" in err
    assert not out.exists()
    # farneback has no such limit
    assert (
        _predict(small, "--out", out, "--checkpoint", tiny_checkpoint, "--flow", "farneback") == 0
    )


def test_out_under_a_file_is_one_line(tmp_path, frames, tiny_checkpoint, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert _predict(frames, "--out", blocker / "out", "--checkpoint", tiny_checkpoint) == 1
    err = capsys.readouterr().err
    assert str(blocker) in err and "is a file" in err and blocker.read_text() == "x"


def test_image_folder_order_reaches_the_outputs(tmp_path, tiny_checkpoint):
    """12 frames 0..11: output i is made from frame i (natural order end to end)."""
    folder = tmp_path / "twelve"
    folder.mkdir()
    for i in range(12):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((24, 24, 3), 20 * i, np.uint8))
    out = tmp_path / "out"
    assert (
        _predict(folder, "--out", out, "--checkpoint", tiny_checkpoint, "--flow", "farneback") == 0
    )
    # the same frames named with zero padding sort the same in any order: the outputs must
    # match, which string order (0, 1, 10, 11, 2, ...) of the first folder would break
    padded = tmp_path / "padded"
    padded.mkdir()
    for i in range(12):
        (padded / f"{i:02d}.png").write_bytes((folder / f"{i}.png").read_bytes())
    out2 = tmp_path / "out2"
    assert (
        _predict(padded, "--out", out2, "--checkpoint", tiny_checkpoint, "--flow", "farneback") == 0
    )
    assert snapshot(out / "depth") == snapshot(out2 / "depth")


def _mkv(path, frames: int = 40):
    from flowgru.engine.sinks import H264Writer

    rng = np.random.default_rng(0)
    writer = H264Writer(path, 48, 32, 10.0, 8)
    for _ in range(frames):
        writer.send(rng.integers(0, 255, (32, 48, 3), dtype=np.uint8).tobytes())
    writer.close()
    return path


def test_truncated_video_warns_and_fails_under_strict(tmp_path, tiny_checkpoint, capsys):
    """A Matroska file cut short keeps its header (40 frames) but decodes to fewer."""
    video = _mkv(tmp_path / "clip.mkv")
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 4])
    out = tmp_path / "out"
    ck = ["--checkpoint", tiny_checkpoint, "--flow", "farneback"]
    assert _predict(video, "--out", out, *ck) == 0
    err = capsys.readouterr().err
    assert "warning" in err and str(video) in err and "of the 40 frames" in err
    summary = json.loads((out / "summary.json").read_text())
    decoded = summary["frames"]
    assert 0 < decoded < 38 and "of the 40 frames" in summary["warnings"][0]
    assert _predict(video, "--out", out, *ck, "--strict", "--force") == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--strict" in err and f"decoded {decoded} of the 40" in err
    marker = json.loads((out / ".flowgru_progress" / "clip.json").read_text())
    assert marker["frames"] is None  # only the pending marker: a re-run recomputes it


def test_whole_video_has_no_warning(tmp_path, tiny_checkpoint, capsys):
    video = _mkv(tmp_path / "clip.mkv", frames=6)
    out = tmp_path / "out"
    argv = [video, "--out", out, "--checkpoint", tiny_checkpoint, "--flow", "farneback"]
    assert _predict(*argv, "--strict") == 0
    assert "warning" not in capsys.readouterr().err


def test_resume_recomputes_for_another_fps_or_preset(tmp_path, frames, tiny_checkpoint):
    out = tmp_path / "out"
    argv = ["predict", str(frames), "--out", str(out), "--checkpoint", str(tiny_checkpoint)]
    argv += ["--quiet", "--device", "cpu", "--flow", "farneback"]

    def skipped(*extra) -> int:
        assert main([*argv, *extra]) == 0
        return json.loads((out / "summary.json").read_text())["frames_skipped"]

    assert skipped("--fps", "5") == 0
    assert skipped("--fps", "5") == 3  # same settings: trusted
    assert skipped("--fps", "12") == 0  # another frame rate: the video is made again
    assert skipped("--fps", "12", "--video-preset", "medium") == 0


def test_non_finite_depth_names_the_weights_and_precision(tmp_path, frames, capsys):
    """Finite weights that overflow: the one line names the map, the checkpoint, the option."""
    import torch

    from flowgru.model import FlowGRU, ModelConfig
    from flowgru.weights import save_weights

    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=0.125, output_bias=8.0))
    with torch.no_grad():
        for p in model.parameters():
            p.fill_(3e38)  # finite, but every product overflows
    ckpt = tmp_path / "huge.safetensors"
    save_weights(ckpt, model)
    out = tmp_path / "out"
    assert _predict(frames, "--out", out, "--checkpoint", ckpt, "--precision", "fp32") == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "NaN or Inf" in err and "0000000000.png" in err
    assert f"--checkpoint {ckpt}" in err and "--precision fp32" in err


def test_resume_recomputes_for_another_backend_or_cuts_file(tmp_path, frames, tiny_checkpoint):
    out, cuts = tmp_path / "out", tmp_path / "cuts.txt"
    cuts.write_text("1\n")
    argv = ["predict", str(frames), "--out", str(out), "--checkpoint", str(tiny_checkpoint)]
    argv += ["--quiet", "--device", "cpu", "--flow", "farneback", "--no-video"]

    def skipped(*extra) -> int:
        assert main([*argv, *extra]) == 0
        return json.loads((out / "summary.json").read_text())["frames_skipped"]

    assert skipped("--cuts", str(cuts)) == 0
    assert skipped("--cuts", str(cuts)) == 3
    cuts.write_text("2\n")  # same file name, other cuts: other maps
    assert skipped("--cuts", str(cuts)) == 0
    assert skipped("--cuts", str(cuts), "--backend", "jit") == 0


def test_cut_entries_that_apply_nowhere_are_named_in_a_warning(
    tmp_path, frames, tiny_checkpoint, capsys
):
    """A --cuts entry of an unknown sequence or past the last frame is not silently dropped:
    one warning line names each (also in summary.json); a cut that applies still does."""
    cuts = tmp_path / "cuts.txt"
    cuts.write_text("# shots\n1\nframez 2\nframes 9\n40\n")
    out = tmp_path / "out"
    capsys.readouterr()
    assert _predict(frames, "--out", out, "--checkpoint", tiny_checkpoint, "--cuts", cuts) == 0
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("flowgru predict: warning: "), lines
    for text in ("line 3 (framez 2) names no sequence", "line 4 (frames 9) lies past", "line 5"):
        assert text in lines[0], (text, lines[0])
    assert "line 2" not in lines[0] and "0-based position" in lines[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["warnings"] == [lines[0].removeprefix("flowgru predict: warning: ")]
    assert summary["sequences"][0]["cuts"] == [1]


def test_stabilize_names_cut_entries_that_apply_nowhere(tmp_path, frames, capsys):
    maps = tmp_path / "maps"
    maps.mkdir()
    for i in range(3):
        np.save(maps / f"{i:04d}.npy", np.full((32, 48), 5.0 + i, np.float32))
    cuts = tmp_path / "cuts.txt"
    cuts.write_text("other 1\n5\n")
    argv = ["stabilize", "--pred", maps, "--frames", frames, "--out", tmp_path / "o"]
    capsys.readouterr()
    assert main([*map(str, argv), "--cuts", str(cuts), "--quiet"]) == 0
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "flowgru stabilize: warning: " in lines[0], lines
    assert "line 1 (other 1) names no sequence" in lines[0] and "line 2 (5) lies past" in lines[0]


def test_image_folder_maps_keep_their_frames_numbers_and_a_gap_warns(
    tmp_path, tiny_checkpoint, capsys
):
    """Frames 0, 1, 2, 5: the map of 5.png is 0000000005.png (it was written as 3), and the
    gap is a warning line (in summary.json too); frames numbered from 7 keep 7, 8, 9."""
    gap = write_frames(tmp_path / "gap", count=4)
    (gap / "3.png").rename(gap / "5.png")
    out = tmp_path / "out"
    capsys.readouterr()
    assert _predict(gap, "--out", out, "--checkpoint", tiny_checkpoint) == 0
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("flowgru predict: warning: "), lines
    assert "1 gap (2 frames missing; the first between 2.png and 5.png)" in lines[0]
    names = sorted(p.name for p in (out / "depth").glob("*.png"))
    assert names == [f"{i:010d}.png" for i in (0, 1, 2, 5)]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["warnings"] == [lines[0].removeprefix("flowgru predict: warning: ")]
    later = tmp_path / "later"
    later.mkdir()
    for i in range(3):
        (later / f"frame_{7 + i:04d}.png").write_bytes((gap / f"{i}.png").read_bytes())
    assert _predict(later, "--out", tmp_path / "out2", "--checkpoint", tiny_checkpoint) == 0
    assert capsys.readouterr().err == ""
    names = sorted(p.name for p in (tmp_path / "out2" / "depth").glob("*.png"))
    assert names == [f"{i:010d}.png" for i in (7, 8, 9)]


def test_another_input_into_the_same_out_leaves_no_stale_maps_or_skips(tmp_path, capsys):
    """A review's cases: ``predict A --out o; predict B --out o`` (B of fewer frames) left A's
    last maps beside B's; a third ``predict A --out o`` was skipped as complete although B's
    maps had replaced A's. Each input's maps replace the other's whole, and its progress
    marker with them."""
    from reliability_helpers import write_frames

    from flowgru.engine.resume import PROGRESS_DIR

    a = write_frames(tmp_path / "a", count=5, seed=1)
    b = write_frames(tmp_path / "b", count=3, seed=2)
    out = tmp_path / "o"
    argv = ["--out", str(out), "--quiet", "--no-video", "--device", "cpu", "--npy"]
    assert main(["predict", str(a), *argv]) == 0
    first = {p.name: p.read_bytes() for p in (out / "depth").iterdir()}
    assert main(["predict", str(b), *argv]) == 0
    names = sorted(p.name for p in (out / "depth").iterdir())
    assert names == [f"{i:010d}{e}" for i in range(3) for e in (".npy", ".png")]
    assert [p.stem for p in (out / PROGRESS_DIR).iterdir()] == ["b"]
    capsys.readouterr()
    assert main(["predict", str(a), *argv]) == 0
    assert {p.name: p.read_bytes() for p in (out / "depth").iterdir()} == first
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 5 and summary["frames_skipped"] == 0


def test_a_users_files_named_like_maps_are_never_removed(tmp_path):
    """A review's data-loss case: files of the user's named like maps (0000000042.png,
    0000000043.npy) in OUT/depth were removed when another input was predicted into OUT,
    though no run had written them. Only maps a progress marker records are removed, also
    those of a run killed midway (its pending marker names them)."""
    from reliability_helpers import write_frames

    from flowgru.engine import resume

    a = write_frames(tmp_path / "a", count=5, seed=1)
    b = write_frames(tmp_path / "b", count=3, seed=2)
    out = tmp_path / "o"
    argv = ["--out", str(out), "--quiet", "--no-video", "--device", "cpu"]
    assert main(["predict", str(a), *argv]) == 0
    mine = {"0000000042.png": b"a user's map", "0000000043.npy": b"and an array"}
    for name, data in mine.items():
        (out / "depth" / name).write_bytes(data)
    assert main(["predict", str(b), *argv]) == 0
    names = sorted(p.name for p in (out / "depth").iterdir())
    assert names == [f"{i:010d}.png" for i in range(3)] + sorted(mine)  # a's 3 and 4 gone
    assert all((out / "depth" / n).read_bytes() == d for n, d in mine.items())
    # a killed run of a: only its pending marker (from before its first map) names its maps
    from types import SimpleNamespace

    assert main(["predict", str(a), *argv]) == 0
    job = SimpleNamespace(key="a", count=5, rel_path=lambda i: f"depth/{i:010d}.png")
    resume.begin_marker(out, job, set())
    assert main(["predict", str(b), *argv]) == 0
    names = sorted(p.name for p in (out / "depth").iterdir())
    assert names == [f"{i:010d}.png" for i in range(3)] + sorted(mine)


def test_a_skipped_rerun_says_so(tmp_path, capsys):
    from reliability_helpers import write_frames

    a = write_frames(tmp_path / "a", count=3)
    argv = ["predict", str(a), "--out", str(tmp_path / "o"), "--no-video", "--device", "cpu"]
    assert main(argv) == 0
    capsys.readouterr()
    assert main(argv) == 0
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("0 frames in") and "3 frames of 1 sequence skipped" in last


def test_two_runs_into_one_out_at_once_are_refused(tmp_path, capsys):
    """A review's case: two predicts into one --out at the same time both exited 0 and only
    one input's maps survived. The second is refused while the first holds the folder."""
    import fcntl
    import os

    from reliability_helpers import snapshot, write_frames

    a = write_frames(tmp_path / "a", count=3)
    out = tmp_path / "o"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)  # what the running command holds
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        before = snapshot(tmp_path)
        argv = ["predict", str(a), "--out", str(out), "--no-video", "--device", "cpu"]
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "another flowgru process is writing into" in err
        assert snapshot(tmp_path) == before
    finally:
        os.close(fd)
    assert main(argv) == 0  # the lock is gone with its holder


def test_a_very_long_input_name_gets_a_marker_it_can_write(tmp_path):
    """A review's case: a 250-character folder name failed after every map was written,
    naming predict's own progress marker (its name was over the file system's 255 bytes)."""
    from reliability_helpers import write_frames

    from flowgru.engine.resume import marker_path

    long = write_frames(tmp_path / ("a" * 250), count=3)
    out = tmp_path / "o"
    assert main(["predict", str(long), "--out", str(out), "--no-video", "--quiet"]) == 0
    marker = marker_path(out, long.name)
    assert marker.is_file() and len(marker.name.encode()) <= 255
    assert marker_path(out, "a" * 250) != marker_path(out, "a" * 249 + "b")  # still unique
    assert main(["predict", str(long), "--out", str(out), "--no-video", "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_skipped"] == 3  # the re-run found its marker


def test_a_variable_frame_rate_video_gives_one_map_per_coded_frame(tmp_path):
    """A review's case: a variable-frame-rate video of 40 coded frames gave 264 maps (ffmpeg
    resampled it to its nominal rate: repeated frames, map N not the video's frame N)."""
    import subprocess

    import imageio_ffmpeg
    from reliability_helpers import write_frames

    frames = write_frames(tmp_path / "f", count=12, size=(64, 96))
    lines = []
    for i in range(12):
        lines += [f"file '{frames / f'{i}.png'}'", f"duration {0.5 if i < 6 else 0.02}"]
    (tmp_path / "list.txt").write_text("\n".join(lines) + "\n")
    video = tmp_path / "vfr.mp4"
    ffmpeg = imageio_ffmpeg.get_ffmpeg_exe()
    cmd = [ffmpeg, "-loglevel", "error", "-y", "-f", "concat", "-safe", "0", "-i"]
    cmd += [str(tmp_path / "list.txt"), "-fps_mode", "passthrough", "-c:v", "libx264"]
    subprocess.run([*cmd, "-pix_fmt", "yuv420p", str(video)], check=True)
    out = tmp_path / "o"
    assert main(["predict", str(video), "--out", str(out), "--quiet", "--no-video"]) == 0
    assert len(list((out / "depth").glob("*.png"))) == 12
    assert json.loads((out / "summary.json").read_text())["frames"] == 12


def test_a_sequence_predicted_again_loses_its_video_under_the_other_name(tmp_path):
    """A review's silent-wrong case: predict ROOT --out o (videos/KEY.mp4 per drive), then one
    drive again with another model (its video now o/depth.mp4): the old videos/KEY.mp4 of that
    drive stayed, made from the other model's maps. It is removed; the other drive's stays;
    and the other way round (depth.mp4 of a one-drive run, then the root)."""
    from reliability_helpers import kitti_root

    root = kitti_root(tmp_path / "data", frames=3)
    other = root / "2011_09_26" / "2011_09_26_drive_0002_sync"
    shutil.copytree(root / "2011_09_26" / "2011_09_26_drive_0001_sync", other)
    out = tmp_path / "o"
    argv = ["--out", str(out), "--quiet", "--device", "cpu", "--flow", "farneback"]
    assert main(["predict", str(root), *argv]) == 0
    videos = sorted(p.name for p in (out / "videos").iterdir())
    assert len(videos) == 2
    assert main(["predict", str(other), *argv, "--checkpoint", "per_frame"]) == 0
    assert (out / "depth.mp4").is_file()
    assert sorted(p.name for p in (out / "videos").iterdir()) == [videos[0]]  # drive 0001's
    assert main(["predict", str(root), *argv, "--force"]) == 0
    assert not (out / "depth.mp4").exists()  # drive 0002's one-drive video, named in its marker
    assert sorted(p.name for p in (out / "videos").iterdir()) == videos


def test_sequences_of_two_models_in_one_out_are_said(tmp_path, capsys, caplog):
    """A review's silent-wrong case: predict ROOT --out o, then one drive again with another
    model: o held the two models' drives, summary.json named only the last, and evaluate
    scored the mixture as one method. Both predict and evaluate now say so."""
    from reliability_helpers import kitti_root

    root = kitti_root(tmp_path / "data", frames=3)
    other = root / "2011_09_26" / "2011_09_26_drive_0002_sync"
    shutil.copytree(root / "2011_09_26" / "2011_09_26_drive_0001_sync", other)
    out = tmp_path / "o"
    argv = ["--out", str(out), "--quiet", "--device", "cpu", "--no-video"]
    assert main(["predict", str(root), *argv]) == 0
    assert "different models" not in capsys.readouterr().err
    assert main(["predict", str(other), *argv, "--checkpoint", "per_frame"]) == 0
    err = capsys.readouterr().err
    assert "holds sequences predicted with 2 different models or settings" in err
    summary = json.loads((out / "summary.json").read_text())
    assert any("2 different models" in w for w in summary["warnings"])
    evaluate = ["evaluate", "--pred", str(out), "--data", str(root), "--no-tdt", "--quiet"]
    main([*evaluate, "--crop", "none"])
    assert any("2 different models" in r.getMessage() for r in caplog.records)
