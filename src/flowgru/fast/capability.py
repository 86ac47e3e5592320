"""What this machine can do: the one place every fast-path decision asks.

flowgru's speed comes from paths that only some machines have: oneDNN's fused bf16
convolutions (x86 with AVX-512 BW/VL/DQ or AVX-NE-CONVERT), bf16 that is fast rather than
emulated (AMX-BF16 or AVX512-BF16), oneDNN's int8 convolutions, the C element-wise kernels
(a C compiler), CUDA devices with native bf16. This module answers each question once;
:mod:`flowgru.fast.fuse`, :mod:`flowgru.fast.int8`, :mod:`flowgru.fast.native`,
:mod:`flowgru.fast.cores`, ``--precision auto`` and ``flowgru bench`` ask it, and nothing
else reads ``/proc/cpuinfo`` or probes torch's backends for these questions.

**Emulating a lesser CPU.** oneDNN's ``ONEDNN_MAX_CPU_ISA`` (or ``DNNL_MAX_CPU_ISA``) and the
project's ``FLOWGRU_CPU`` cap the instruction set the answers assume, using oneDNN's names
(``avx2``, ``avx512_core``, ``avx512_core_bf16``, ``avx512_core_amx``, ...; ``FLOWGRU_CPU``
also takes ``avx512`` and ``amx``; ``all``/``native``/``default`` mean no cap). Under a cap the
features above it count as absent: an AMX machine run with ``FLOWGRU_CPU=avx2`` picks fp32,
refuses int8, builds the C kernels for AVX2 (``-march=x86-64-v3``) and skips the fused copy,
as an AVX2-only machine would. To make oneDNN's and ATen's own kernels follow, set
``ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2`` as well (``.ci/run`` does).
"""

from __future__ import annotations

import functools
import os
import platform
import shutil
from dataclasses import dataclass

import torch

from flowgru.errors import ConfigError

# oneDNN's x86 ISA levels, lowest first, with the /proc/cpuinfo flags each one adds
LEVELS: tuple[tuple[str, frozenset[str]], ...] = (
    ("sse41", frozenset({"sse4_1"})),
    ("avx", frozenset({"avx"})),
    ("avx2", frozenset({"avx2", "fma", "f16c"})),
    ("avx2_vnni", frozenset({"avx_vnni"})),
    ("avx2_vnni_2", frozenset({"avx_ne_convert", "avx_vnni_int8"})),
    ("avx512_core", frozenset({"avx512f", "avx512bw", "avx512vl", "avx512dq", "avx512cd"})),
    ("avx512_core_vnni", frozenset({"avx512_vnni"})),
    ("avx512_core_bf16", frozenset({"avx512_bf16"})),
    ("avx512_core_fp16", frozenset({"avx512_fp16"})),
    ("avx512_core_amx", frozenset({"amx_tile", "amx_bf16", "amx_int8"})),
    ("avx512_core_amx_fp16", frozenset({"amx_fp16"})),
)
_LEVEL_NAMES = [name for name, _ in LEVELS]
_ALIASES = {  # FLOWGRU_CPU's short names; oneDNN's AVX10 names at the level they contain
    "avx512": "avx512_core",
    "amx": "avx512_core_amx",
    "avx512_bf16": "avx512_core_bf16",
    "avx10_1_512": "avx512_core_fp16",
    "avx10_1_512_amx": "avx512_core_amx",
    "avx10_1_512_amx_fp16": "avx512_core_amx_fp16",
}
_NO_CAP = {"", "all", "native", "default"}
REPORTED = (  # the features `describe` and `flowgru bench` list
    "avx2",
    "fma",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512dq",
    "avx512_bf16",
    "avx_vnni",
    "avx512_vnni",
    "avx_ne_convert",
    "amx_bf16",
    "amx_int8",
    # ARM (the Features line of /proc/cpuinfo)
    "asimd",
    "sve",
    "bf16",
    "i8mm",
)


@functools.lru_cache(maxsize=1)
def _cpuinfo() -> tuple[str, frozenset[str]]:
    """(model name, flags) of ``/proc/cpuinfo``; the platform's name and no flags elsewhere."""
    name, flags = platform.processor() or platform.machine(), frozenset()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip().lower()
                if key in ("model name", "cpu model") and value.strip():
                    name = value.strip()
                elif key in ("flags", "features") and not flags:
                    flags = frozenset(value.split())
                if flags and name and key == "":  # the first processor's block is enough
                    break
    except OSError:
        pass
    return name, flags


def isa_cap() -> tuple[str | None, str | None]:
    """(the lowest ISA level named by ``FLOWGRU_CPU`` / ``ONEDNN_MAX_CPU_ISA`` /
    ``DNNL_MAX_CPU_ISA``, the variable that set it); (None, None) without a cap. An unknown
    ``FLOWGRU_CPU`` is a one-line ``ConfigError``; a oneDNN name this module does not know
    caps nothing here (oneDNN itself reads it)."""
    cap, source = None, None
    for var in ("FLOWGRU_CPU", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"):
        value = os.environ.get(var, "").strip().lower()
        if value in _NO_CAP:
            continue
        value = _ALIASES.get(value, value)
        if value not in _LEVEL_NAMES:
            if var == "FLOWGRU_CPU":
                raise ConfigError(
                    f"FLOWGRU_CPU={value!r} is not an ISA level; use one of "
                    f"{', '.join(['native', *_ALIASES, *_LEVEL_NAMES])}"
                )
            continue
        if cap is None or _LEVEL_NAMES.index(value) < _LEVEL_NAMES.index(cap):
            cap, source = value, var
    return cap, source


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags as the project may use them: ``/proc/cpuinfo``'s, less those
    above the ISA cap (module docstring). Empty where there is no ``/proc/cpuinfo``."""
    flags = _cpuinfo()[1]
    cap, _ = isa_cap()
    if cap is None:
        return flags
    above = set().union(*(f for _, f in LEVELS[_LEVEL_NAMES.index(cap) + 1 :]))
    return flags - above


def cpu_cores() -> int:
    """The CPUs this process may run on (its affinity mask where the OS has one, as a
    container or ``taskset`` limits it; else the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def cpu_name() -> str:
    return _cpuinfo()[0]


def is_x86() -> bool:
    return platform.machine().lower() in ("x86_64", "amd64", "i686", "x86")


def _has(*names: str) -> bool:
    flags = cpu_flags()
    if flags:
        return all(n in flags for n in names)
    return False


def cpu_class() -> str:
    """``amx``, ``avx512_bf16``, ``avx512``, ``avx2``, ``x86`` (older), ``arm`` or ``other``:
    the row of README's speed table this machine's figures belong to."""
    if not is_x86():
        return "arm" if platform.machine().lower() in ("aarch64", "arm64") else "other"
    if _has("amx_bf16"):
        return "amx"
    if _has("avx512_bf16"):
        return "avx512_bf16"
    if _has("avx512f", "avx512bw"):
        return "avx512"
    return "avx2" if _has("avx2", "fma") else "x86"


def fast_bf16() -> bool:
    """The CPU multiplies bf16 in hardware (AMX-BF16 or AVX512-BF16). Without either, oneDNN
    emulates bf16 convolutions, 10-25× slower than fp32 (measured on AVX2)."""
    return _has("amx_bf16") or _has("avx512_bf16")


def onednn_amx() -> bool:
    """oneDNN runs bf16 convs on AMX tiles: the CPU has them and no cap is below AMX."""
    probe = getattr(torch.cpu, "_is_amx_tile_supported", None)
    return _has("amx_bf16") and bool(probe and probe())


def _mkldnn_bf16() -> bool:
    """PyTorch's own answer (from the real CPU, blind to any cap)."""
    return torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()


def bf16_fusion() -> bool:
    """oneDNN's fused bf16 convolutions with prepacked weights (:mod:`flowgru.fast.fuse`)
    work here: an x86 CPU with AVX-512 BW, VL and DQ or AVX-NE-CONVERT (under the ISA cap
    too) and PyTorch's oneDNN build supporting bf16 on it. Elsewhere (ARM included: the
    fused path was never run there) bf16 runs the unfused copy."""
    if not is_x86() or not _mkldnn_bf16():
        return False
    return _has("avx512bw", "avx512vl", "avx512dq") or _has("avx_ne_convert")


def int8_convs() -> bool:
    """PyTorch's build has oneDNN's uint8 × int8 convolutions (``onednn.qconv2d_pointwise``)."""
    return torch.backends.mkldnn.is_available() and hasattr(torch.ops.onednn, "qconv2d_pointwise")


def int8_inference() -> bool:
    """``--precision int8`` can run: int8 convolutions for the RGB stream and the fused bf16
    copy for the rest (:mod:`flowgru.fast.int8`)."""
    return int8_convs() and bf16_fusion()


def _lacks_fusion() -> str:
    if not is_x86():
        return f"the fused bf16 convolutions it builds on are x86-only (this CPU: {cpu_class()})"
    return (
        f"this CPU ({cpu_class()}{_cap_note()}) lacks AVX-512 BW/VL/DQ and AVX-NE-CONVERT, "
        "which oneDNN's fused bf16 convolutions need"
    )


def _cap_note() -> str:
    cap, source = isa_cap()
    return f", capped by {source}={cap}" if cap else ""


# -- the C element-wise kernels ------------------------------------------------------------
def native_march() -> str:
    """The ``-march`` the C kernels are compiled with: the machine's own, or the cap's."""
    cap, _ = isa_cap()
    if cap is None or not is_x86():
        return "-march=native"
    flags = cpu_flags()  # a cap above the CPU's own level changes nothing
    level = max((i for i, (_, f) in enumerate(LEVELS) if f & flags), default=0)
    if level >= _LEVEL_NAMES.index("avx512_core"):
        return "-march=x86-64-v4"
    if level >= _LEVEL_NAMES.index("avx2"):
        return "-march=x86-64-v3"
    return "-march=x86-64-v2"


def c_compiler() -> str:
    """The C compiler the kernels are built with: ``$CC``, else ``cc``."""
    return os.environ.get("CC") or "cc"


def native_kernels() -> tuple[bool, str]:
    """(whether :mod:`flowgru.fast.native` may build and load its C kernels, why not)."""
    if os.environ.get("FLOWGRU_NATIVE", "1").strip() == "0":
        return False, "disabled by FLOWGRU_NATIVE=0"
    compiler = c_compiler()
    if shutil.which(compiler) is None:
        return False, f"no C compiler {compiler!r} on PATH"
    return True, ""


# -- CUDA ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class CudaDevice:
    index: int
    name: str
    capability: tuple[int, int]
    memory_bytes: int

    @property
    def bf16(self) -> bool:
        """bf16 in the tensor cores (Ampere, compute capability 8.0, and later); older GPUs
        emulate it (``torch.cuda.is_bf16_supported()`` counts that emulation as support)."""
        return self.capability >= (8, 0)

    @property
    def fp16(self) -> bool:
        """fp16 tensor cores (Volta, 7.0, and later)."""
        return self.capability >= (7, 0)

    @property
    def tf32(self) -> bool:
        """fp32 matmuls and convs may run as TF32 (Ampere and later)."""
        return self.capability >= (8, 0)


def cuda_devices() -> list[CudaDevice]:
    """The visible CUDA devices (none without CUDA)."""
    if not torch.cuda.is_available():
        return []
    out = []
    for i in range(torch.cuda.device_count()):
        p = torch.cuda.get_device_properties(i)
        out.append(CudaDevice(i, p.name, (p.major, p.minor), int(p.total_memory)))
    return out


def cuda_device(device: torch.device) -> CudaDevice:
    index = device.index if device.index is not None else torch.cuda.current_device()
    return cuda_devices()[index]


def cuda_unavailable_reason() -> str:
    """Why there is no CUDA device to use, in a few words."""
    if torch.version.cuda is None:
        return "this PyTorch build has no CUDA"
    return "no CUDA device is visible (driver, CUDA_VISIBLE_DEVICES)"


def auto_device() -> tuple[torch.device, str]:
    """What ``--device auto`` picks, and why: the first visible CUDA device, else the CPU."""
    gpus = cuda_devices()
    if gpus:
        gpu = gpus[torch.cuda.current_device()] if len(gpus) > 1 else gpus[0]
        return torch.device("cuda", gpu.index), f"auto: {describe_cuda(gpu)}"
    return torch.device("cpu"), f"auto: the CPU, as {cuda_unavailable_reason()}"


def describe_cuda(gpu: CudaDevice) -> str:
    major, minor = gpu.capability
    return f"cuda:{gpu.index} ({gpu.name}, sm_{major}{minor})"


# -- TF32: fp32 matmuls and convolutions on Ampere+ tensor cores ---------------------------
def tf32_default(precision: str) -> bool:
    """TF32 by default only where the run already trades precision (bf16): ``fp32`` means
    IEEE fp32, so its results reproduce the CPU's (and the TF import's) to ~1e-6."""
    return precision != "fp32"


def set_tf32(enabled: bool) -> bool:
    """Let CUDA's fp32 matmuls and cuDNN's fp32 convolutions run as TF32 (``enabled``) or
    keep them IEEE fp32, explicitly: PyTorch's own defaults differ (convs TF32, matmuls not).
    Process-wide; nothing changes on the CPU. Returns :func:`tf32_enabled`."""
    torch.backends.cuda.matmul.allow_tf32 = bool(enabled)
    torch.backends.cudnn.allow_tf32 = bool(enabled)
    return tf32_enabled()


def tf32_enabled() -> bool:
    """fp32 matmuls and convs may both run as TF32 (PyTorch's setting, not the GPU's)."""
    return bool(torch.backends.cuda.matmul.allow_tf32 and torch.backends.cudnn.allow_tf32)


def tf32_in_use(device: torch.device) -> bool:
    """fp32 work on ``device`` runs as TF32: a CUDA device of sm_80 or later with TF32 on."""
    return device.type == "cuda" and cuda_device(device).tf32 and tf32_enabled()


# -- precision ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PrecisionChoice:
    precision: str  # fp32, bf16 or int8
    reason: str  # one sentence: why this one


def choose_precision(device: torch.device) -> PrecisionChoice:
    """What ``--precision auto`` runs: the fastest precision whose accuracy is checked here.
    bf16 (its depth is within 1 % Abs Rel of fp32 on the synthetic drives,
    ``tests/fast/test_fast_path.py``) where it is fast: a CPU with AMX-BF16 or AVX512-BF16
    and the fused copy, a CUDA device with bf16 tensor cores; fp32 everywhere else. int8 is
    never chosen: its depth is 1-4 % from fp32's, a trade the user makes."""
    if device.type == "cuda":
        gpu = cuda_device(device)
        if gpu.bf16:
            return PrecisionChoice(
                "bf16",
                f"{gpu.name} (sm_{gpu.capability[0]}{gpu.capability[1]}) has bf16 tensor cores",
            )
        return PrecisionChoice(
            "fp32",
            f"{gpu.name} (sm_{gpu.capability[0]}{gpu.capability[1]}) has no bf16 tensor cores",
        )
    if device.type != "cpu":
        return PrecisionChoice("fp32", f"no reduced-precision path on {device.type}")
    if fast_bf16() and bf16_fusion():
        unit = "AMX-BF16" if _has("amx_bf16") else "AVX512-BF16"
        return PrecisionChoice("bf16", f"the CPU multiplies bf16 in hardware ({unit})")
    return PrecisionChoice(
        "fp32",
        f"this CPU ({cpu_class()}{_cap_note()}) has no AMX-BF16 or AVX512-BF16: bf16 would be "
        "emulated, slower than fp32",
    )


def precision_refusal(precision: str, device: torch.device) -> str | None:
    """Why ``precision`` cannot run on ``device`` (one line, with what to use instead), or
    None where it can."""
    if precision == "int8":
        if device.type != "cpu":
            return (
                f"precision int8 runs on the CPU only, not {device}: use --precision bf16 or fp32"
            )
        if not int8_convs():
            return (
                "precision int8 needs PyTorch's oneDNN int8 convolutions, which this build "
                "lacks: use --precision fp32 (or auto)"
            )
        if not bf16_fusion():
            return (
                f"precision int8 cannot run here: {_lacks_fusion()}; use --precision fp32 (or auto)"
            )
    return None


def describe(device: torch.device | None = None) -> dict:
    """What this module knows, as plain data (``flowgru bench``'s ``host``)."""
    cap, source = isa_cap()
    native_ok, native_why = native_kernels()
    info = {
        "cpu": cpu_name(),
        "cpu_class": cpu_class(),
        "cores": cpu_cores(),
        "isa": sorted(f for f in cpu_flags() if f in REPORTED),
        "isa_cap": f"{source}={cap}" if cap else None,
        "fast_bf16": fast_bf16(),
        "onednn_amx": onednn_amx(),
        "bf16_fusion": bf16_fusion(),
        "int8": int8_inference(),
        "native_kernels": native_ok if native_ok else native_why,
        "cuda": [
            {
                "index": d.index,
                "name": d.name,
                "capability": list(d.capability),
                "bf16": d.bf16,
                "tf32_capable": d.tf32,
            }
            for d in cuda_devices()
        ],
        "tf32_enabled": tf32_enabled() if torch.cuda.is_available() else None,
    }
    if device is not None:
        choice = choose_precision(device)
        info["auto_precision"] = {"precision": choice.precision, "reason": choice.reason}
    return info
