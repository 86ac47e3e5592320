"""``flowgru train`` never overwrites a run by accident, and refuses a resume it cannot do."""

from __future__ import annotations

import shutil

import pytest
import torch
import yaml
from safetensors.torch import load_file

from flowgru.cli import main
from flowgru.train.checkpoint import checkpoint_name, list_checkpoints, prepare_run_dir

TINY = {
    "model": {"width": 0.125},
    "data": {
        "kind": "toy",
        "crop": [32, 64],
        "clip_length": 2,
        "chunk_size": 2,
        "samples": 4,
        "workers": 0,
    },
    "optim": {"lr": 1e-3},
    "train": {
        "epochs": 1,
        "batch_size": 4,
        "max_steps": 1,
        "progress": False,
        "tensorboard": False,
        "seed": 3,
    },
}


@pytest.fixture
def config(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY), encoding="utf-8")
    return path


def _snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_existing_run_needs_resume_or_force(tmp_path, config, capsys):
    run = tmp_path / "run"
    assert main(["train", "--config", str(config), "--out", str(run)]) == 0
    before = _snapshot(run)
    capsys.readouterr()
    rc = main(["train", "--config", str(config), "--out", str(run)])
    err = capsys.readouterr().err
    assert rc == 1 and str(run) in err and "--resume" in err and "--force" in err
    assert err.count("\n") == 1
    assert _snapshot(run) == before  # nothing written or lost


def test_force_never_deletes_a_folder_of_run_like_files_flowgru_did_not_write(
    tmp_path, config, capsys
):
    """A review's case: --out holding the user's model.safetensors, config.yaml, log.jsonl and
    checkpoints/ckpt_00000099.pt, no record of flowgru's: --force deleted all four."""
    run = tmp_path / "theirs"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text("# mine\n")
    (run / "log.jsonl").write_text('{"note": "my own log"}\n')
    (run / "model.safetensors").write_bytes(b"my weights")
    torch.save({"x": 1}, run / "checkpoints" / checkpoint_name(99))
    before = _snapshot(run)
    for flag in ("--force", "--resume"):
        rc = main(["train", "--config", str(config), "--out", str(run), flag])
        err = capsys.readouterr().err
        assert rc == 1 and "was not written by flowgru train" in err and err.count("\n") == 1
        assert _snapshot(run) == before


@pytest.mark.parametrize("entry", ["checkpoints", "tb"])
def test_force_never_deletes_through_a_symlinked_run_entry(tmp_path, config, capsys, entry):
    """A review's case: a run whose ``checkpoints`` (or ``tb``) became a symbolic link to a
    folder of the user's: --force deleted the ckpt_*.pt there (tb: a message without a path
    after the log and weights were already gone)."""
    run = tmp_path / "run"
    argv = ["train", "--config", str(config), "--out", str(run)]
    assert main(argv) == 0
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    torch.save({"x": 1}, theirs / checkpoint_name(99))
    if (run / entry).exists():
        shutil.rmtree(run / entry)
    (run / entry).symlink_to(theirs)
    before, kept = _snapshot(run), _snapshot(theirs)
    capsys.readouterr()
    for flag in ("--force", "--resume"):
        rc = main([*argv, flag])
        err = capsys.readouterr().err
        assert rc == 1 and f"{run / entry}: is a symbolic link" in err and err.count("\n") == 1
        assert _snapshot(run) == before and _snapshot(theirs) == kept


def test_a_config_of_the_users_inside_out_is_never_written_over(tmp_path, config, capsys):
    """A review's case: ``--config tru4/config.yaml --out tru4 --force`` replaced the user's
    config (comments and all) with the resolved one."""
    run = tmp_path / "tru4"
    run.mkdir()
    own = run / "config.yaml"
    own.write_text(config.read_text() + "# precious\n")
    before = _snapshot(run)
    for flags in ([], ["--force"], ["--resume"]):
        rc = main(["train", "--config", str(own), "--out", str(run), *flags])
        err = capsys.readouterr().err
        assert rc == 1 and "--config" in err and err.count("\n") == 1, err
        assert _snapshot(run) == before
    # the run's own copy, which flowgru wrote, resumes the run
    out = tmp_path / "run"
    assert main(["train", "--config", str(config), "--out", str(out)]) == 0
    argv = ["train", "--config", str(out / "config.yaml"), "--out", str(out), "--resume"]
    assert main([*argv, "--set", "train.max_steps=2"]) == 0


def test_force_starts_over_without_stale_checkpoints(tmp_path, config, capsys):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    # a run of a flowgru from before the record: its log's first line is the trainer's
    (run / "log.jsonl").write_text('{"event": "start", "world_size": 1, "old": 1}\n')
    torch.save({"x": 1}, run / "checkpoints" / checkpoint_name(500))
    orphan = run / "checkpoints" / ".ckpt_00000600.pt.flowgru-abcd1234.part"
    orphan.write_bytes(b"half")
    assert main(["train", "--config", str(config), "--out", str(run), "--force"]) == 0
    assert [step for step, _ in list_checkpoints(run / "checkpoints")] == [1]
    assert "old" not in (run / "log.jsonl").read_text()
    assert not orphan.exists()
    # resuming with another width is one clear error, and changes nothing
    before = _snapshot(run)
    capsys.readouterr()
    rc = main(
        [
            "train",
            "--config",
            str(config),
            "--out",
            str(run),
            "--resume",
            "--set",
            "model.width=0.25",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 1 and "cannot resume" in err and "model.width=0.125" in err
    assert checkpoint_name(1) in err and err.count("\n") == 1
    assert _snapshot(run) == before


def test_resume_and_force_together_are_refused(tmp_path):
    with pytest.raises(Exception, match="exclude each other"):
        prepare_run_dir(tmp_path, resume=True, force=True)


def test_out_that_is_a_file_is_refused(tmp_path, config, capsys):
    out = tmp_path / "run"
    out.write_text("precious")
    assert main(["train", "--config", str(config), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert str(out) in err and "not a folder" in err and out.read_text() == "precious"


def test_resume_refuses_tampered_weights_before_loading(tmp_path, config, capsys):
    """A trainer checkpoint whose tensor became bool (or NaN) is named, not cast and trained."""
    from flowgru.safeload import load_torch_file

    run = tmp_path / "run"
    assert main(["train", "--config", str(config), "--out", str(run)]) == 0
    (_, path), *_ = list_checkpoints(run / "checkpoints")[-1:]
    state = load_torch_file(path)
    name = next(k for k, v in state["model"].items() if v.is_floating_point())
    state["model"][name] = state["model"][name] > 0
    torch.save(state, path)
    before = _snapshot(run)
    capsys.readouterr()
    argv = ["train", "--config", str(config), "--out", str(run), "--resume"]
    assert main(argv + ["--set", "train.max_steps=2"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and name in err and "is bool" in err
    assert _snapshot(run) == before


def test_resume_with_other_optimiser_settings_is_refused(tmp_path, config, capsys):
    """A resume restores Adam's and the schedule's settings from the checkpoint: a changed
    optim.lr (or milestones) would be kept silently, so it is refused, naming the setting, the
    stored and the asked value, as a changed model width is; unchanged settings resume."""
    run = tmp_path / "run"
    argv = ["train", "--config", str(config), "--out", str(run)]
    assert main(argv) == 0
    before = _snapshot(run)
    capsys.readouterr()
    more = ["--set", "train.max_steps=2", "--set", "train.epochs=2"]
    rc = main([*argv, "--resume", *more, "--set", "optim.lr=0.0005", "--set", "optim.gamma=0.1"])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and checkpoint_name(1) in err, err
    assert "optim.lr=0.001 in the checkpoint (config asks 0.0005)" in err
    assert "optim.gamma=0.5 in the checkpoint (config asks 0.1)" in err
    assert _snapshot(run) == before
    assert main([*argv, "--resume", *more, "--set", "optim.grad_clip=1.0"]) == 0  # applied
    assert [step for step, _ in list_checkpoints(run / "checkpoints")][-1] == 2


def test_resume_refuses_other_loss_weights_and_records_what_it_changed(tmp_path, config, capsys):
    """A review's case: ``--resume --set loss.flow=10`` was applied silently and config.yaml
    rewritten as if the whole run had used it. Loss weights are the run's objective: refused
    in one line; a change a resume may make (max_steps, epochs) is said and logged."""
    import json

    run = tmp_path / "run"
    argv = ["train", "--config", str(config), "--out", str(run)]
    assert main(argv) == 0
    before = _snapshot(run)
    capsys.readouterr()
    more = ["--set", "train.max_steps=2", "--set", "train.epochs=2"]
    rc = main([*argv, "--resume", *more, "--set", "loss.flow=10"])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("\n") == 1 and checkpoint_name(1) in err, err
    assert "loss.flow=0.05 in the checkpoint (config asks 10.0)" in err
    assert _snapshot(run) == before
    assert main([*argv, "--resume", *more]) == 0
    err = capsys.readouterr().err
    assert "resuming with changed settings: train.epochs=1 -> 2, train.max_steps=1 -> 2" in err
    starts = [e for e in map(json.loads, (run / "log.jsonl").read_text().splitlines())]
    starts = [e for e in starts if e["event"] == "start"]
    assert starts[0]["changed"] is None
    assert starts[1]["changed"] == {"train.epochs": [1, 2], "train.max_steps": [1, 2]}


def test_a_run_refused_before_writing_leaves_no_new_out(tmp_path, config, capsys):
    """A train.init_from that is refused (here: missing) leaves no empty --out behind."""
    run = tmp_path / "run"
    argv = ["train", "--config", str(config), "--out", str(run)]
    assert main([*argv, "--set", f"train.init_from={tmp_path / 'none.pt'}"]) == 1
    assert "none.pt" in capsys.readouterr().err and not run.exists()
    (tmp_path / "mine").mkdir()  # a folder that was there stays
    argv = ["train", "--config", str(config), "--out", str(tmp_path / "mine")]
    assert main([*argv, "--set", f"train.init_from={tmp_path / 'none.pt'}"]) == 1
    assert (tmp_path / "mine").is_dir()


def _run(tmp_path, name, **sections):
    cfg = {k: dict(v) for k, v in TINY.items()}
    for section, values in sections.items():
        cfg[section].update(values)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg), encoding="utf-8")
    return ["train", "--config", str(path), "--out", str(tmp_path / name)]


def test_resume_with_another_order_of_clips_is_refused(tmp_path, capsys):
    """A resume goes on inside its epoch at the batch it stopped at: another train.batch_size
    (the position counts its batches), train.seed (the shuffle, each clip's frames) or clip
    list (data.samples) would skip or repeat clips, so each is refused in one line naming the
    stored and the asked value, nothing changed. A setting that leaves the clips as they were
    (data.chunk_size of toy clips, data.workers, train.max_steps) resumes, and the run ends
    with the weights of the same run uninterrupted."""
    data, train = {"samples": 8}, {"batch_size": 2, "max_steps": 3}
    assert main(_run(tmp_path, "full", data=data, train=train)) == 0
    argv = _run(tmp_path, "run", data=data, train={**train, "max_steps": 1})
    assert main(argv) == 0
    run = tmp_path / "run"
    before = _snapshot(run)
    capsys.readouterr()
    for change, said in (
        ("train.batch_size=4", "train.batch_size=2 in the checkpoint (config asks 4)"),
        ("train.seed=4", "train.seed=3 in the checkpoint (config asks 4)"),
        ("data.samples=12", "data.samples=8 in the checkpoint (config asks 12) (8 clips in"),
    ):
        assert main([*argv, "--resume", "--set", change]) == 1, change
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and checkpoint_name(1) in err and said in err, err
        assert "skipped or repeated" in err
        assert _snapshot(run) == before
    harmless = ["--set", "data.chunk_size=5", "--set", "data.workers=1"]
    assert main([*argv, "--resume", "--set", "train.max_steps=3", *harmless]) == 0
    assert [step for step, _ in list_checkpoints(run / "checkpoints")][-1] == 3
    full, resumed = (load_file(str(tmp_path / n / "model.safetensors")) for n in ("full", "run"))
    assert full.keys() == resumed.keys()
    assert all(torch.equal(full[k], resumed[k]) for k in full)  # no clip skipped or repeated


def test_resume_follows_the_clips_not_the_data_root(tmp_path, capsys):
    """The clip list is compared, not the path: a data root moved elsewhere resumes; a drive
    added to it (the same settings, other clips behind the indices) is refused."""
    from flowgru.data.synthetic import render, writer

    root = tmp_path / "synth"
    intr = render.Intrinsics.kitti(96, 32)
    writer.write_calib(root, intr)
    for drive in (1, 2):
        writer.write_drive(root, drive, 4, intr)
    data = {
        "kind": "synthetic",
        "root": str(root),
        "flow": "gt",
        "crop": [32, 64],
        "frame_offset": 0,
        "workers": 0,
    }
    argv = _run(tmp_path, "run", data=data, train={"batch_size": 2})
    assert main(argv) == 0
    run = tmp_path / "run"
    moved = tmp_path / "moved"
    root.rename(moved)
    more = ["--resume", "--set", f"data.root={moved}", "--set", "train.max_steps=2"]
    assert main([*argv, *more]) == 0  # the same clips under another path
    assert [step for step, _ in list_checkpoints(run / "checkpoints")][-1] == 2
    writer.write_drive(moved, 3, 4, intr)
    before = _snapshot(run)
    capsys.readouterr()
    more[-1] = "train.max_steps=3"
    assert main([*argv, *more]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and checkpoint_name(2) in err, err
    assert f"data.root={str(moved)!r} holds other clips than when the run began" in err
    assert "(4 clips in the checkpoint's run, 6 now)" in err
    assert _snapshot(run) == before


def test_a_cut_latest_checkpoint_names_the_one_before_it(tmp_path, config, capsys):
    """A review's case: a truncated checkpoint's error ended mid-sentence in torch's advice and
    did not say whether the run could go on. It reads as cut short, in one line, and names the
    untouched checkpoint before it (or says it is the only one)."""
    run = tmp_path / "run"
    argv = ["train", "--config", str(config), "--out", str(run)]
    assert (
        main(
            [
                *argv,
                "--set",
                "train.ckpt_every=1",
                "--set",
                "train.epochs=3",
                "--set",
                "train.max_steps=2",
            ]
        )
        == 0
    )
    found = list_checkpoints(run / "checkpoints")
    assert [step for step, _ in found] == [1, 2]
    (_, first), (_, last) = found
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    before = _snapshot(run)
    capsys.readouterr()
    assert main([*argv, "--resume", "--set", "train.epochs=3", "--set", "train.max_steps=3"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(last) in err, err
    assert "its zip archive has no central directory: the file is cut short" in err
    assert f"the checkpoint before it, {first.name}, is untouched" in err
    assert _snapshot(run) == before
    first.unlink()
    assert main([*argv, "--resume", "--set", "train.epochs=3", "--set", "train.max_steps=3"]) == 1
    assert "it is the run's only checkpoint" in capsys.readouterr().err


@pytest.mark.parametrize(
    "name,value,said",
    [
        ("RANK", "x", "RANK='x': not an integer"),
        ("WORLD_SIZE", "abc", "not an integer"),
        ("WORLD_SIZE", "0", "WORLD_SIZE=0: must be >= 1"),
        ("RANK", "3", "is not below"),
    ],
)
def test_torchrun_variables_that_are_wrong_are_one_line(
    tmp_path, config, capsys, monkeypatch, name, value, said
):
    """A review's case: ``RANK=x flowgru train`` and ``WORLD_SIZE=abc`` ended in tracebacks."""
    monkeypatch.setenv(name, value)
    assert main(["train", "--config", str(config), "--out", str(tmp_path / "run")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and said in err, err
    assert not (tmp_path / "run").exists()


def test_a_run_among_a_data_roots_drives_or_a_cache_that_is_the_root_is_refused(tmp_path, capsys):
    """A review's cases: ``train --out`` accepted another synthetic root (predict, demo and
    stabilize refuse one), and ``data.flow_cache=ROOT`` wrote dis-*/ into the data root itself
    (``flowgru flow --cache ROOT`` refuses that)."""
    from reliability_helpers import kitti_root, snapshot

    root = kitti_root(tmp_path / "root")
    other = kitti_root(tmp_path / "other")
    before = snapshot(tmp_path)
    base = ["train", "--config", "synthetic_cpu_small", "--set", f"data.root={root}"]
    assert main([*base, "--out", str(other)]) == 1
    assert "--out is a data root" in capsys.readouterr().err
    run = ["--out", str(tmp_path / "run"), "--set", f"data.flow_cache={root}"]
    assert main([*base, *run]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "data.flow_cache is the input data.root" in err
    frames = next(root.rglob("image_02/data"))
    run = ["--out", str(tmp_path / "run"), "--set", f"data.flow_cache={frames / 'cache'}"]
    assert main([*base, *run]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "lies inside the frames folder" in err
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("state", ["finished run", "run being written"])
def test_a_second_train_into_an_out_in_use_is_refused_before_any_work(
    tmp_path, config, capsys, state
):
    """A review's data-loss case: two trains into one --out at once both trained, their
    checkpoints and log mixed, and the lock was only taken at the end. Now the first holds
    --out from its start: the second is refused in one line, whatever the folder holds then
    (a finished run; a config.yaml the first is writing, not yet in its marker), and nothing
    in it changes."""
    import fcntl
    import os

    run = tmp_path / "run"
    argv = ["train", "--config", str(config), "--out", str(run)]
    if state == "finished run":
        assert main(argv) == 0
    else:
        run.mkdir()
        (run / "config.yaml").write_text("model: {}\n")  # the first run's, unrecorded yet
    before = _snapshot(run)
    capsys.readouterr()
    fd = os.open(run, os.O_RDONLY)  # what the running train holds
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        for extra in ([], ["--resume"], ["--force"]):
            assert main([*argv, *extra]) == 1
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and "another flowgru process is writing into" in err
            assert _snapshot(run) == before
    finally:
        os.close(fd)


def test_a_train_holds_its_new_out_while_it_trains(tmp_path, config, monkeypatch):
    """The lock is taken before the run folder is prepared (it was taken only at the end):
    while train() runs, another process cannot lock --out."""
    import fcntl
    import os

    from flowgru.train import loop

    run = tmp_path / "run"
    real = loop.train
    seen = []

    def train_and_probe(cfg, out, resume=False, **kwargs):
        fd = os.open(out, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            seen.append("free")
        except BlockingIOError:
            seen.append("held")
        finally:
            os.close(fd)
        return real(cfg, out, resume=resume, **kwargs)

    monkeypatch.setattr(loop, "train", train_and_probe)
    assert main(["train", "--config", str(config), "--out", str(run)]) == 0
    assert seen == ["held"]


def test_a_train_killed_before_its_first_log_line_leaves_a_run_flowgru_knows(
    tmp_path, config, capsys, monkeypatch
):
    """A review's case: a train killed after writing config.yaml but before its log's first
    line (the data set's set-up) left a folder that every re-run, --resume and --force refused
    as the user's: the run's entries were recorded only at its end. They are recorded as the
    run starts writing; the plain re-run is told --resume or --force, and both work."""
    from flowgru.train import loop

    run = tmp_path / "run"
    argv = ["train", "--config", str(config), "--out", str(run)]

    class Killed(BaseException):
        pass

    def killed(*args, **kwargs):
        raise Killed  # after config.yaml, before the log's start line

    monkeypatch.setattr(loop, "RunLog", killed)
    with pytest.raises(Killed):
        main(argv)
    monkeypatch.undo()
    assert (run / "config.yaml").is_file() and (run / ".flowgru_outputs.json").is_file()
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--resume" in err and "not written by" not in err
    assert main([*argv, "--force"]) == 0


def test_a_diverged_run_stops_in_one_line_and_writes_no_nan_model(tmp_path, config, capsys):
    """A review's silent-wrong case: optim.lr=1000 took every loss to NaN; the run went on to
    its end, exit 0, and wrote an all-NaN model.safetensors. It now stops at the first
    report or checkpoint whose loss is not finite, and writes no model."""
    run = tmp_path / "run"
    argv = ["train", "--config", str(config), "--out", str(run), "--set", "optim.lr=1000"]
    argv += ["--set", "train.max_steps=6", "--set", "data.samples=24", "--set", "train.log_every=1"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    (line,) = [ln for ln in err.splitlines() if "error" in ln]
    assert "training diverged by step" in line and "optim.lr" in line
    assert not (run / "model.safetensors").exists()
    for _, path in list_checkpoints(run / "checkpoints"):
        state = torch.load(path, weights_only=True)["model"]
        assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())


def test_a_val_flow_of_gt_on_drives_without_it_is_refused_before_training(tmp_path, config, capsys):
    """A review's case: val.flow gt on drives without flow_gt failed at the first validation,
    after an epoch of training, with advice naming evaluate's --tdt-flow."""
    from reliability_helpers import kitti_root

    root = kitti_root(tmp_path / "val")
    run = tmp_path / "run"
    argv = ["train", "--config", str(config), "--out", str(run)]
    argv += ["--set", f"val.root={root}", "--set", "val.flow=gt"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "val.flow is gt, but" in err and "set val.flow to dis or farneback" in err
    assert not list_checkpoints(run / "checkpoints") if (run / "checkpoints").exists() else True
    log = (run / "log.jsonl").read_text() if (run / "log.jsonl").exists() else ""
    assert '"event": "train"' not in log
