"""The trainer's CUDA paths without a GPU: ``torch.cuda`` mocked (availability, count,
RNG), the process group mocked; what would crash on a GPU machine is refused or handled."""

from __future__ import annotations

import pytest
import torch

from flowgru.errors import ConfigError
from flowgru.fast import capability
from flowgru.train import checkpoint as ckpt
from flowgru.train import distributed as dist_utils


class FakeCuda:
    """The parts of ``torch.cuda`` the trainer uses, for ``count`` GPUs."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.current = None
        self.rng = {i: torch.full((16,), i, dtype=torch.uint8) for i in range(count)}
        self.restored: dict[int, torch.Tensor] = {}

    def install(self, monkeypatch) -> FakeCuda:
        cuda = torch.cuda
        monkeypatch.setattr(cuda, "is_available", lambda: self.count > 0)
        monkeypatch.setattr(cuda, "device_count", lambda: self.count)
        monkeypatch.setattr(cuda, "set_device", self.set_device)
        monkeypatch.setattr(cuda, "get_rng_state", self.get_rng_state)
        monkeypatch.setattr(cuda, "set_rng_state", self.set_rng_state)
        gpus = [capability.CudaDevice(i, f"GPU {i}", (8, 0), 1 << 30) for i in range(self.count)]
        monkeypatch.setattr(capability, "cuda_devices", lambda: gpus)

        def every_gpu(*_):
            raise AssertionError("the rank's own GPU only")

        monkeypatch.setattr(cuda, "get_rng_state_all", every_gpu)
        monkeypatch.setattr(cuda, "set_rng_state_all", every_gpu)
        return self

    def _index(self, device) -> int:
        index = torch.device(device).index if not isinstance(device, int) else device
        if index is None or not 0 <= index < self.count:
            raise RuntimeError(f"invalid device ordinal {device}")  # what CUDA says
        return index

    def set_device(self, device) -> None:
        self.current = self._index(device)

    def get_rng_state(self, device="cuda"):
        return self.rng[self._index(device)].clone()

    def set_rng_state(self, state, device="cuda") -> None:
        self.restored[self._index(device)] = state.clone()


@pytest.fixture
def torchrun_env(monkeypatch):
    def launch(local_rank: int, local_world: int, rank: int | None = None, world=None):
        rank = local_rank if rank is None else rank
        world = local_world if world is None else world
        for key, value in (
            ("RANK", rank),
            ("WORLD_SIZE", world),
            ("LOCAL_RANK", local_rank),
            ("LOCAL_WORLD_SIZE", local_world),
        ):
            monkeypatch.setenv(key, str(value))

    return launch


@pytest.mark.parametrize("local_rank", [0, 1])
def test_more_local_ranks_than_gpus_is_one_clear_refusal_on_every_rank(
    monkeypatch, torchrun_env, local_rank
):
    FakeCuda(1).install(monkeypatch)
    torchrun_env(local_rank, 2)
    joined = []
    monkeypatch.setattr(dist_utils.dist, "init_process_group", lambda *a, **k: joined.append(a))
    for device in ("auto", "cuda"):
        with pytest.raises(ConfigError) as refusal:
            dist_utils.init_distributed(device)
        message = str(refusal.value)
        assert "\n" not in message
        assert "2 processes on this machine but 1 visible CUDA device" in message
        assert "--nproc_per_node 1" in message
    assert joined == []  # refused before joining: no rank waits for the others


def test_one_gpu_per_local_rank_and_nccl(monkeypatch, torchrun_env):
    fake = FakeCuda(4).install(monkeypatch)
    torchrun_env(local_rank=2, local_world=4, rank=6, world=8)
    joined = {}

    def init_process_group(backend, **kwargs):
        joined.update(kwargs, backend=backend)

    monkeypatch.setattr(dist_utils.dist, "is_initialized", lambda: False)
    monkeypatch.setattr(dist_utils.dist, "init_process_group", init_process_group)
    info = dist_utils.init_distributed("auto")
    assert info.device == torch.device("cuda", 2) and fake.current == 2
    assert info.device_reason == "auto: cuda:2 (GPU 2, sm_80)"
    assert (info.rank, info.world_size, info.local_rank, info.backend) == (6, 8, 2, "nccl")
    assert joined["backend"] == "nccl" and joined["device_id"] == torch.device("cuda", 2)
    assert (joined["rank"], joined["world_size"]) == (6, 8)


def test_single_process_on_a_gpu_machine(monkeypatch):
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE"):
        monkeypatch.delenv(key, raising=False)
    FakeCuda(2).install(monkeypatch)
    info = dist_utils.init_distributed("auto")
    assert info.device == torch.device("cuda", 0) and not info.distributed
    assert info.device_reason == "auto: cuda:0 (GPU 0, sm_80)"
    assert dist_utils.init_distributed("cpu").device == torch.device("cpu")


def test_no_cuda_refuses_device_cuda(monkeypatch):
    FakeCuda(0).install(monkeypatch)
    with pytest.raises(ConfigError, match="no CUDA device"):
        dist_utils.pick_device("cuda")
    assert dist_utils.pick_device("auto") == torch.device("cpu")


def test_checkpoint_holds_only_the_ranks_own_gpu_rng(monkeypatch):
    fake = FakeCuda(4).install(monkeypatch)
    state = ckpt.rng_state(torch.device("cuda", 3))
    assert torch.equal(state["cuda"], fake.rng[3])
    assert "cuda" not in ckpt.rng_state(torch.device("cpu"))

    # resumed on a machine that shows one GPU (CUDA_VISIBLE_DEVICES=3): its rank is cuda:0
    fewer = FakeCuda(1).install(monkeypatch)
    ckpt.set_rng_state(state, torch.device("cuda", 0))
    assert torch.equal(fewer.restored[0], fake.rng[3])


def test_older_checkpoints_with_every_gpus_rng_still_resume(monkeypatch):
    fake = FakeCuda(1).install(monkeypatch)
    state = ckpt.rng_state(torch.device("cpu"))
    state["cuda"] = [torch.full((16,), 7 + i, dtype=torch.uint8) for i in range(4)]  # 4 GPUs
    ckpt.set_rng_state(state, torch.device("cuda", 0))
    assert torch.equal(fake.restored[0], state["cuda"][0])
    ckpt.set_rng_state(state, torch.device("cpu"))  # a CPU resume ignores the CUDA states
    assert list(fake.restored) == [0]


def test_rng_round_trip_on_the_cpu_is_exact():
    state = ckpt.rng_state()
    expected = torch.rand(5)
    ckpt.set_rng_state(state)
    assert torch.equal(torch.rand(5), expected)


@pytest.fixture
def cuda_flags():
    before = (
        torch.backends.cuda.matmul.allow_tf32,
        torch.backends.cudnn.allow_tf32,
        torch.backends.cudnn.benchmark,
        torch.backends.cudnn.deterministic,
        torch.are_deterministic_algorithms_enabled(),
        torch.is_deterministic_algorithms_warn_only_enabled(),
    )
    yield
    torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = before[:2]
    torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = before[2:4]
    torch.use_deterministic_algorithms(before[4], warn_only=before[5])


@pytest.mark.parametrize(
    ("setting", "device", "on", "benchmark"),
    [
        ("auto", "cpu", True, None),
        ("auto", "cuda", False, True),  # off on CUDA: autotuned, no false promise
        (True, "cuda", True, False),
        (False, "cpu", False, None),
    ],
)
def test_deterministic_means_what_it_says_per_device(cuda_flags, setting, device, on, benchmark):
    from flowgru.train.state import apply_determinism

    info = apply_determinism(setting, torch.device(device))
    assert info["deterministic"] is on and torch.are_deterministic_algorithms_enabled() is on
    assert info["cudnn_benchmark"] is benchmark
    assert torch.backends.cudnn.benchmark is bool(benchmark)
    if device == "cuda":  # the docs' promise: not bit-identical there, whatever the setting
        assert "not bit for bit" in info["reproducibility"]
        assert "grid_sample" in info["reproducibility"]
    else:
        assert info["reproducibility"].startswith("bit-identical")


@pytest.mark.parametrize(
    ("setting", "precision", "expected"),
    [("auto", "fp32", False), ("auto", "bf16", True), (True, "fp32", True), (False, "bf16", False)],
)
def test_training_tf32_is_explicit(monkeypatch, cuda_flags, setting, precision, expected):
    from flowgru.train.state import apply_tf32

    FakeCuda(1).install(monkeypatch)  # an sm_80 GPU
    assert apply_tf32(setting, precision, torch.device("cuda", 0)) is expected
    assert torch.backends.cudnn.allow_tf32 is expected
    assert torch.backends.cuda.matmul.allow_tf32 is expected
    assert apply_tf32(setting, precision, torch.device("cpu")) is None


def test_train_device_flag_and_the_config_keys(tmp_path):
    import argparse

    from flowgru.commands import train as train_cmd
    from flowgru.train.config import config_from_dict

    parser = argparse.ArgumentParser()
    train_cmd.register(parser.add_subparsers(), "train")
    args = parser.parse_args(["train", "--config", "x.yaml", "--device", "cpu"])
    assert args.device == "cpu"
    cfg = config_from_dict({"train": {"deterministic": True, "tf32": "auto"}})
    assert cfg.train.deterministic is True and cfg.train.tf32 == "auto"
    assert config_from_dict({}).train.deterministic == "auto"
    with pytest.raises(ConfigError, match="train.tf32 must be auto, true or false"):
        config_from_dict({"train": {"tf32": "fast"}})


def test_the_trainer_waits_for_the_gpu_at_logging_steps_only(monkeypatch, tmp_path):
    """frames_per_s counts the GPU work still queued when a report is due, and only then
    does the trainer wait (one host sync per log_every, none per update)."""
    from flowgru.train import loop as loop_mod
    from flowgru.train.config import config_from_dict

    waits, steps = [], []
    monkeypatch.setattr(loop_mod, "_wait_for", lambda device: waits.append(len(steps)))
    cfg = config_from_dict(
        {
            "model": {"width": 0.125},
            "data": {
                "kind": "toy",
                "crop": [16, 24],
                "clip_length": 1,
                "chunk_size": 1,
                "samples": 8,
                "workers": 0,
            },
            "train": {
                "batch_size": 1,
                "log_every": 3,
                "progress": False,
                "tensorboard": False,
                "device": "cpu",
                "max_steps": 7,
                "ckpt_every": 1000,
            },
        }
    )
    monkeypatch.setattr(loop_mod._Loop, "batch", lambda self, batch: steps.append(0) or [])
    monkeypatch.setattr(loop_mod._Loop, "report", lambda self, lr: None)
    loop_mod.train(cfg, tmp_path / "run")
    assert len(steps) == 7 and waits == [3, 6, 7]  # after steps 3, 6 and the last
