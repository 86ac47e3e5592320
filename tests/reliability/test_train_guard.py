"""``flowgru train`` never overwrites a run by accident, and refuses a resume it cannot do."""

from __future__ import annotations

import pytest
import torch
import yaml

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
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text("old: run\n")
    torch.save({"x": 1}, run / "checkpoints" / checkpoint_name(500))
    before = _snapshot(run)
    rc = main(["train", "--config", str(config), "--out", str(run)])
    err = capsys.readouterr().err
    assert rc == 1 and str(run) in err and "--resume" in err and "--force" in err
    assert err.count("\n") == 1
    assert _snapshot(run) == before  # nothing written or lost


def test_force_starts_over_without_stale_checkpoints(tmp_path, config, capsys):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "log.jsonl").write_text('{"event": "old"}\n')
    torch.save({"x": 1}, run / "checkpoints" / checkpoint_name(500))
    orphan = run / "checkpoints" / ".ckpt_00000600.pt.abcd1234.part"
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
