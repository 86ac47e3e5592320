"""``flowgru bench`` on a tiny setting: every requested row is timed and written."""

from __future__ import annotations

import json
import statistics

import pytest
import torch

from flowgru.cli import main
from flowgru.fast import capability


def test_bench_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["bench", "--size", "48x32", "--width", "0.125,0.25", "--frames", "2", "--warmup", "1"]
    argv += ["--backend", "eager", "--no-onnx", "--stream", "none", "--rounds", "1"]
    assert main([*argv, "--flow-size", "48x32", "--device", "cpu", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    rows = [(r["width"], r["precision"], r["channels_last"]) for r in data["network"]]
    # the default precisions: what auto picks here, then fp32 beside it (once where auto is fp32)
    auto = capability.choose_precision(torch.device("cpu")).precision
    precisions = [auto] if auto == "fp32" else [auto, "fp32"]
    assert rows == [(w, p, True) for w in (0.125, 0.25) for p in precisions]
    assert set(data["peak"]) == {"fp32", *precisions}  # no emulated bf16 probe where unused
    assert all(r["ms_per_frame"] > 0 and r["size"] == [48, 32] for r in data["network"])
    assert data["network"][0]["params"] < data["network"][-1]["params"]
    assert data["flow"][0]["method"] == "dis" and data["flow"][0]["ms_per_frame"] > 0
    assert "width 0.25" in capsys.readouterr().out
    assert main(["bench", "--precision", "fp16"]) == 1


def test_bench_peak_efficiency_stream_and_onnx(tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    out = tmp_path / "bench.json"
    argv = ["bench", "--size", "40x24", "--width", "0.125", "--frames", "1", "--warmup", "1"]
    argv += ["--precision", "bf16", "--backend", "eager,jit", "--onnx", "--rounds", "2"]
    argv += ["--stream", "0.125@48x32", "--stream-frames", "4", "--flow-size", "40x24"]
    assert main([*argv, "--device", "cpu", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["peak"]["bf16"]["tflops"] > 0 and data["peak"]["fp32"]["tflops"] > 0
    assert len(data["peak"]["bf16"]["tflops_per_round"]) == 2  # interleaved rounds
    assert data["flops"]["0.125"] > 0 and data["largest_conv"]["flops"] > 0
    backends = [(r["backend"], r["precision"]) for r in data["network"]]
    assert backends == [("eager", "bf16"), ("jit", "bf16"), ("onnxruntime", "fp32")]
    assert all(0 < r["efficiency"] and r["frames"] == 2 for r in data["network"])
    for r in data["network"]:  # the best peak call is at least its median: the ratio is lower
        assert r["efficiency"] <= r["efficiency_median"]
        assert r["efficiency_paired"] > 0  # present; its formula: the test below
    (run,) = data["stream"]
    assert run["frames"] == 4 and data["fps_end_to_end"] == run["overlapped"]["fps_end_to_end"]
    assert run["sequential"]["frames"] == run["overlapped"]["frames"] >= 4
    assert set(run["sequential"]["ms_per_frame_stage"]) == {"read", "flow", "network", "write"}
    cpu = run["overlapped"]["cpu_ms_per_frame"]
    assert cpu["process"] > 0 and cpu["ffmpeg"] > 0  # decoding and encoding in ffmpeg
    assert "end to end" in capsys.readouterr().out


def test_bench_streams_a_checkpoint_file(tmp_path):
    """--stream takes a weights file (e.g. an import-tf .safetensors) like a bundled model."""
    import torch

    from flowgru.model import FlowGRU, ModelConfig
    from flowgru.weights import save_weights

    torch.manual_seed(0)
    weights = tmp_path / "w@x.safetensors"  # an '@' in the path: the size is after the last
    save_weights(weights, FlowGRU(ModelConfig(width=0.125, memory="none")))
    out = tmp_path / "bench.json"
    argv = ["bench", "--size", "40x24", "--width", "0.125", "--frames", "1", "--warmup", "1"]
    argv += ["--precision", "fp32", "--rounds", "1", "--flow-size", "40x24"]
    argv += ["--stream", f"{weights}@48x32", "--stream-frames", "4"]
    assert main([*argv, "--device", "cpu", "--json", str(out)]) == 0
    (run,) = json.loads(out.read_text())["stream"]
    assert run["model"] == str(weights) and run["width"] == 0.125
    assert main(["bench", "--stream", f"{tmp_path / 'missing.safetensors'}@48x32"]) == 1


def test_bench_int8_rows_and_peak_or_its_refusal(tmp_path, capsys):
    """Where int8 runs, its rows are measured against the int8 conv peak; where it cannot
    (AVX2: no fused bf16 copy for the rest of the network), bench says so in one line, records
    the reason, and measures the other precisions."""
    from flowgru.fast import capability
    from flowgru.fast.int8 import int8_available

    out = tmp_path / "bench.json"
    argv = ["bench", "--size", "40x24", "--width", "0.125", "--frames", "1", "--warmup", "1"]
    argv += ["--precision", "bf16,int8", "--backend", "eager", "--no-onnx", "--rounds", "1"]
    argv += ["--stream", "none", "--flow-size", "40x24", "--device", "cpu"]
    assert main([*argv, "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    rows = {r["precision"]: r for r in data["network"]}
    auto = capability.choose_precision(torch.device("cpu"))
    assert data["precision"] == {"auto": auto.precision, "reason": auto.reason}
    assert data["host"]["cpu_class"] == capability.cpu_class()
    if int8_available(torch.device("cpu")):
        assert data["peak"]["int8"]["tflops"] > 0  # the int8 peak, measured beside the others
        assert set(rows) == {"bf16", "int8"} and data["refused"] == {}
        assert rows["int8"]["efficiency_reference"] == "int8 conv peak"
    else:
        assert set(rows) == {"bf16"} and "int8" not in data["peak"]
        reason = data["refused"]["int8"]
        assert reason == capability.precision_refusal("int8", torch.device("cpu"))
        assert "--precision fp32" in reason
        assert f"int8: skipped, {reason}" in capsys.readouterr().out


def test_bench_options_are_the_flags_with_the_same_defaults():
    """BenchOptions has a field per ``flowgru bench`` flag, defaulting as the flag does."""
    import argparse
    import dataclasses

    from flowgru.apps.bench import BenchOptions
    from flowgru.commands import bench as command

    parser = command.register(argparse.ArgumentParser().add_subparsers(), "bench", "")
    flags = {k: v for k, v in vars(parser.parse_args([])).items() if k != "func"}
    assert flags == dataclasses.asdict(BenchOptions())


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"size": "big"}, "--size must be WIDTHxHEIGHT (e.g. 960x320), got 'big'"),
        ({"size": "none"}, "bench needs --size WxH"),
        ({"flow_size": "64x32,2x2"}, "--flow-size 2x2: width and height must be 4..16384"),
        ({"width": "1,x"}, "--width: bad list '1,x'"),
        ({"width": ","}, "--width is empty"),
        ({"precision": "fp16"}, "--precision: 'fp16' is not one of "),
        ({"backend": "tvm"}, "--backend: 'tvm' is not one of "),
        ({"stream": "bundled"}, "--stream: 'bundled' is not MODEL@WxH (e.g. bundled@640x272)"),
        ({"stream": "bundled@big"}, "--stream must be WIDTHxHEIGHT (e.g. 960x320), got 'big'"),
        ({"frames": 0}, "--frames and --rounds must be >= 1, --warmup >= 0, --stream-frames >= 2"),
        ({"stream_frames": 1}, "--frames and --rounds must be >= 1"),
        ({"threads": 0}, "--threads must be between 1 and 4096, got 0"),
        ({"flow_size": "64x32,8x8"}, "--flow-size 8x8: frames of 8x8 are smaller than the 12x12"),
        ({"flow": "farneback", "dis_preset": "fast"}, "--dis-preset is a DIS setting: --flow"),
    ],
)
def test_bench_options_are_checked_in_one_place(change, message):
    """check_options parses the lists and sizes, and refuses a bad value in one line naming
    its flag, before any work."""
    import dataclasses

    from flowgru.apps.bench import BenchOptions, BenchPlan, check_options
    from flowgru.errors import ConfigError

    options = BenchOptions(width="1, 0.25", flow_size="64x32", stream="0.5@48x32")
    assert check_options(options) == BenchPlan(
        (960, 320), [1.0, 0.25], ["auto", "fp32"], ["eager", "jit"], [(64, 32)], [("0.5", (48, 32))]
    )
    with pytest.raises(ConfigError) as error:
        check_options(dataclasses.replace(options, **change))
    assert str(error.value).startswith(message) and "\n" not in str(error.value)


def test_a_stream_file_that_is_no_checkpoint_is_refused_before_any_timing(tmp_path):
    """A review's case: ``--stream FILE@WxH`` with a file of random bytes was refused only when
    the stream started, after minutes of network timings; check_options loads it first."""
    from flowgru.apps.bench import BenchOptions, check_options
    from flowgru.errors import FlowGRUError

    junk = tmp_path / "junk.pt"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(FlowGRUError) as error:
        check_options(BenchOptions(stream=f"{junk}@48x32"))
    assert str(junk) in str(error.value) and "\n" not in str(error.value)


def test_paired_efficiency_is_the_median_of_per_frame_ratios():
    """efficiency_paired: frame i's FLOP rate over the probe rate measured just before it,
    median over frames; the other two figures use the median frame against the peak."""
    from types import SimpleNamespace

    from flowgru.apps.bench_report import report_network

    flops = 6e9
    case = SimpleNamespace(
        width=1.0,
        variant="official",
        params=1,
        precision="bf16",
        backend="eager",
        session=None,
        streamer=SimpleNamespace(channels_last=True),
        samples=[100.0, 200.0, 300.0],  # ms: 60, 30 and 20 GFLOP/s
        probe_rates=[60e9, 60e9, 20e9],  # a loaded host for the last frame, as for its probe
    )
    peak = {"bf16": {"tflops": 0.1, "tflops_median": 0.05}, "fp32": {}}
    results = {"peak": peak, "network": []}
    report_network([case], {1.0: flops}, (8, 8), results)
    (row,) = results["network"]
    assert row["efficiency_paired"] == pytest.approx(statistics.median([1.0, 0.5, 1.0]))
    assert row["efficiency"] == pytest.approx(30e9 / 0.1e12)  # the median frame, 200 ms
    assert row["efficiency_median"] == pytest.approx(30e9 / 0.05e12)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_conv_probe_times_the_conv_alone_on_inputs_of_its_dtype(precision):
    """The probe's output is the conv of its shape, and nothing in its timed call casts: its
    input is already in the compute dtype (an autocast call on a float32 input timed casts of
    the input, weight and bias too, and understated the peak). A bf16 probe takes the fused
    copy's oneDNN call on a packed weight where the copy fuses; the global random state is left
    as it is."""
    import torch.nn.functional as F
    from torch.utils._python_dispatch import TorchDispatchMode

    from flowgru.apps.perf import ConvProbe, ConvShape
    from flowgru.fast.fuse import fusion_available

    shape = ConvShape(1, 16, 12, 20, 24, 3, 1, 2, 2, 2 * 24 * 12 * 20 * 16 * 9)
    state = torch.get_rng_state()
    probe = ConvProbe(shape, precision)
    assert torch.equal(torch.get_rng_state(), state)
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32

    class Ops(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            called.append(str(func))
            return func(*args, **(kwargs or {}))

    called: list[str] = []
    out = probe()
    with Ops():
        probe.time_call()
    assert len(called) == 1 and "conv" in called[0], called  # one op: the conv, no cast
    if precision == "bf16" and fusion_available(torch.device("cpu")):
        assert "_convolution_pointwise" in called[0]  # the packed weight, as the copy runs it
    assert out.dtype == dtype and out.shape == (1, 24, 12, 20)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, 16, 12, 20, generator=g)
    w = torch.randn(24, 16, 3, 3, generator=g)
    expected = F.conv2d(x.to(dtype).double(), w.to(dtype).double(), padding=2, dilation=2)
    tolerance = 0.05 if precision == "bf16" else 1e-4  # bf16 output rounding: 2^-8 relative
    assert torch.allclose(out.double(), expected, rtol=tolerance, atol=tolerance)


def test_int8_conv_probe_runs_the_int8_encoders_conv():
    """The int8 probe is the int8 encoder's conv (uint8 × int8, ReLU, bf16 out), made from the
    same seeded weights, and leaves the global random state as it is."""
    from flowgru.apps.perf import ConvProbe, ConvShape

    shape = ConvShape(1, 16, 12, 20, 24, 3, 1, 1, 1, 2 * 24 * 12 * 20 * 16 * 9)
    state = torch.get_rng_state()
    probe = ConvProbe(shape, "int8")
    assert torch.equal(torch.get_rng_state(), state)
    out = probe()
    assert out.shape == (1, 24, 12, 20) and out.dtype == torch.bfloat16
    g = torch.Generator().manual_seed(0)  # the probe's input and weight, in float
    x = torch.randn(1, 16, 12, 20, generator=g).clamp(0, 4)  # uint8 at 4/255 saturates at 4
    w = torch.randn(24, 16, 3, 3, generator=g)
    expected = torch.nn.functional.conv2d(x, w, padding=1).relu()
    error = (out.float() - expected).abs().max() / expected.abs().max()
    assert error < 0.03, error  # int8 weights and uint8 inputs: ~1 % here
    assert probe.time_call() > 0
