"""Config validation, --set overrides, the LR schedule and the shipped configs."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from train_helpers import env, tiny_config, write_config

from flowgru.errors import ConfigError
from flowgru.train.config import (
    PACKAGE_CONFIGS,
    available_configs,
    config_from_dict,
    load_config,
    resolve_config,
)
from flowgru.train.schedule import StepSchedule, lr_at_epoch

SHIPPED = ["kitti_paper", "cityscapes_pretrain", "kitti_finetune", "synthetic_cpu_small"]


@pytest.mark.parametrize(
    "section, key, valid",
    [
        ("train", "bptt_k", "bptt"),
        ("optim", "learning_rate", "lr"),
        ("model", "widht", "width"),
        ("data", "clip_len", "clip_length"),
    ],
)
def test_unknown_key_is_named_with_valid_keys(section, key, valid):
    with pytest.raises(ConfigError) as err:
        config_from_dict({section: {key: 1}})
    message = str(err.value)
    assert f"{section}.{key}" in message
    listed = message.split("valid keys in")[1]
    assert valid in listed.replace(",", " ").split()


@pytest.mark.parametrize(
    "override, message",
    [
        ("train.bptt=three", "train.bptt must be an integer"),
        ("train.bptt=1.5", "train.bptt must be an integer"),
        ("optim.betas=0.9", "optim.betas must be a list"),
        ("train.precision=fp16", "train.precision"),
        ("model.confidence=3", "model.confidence"),
        ("trian.bptt=3", "unknown section 'trian'"),
        ("bptt=3", "section.key"),
    ],
)
def test_mistyped_values_are_refused(override, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        load_config(None, [override])


def test_set_overrides_use_yaml_typing():
    cfg = load_config(
        None,
        [
            "train.bptt=3",
            "optim.milestones=[2, 5]",
            "model.width=1",
            "val.root=null",
            "train.precision=bf16",
            "optim.grad_clip=5",
        ],
    )
    assert cfg.train.bptt == 3 and cfg.optim.milestones == [2, 5]
    assert cfg.model.width == 1.0 and isinstance(cfg.model.width, float)
    assert cfg.val.root is None and cfg.train.precision == "bf16"
    assert cfg.optim.grad_clip == 5.0
    assert config_from_dict(cfg.to_dict()) == cfg  # round trip


@pytest.mark.parametrize(
    "text, value", [("1e-3", 1e-3), ("2E+4", 2e4), (".5e1", 5.0), ("1.5e-4", 1.5e-4)]
)
def test_exponent_notation_is_a_number_in_float_fields(tmp_path, text, value):
    """YAML 1.1 reads ``1e-3`` (no '.') as text: a float field takes it as the number."""
    path = tmp_path / "c.yaml"
    path.write_text(f"optim:\n  gamma: {text}\n")
    assert load_config(path).optim.gamma == value
    assert load_config(None, [f"optim.gamma={text}"]).optim.gamma == value
    with pytest.raises(ConfigError, match="must be an integer"):
        load_config(None, [f"train.bptt={text}"])  # an integer field is not rounded into
    with pytest.raises(ConfigError, match="must be a number"):
        load_config(None, ["optim.lr=1e-3x"])


def test_broken_yaml_file_on_the_command_line(tmp_path):
    cfg = tiny_config()
    cfg["train"]["batchsize"] = 4
    path = write_config(tmp_path / "broken.yaml", cfg)
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "flowgru",
            "train",
            "--config",
            str(path),
            "--out",
            str(tmp_path / "out"),
        ],
        env=env(),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 1
    assert "train.batchsize" in result.stderr and "batch_size" in result.stderr
    assert not (tmp_path / "out").exists()


def test_release_schedule_at_epoch_boundaries():
    expected = {
        1: 1e-4,
        99: 1e-4,
        100: 5e-5,
        139: 5e-5,
        140: 2.5e-5,
        169: 2.5e-5,
        170: 1.25e-5,
        200: 1.25e-5,
    }
    for epoch, lr in expected.items():
        assert lr_at_epoch(epoch, 1e-4, [100, 140, 170], 0.5) == pytest.approx(lr, rel=1e-12)
    paper = load_config("kitti_paper")
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    schedule = StepSchedule(opt, paper.optim.lr, paper.optim.milestones, paper.optim.gamma)
    for epoch, lr in expected.items():
        assert schedule.set_epoch(epoch) == pytest.approx(lr, rel=1e-12)
        assert opt.param_groups[0]["lr"] == pytest.approx(lr, rel=1e-12)
    restored = StepSchedule(opt, 1.0, [1], 0.1)
    restored.load_state_dict(schedule.state_dict())
    assert opt.param_groups[0]["lr"] == pytest.approx(1.25e-5)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_configs_load_from_the_package(name):
    cfg = load_config(name)
    assert resolve_config(name) == PACKAGE_CONFIGS / f"{name}.yaml"
    if name == "kitti_paper":
        assert (cfg.data.crop, cfg.data.clip_length, cfg.data.chunk_size) == ([320, 960], 20, 50)
        assert (cfg.train.batch_size, cfg.train.bptt, cfg.train.epochs) == (16, 1, 200)
        assert cfg.optim.betas == [0.9, 0.999] and cfg.data.flow == "dis"
        assert cfg.model.variant == "official" and cfg.model.width == 1.0
    if name == "kitti_finetune":
        assert cfg.train.init_from and cfg.train.epochs == 100


def test_every_shipped_config_is_listed():
    package = sorted(p.stem for p in PACKAGE_CONFIGS.glob("*.yaml"))
    assert available_configs() == package and set(SHIPPED) <= set(package)


def test_a_config_that_is_a_folder_is_named_as_a_folder(tmp_path, monkeypatch):
    """A review's case: ``--config DIR`` read "no such config file"; a shipped name stays
    itself beside a folder of that name (a run's --out in the working folder)."""
    from flowgru.errors import ConfigError

    (tmp_path / "cfgdir").mkdir()
    with pytest.raises(ConfigError, match="cfgdir: is a folder, not a config file"):
        resolve_config(tmp_path / "cfgdir")
    monkeypatch.chdir(tmp_path)
    (tmp_path / SHIPPED[0]).mkdir()
    assert resolve_config(SHIPPED[0]) == PACKAGE_CONFIGS / f"{SHIPPED[0]}.yaml"
