"""The output-safety rule (``flowgru.outputs``): what it allows, beside what it refuses
(the refusals themselves are cases of ``tests/test_bad_inputs.py``)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from reliability_helpers import (
    DATE,
    DRIVE,
    SEQ,
    kitti_root,
    snapshot,
    write_frames,
    write_predictions,
)

from flowgru import outputs
from flowgru.cli import main
from flowgru.errors import ConfigError
from flowgru.outputs import MARKER, OutputFolder, check_disjoint


def _maps(folder: Path, count: int = 3) -> Path:
    folder.mkdir(parents=True)
    for i in range(count):
        np.save(folder / f"{i:04d}.npy", np.full((32, 48), 5.0 + i, np.float32))
    return folder


def _stabilize(pred, frames, out) -> int:
    argv = ["stabilize", "--pred", str(pred), "--frames", str(frames), "--out", str(out)]
    return main([*argv, "--quiet"])


def test_stabilize_writes_beside_unrelated_files_and_replaces_only_its_own(tmp_path):
    frames, pred, out = write_frames(tmp_path / "frames"), _maps(tmp_path / "p"), tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert _stabilize(pred, frames, out) == 0
    first = snapshot(out / "depth")
    assert len(first) == 3 and (out / "notes.txt").read_text() == "mine"
    assert set(json.loads((out / MARKER).read_text())["created"]) >= {"depth", "summary.json"}
    _maps(tmp_path / "p2")
    for i in range(3):
        np.save(tmp_path / "p2" / f"{i:04d}.npy", np.full((32, 48), 9.0, np.float32))
    assert _stabilize(tmp_path / "p2", frames, out) == 0  # its own depth/: replaced whole
    assert snapshot(out / "depth") != first and (out / "notes.txt").read_text() == "mine"


def test_predict_writes_beside_unrelated_files(tmp_path, frames, tiny_checkpoint):
    out = tmp_path / "o"
    (out / "depth").mkdir(parents=True)
    (out / "depth" / "README").write_text("mine")
    argv = ["predict", str(frames), "--out", str(out), "--checkpoint", str(tiny_checkpoint)]
    assert main([*argv, "--quiet", "--no-video", "--device", "cpu"]) == 0
    assert (out / "depth" / "README").read_text() == "mine"
    created = json.loads((out / MARKER).read_text())["created"]
    assert "depth/0000000000.png" in created and "depth" not in created
    assert main([*argv, "--quiet", "--no-video", "--device", "cpu", "--force"]) == 0


def test_predict_output_of_an_older_flowgru_is_still_its_own(tmp_path, frames, tiny_checkpoint):
    """An --out without the marker but with predict's progress folder and summary."""
    out = tmp_path / "o"
    argv = ["predict", str(frames), "--out", str(out), "--checkpoint", str(tiny_checkpoint)]
    argv += ["--quiet", "--no-video", "--device", "cpu"]
    assert main(argv) == 0
    (out / MARKER).unlink()
    assert main([*argv, "--force"]) == 0
    # its entries are in the marker from now on: the next run still owns them
    assert {"depth", "summary.json"} <= set(json.loads((out / MARKER).read_text())["created"])
    assert main([*argv, "--force"]) == 0


def test_case_insensitive_file_systems_compare_folded(tmp_path, monkeypatch):
    (tmp_path / "Frames").mkdir()
    check_disjoint([("--out", tmp_path / "frames2")], [("--pred", tmp_path / "Frames")])
    monkeypatch.setattr(outputs, "case_insensitive", lambda folder: True)
    with pytest.raises(ConfigError, match="lies inside the input --pred"):
        check_disjoint([("--out", tmp_path / "FRAMES" / "x")], [("--pred", tmp_path / "Frames")])


def test_case_probe_on_this_file_system(tmp_path):
    (tmp_path / "abc").mkdir()
    expected = (tmp_path / "ABC").exists()  # True only on a case-insensitive file system
    assert outputs.case_insensitive(tmp_path / "abc" / "new") is expected


def test_outputs_that_are_not_inputs_pass(tmp_path):
    (tmp_path / "in").mkdir()
    check_disjoint(
        [("--out", tmp_path / "out"), ("--table", tmp_path / "t.md")],
        [("--pred", tmp_path / "in"), ("--split", None)],
    )


def test_folder_claim_record_and_rollback(tmp_path):
    out = tmp_path / "o"
    owned = OutputFolder(out, "--out", "test")
    owned.claim(["depth/0.png", "summary.json"])
    assert owned.owns("depth/5.png") and not owned.owns("other.txt")
    owned.rollback()  # nothing it listed was written: no marker, no folder
    assert not out.exists()
    out.mkdir()
    (out / "summary.json").write_text("{}")
    with pytest.raises(ConfigError, match="summary.json: already exists and was not written"):
        OutputFolder(out, "--out", "test").claim(["summary.json"])
    assert (out / "summary.json").read_text() == "{}" and not (out / MARKER).exists()


def test_a_damaged_marker_is_one_clear_error(tmp_path):
    (tmp_path / MARKER).write_text("[not a mapping")
    with pytest.raises(ConfigError, match="unreadable record"):
        OutputFolder(tmp_path)


def test_orphans_are_removed_only_under_owned_entries(tmp_path):
    owned = OutputFolder(tmp_path / "o")
    owned.claim(["depth/0.png", "summary.json"])
    (tmp_path / "o" / "depth").mkdir()
    ours = [
        tmp_path / "o" / "depth" / ".0.png.flowgru-abcdefgh.part",
        tmp_path / "o" / ".summary.json.flowgru-a1b2c3d4.part",
    ]
    theirs = tmp_path / "o" / ".notes.txt.flowgru-a1b2c3d4.part"
    for p in [*ours, theirs]:
        p.write_bytes(b"")
    assert sorted(owned.remove_orphans()) == sorted(ours)
    assert theirs.exists()


def test_file_orphans_of_one_name(tmp_path):
    target = tmp_path / "m.safetensors"
    mine = tmp_path / ".m.safetensors.flowgru-abcdefgh.part.safetensors"
    other = tmp_path / ".n.safetensors.flowgru-abcdefgh.part.safetensors"
    untagged = tmp_path / ".m.safetensors.abcdefgh.part.safetensors"  # the user's own name
    for path in (mine, other, untagged):
        path.write_bytes(b"")
    assert outputs.remove_file_orphans(target) == [mine]
    assert other.exists() and untagged.exists()


def test_evaluate_keeps_a_users_files_named_like_temporary_files(tmp_path):
    """A review's case: ``--table ud/t2.md`` deleted ``ud/.t2.md.abcdefgh.part`` (a user's)."""
    from flowgru.atomic import part_target, write_text

    folder = tmp_path / "ud"
    folder.mkdir()
    theirs = [folder / ".t2.md.abcdefgh.part", folder / ".t2.md.ABCDEFGH.part.md"]
    for path in theirs:
        path.write_text("precious")
    assert outputs.remove_file_orphans(folder / "t2.md") == []
    write_text(folder / "t2.md", "table")
    assert all(p.read_text() == "precious" for p in theirs)
    assert part_target(".t2.md.flowgru-Ab_1x9Zq.part.md") == "t2.md"
    assert part_target(".a.partial.png.flowgru-abcdefgh.part") == "a.partial.png"
    assert part_target(".t2.md.abcdefgh.part") is None


def test_show_escapes_control_characters():
    assert outputs.show("a\nb\tc") == "a\\nb\\tc"
    assert outputs.show("dépôt") == "dépôt"


@pytest.fixture
def release_copy(tmp_path):
    shared = (
        os.environ.get("FLOWGRU_SHARED") or Path(__file__).resolve().parents[2] / ".." / "shared"
    )
    root = Path(shared) / "reference" / "release_tf"
    if not (root / "model.ckpt.index").is_file():
        pytest.skip(f"release reference not found at {root}")
    copy = tmp_path / "rel"
    copy.mkdir()
    for name in ("model.ckpt.index", "model.ckpt.data-00000-of-00001"):
        shutil.copyfile(root / name, copy / name)
    return copy


def test_import_tf_refuses_an_out_that_is_its_checkpoint(tmp_path, release_copy, capsys):
    out = tmp_path / "m.safetensors"
    out.symlink_to(release_copy / "model.ckpt.index")
    before = snapshot(release_copy)
    assert main(["import-tf", str(release_copy / "model.ckpt"), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "--out is the input checkpoint" in err and err.count("\n") == 1
    assert snapshot(release_copy) == before


def test_import_tf_removes_its_killed_runs_temporary_files(tmp_path, release_copy):
    out = tmp_path / "m.safetensors"
    orphan = tmp_path / ".m.safetensors.flowgru-k2j4h5g6.part.safetensors"  # a killed import's
    other = tmp_path / ".n.safetensors.flowgru-k2j4h5g6.part.safetensors"  # another file's: kept
    orphan.write_bytes(b"half")
    other.write_bytes(b"half")
    assert main(["import-tf", str(release_copy / "model.ckpt"), "--out", str(out)]) == 0
    assert out.is_file() and not orphan.exists() and other.exists()


def test_synth_adds_drives_to_its_own_root_and_cleans_only_there(tmp_path):
    out = tmp_path / "s"
    argv = ["synth", "--out", str(out), "--frames", "2", "--size", "32x24"]
    assert main(argv) == 0
    (out / MARKER).unlink()  # a root written before the marker existed: its DATE is known
    orphan = out / "2000_01_01" / ".x.png.flowgru-abcdefgh.part"
    foreign = out / ".mine.txt.flowgru-abcdefgh.part"
    orphan.write_bytes(b"")
    foreign.write_bytes(b"theirs")
    assert main([*argv, "--seed", "1"]) == 0
    assert not orphan.exists() and foreign.read_bytes() == b"theirs"
    assert len(list((out / "2000_01_01").glob("*_sync"))) == 2


def test_a_video_of_unknown_length_plans_every_map_already_there(tmp_path):
    """Its header gives no frame count: every existing map it would write is checked."""
    from flowgru.engine.jobs import planned_outputs
    from flowgru.engine.stream import StreamJob

    job = StreamJob(
        key="clip", frames=lambda: iter(()), rel_path=lambda i: Path("depth", f"{i:010d}.png")
    )
    (tmp_path / "depth").mkdir()
    (tmp_path / "depth" / "0000000007.png").write_bytes(b"theirs")
    planned = planned_outputs([job], False, [None], tmp_path)
    assert Path("depth/0000000007.png") in planned
    with pytest.raises(ConfigError, match="0000000007.png: already exists and was not written"):
        OutputFolder(tmp_path).claim(planned)


def test_stabilize_never_replaces_the_maps_predict_wrote(tmp_path, frames, tiny_checkpoint, capsys):
    """One folder, two commands: each replaces only what it created itself."""
    out = tmp_path / "o"
    argv = ["predict", str(frames), "--out", str(out), "--checkpoint", str(tiny_checkpoint)]
    assert main([*argv, "--quiet", "--no-video", "--device", "cpu"]) == 0
    maps = _maps(tmp_path / "p")
    before = snapshot(out)
    capsys.readouterr()
    assert _stabilize(maps, frames, out) == 1
    err = capsys.readouterr().err
    assert "depth: already exists and was not written by flowgru stabilize" in err
    assert "(flowgru predict wrote it)" in err and snapshot(out) == before


# -- named output files: replaced only when the same command wrote them --------------------
def _evaluate_into(tmp_path, *outs) -> list[str]:
    from reliability_helpers import kitti_root, write_predictions

    root = tmp_path / "data"
    if not root.exists():
        kitti_root(root)
        write_predictions(tmp_path / "pred")
    argv = ["evaluate", "--pred", str(tmp_path / "pred"), "--data", str(root), "--quiet"]
    return argv + [str(o) for o in outs]


def test_evaluate_replaces_its_own_output_files_and_nothing_else(tmp_path, capsys):
    """Its own earlier outputs are replaced on a re-run (the marker lists each with the
    SHA-256 of what was written); an output edited since, or a user's file, is refused
    until --overwrite."""
    res = tmp_path / "res"
    res.mkdir()
    outs = ["--out", res / "m.json", "--table", res / "t.md", "--per-frame", res / "f.csv"]
    outs += ["--plot", res / "p.png", "--csv", res / "c.csv"]
    argv = _evaluate_into(tmp_path, *outs)
    assert main(argv) == 0
    marker = json.loads((res / MARKER).read_text())
    names = {"m.json", "t.md", "f.csv", "p.png", "c.csv"}
    assert set(marker["created"]) == names and set(marker["created"].values()) == {"evaluate"}
    assert marker["sha256"]["t.md"] == outputs.file_digest(res / "t.md")
    assert main(argv) == 0  # the same command onto its own earlier outputs
    (res / "t.md").write_text("my edits\n")
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "t.md: --table was changed since flowgru evaluate" in err
    assert (res / "t.md").read_text() == "my edits\n"
    assert main([*argv, "--overwrite"]) == 0 and (res / "t.md").read_text() != "my edits\n"
    assert main(argv) == 0  # recorded again: its own once more


def test_a_run_that_fails_midway_records_what_it_wrote(tmp_path, monkeypatch, capsys):
    import errno

    from flowgru.evaluate import report

    res = tmp_path / "res"
    argv = _evaluate_into(tmp_path, "--out", res / "m.json", "--plot", res / "p.png")

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(res / "p.png"))

    with monkeypatch.context() as m:
        m.setattr(report, "plot_tdt", full)
        assert main(argv) == 1
    assert (res / "m.json").is_file() and not (res / "p.png").exists()
    assert set(json.loads((res / MARKER).read_text())["created"]) == {"m.json"}
    assert main(argv) == 0  # its re-run replaces what the failed run wrote


def test_export_replaces_its_own_graph_and_report(tmp_path, capsys):
    argv = ["export", "--onnx", str(tmp_path / "m.onnx"), "--json", str(tmp_path / "r.json")]
    argv += ["--size", "64x32", "--no-check"]
    assert main(argv) == 0
    assert set(json.loads((tmp_path / MARKER).read_text())["created"]) == {"m.onnx", "r.json"}
    assert main(argv) == 0
    other = ["evaluate", "--pred", "x", "--data", "y", "--out", str(tmp_path / "r.json")]
    capsys.readouterr()
    assert main(other) == 1  # another command's output: not evaluate's to replace
    assert "--out already exists and was written by flowgru export" in capsys.readouterr().err


def test_output_files_without_a_command_record(tmp_path):
    """OutputFiles on its own: claim refuses a foreign file, record lists what was written."""
    path = tmp_path / "out" / "x.txt"
    files = outputs.OutputFiles([("--x", path)], "demo")
    files.claim()
    path.parent.mkdir()
    path.write_text("mine")
    files.record()
    again = outputs.OutputFiles([("--x", path)], "demo")
    again.claim()  # its own, unchanged
    (tmp_path / "y.txt").write_text("user")
    with pytest.raises(ConfigError, match="not written by flowgru demo"):
        outputs.OutputFiles([("--y", tmp_path / "y.txt")], "demo").claim()
    outputs.OutputFiles([("--y", tmp_path / "y.txt")], "demo", overwrite=True).claim()


def test_predictions_in_another_unit_are_said_without_median_scaling(tmp_path, caplog):
    """A review's case: .npy predictions in millimetres scored with ``--align none`` gave
    metrics and exit 0 without a word (every pixel at the 80 m cap). A warning names the
    folder; metre predictions say nothing."""
    root = kitti_root(tmp_path / "data")
    metres = write_predictions(tmp_path / "m")
    argv = ["evaluate", "--data", str(root), "--no-tdt", "--quiet", "--align", "none"]
    assert main([*argv, "--pred", str(metres)]) == 0
    assert "clamp" not in caplog.text
    mm = tmp_path / "mm" / SEQ
    mm.mkdir(parents=True)
    for f in range(4):
        np.save(mm / f"{f:010d}.npy", np.full((32, 48), 10_000.0, np.float32))
    assert main([*argv, "--pred", str(tmp_path / "mm")]) == 0
    said = [r.getMessage() for r in caplog.records if "clamp" in r.getMessage()]
    assert len(said) == 1 and "millimetres?" in said[0]
    assert said[0].startswith(f"{tmp_path / 'mm'}: 100 % of the valid pixels lie at the")


def test_negative_depths_are_said_not_scored_quietly(tmp_path, caplog):
    """A review's case: predictions negative over part of each frame (a sign error, a signed
    output) were clipped to --min-depth and scored with exit 0. A warning names the folder
    and counts the frames; with median scaling too, since the ratio stays positive."""
    root = kitti_root(tmp_path / "data")
    top = tmp_path / "signed"
    pred = top / SEQ
    pred.mkdir(parents=True)
    for f in range(4):
        depth = np.full((32, 48), 10.0, np.float32)
        if f % 2:
            depth[:, :12] = -5.0  # a quarter of the frame
        np.save(pred / f"{f:010d}.npy", depth)
    argv = ["evaluate", "--data", str(root), "--no-tdt", "--quiet", "--pred", str(top)]
    assert main(argv) == 0
    said = [r.getMessage() for r in caplog.records if "negative" in r.getMessage()]
    assert len(said) == 1 and said[0].startswith(f"{top}: 2 of 4 frames hold negative")
    assert "--min-depth" in said[0]
    caplog.clear()
    assert main([*argv[:-1], str(write_predictions(tmp_path / "m"))]) == 0
    assert "negative" not in caplog.text


def _png_and_npy(folder: Path, frames: int = 4, size=(32, 48)) -> Path:
    """Maps as ``flowgru predict --npy`` writes them: NNNNNNNNNN.png and .npy of each frame."""
    from flowgru.io.depth_png import write_depth_png

    folder.mkdir(parents=True)
    rng = np.random.default_rng(1)
    for f in range(frames):
        depth = (8 + 4 * rng.random(size)).astype(np.float32)
        np.save(folder / f"{f:010d}.npy", depth)
        write_depth_png(folder / f"{f:010d}.png", depth)
    return folder


def test_predict_npy_pair_is_read_as_npy_and_differing_pairs_are_refused(tmp_path, capsys):
    """A review's cases: ``evaluate`` refused predict --npy's own folder (two formats, no way
    to choose), and ``stabilize`` read its PNGs without a word even where the .npy beside
    them held other maps (x3). The pair of the same maps is read as the exact .npy by both;
    a pair that differs is refused by both in one line."""
    root = kitti_root(tmp_path / "data")
    both = tmp_path / "both"
    _png_and_npy(both / SEQ)
    only = tmp_path / "only" / SEQ
    only.mkdir(parents=True)
    for npy in (both / SEQ).glob("*.npy"):
        (only / npy.name).write_bytes(npy.read_bytes())
    argv = ["evaluate", "--data", str(root), "--no-tdt", "--quiet", "--out"]
    assert main([*argv, str(tmp_path / "a.json"), "--pred", str(both)]) == 0
    assert main([*argv, str(tmp_path / "b.json"), "--pred", str(tmp_path / "only")]) == 0
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    assert a["abs_rel"] == b["abs_rel"]  # the .npy maps, not their PNG rounding
    frames = write_frames(tmp_path / "frames", count=4)
    stab = ["stabilize", "--frames", str(frames), "--quiet", "--npy"]
    assert main([*stab, "--pred", str(both / SEQ), "--out", str(tmp_path / "s1")]) == 0
    assert main([*stab, "--pred", str(only), "--out", str(tmp_path / "s2")]) == 0
    for f in range(4):
        s1, s2 = (np.load(tmp_path / s / "depth" / f"{f:010d}.npy") for s in ("s1", "s2"))
        np.testing.assert_array_equal(s1, s2)
    npy = both / SEQ / "0000000000.npy"
    np.save(npy, 3 * np.load(npy))
    capsys.readouterr()
    assert main([*argv, str(tmp_path / "c.json"), "--pred", str(both)]) == 1
    assert main([*stab, "--pred", str(both / SEQ), "--out", str(tmp_path / "s3")]) == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all("the .png and .npy maps of" in line for line in err), err
    assert not (tmp_path / "c.json").exists() and not (tmp_path / "s3").exists()


def test_an_out_that_is_a_data_root_is_refused(tmp_path, capsys):
    """A review's case: ``demo --out ROOT`` wrote tdt.png and the rest among a synthetic
    root's drives, after which ``predict ROOT`` refused the root as "both an image folder and
    a KITTI raw root"; stabilize wrote depth/ and summary.json there. demo, stabilize and
    predict refuse such an --out in one line before any work."""
    root = kitti_root(tmp_path / "root")
    frames = write_frames(tmp_path / "frames", count=3)
    maps = write_predictions(tmp_path / "maps", frames=3) / SEQ
    before = snapshot(tmp_path)
    runs = [
        ["demo", "--out", str(root), "--frames", "3"],
        ["stabilize", "--pred", str(maps), "--frames", str(frames), "--out", str(root)],
        ["predict", str(frames), "--out", str(root), "--quiet", "--device", "cpu"],
    ]
    for argv in runs:
        capsys.readouterr()
        assert main(argv) == 1, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--out is a data root" in err and str(root) in err
    assert snapshot(tmp_path) == before


def test_tae_that_cannot_be_scored_from_the_poses_there_is_said(tmp_path, caplog, capsys):
    """A review's cases: with the poses there but calib_cam_to_cam.txt gone, TAE was dropped
    without a word; ``--no-tdt --tae`` silently scored none and ``--no-tdt --tae-protocol
    vda`` scored TAE anyway. The skip is a warning; the contradictions are refused."""
    from flowgru.io.depth_png import write_depth_png

    root = tmp_path / "root"
    synth = ["synth", "--out", str(root), "--drives", "1", "--frames", "3", "--size", "64x32"]
    assert main(synth) == 0
    drive = next((root / "2000_01_01").glob("*_sync"))
    pred = tmp_path / "pred"
    for f in range(3):
        write_depth_png(
            pred / drive.relative_to(root) / "image_02" / f"{f:010d}.png",
            np.full((32, 64), 10.0, np.float32),
        )
    argv = ["evaluate", "--data", str(root), "--pred", str(pred), "--quiet", "--tdt-flow", "gt"]
    assert main(argv) == 0 and "TAE skipped" not in caplog.text
    (root / "2000_01_01" / "calib_cam_to_cam.txt").rename(tmp_path / "calib.txt")
    assert main(argv) == 0
    said = [r.getMessage() for r in caplog.records if "TAE skipped" in r.getMessage()]
    assert len(said) == 1 and "calib_cam_to_cam.txt" in said[0], said
    capsys.readouterr()
    for extra in (["--tae"], ["--tae-protocol", "vda"]):
        assert main([*argv, "--no-tdt", *extra]) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--no-tdt scores accuracy only" in err and extra[0] in err


def test_methods_scored_on_different_frames_are_said(tmp_path, capsys):
    """A review's case: ``--pred a=... --pred c=... --allow-missing`` ranked methods scored on
    6 and 4 frames in one table without a word. A warning, and the caption's frame counts."""
    root = kitti_root(tmp_path / "data")
    a = write_predictions(tmp_path / "a", frames=4)
    c = write_predictions(tmp_path / "c", frames=3)
    argv = ["evaluate", "--data", str(root), "--no-tdt", "--allow-missing"]
    assert main([*argv, "--pred", f"a={a}", "--pred", f"c={c}"]) == 0
    out, err = capsys.readouterr()
    assert "scored on different frames (a: 4, c: 3" in err
    assert "frames scored a: 4, c: 3" in out
    assert main([*argv, "--pred", f"a={a}", "--pred", f"b={a}"]) == 0
    out, err = capsys.readouterr()
    assert "different frames" not in err and "frames scored 4" in out


def test_a_video_array_member_is_read_by_the_prediction_kind(tmp_path, capsys):
    """A review's cases: an .npz with ``depth`` and ``disparity`` members read ``depth`` under
    --pred-kind disparity, and one whose only member is ``disparity`` was scored as depth."""
    root = kitti_root(tmp_path / "data")
    depth = np.stack([10 + np.tile(np.linspace(0, 1, 48), (32, 1))] * 4).astype(np.float32)
    both = tmp_path / "both" / f"{SEQ}.npz"
    both.parent.mkdir(parents=True)
    np.savez(both, depth=depth, disparity=1 / depth)
    argv = ["evaluate", "--data", str(root), "--no-tdt", "--quiet", "--out"]
    assert main([*argv, str(tmp_path / "d.json"), "--pred", str(tmp_path / "both")]) == 0
    assert (
        main(
            [
                *argv,
                str(tmp_path / "p.json"),
                "--pred",
                str(tmp_path / "both"),
                "--pred-kind",
                "disparity",
            ]
        )
        == 0
    )
    d, p = (json.loads((tmp_path / n).read_text()) for n in ("d.json", "p.json"))
    assert d["abs_rel"] == pytest.approx(p["abs_rel"], abs=1e-6)  # the same maps either way
    only = tmp_path / "only" / f"{SEQ}.npz"
    only.parent.mkdir(parents=True)
    np.savez(only, disparity=1 / depth)
    capsys.readouterr()
    assert main([*argv, str(tmp_path / "o.json"), "--pred", str(tmp_path / "only")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds 'disparity'" in err and "--pred-kind disparity" in err
    vda = tmp_path / "vda" / f"{SEQ}.npz"  # Video Depth Anything's name holds disparity
    vda.parent.mkdir(parents=True)
    np.savez(vda, depths=1 / depth)
    assert (
        main(
            [
                *argv,
                str(tmp_path / "v.json"),
                "--pred",
                str(tmp_path / "vda"),
                "--pred-kind",
                "disparity",
            ]
        )
        == 0
    )
    v = json.loads((tmp_path / "v.json").read_text())
    assert v["abs_rel"] == pytest.approx(d["abs_rel"], abs=1e-6)


def test_stabilize_records_its_cut_warnings_in_the_summary(tmp_path, capsys):
    """A review's case: stabilize printed the "--cuts entry past the last frame" warning but
    its summary.json said ``warnings: []`` (predict records it)."""
    frames = write_frames(tmp_path / "frames", count=3)
    maps = write_predictions(tmp_path / "maps", frames=3) / SEQ
    cuts = tmp_path / "cuts.txt"
    cuts.write_text("999\n")
    out = tmp_path / "s"
    argv = ["stabilize", "--pred", str(maps), "--frames", str(frames), "--out", str(out)]
    assert main([*argv, "--cuts", str(cuts), "--quiet"]) == 0
    err = capsys.readouterr().err
    said = [line for line in err.splitlines() if "warning" in line]
    assert len(said) == 1 and "999" in said[0], err  # said once
    warnings = json.loads((out / "summary.json").read_text())["warnings"]
    assert len(warnings) == 1 and warnings[0] in said[0]


def test_the_summary_line_says_the_scaling_and_a_split_may_start_with_a_bom(tmp_path, capsys):
    """A review's cases: with --align none the line read "median scaling, alignment none";
    a split file saved with a byte-order mark selected no frame, blamed on the data."""
    from reliability_helpers import DATE, DRIVE

    root = kitti_root(tmp_path / "data")
    pred = write_predictions(tmp_path / "p")
    argv = ["evaluate", "--data", str(root), "--pred", str(pred), "--no-tdt"]
    assert main([*argv, "--align", "none"]) == 0
    out = capsys.readouterr().out
    assert "no scaling (alignment none)" in out and "median scaling" not in out
    assert main(argv) == 0 and "median scaling per frame" in capsys.readouterr().out
    split = tmp_path / "s.txt"
    split.write_bytes(b"\xef\xbb\xbf" + f"{DATE}/{DRIVE} 1 l\n{DATE}/{DRIVE} 2 l\n".encode())
    assert main([*argv, "--split", str(split)]) == 0
    assert "2 frames for accuracy" in capsys.readouterr().out


def test_a_scenes_frames_are_the_frames_scored(tmp_path):
    """A review's case: with ground truth for 3 of 6 frames the JSON's top level said 3 frames
    and the scene 6 (its means were of 3)."""
    root = kitti_root(tmp_path / "data", frames=4)
    velodyne = sorted(root.rglob("velodyne_points/data/*.bin"))
    for sweep in velodyne[2:]:
        sweep.unlink()  # ground truth for frames 0 and 1 only
    pred = write_predictions(tmp_path / "p", frames=4)
    out = tmp_path / "m.json"
    argv = ["evaluate", "--data", str(root), "--pred", str(pred), "--quiet", "--out", str(out)]
    assert main(argv) == 0
    result = json.loads(out.read_text())
    (scene,) = result["scenes"].values()
    assert result["frames"] == scene["frames"] == 2 and scene["predicted_frames"] == 4


def test_evaluate_contradictions_and_mismatches_are_said(tmp_path, capsys, caplog, monkeypatch):
    """A review's silent-wrong cases: --no-median-scaling overrode an explicit --align; --crop
    nyu (a 640x480 box) cut 48x32 ground truth without a word; maps numbered 1..4 for frames
    0..3 scored under --allow-missing with the others unread; --pred x=p read a folder named
    'x=p' where p exists too."""
    root = kitti_root(tmp_path / "data", size=(64, 128))
    pred = write_predictions(tmp_path / "p", size=(64, 128))
    argv = ["evaluate", "--data", str(root), "--no-tdt", "--quiet"]
    assert main([*argv, "--pred", str(pred), "--no-median-scaling", "--align", "scale-video"]) == 1
    assert "--no-median-scaling means --align none" in capsys.readouterr().err
    main([*argv, "--pred", str(pred), "--crop", "nyu"])  # scored or not: the box is said
    said = [r.getMessage() for r in caplog.records if "--crop nyu" in r.getMessage()]
    assert len(said) == 1 and "this ground truth is 128x64" in said[0]
    main([*argv, "--pred", str(pred), "--crop", "nyu"])  # said by every run, not once a process
    said = [r.getMessage() for r in caplog.records if "--crop nyu" in r.getMessage()]
    assert len(said) == 2
    shifted = tmp_path / "shifted" / SEQ
    shifted.mkdir(parents=True)
    for f in range(4):
        src = pred / SEQ / f"{f:010d}.png"
        (shifted / f"{f + 1:010d}.png").write_bytes(src.read_bytes())
    caplog.clear()
    shifted_argv = [*argv, "--pred", str(tmp_path / "shifted"), "--allow-missing"]
    assert main([*shifted_argv, "--crop", "none"]) == 0
    said = [r.getMessage() for r in caplog.records if "match no frame" in r.getMessage()]
    assert len(said) == 1 and said[0].startswith("1 prediction file(s)") and "0000000004" in said[0]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "x=p").mkdir()
    capsys.readouterr()
    assert main([*argv, "--pred", "x=p"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "both a folder of that name and NAME=DIR" in err
    # options that would do nothing: refused, not ignored
    for extra, said in (
        (["--tdt-flow", "dis"], "but --tdt-flow dis is a setting of a temporal metric"),
        (["--sintel-pass", "clean"], "--sintel-pass clean is for --benchmark sintel only"),
        (["--pred", str(pred), "--label", "Mine"], "--label names the only --pred, but 2"),
    ):
        assert main([*argv, "--pred", str(pred), *extra]) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and said in err, err


def test_stabilize_mismatched_numbers_and_a_stale_video_are_handled(tmp_path, capsys):
    """A review's silent-wrong cases: maps numbered 1..3 beside frames 0..2 were paired by
    position without a word; a run without --video after one with it kept the old
    depth.mp4 beside the new maps."""
    frames = write_frames(tmp_path / "frames", count=3)
    maps = tmp_path / "maps"
    maps.mkdir()
    src = write_predictions(tmp_path / "m", frames=3) / SEQ
    for f in range(3):
        (maps / f"{f + 1:010d}.png").write_bytes((src / f"{f:010d}.png").read_bytes())
    out = tmp_path / "s"
    argv = ["stabilize", "--pred", str(maps), "--frames", str(frames), "--out", str(out)]
    assert main([*argv, "--quiet", "--video"]) == 0
    assert (out / "depth.mp4").is_file()
    warnings = json.loads((out / "summary.json").read_text())["warnings"]
    assert any("numbered differently (map 1 beside frame 0" in w for w in warnings)
    assert "numbered differently" in capsys.readouterr().err
    assert main([*argv, "--quiet", "--strength", "0.2"]) == 0
    assert not (out / "depth.mp4").exists()


def test_stabilize_of_a_roots_predictions_names_a_sequence_folder(tmp_path, capsys):
    """A review's case: --pred of predict's output for a KITTI root said "holds no
    predictions" (its maps lie one sequence folder down)."""
    frames = write_frames(tmp_path / "frames", count=4)
    pred = write_predictions(tmp_path / "p")  # PRED/DATE/DRIVE/image_02/*.png
    argv = ["stabilize", "--pred", str(pred), "--frames", str(frames), "--out", str(tmp_path / "s")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"give the folder of its maps, e.g. {pred / SEQ}" in err


def test_repeated_split_entries_and_tdt_settings_without_tdt_are_said(tmp_path, capsys, caplog):
    """A review's cases: four split entries, two repeated, gave "2 frames" without a word;
    --tdt-raw-without-gt beside --no-tdt was ignored."""
    from reliability_helpers import DATE, DRIVE

    root = kitti_root(tmp_path / "data")
    pred = write_predictions(tmp_path / "p")
    split = tmp_path / "s.txt"
    split.write_text(f"{DATE}/{DRIVE} 1 l\n{DATE}/{DRIVE} 2 l\n" * 2)
    argv = ["evaluate", "--data", str(root), "--pred", str(pred), "--no-tdt", "--quiet"]
    argv += ["--crop", "none"]
    assert main([*argv, "--split", str(split)]) == 0
    said = [r.getMessage() for r in caplog.records if "repeat an earlier one" in r.getMessage()]
    assert len(said) == 1 and said[0].startswith(f"{split}: 2 entries repeat")
    capsys.readouterr()
    assert main([*argv, "--tdt-raw-without-gt"]) == 1
    assert "--tdt-raw-without-gt is a setting of a temporal metric" in capsys.readouterr().err


def test_predictions_far_smaller_than_the_ground_truth_are_said(tmp_path, caplog):
    """A review's unclear case: 2x4-pixel predictions against 128x64 ground truth were
    upsampled and scored without a word. Over 4x smaller in width or height is said once with
    the first such map; half resolution (the usual case) is not."""
    root = kitti_root(tmp_path / "data", size=(64, 128))
    argv = ["evaluate", "--data", str(root), "--no-tdt", "--quiet", "--crop", "none"]
    assert main([*argv, "--pred", str(write_predictions(tmp_path / "half", size=(32, 64)))]) == 0
    assert not [r for r in caplog.records if "upsampled" in r.getMessage()]
    assert main([*argv, "--pred", str(write_predictions(tmp_path / "tiny", size=(2, 4)))]) == 0
    said = [r.getMessage() for r in caplog.records if "upsampled" in r.getMessage()]
    assert len(said) == 1 and said[0].startswith("4 prediction(s) are over 4x smaller")
    assert "4x2 against 128x64" in said[0]


def test_predictions_of_drives_the_data_lacks_are_said(tmp_path, caplog):
    """A review's unclear case: predictions of a drive the data root does not hold were never
    read without a word (the run scored fewer drives than the user predicted). Said once,
    naming the first such folder; a per-video file of a sequence and hidden files are not."""
    root = kitti_root(tmp_path / "data", size=(64, 128))
    pred = write_predictions(tmp_path / "p", size=(64, 128))
    argv = ["evaluate", "--data", str(root), "--pred", str(pred), "--no-tdt", "--quiet"]
    argv += ["--crop", "none"]
    (pred / ".cache").mkdir()
    (pred / ".cache" / "0000000000.png").write_bytes(b"")
    assert main(argv) == 0
    assert not [r for r in caplog.records if "belong to no sequence" in r.getMessage()]
    other = pred / DATE / "2011_09_26_drive_0099_sync" / "image_02"
    other.mkdir(parents=True)
    for f in range(2):
        (other / f"{f:010d}.png").write_bytes((pred / SEQ / f"{f:010d}.png").read_bytes())
    assert main(argv) == 0
    (said,) = [r.getMessage() for r in caplog.records if "belong to no sequence" in r.getMessage()]
    assert said.startswith("predictions in 1 folder(s)") and str(other) in said


def test_ground_truth_of_two_sources_is_said_and_can_be_chosen(tmp_path, caplog):
    """A review's unclear case: a root where one drive has depth annotations and another only
    Velodyne sweeps was scored as one mean over both kinds without a word. Said, recorded in
    the JSON (settings.ground_truth_sources), and --gt picks one kind."""
    from flowgru.io.depth_png import write_depth_png

    root = kitti_root(tmp_path / "data")
    other = "2011_09_26_drive_0002_sync"
    shutil.copytree(root / DATE / DRIVE, root / DATE / other)
    for f in range(4):
        depth = np.full((32, 48), 12.0)
        write_depth_png(
            root / DATE / other / "proj_depth/groundtruth/image_02" / f"{f:010d}.png", depth
        )
    pred = write_predictions(tmp_path / "p")
    shutil.copytree(pred / DATE / DRIVE, pred / DATE / other)
    out = tmp_path / "m.json"
    argv = ["evaluate", "--data", str(root), "--pred", str(pred), "--no-tdt", "--quiet"]
    argv += ["--crop", "none", "--out", str(out), "--overwrite"]
    assert main(argv) == 0
    said = [r.getMessage() for r in caplog.records if "mixes sources" in r.getMessage()]
    assert len(said) == 1 and "1 sequence(s) are scored against depth annotations, 1" in said[0]
    settings = json.loads(out.read_text())["settings"]
    assert settings["ground_truth_sources"] == {"annotated": 1, "velodyne": 1}
    caplog.clear()
    assert main([*argv, "--gt", "velodyne"]) == 0
    assert not [r for r in caplog.records if "mixes sources" in r.getMessage()]
    settings = json.loads(out.read_text())["settings"]
    assert settings["ground_truth_sources"] == {"velodyne": 2}
    assert settings["ground_truth"] == "velodyne"
    assert main([*argv, "--gt", "annotated"]) == 0
    result = json.loads(out.read_text())
    assert result["settings"]["ground_truth_sources"] == {"annotated": 1}
    assert result["frames"] == 4  # the annotated drive's frames only


def test_a_folder_claimed_by_another_writer_meanwhile_keeps_its_marker(tmp_path):
    """Two commands into one new --out: both claim it while it does not exist (nothing to
    lock yet); the first makes it, locks it and writes its marker. The second's record is
    refused before it writes a marker of its own over the first's."""
    import fcntl

    from flowgru.errors import ConfigError

    out = tmp_path / "o"
    second = outputs.OutputFolder(out, "--out", "predict")
    second.claim(["depth/0000000000.png"], write=False)  # --out absent: nothing locked yet
    out.mkdir()  # the first writer, meanwhile
    marker = out / outputs.MARKER
    marker.write_text('{"by": "flowgru predict", "created": {"other": "predict"}}\n')
    fd = os.open(out, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        with pytest.raises(ConfigError, match="another flowgru process is writing into"):
            second.record()
        assert json.loads(marker.read_text())["created"] == {"other": "predict"}
    finally:
        os.close(fd)


def test_an_output_whose_record_cannot_be_written_is_said(tmp_path, caplog, monkeypatch):
    """A review's case: the disk filled just as evaluate recorded its --out in the folder's
    marker; the run exited 0 without a word and its re-run refused the file as the user's.
    Now the missing record is a warning naming the file and what the re-run will need."""
    import errno

    root = kitti_root(tmp_path / "data")
    pred = write_predictions(tmp_path / "p")
    out = tmp_path / "res" / "m.json"

    def full(self, name, digest):
        raise OSError(errno.ENOSPC, "No space left on device", str(self.folder / outputs.MARKER))

    monkeypatch.setattr(outputs.OutputFolder, "record_file", full)
    argv = ["evaluate", "--data", str(root), "--pred", str(pred), "--no-tdt", "--quiet"]
    assert main([*argv, "--crop", "none", "--out", str(out)]) == 0
    said = [r.getMessage() for r in caplog.records if "could not be" in r.getMessage()]
    assert len(said) == 1 and said[0].startswith(f"{out}: written, but its record")
    assert "No space left on device" in said[0] and "--overwrite" in said[0]


def test_stabilize_names_its_output_not_its_staging_folder(tmp_path, capsys, monkeypatch):
    """A review's case: a full disk during stabilize named OUT/.stabilize.partial/depth.mp4,
    a hidden folder of its own; the error names OUT/..., and a re-run completes."""
    import errno

    from flowgru.engine import sinks

    frames = write_frames(tmp_path / "frames", count=3)
    maps = write_predictions(tmp_path / "m", frames=3) / SEQ
    out = tmp_path / "s"

    def full(path, summary):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(sinks, "write_summary", full)
    argv = ["stabilize", "--pred", str(maps), "--frames", str(frames), "--out", str(out)]
    assert main([*argv, "--quiet"]) == 1
    err = capsys.readouterr().err
    assert f"{out / 'summary.json'}: No space left on device" in err and ".stabilize" not in err
    monkeypatch.undo()
    assert main([*argv, "--quiet"]) == 0
    assert (out / "summary.json").is_file() and not (out / ".stabilize.partial").exists()


def test_tdt_pairs_without_ground_truth_are_counted_and_said(tmp_path, caplog):
    """A review's silent-wrong case: a TDT pair neither of whose frames has ground truth was
    compared raw (the method's units) and averaged with the scaled pairs without a word; on a
    Cityscapes-like root, x100 on the frames without depth moved TDT 6.99 -> 61.66 at equal
    accuracy. The JSON counts such pairs and a warning says how many."""
    root = kitti_root(tmp_path / "data")
    velodyne = root / DATE / DRIVE / "velodyne_points" / "data"
    for f in (1, 2):  # frames 1 and 2 without ground truth: the pair (2, 1) has none
        (velodyne / f"{f:010d}.bin").unlink()
    pred = write_predictions(tmp_path / "p")
    out = tmp_path / "m.json"
    argv = ["evaluate", "--data", str(root), "--pred", str(pred), "--quiet", "--crop", "none"]
    assert main([*argv, "--out", str(out), "--no-tae", "--no-opw"]) == 0
    result = json.loads(out.read_text())
    assert result["tdt_unscaled_pairs"] == 1 and result["tdt_frames"] == 3
    said = [r.getMessage() for r in caplog.records if "compared unscaled" in r.getMessage()]
    assert len(said) == 1 and said[0].startswith("1 of 3 TDT pairs")
