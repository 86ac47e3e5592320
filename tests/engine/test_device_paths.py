"""The inference side's device logic without a GPU: ``--device`` resolution (what ``auto``
chose and why), TF32 set explicitly per precision, bench rows labelled with their device and
provider, export leaving the caller's model where it was. ``torch.cuda`` is mocked through
:mod:`flowgru.fast.capability`, the one module that asks it."""

from __future__ import annotations

import pytest
import torch

from flowgru.engine import streamer as streamer_mod
from flowgru.engine.streamer import configure_cuda, resolve_device_with_reason
from flowgru.errors import ConfigError
from flowgru.fast import capability

GPUS = [
    capability.CudaDevice(0, "Tesla T4", (7, 5), 16 << 30),
    capability.CudaDevice(1, "NVIDIA A100", (8, 0), 80 << 30),
]


@pytest.fixture
def gpus(monkeypatch):
    monkeypatch.setattr(capability, "cuda_devices", lambda: GPUS)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    return GPUS


@pytest.fixture
def cuda_flags():
    """Leaves PyTorch's process-wide TF32 and cuDNN flags as they were."""
    before = (
        torch.backends.cuda.matmul.allow_tf32,
        torch.backends.cudnn.allow_tf32,
        torch.backends.cudnn.benchmark,
    )
    yield
    matmul, conv, benchmark = before
    torch.backends.cuda.matmul.allow_tf32 = matmul
    torch.backends.cudnn.allow_tf32 = conv
    torch.backends.cudnn.benchmark = benchmark


def test_auto_says_what_it_chose(gpus):
    device, reason = resolve_device_with_reason("auto")
    assert device == torch.device("cuda", 0)
    assert reason == "auto: cuda:0 (Tesla T4, sm_75)"
    assert resolve_device_with_reason("cuda:1") == (torch.device("cuda", 1), "requested")


def test_auto_on_a_machine_without_cuda_says_so(monkeypatch):
    monkeypatch.setattr(capability, "cuda_devices", lambda: [])
    device, reason = resolve_device_with_reason("auto")
    assert device == torch.device("cpu")
    assert reason.startswith("auto: the CPU, as ") and "CUDA" in reason
    with pytest.raises(ConfigError, match="requested but .*CUDA"):
        resolve_device_with_reason("cuda")


def test_a_gpu_that_is_not_there_is_refused_in_one_line(gpus):
    with pytest.raises(ConfigError) as refusal:
        resolve_device_with_reason("cuda:2")
    assert str(refusal.value) == (
        "device 'cuda:2' requested but only 2 CUDA devices are visible (cuda:0..cuda:1)"
    )
    for name in ("gpu", "mps:0"):
        with pytest.raises(ConfigError, match="unknown device"):
            resolve_device_with_reason(name)


@pytest.mark.parametrize(
    ("index", "precision", "tf32", "expected"),
    [
        (1, "fp32", None, False),  # fp32 means IEEE fp32, even on an A100
        (1, "bf16", None, True),  # the rest of a bf16 run may use TF32
        (1, "fp32", True, True),  # asked for
        (0, "bf16", None, False),  # a T4 has no TF32
    ],
)
def test_tf32_is_set_explicitly(gpus, cuda_flags, index, precision, tf32, expected):
    torch.backends.cudnn.benchmark = False
    in_use = configure_cuda(torch.device("cuda", index), precision, tf32)
    assert in_use is expected
    wanted = capability.tf32_default(precision) if tf32 is None else tf32
    assert torch.backends.cuda.matmul.allow_tf32 is wanted  # PyTorch's default: off
    assert torch.backends.cudnn.allow_tf32 is wanted  # PyTorch's default: on
    assert torch.backends.cudnn.benchmark is True  # a stream keeps one size: tune it once


def test_a_cpu_stream_touches_no_cuda_setting(cuda_flags):
    from flowgru.model import FlowGRU, ModelConfig

    torch.backends.cudnn.benchmark = False
    streamer = streamer_mod.DepthStreamer(FlowGRU(ModelConfig(width=0.125)), device="cpu")
    assert streamer.tf32 is False and streamer.device_reason == "requested"
    assert torch.backends.cudnn.benchmark is False


def test_bench_rows_on_another_device_are_labelled_not_scored():
    from types import SimpleNamespace

    from flowgru.apps.bench import _report_network

    def case(backend, device, provider, session):
        return SimpleNamespace(
            width=1.0,
            variant="official",
            params=1,
            precision="fp32",
            backend=backend,
            device=device,
            provider=provider,
            session=session,
            streamer=SimpleNamespace(channels_last=True, tf32=False),
            samples=[100.0, 100.0],
            probe_rates=[1e12, 1e12],
        )

    cases = [
        case("eager", "cuda:0", "pytorch", None),
        case("onnxruntime", "cpu", "CPUExecutionProvider", object()),
    ]
    results = {"device": "cuda:0", "peak": {"fp32": {"tflops": 10, "tflops_median": 9}}}
    results["network"] = []
    _report_network(cases, {1.0: 1e9}, (8, 8), results)
    gpu, ort = results["network"]
    assert (gpu["device"], gpu["provider"], gpu["tf32"]) == ("cuda:0", "pytorch", False)
    assert gpu["efficiency"] == pytest.approx(1e10 / 10e12)
    assert (ort["device"], ort["provider"]) == ("cpu", "CPUExecutionProvider")
    assert ort["efficiency"] is None and ort["efficiency_paired"] is None
    assert ort["efficiency_reference"].startswith("none: ran on cpu (CPUExecutionProvider)")


def test_export_leaves_the_callers_model_as_it_was(tmp_path):
    pytest.importorskip("onnx")
    from flowgru.apps.export import export_onnx
    from flowgru.model import FlowGRU, ModelConfig

    model = FlowGRU(ModelConfig(width=0.125)).to(memory_format=torch.channels_last).train()
    before = {name: (p, p.data_ptr()) for name, p in model.named_parameters()}
    export_onnx(model, tmp_path / "step.onnx", width=16, height=8, check=False, dynamic=False)
    assert (tmp_path / "step.onnx").is_file()
    assert model.training and model.check_inputs
    for name, p in model.named_parameters():
        assert p is before[name][0] and p.data_ptr() == before[name][1], name
    conv = model.encoder.rgb.modules()
    weights = [m.weight for m in conv if isinstance(m, torch.nn.Conv2d)]
    assert weights and all(w.is_contiguous(memory_format=torch.channels_last) for w in weights)


def test_demo_takes_a_device_and_refuses_a_missing_one_first(tmp_path, capsys, monkeypatch):
    from flowgru.cli import main

    monkeypatch.setattr(capability, "cuda_devices", lambda: [])
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "2", "--device", "cuda"]) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("flowgru demo: error: device 'cuda' requested but ")
    assert not out.exists()  # nothing rendered


def test_train_auto_device_is_said(tmp_path, capsys, monkeypatch):
    from flowgru.train import distributed as dist_utils

    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    info = dist_utils.init_distributed("auto")
    assert info.device == torch.device("cpu")
    assert info.device_reason.startswith("auto: the CPU, as ")


def test_keep_leaves_the_callers_cuda_settings(gpus, cuda_flags, monkeypatch):
    """The trainer's validation streams on the run's device without resetting its TF32 and
    cuDNN choices (train.tf32, train.deterministic) for the rest of the run."""
    from flowgru.model import FlowGRU, ModelConfig

    calls = []
    monkeypatch.setattr(streamer_mod, "configure_cuda", lambda *a: calls.append(a))
    model = FlowGRU(ModelConfig(width=0.125))
    monkeypatch.setattr(model, "to", lambda *a, **k: model)  # no GPU to move it to
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = True
    streamer = streamer_mod.DepthStreamer(
        model, flow=None, device=torch.device("cuda", 1), channels_last=False, tf32="keep"
    )
    assert calls == [] and streamer.tf32 is True  # the A100 with TF32 as the run left it
    streamer_mod.DepthStreamer(model, flow=None, device=torch.device("cuda", 1))
    assert len(calls) == 1


def test_bench_says_what_auto_chose(monkeypatch, capsys):
    import argparse

    from flowgru.apps import bench

    monkeypatch.setattr(capability, "cuda_devices", lambda: [])
    stop = RuntimeError("stop after the device")
    monkeypatch.setattr(bench, "_runnable_precisions", lambda *a: (_ for _ in ()).throw(stop))
    args = argparse.Namespace(
        size="64x32",
        width="0.125",
        precision="fp32",
        backend="eager",
        flow_size="64x32",
        stream="none",
        frames=1,
        warmup=0,
        rounds=1,
        stream_frames=2,
        threads=None,
        device="auto",
        onnx=False,
        flow="dis",
        dis_preset="medium",
    )
    with pytest.raises(RuntimeError, match="stop after the device"):
        bench.run_bench(args)
    assert capsys.readouterr().out.startswith("device auto: the CPU, as ")
