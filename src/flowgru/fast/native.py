"""Element-wise kernels of the inference step, in C: one pass where PyTorch makes several.

Between its convolutions the step's element-wise work is memory-bound: each PyTorch op reads
and writes whole maps, and a cast is an op of its own. The kernels of ``native.c`` do a chain
of them in one pass, with the same float32 operations in the same order and PyTorch's
float32 → bfloat16 rounding, so each returns the same bits as the chain it replaces
(``tests/ops/test_native.py`` checks every one against it):

* :func:`cat_to` — ``torch.cat(maps, 1).to(bf16)`` or ``torch.cat(maps, 1)`` of float32 maps:
  the refine network's 11-channel input;
* :func:`scaled_cat` — ``torch.cat([k * a, (1 - k) * b], 1)`` of bf16 maps: the encoder's x^t;
* :func:`mul_to` — ``(a.float() * b).to(bf16)``: r ⊙ h̄ for the conv of eq. 4;
* :func:`add_widen` — ``(a + b).float()`` of bf16 maps: eq. 4's pre-activation;
* :func:`gru_update` — eq. 5 from the bf16 gate z, the float32 tanh and h̄.

The C file is compiled once per machine with the system's C compiler (``$CC``, else ``cc``;
OpenMP, ``-march`` for the CPU or for its ISA cap (:mod:`flowgru.fast.capability`), no fast-math,
no contraction into fused multiply-adds) into
``$FLOWGRU_CACHE`` (default ``~/.cache/flowgru``)/native/<hash>/ and loaded with ctypes; it runs
on the threads of PyTorch's own OpenMP runtime. A cached library is loaded only with this
user's signature (an HMAC-SHA256 under a secret kept outside the cache, in
``$XDG_CONFIG_HOME`` (default ``~/.config``)/flowgru/native.key, mode 0600): a cache copied,
unpacked or planted from elsewhere carries no valid signature and is rebuilt. Where there is
no compiler, the build fails, ``FLOWGRU_NATIVE=0`` is set, or an input does not fit (not on
the CPU, a gradient needed, not a channels-last map or a channel slice of one), each function
runs the PyTorch ops it stands for: the same values, only slower.
"""

from __future__ import annotations

import ctypes
import hashlib
import hmac
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

import torch

from flowgru.atomic import write_text
from flowgru.fast import capability
from flowgru.fast.cat import _compiling

_log = logging.getLogger(__name__)
_SOURCE = Path(__file__).with_name("native.c")
_FLAGS = ["-ffp-contract=off", "-fopenmp", "-shared", "-fPIC"]
DIGEST = "flowgru_native.sha256"  # beside the library: the build key and its signature
SECRET_BYTES = 32
_PRIVATE_PREFIX = "flowgru-native-"  # a build for one process, removed once loaded
_UNSET = object()
_library: object = _UNSET  # ctypes.CDLL, None where unavailable, _UNSET before the first try

_i64, _i32, _ptr = ctypes.c_int64, ctypes.c_int32, ctypes.c_void_p
_SIGNATURES = {
    "flowgru_cat_to_bf16": [_i32, _i64, _i32, _ptr, _ptr, _ptr, _ptr, _i64],
    "flowgru_cat_f32": [_i32, _i64, _i32, _ptr, _ptr, _ptr, _ptr, _i64],
    "flowgru_scaled_cat_bf16": [_i32, _i64, _i32, _ptr, _ptr, _ptr, _ptr, _ptr, _i64],
    "flowgru_mul_to_bf16": [_i32, _i64, _i64, _ptr, _i64, _ptr, _i64, _ptr, _i64],
    "flowgru_add_to_float": [_i32, _i64, _i64, _ptr, _i64, _ptr, _i64, _ptr, _i64],
    "flowgru_gru_update": [_i32, _i64, _i64, _ptr, _i64, _ptr, _i64, _ptr, _i64, _ptr, _i64],
}


def _flags() -> list[str]:
    """The compiler flags: ``-march`` for this CPU, or for the ISA cap that emulates a lesser
    one (:func:`flowgru.fast.capability.native_march`)."""
    return ["-O3", capability.native_march(), *_FLAGS]


def _cache_dir() -> Path:
    root = os.environ.get("FLOWGRU_CACHE") or Path(
        os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache", "flowgru"
    )
    return Path(root, "native")


def _key() -> str:
    """What the library is built from: the C source, compiler and flags, and the CPU."""
    compiler = capability.c_compiler()
    flags = " ".join(sorted(capability.cpu_flags())) or platform.processor()
    parts = [_SOURCE.read_bytes(), " ".join([compiler, *_flags()]).encode(), flags.encode()]
    return hashlib.sha256(b"\0".join(parts)).hexdigest()


def _secret_path() -> Path:
    root = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(root, "flowgru", "native.key")


def _secret() -> bytes | None:
    """This user's signing secret (created on first use, 0600, outside the cache); None where
    it cannot be kept private (then nothing cached is ever loaded)."""
    path = _secret_path()
    try:
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".native.key.")  # mode 0600
            try:
                os.write(fd, os.urandom(SECRET_BYTES))
                os.close(fd)
                os.link(tmp, path)  # never replaces a secret another process made meanwhile
            except FileExistsError:
                pass
            finally:
                os.unlink(tmp)
        if not (_private(path, readable=False) and _private(path.parent)):
            return None
        secret = path.read_bytes()
    except OSError:
        return None
    return secret if len(secret) == SECRET_BYTES else None


def _signature(path: Path, key: str, secret: bytes) -> str:
    """HMAC-SHA256 of the build key and the library's bytes under this user's secret."""
    return hmac.new(secret, key.encode() + b"\0" + path.read_bytes(), hashlib.sha256).hexdigest()


def _private(path: Path, *, readable: bool = True) -> bool:
    """``path`` belongs to this user and no one else may write it (nor read it, with
    ``readable=False``); always true without uids."""
    if not hasattr(os, "getuid"):
        return True
    st = path.stat()
    others = 0o022 if readable else 0o077
    return st.st_uid == os.getuid() and not st.st_mode & others


def _trusted(target: Path, key: str) -> bool:
    """A cached library may be loaded: it and its folder are private to this user, and the
    record beside it (``DIGEST``) holds the build key and this user's signature of its bytes,
    which only a build by this user could write. Anything else in a shared, copied or
    unpacked ``FLOWGRU_CACHE`` could hand over code."""
    secret = _secret()
    if secret is None:
        return False
    try:
        record = target.with_name(DIGEST).read_text(encoding="ascii").split()
        if not (_private(target) and _private(target.parent)) or len(record) != 2:
            return False
        return record[0] == key and hmac.compare_digest(record[1], _signature(target, key, secret))
    except (OSError, UnicodeDecodeError):
        return False


def _build() -> Path:
    """The compiled library: the cached one where :func:`_trusted`, else built into the cache
    (atomically: a concurrent build by another process leaves one whole file) with its
    signature recorded; into a private temporary folder where the cache folder is not this
    user's alone or cannot be written, or no private secret can be kept."""
    compiler = capability.c_compiler()
    key = _key()
    target = _cache_dir() / key[:16] / "flowgru_native.so"
    if target.exists() and _trusted(target, key):
        return target
    folder = target.parent
    secret = _secret()
    try:
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        usable = secret is not None and _private(folder) and os.access(folder, os.W_OK)
    except OSError:
        usable = False
    if not usable:  # build for this process only
        folder = Path(tempfile.mkdtemp(prefix=_PRIVATE_PREFIX))
        target = folder / "flowgru_native.so"
    with tempfile.NamedTemporaryFile(dir=folder, suffix=".so", delete=False) as tmp:
        partial = Path(tmp.name)
    try:
        subprocess.run(
            [compiler, *_flags(), str(_SOURCE), "-o", str(partial)],
            check=True,
            capture_output=True,
            text=True,
            timeout=120,
        )
        os.chmod(partial, 0o755)
        if usable:
            record = f"{key} {_signature(partial, key, secret)}\n"  # type: ignore[arg-type]
            os.replace(partial, target)
            write_text(target.with_name(DIGEST), record)
        else:
            os.replace(partial, target)
    finally:
        partial.unlink(missing_ok=True)
    return target


def _load(path: Path) -> ctypes.CDLL:
    """The library at ``path``, loaded; a build for this process only (:func:`_build`'s
    private temporary folder) is removed once loaded, so no run leaves one behind."""
    try:
        return ctypes.CDLL(str(path))
    finally:
        folder = path.parent
        if folder.name.startswith(_PRIVATE_PREFIX) and folder.parent == Path(tempfile.gettempdir()):
            shutil.rmtree(folder, ignore_errors=True)


def library() -> ctypes.CDLL | None:
    """The kernels, built and loaded on first use; None where they are unavailable (module
    docstring). Loaded after torch, so their OpenMP calls run on torch's runtime."""
    global _library
    if _library is _UNSET:
        _library = None
        allowed, why = capability.native_kernels()
        if not allowed:
            _log.info("native kernels unavailable, PyTorch ops instead: %s", why)
        else:
            try:
                lib = _load(_build())
                for name, args in _SIGNATURES.items():
                    getattr(lib, name).argtypes = args
                    getattr(lib, name).restype = None
                _library = lib
            except (OSError, subprocess.SubprocessError) as error:
                detail = getattr(error, "stderr", "") or error
                _log.info("native kernels unavailable, PyTorch ops instead: %s", detail)
    return _library  # type: ignore[return-value]


def _pixel_stride(x: torch.Tensor, dtype: torch.dtype) -> int | None:
    """The elements between neighbouring pixels of N×C×H×W ``x`` where its channels are
    contiguous and its pixels evenly spaced (a channels-last map or a channel slice of one), on
    the CPU in ``dtype`` with no gradient to track; else None."""
    if type(x) is not torch.Tensor:  # a subclass (fake, functional, a parameter): PyTorch's
        return None
    if x.dim() != 4 or x.dtype != dtype or x.device.type != "cpu" or x.stride(1) != 1:
        return None
    if torch.is_grad_enabled() and x.requires_grad:
        return None
    n, _, h, w = x.shape
    step = x.stride(3)
    if (h > 1 and x.stride(2) != w * step) or (n > 1 and x.stride(0) != h * w * step):
        return None
    return step


def _traced() -> bool:
    """A graph is being traced or compiled (TorchScript, ONNX export, torch.compile): the
    kernels, which it cannot see, must not stand in for ops it records."""
    return torch.jit.is_tracing() or torch.jit.is_scripting() or _compiling()


def _fits(maps: Sequence[tuple[torch.Tensor, torch.dtype]]) -> list[int] | None:
    """The pixel strides of ``maps`` ((tensor, expected dtype) pairs of one N, H and W) where
    the kernels apply to all of them, else None. Maps off the CPU never build the library."""
    if not maps or any(x.device.type != "cpu" for x, _ in maps):
        return None
    if _traced() or library() is None:
        return None
    first = maps[0][0]
    size = (first.shape[0], *first.shape[2:])
    strides = []
    for x, dtype in maps:
        step = _pixel_stride(x, dtype)
        if step is None or (x.shape[0], *x.shape[2:]) != size:
            return None
        strides.append(step)
    return strides


def _empty(like: torch.Tensor, channels: int, dtype: torch.dtype) -> torch.Tensor:
    n, _, h, w = like.shape
    return torch.empty((n, channels, h, w), dtype=dtype, memory_format=torch.channels_last)


def _pixels(x: torch.Tensor) -> int:
    return x.shape[0] * x.shape[2] * x.shape[3]


def cat_to(maps: Sequence[torch.Tensor], dtype: torch.dtype) -> torch.Tensor:
    """``torch.cat(maps, dim=1).to(dtype)`` of float32 maps in one pass, for ``dtype``
    bfloat16 (cast while copied) or float32 (the copy alone: PyTorch's channels-last cat of
    few-channel maps copies pixel by pixel)."""
    kernel = {torch.bfloat16: "flowgru_cat_to_bf16", torch.float32: "flowgru_cat_f32"}.get(dtype)
    strides = _fits([(m, torch.float32) for m in maps]) if kernel else None
    if strides is None:
        return torch.cat(list(maps), dim=1).to(dtype)
    channels = [m.shape[1] for m in maps]
    out = _empty(maps[0], sum(channels), dtype)
    count = len(maps)
    pointers = (ctypes.c_void_p * count)(*(m.data_ptr() for m in maps))
    getattr(library(), kernel)(
        torch.get_num_threads(),
        _pixels(out),
        count,
        pointers,
        (ctypes.c_int64 * count)(*channels),
        (ctypes.c_int64 * count)(*strides),
        out.data_ptr(),
        out.shape[1],
    )
    return out


def scaled_cat(maps: Sequence[torch.Tensor], scales: Sequence[torch.Tensor]) -> torch.Tensor:
    """``torch.cat([s * m for s, m in zip(scales, maps)], dim=1)`` for 0-dim float32 ``scales``
    (a learned one included: no gradient is taken through the kernel) and bf16 ``maps``."""
    fits = len(maps) == len(scales) and all(
        s.dim() == 0 and s.dtype == torch.float32 and s.device.type == "cpu" for s in scales
    )
    if fits and torch.is_grad_enabled() and any(s.requires_grad for s in scales):
        fits = False
    strides = _fits([(m, torch.bfloat16) for m in maps]) if fits and maps else None
    if strides is None:
        return torch.cat([s * m for s, m in zip(scales, maps, strict=True)], dim=1)
    channels = [m.shape[1] for m in maps]
    out = _empty(maps[0], sum(channels), torch.bfloat16)
    count = len(maps)
    # a 0-dim float32 tensor times a bf16 map multiplies by its bf16 rounding
    values = [float(s.detach().to(torch.bfloat16)) for s in scales]
    library().flowgru_scaled_cat_bf16(
        torch.get_num_threads(),
        _pixels(out),
        count,
        (ctypes.c_void_p * count)(*(m.data_ptr() for m in maps)),
        (ctypes.c_int64 * count)(*channels),
        (ctypes.c_int64 * count)(*strides),
        (ctypes.c_float * count)(*values),
        out.data_ptr(),
        out.shape[1],
    )
    return out


def _per_channel(
    kernel: str, maps: Sequence[torch.Tensor], strides: list[int], dtype: torch.dtype
) -> torch.Tensor:
    """One call of an element-wise ``kernel`` of ``native.c`` over ``maps`` (same shape; their
    pixel strides ``strides``) into a new channels-last map of ``dtype``."""
    first = maps[0]
    out = _empty(first, first.shape[1], dtype)
    args = [a for m, step in zip(maps, strides, strict=True) for a in (m.data_ptr(), step)]
    getattr(library(), kernel)(
        torch.get_num_threads(), _pixels(first), first.shape[1], *args, out.data_ptr(), out.shape[1]
    )
    return out


def mul_to(a: torch.Tensor, b: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``(a.float() * b).to(dtype)`` for a bf16 ``a`` and a float32 ``b`` of one shape."""
    fits = dtype == torch.bfloat16 and a.shape == b.shape
    strides = _fits([(a, torch.bfloat16), (b, torch.float32)]) if fits else None
    if strides is None:
        return a.float().mul_(b).to(dtype)
    return _per_channel("flowgru_mul_to_bf16", [a, b], strides, dtype)


def add_widen(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(a + b).float()`` for bf16 ``a``, ``b`` of one shape (the sum rounded to bf16)."""
    strides = _fits([(a, torch.bfloat16), (b, torch.bfloat16)]) if a.shape == b.shape else None
    if strides is None:
        return (a + b).float()
    return _per_channel("flowgru_add_to_float", [a, b], strides, torch.float32)


def gru_update(update: torch.Tensor, tanh: torch.Tensor, aligned: torch.Tensor) -> torch.Tensor:
    """Eq. 5, h^t = (1 − z) ⊙ h̄ + z ⊙ h̃, for the gate z (``update``), h̃ the float32
    ``tanh`` rounded to z's dtype, and the float32 h̄ (``aligned``): the float32 result of
    ``(1 - z).float() * h̄ + (z * h̃).float()``, ``1 - z`` and ``z * h̃`` in z's dtype (the
    kernel: bf16 z)."""
    fits = update.shape == tanh.shape == aligned.shape
    pairs = [(update, torch.bfloat16), (tanh, torch.float32), (aligned, torch.float32)]
    strides = _fits(pairs) if fits else None
    if strides is None:
        candidate = tanh.to(update.dtype)
        kept = (1 - update).float().mul_(aligned)
        return kept.add_((update * candidate).float())
    return _per_channel("flowgru_gru_update", [update, tanh, aligned], strides, torch.float32)
