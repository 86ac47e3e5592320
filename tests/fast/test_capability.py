"""flowgru.fast.capability: the ISA cap, the features it leaves, and the decisions made from them
(precision, fusion, int8, the C kernels' -march), on faked CPUs and GPUs."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from flowgru.fast import capability

AVX2 = {"sse2", "sse4_1", "avx", "avx2", "fma", "f16c"}
AVX512 = AVX2 | {"avx512f", "avx512bw", "avx512vl", "avx512dq", "avx512cd", "avx512_vnni"}
AMX = AVX512 | {"avx512_bf16", "amx_tile", "amx_bf16", "amx_int8"}


@pytest.fixture
def fake_cpu(monkeypatch):
    """Make this an x86 CPU with the given flags (PyTorch's bf16 answer follows AVX-512)."""
    for var in ("FLOWGRU_CPU", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"):
        monkeypatch.delenv(var, raising=False)

    def make(flags, cap: str | None = None):
        flags = frozenset(flags)
        monkeypatch.setattr(capability, "_cpuinfo", lambda: ("fake CPU", flags))
        monkeypatch.setattr(capability, "is_x86", lambda: True)
        monkeypatch.setattr(capability, "_mkldnn_bf16", lambda: "avx512bw" in flags)
        if cap is not None:
            monkeypatch.setenv("FLOWGRU_CPU", cap)

    return make


def test_no_cap_without_variables(fake_cpu):
    fake_cpu(AMX)
    assert capability.isa_cap() == (None, None)
    assert capability.cpu_flags() == frozenset(AMX)


@pytest.mark.parametrize("value", ["", "all", "ALL", "native", "default"])
def test_values_that_mean_no_cap(fake_cpu, monkeypatch, value):
    fake_cpu(AMX)
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", value)
    assert capability.isa_cap() == (None, None)


def test_the_lowest_cap_wins_and_names_its_variable(fake_cpu, monkeypatch):
    fake_cpu(AMX)
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX512_CORE")
    assert capability.isa_cap() == ("avx512_core", "ONEDNN_MAX_CPU_ISA")
    monkeypatch.setenv("FLOWGRU_CPU", "avx2")
    assert capability.isa_cap() == ("avx2", "FLOWGRU_CPU")
    monkeypatch.setenv("FLOWGRU_CPU", "amx")  # an alias, above oneDNN's cap: oneDNN's wins
    assert capability.isa_cap() == ("avx512_core", "ONEDNN_MAX_CPU_ISA")


def test_an_unknown_cap(fake_cpu, monkeypatch):
    """Ours is a one-line error naming the variable; a oneDNN name unknown here caps nothing
    (oneDNN reads it itself), and oneDNN's AVX10 names count at the level they contain."""
    from flowgru.errors import ConfigError

    fake_cpu(AMX)
    monkeypatch.setenv("FLOWGRU_CPU", "avx3")
    with pytest.raises(ConfigError, match="FLOWGRU_CPU='avx3'"):
        capability.isa_cap()
    monkeypatch.delenv("FLOWGRU_CPU")
    monkeypatch.setenv("DNNL_MAX_CPU_ISA", "avx3")
    assert capability.isa_cap() == (None, None)
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX10_1_512")
    assert capability.isa_cap() == ("avx512_core_fp16", "ONEDNN_MAX_CPU_ISA")


def test_a_cap_removes_the_features_above_it_only(fake_cpu):
    fake_cpu(AMX, cap="avx2")
    assert capability.cpu_flags() == frozenset(AVX2)
    fake_cpu(AMX, cap="avx512_core_vnni")
    assert capability.cpu_flags() == frozenset(AVX512)


@pytest.mark.parametrize(
    ("flags", "cap", "expected"),
    [
        (AMX, None, "amx"),
        (AVX512 | {"avx512_bf16"}, None, "avx512_bf16"),
        (AVX512, None, "avx512"),
        (AVX2, None, "avx2"),
        ({"sse2", "sse4_1"}, None, "x86"),
        (AMX, "avx2", "avx2"),
        (AMX, "avx512", "avx512"),
    ],
)
def test_cpu_class(fake_cpu, flags, cap, expected):
    fake_cpu(flags, cap)
    assert capability.cpu_class() == expected


@pytest.mark.parametrize(
    ("flags", "cap", "fusion", "fast", "auto"),
    [
        (AMX, None, True, True, "bf16"),
        (AVX512 | {"avx512_bf16"}, None, True, True, "bf16"),
        (AVX512, None, True, False, "fp32"),  # fused, but bf16 is emulated: fp32 is faster
        (AVX2 | {"avx_ne_convert"}, None, True, False, "fp32"),
        (AVX2, None, False, False, "fp32"),
        (AMX, "avx2", False, False, "fp32"),
    ],
)
def test_fusion_fast_bf16_and_auto(fake_cpu, flags, cap, fusion, fast, auto):
    fake_cpu(flags, cap)
    if "avx_ne_convert" in flags:  # PyTorch's own check accepts AVX-NE-CONVERT too
        capability._mkldnn_bf16 = lambda: True  # restored by monkeypatch
    assert capability.bf16_fusion() is fusion
    assert capability.fast_bf16() is fast
    choice = capability.choose_precision(torch.device("cpu"))
    assert choice.precision == auto and choice.reason and "\n" not in choice.reason
    if cap:
        assert "FLOWGRU_CPU=avx2" in choice.reason  # the emulation is named


def test_int8_refusal_is_one_line_with_what_to_use(fake_cpu):
    fake_cpu(AVX2)
    refusal = capability.precision_refusal("int8", torch.device("cpu"))
    assert refusal is not None and "\n" not in refusal
    assert "AVX-512" in refusal and "--precision fp32" in refusal
    cuda = capability.precision_refusal("int8", torch.device("cuda"))
    assert cuda is not None and "CPU only" in cuda
    assert capability.precision_refusal("fp32", torch.device("cpu")) is None
    assert capability.precision_refusal("bf16", torch.device("cpu")) is None  # slow, not wrong


@pytest.mark.parametrize(
    ("flags", "cap", "march"),
    [
        (AMX, None, "-march=native"),
        (AMX, "avx2", "-march=x86-64-v3"),
        (AMX, "avx512_core", "-march=x86-64-v4"),
        (AVX2, "amx", "-march=x86-64-v3"),  # a cap above the CPU changes nothing
        (AMX, "sse41", "-march=x86-64-v2"),
    ],
)
def test_the_c_kernels_are_built_for_the_capped_isa(fake_cpu, flags, cap, march):
    fake_cpu(flags, cap)
    assert capability.native_march() == march


def test_native_kernels_need_a_compiler_and_can_be_turned_off(monkeypatch):
    monkeypatch.setenv("FLOWGRU_NATIVE", "0")
    assert capability.native_kernels() == (False, "disabled by FLOWGRU_NATIVE=0")
    monkeypatch.setenv("FLOWGRU_NATIVE", "1")
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    ok, why = capability.native_kernels()
    assert not ok and "no-such-compiler-xyz" in why


@pytest.mark.parametrize(
    ("sm", "precision"), [((7, 0), "fp32"), ((7, 5), "fp32"), ((8, 0), "bf16"), ((9, 0), "bf16")]
)
def test_cuda_auto_precision_counts_tensor_cores_not_emulation(monkeypatch, sm, precision):
    gpus = [
        capability.CudaDevice(0, "GPU zero", (6, 1), 8 << 30),
        capability.CudaDevice(1, "GPU one", sm, 16 << 30),
    ]
    monkeypatch.setattr(capability, "cuda_devices", lambda: gpus)
    choice = capability.choose_precision(torch.device("cuda:1"))  # the named device, not 0
    assert choice.precision == precision and "GPU one" in choice.reason
    assert capability.choose_precision(torch.device("cuda:0")).precision == "fp32"


def test_describe_is_plain_data_on_this_machine():
    import json

    info = capability.describe(torch.device("cpu"))
    json.dumps(info)  # plain data
    assert info["cpu_class"] == capability.cpu_class()
    assert info["auto_precision"]["precision"] in ("fp32", "bf16")


def test_no_other_module_asks_the_cpu_or_torch_for_these():
    """One place decides: no other source file reads /proc/cpuinfo or PyTorch's CPU probes."""
    root = Path(capability.__file__).parent
    probes = ("/proc/cpuinfo", "_is_mkldnn_bf16_supported", "is_bf16_supported", "_is_amx_tile")
    offenders = [
        (str(path.relative_to(root)), probe)
        for path in root.rglob("*.py")
        if path.name != "capability.py"
        for probe in probes
        if probe in path.read_text(encoding="utf-8")
    ]
    assert offenders == []


def test_arm_runs_fp32_by_default_and_never_the_fused_copy(monkeypatch):
    for var in ("FLOWGRU_CPU", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"):
        monkeypatch.delenv(var, raising=False)
    flags = frozenset({"fp", "asimd", "sve", "bf16", "i8mm"})
    monkeypatch.setattr(capability, "_cpuinfo", lambda: ("Neoverse-V1", flags))
    monkeypatch.setattr(capability, "_mkldnn_bf16", lambda: True)
    monkeypatch.setattr(capability.platform, "machine", lambda: "aarch64")
    assert capability.cpu_class() == "arm" and not capability.is_x86()
    assert not capability.bf16_fusion() and not capability.fast_bf16()
    assert capability.choose_precision(torch.device("cpu")).precision == "fp32"
    assert "int8" in capability.precision_refusal("int8", torch.device("cpu"))
    assert capability.native_march() == "-march=native"
    assert {"asimd", "sve", "bf16"} <= set(capability.describe()["isa"])


def test_cores_are_those_this_process_may_run_on(monkeypatch):
    monkeypatch.setattr(capability.os, "sched_getaffinity", lambda pid: {0, 3}, raising=False)
    assert capability.cpu_cores() == 2  # taskset / a container's cpuset, not the host's count

    def no_affinity(pid):
        raise OSError

    monkeypatch.setattr(capability.os, "sched_getaffinity", no_affinity, raising=False)
    monkeypatch.setattr(capability.os, "cpu_count", lambda: 6)
    assert capability.cpu_cores() == 6
