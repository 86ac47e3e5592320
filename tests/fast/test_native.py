"""The C kernels of flowgru.fast.native against the PyTorch chains they replace, bit for bit."""

from __future__ import annotations

import hashlib
import shutil
import tempfile

import pytest
import torch

from flowgru.fast import capability, native

BF16, F32 = torch.bfloat16, torch.float32
LAST = torch.channels_last


def _map(c, h=7, w=9, n=1, dtype=F32, seed=0, scale=3.0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, c, h, w, generator=g) * scale
    return x.to(dtype).contiguous(memory_format=LAST)


def _ties(n, c, h, w):
    """float32 values halfway between neighbouring bf16 values (both parities), and exact ones:
    the cases where rounding to nearest, ties to even, decides."""
    g = torch.Generator().manual_seed(5)
    base = torch.randn(n, c, h, w, generator=g).to(BF16).float().view(torch.int32)
    half = base + (torch.randint(0, 2, base.shape, generator=g, dtype=torch.int32) << 15)
    return half.view(F32).contiguous(memory_format=LAST)


def _same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    view = {BF16: torch.int16, F32: torch.int32}[a.dtype]
    return a.dtype == b.dtype and a.shape == b.shape and torch.equal(a.view(view), b.view(view))


@pytest.fixture(params=["native", "torch"])
def mode(request, monkeypatch):
    """Each test runs with the kernels and with their PyTorch fallback."""
    if request.param == "torch":
        monkeypatch.setattr(native, "_library", None)
    elif native.library() is None:
        pytest.skip(_unavailable())
    return request.param


def _unavailable() -> str:
    allowed, why = capability.native_kernels()
    return f"no native kernels here: {why or 'the build failed'}"


needs_compiler = pytest.mark.skipif(
    not capability.native_kernels()[0] or shutil.which(capability.c_compiler()) is None,
    reason=_unavailable(),
)


@needs_compiler
def test_kernels_build_where_a_compiler_exists():
    assert native.library() is not None


@needs_compiler
def test_build_into_a_fresh_cache_and_without_a_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("FLOWGRU_CACHE", str(tmp_path))
    built = native._build()
    assert built.is_file() and built.parent.parent == tmp_path / "native"
    assert native._build() == built  # found, not built again
    names = sorted(p.name for p in built.parent.iterdir())
    assert names == ["flowgru_native.sha256", "flowgru_native.so"]  # no partial file
    monkeypatch.setenv("FLOWGRU_CACHE", str(tmp_path / "other"))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr(native, "_library", native._UNSET)
    assert native.library() is None  # falls back: PyTorch ops give the same values
    x = [_map(2), _map(3, seed=1)]
    assert _same_bits(native.cat_to(x, BF16), torch.cat(x, 1).to(BF16))


@pytest.mark.parametrize("n,h,w", [(1, 7, 9), (2, 5, 3), (1, 320, 96)])
def test_cat_to(mode, n, h, w):
    maps = [_map(2, h, w, n), _map(3, h, w, n, seed=1), _ties(n, 3, h, w), _map(5, h, w, n, seed=2)]
    maps.append(_map(8, h, w, n, seed=3)[:, 2:5])  # a channel slice of a wider map
    out = native.cat_to(maps, BF16)
    assert _same_bits(out, torch.cat(maps, 1).to(BF16))
    assert out.is_contiguous(memory_format=LAST)
    f32 = native.cat_to(maps, F32)  # the copy alone
    assert _same_bits(f32, torch.cat(maps, 1))
    assert mode == "torch" or f32.is_contiguous(memory_format=LAST)
    wide = [*maps, _map(6, h, w, n, seed=4)]  # 22 channels: the kernel's path for over 16
    assert _same_bits(native.cat_to(wide, BF16), torch.cat(wide, 1).to(BF16))


def test_cat_to_special_values(mode):
    x = _map(3)
    x[0, 0, 0, :4] = torch.tensor([float("inf"), -float("inf"), 3.4e38, -0.0])
    x[0, 1, 0, 0] = 1e-40  # subnormal
    out, ref = native.cat_to([x, _map(2)], BF16), torch.cat([x, _map(2)], 1).to(BF16)
    assert _same_bits(out, ref)
    x[0, 2, 1, 1] = float("nan")
    for maps in ([x], [x, _map(14)]):  # up to 16 channels and over
        out = native.cat_to(maps, BF16)
        assert torch.equal(out.isnan(), torch.cat(maps, 1).to(BF16).isnan())
        assert torch.isnan(out[0, 2, 1, 1])
    words = x.view(torch.int32)  # float32 copies keep every bit: NaN payloads, signs, subnormals
    words[0, 2, 2, 2] = 0x7FA00001  # a signalling NaN with a payload
    words[0, 1, 2, 3] = -0x00400001  # 0xFFBFFFFF: a negative one
    assert _same_bits(native.cat_to([x, _map(2)], F32), torch.cat([x, _map(2)], 1))


@pytest.mark.parametrize("k", [0.4321, 0.5, 1 / 3, 0.999, -1.7])
def test_scaled_cat(mode, k):
    """x^t = [k · f_rgb, (1 − k) · f_flow] (the encoder), k a learned 0-dim float32."""
    k = torch.nn.Parameter(torch.tensor(k))
    maps = [_map(8, 6, 10, 2, BF16), _map(16, 6, 10, 2, BF16, seed=1)[:, 4:12]]
    with torch.no_grad():
        ref = torch.cat([k * maps[0], (1 - k) * maps[1]], dim=1)
        out = native.scaled_cat(maps, [k, 1 - k])
    assert _same_bits(out, ref) and out.is_contiguous(memory_format=LAST)
    out = native.scaled_cat(maps, [k, 1 - k])  # a gradient for k: through the PyTorch ops
    out.float().sum().backward()
    assert k.grad is not None and _same_bits(out.detach(), ref)


@pytest.mark.parametrize("n,h,w", [(1, 7, 9), (2, 4, 6), (1, 80, 240)])
def test_mul_to(mode, n, h, w):
    gates = torch.sigmoid(_map(16, h, w, n, BF16))
    reset, aligned = gates[:, 8:], _map(8, h, w, n, seed=4)  # a slice, as in the memory
    out = native.mul_to(reset, aligned, BF16)
    assert _same_bits(out, reset.float().mul_(aligned).to(BF16))
    assert out.is_contiguous(memory_format=LAST)


@pytest.mark.parametrize("n,h,w", [(1, 7, 9), (2, 4, 6), (1, 80, 240)])
def test_add_widen(mode, n, h, w):
    paths = _map(24, h, w, n, BF16)
    a, b = paths[:, 16:], _map(8, h, w, n, BF16, seed=6)
    assert _same_bits(native.add_widen(a, b), (a + b).float())


@pytest.mark.parametrize("n,h,w", [(1, 7, 9), (2, 4, 6), (1, 80, 240)])
def test_gru_update(mode, n, h, w):
    gates = torch.sigmoid(_map(16, h, w, n, BF16, seed=7))
    update = gates[:, :8]
    tanh = torch.tanh(_ties(n, 8, h, w))
    aligned = _map(8, h, w, n, seed=8)
    candidate = tanh.to(BF16)
    ref = (1 - update).float().mul_(aligned).add_((update * candidate).float())
    assert _same_bits(native.gru_update(update, tanh, aligned), ref)
    # float32 gates (no bf16 rounding): the PyTorch chain in float32
    u32 = update.float()
    ref32 = (1 - u32) * aligned + u32 * tanh
    assert torch.equal(native.gru_update(u32, tanh, aligned), ref32)


@needs_compiler
def test_a_tampered_or_shared_cache_is_never_loaded(tmp_path, monkeypatch):
    """The cached library is loaded only when its bytes match the digest its build recorded
    and it and its folder are this user's alone; otherwise it is rebuilt, and a folder others
    may write is not built into."""
    monkeypatch.setenv("FLOWGRU_CACHE", str(tmp_path))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    built = native._build()
    key = native._key()
    assert native._trusted(built, key)
    secret = tmp_path / "config" / "flowgru" / "native.key"
    assert secret.stat().st_mode & 0o777 == 0o600 and len(secret.read_bytes()) == 32
    original = built.read_bytes()
    built.write_bytes(original + b"\0")  # another library under the same name
    assert not native._trusted(built, key)
    rebuilt = native._build()
    assert rebuilt == built and rebuilt.read_bytes() == original  # rebuilt in place
    built.with_name(native.DIGEST).write_text(f"{key} {'0' * 64}\n")  # a forged record
    assert not native._trusted(built, key)
    assert native._build() == built and native._trusted(built, key)
    # a review's case: a cache unpacked from elsewhere whose record holds the library's plain
    # SHA-256 (self-attesting) is not this user's build
    digest = hashlib.sha256(built.read_bytes()).hexdigest()
    built.with_name(native.DIGEST).write_text(f"{key} {digest}\n")
    assert not native._trusted(built, key)
    assert native._build() == built and native._trusted(built, key)
    # the same cache, signed by another user's secret: not trusted either
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "other_user"))
    assert not native._trusted(built, key)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    assert native._trusted(built, key)
    built.parent.chmod(0o777)  # a folder anyone may write: not trusted, not built into
    try:
        assert not native._trusted(built, key)
        elsewhere = native._build()
        assert elsewhere.parent != built.parent and elsewhere.is_file()
        shutil.rmtree(elsewhere.parent)
    finally:
        built.parent.chmod(0o700)


@needs_compiler
def test_without_a_private_secret_nothing_cached_is_loaded(tmp_path, monkeypatch):
    """A secret readable by others (or none that can be kept) signs nothing: each process
    builds its own library in a private temporary folder."""
    monkeypatch.setenv("FLOWGRU_CACHE", str(tmp_path))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    built = native._build()
    secret = tmp_path / "config" / "flowgru" / "native.key"
    secret.chmod(0o644)
    try:
        assert not native._trusted(built, native._key())
        elsewhere = native._build()
        assert elsewhere.parent != built.parent and elsewhere.is_file()
        assert not elsewhere.with_name(native.DIGEST).exists()
        shutil.rmtree(elsewhere.parent)
    finally:
        secret.chmod(0o600)


@needs_compiler
def test_a_build_for_one_process_leaves_nothing_behind(tmp_path, monkeypatch):
    """Without a private secret the library is built into a temporary folder of its own; once
    loaded, that folder is gone (every process would otherwise leave one in /tmp)."""
    monkeypatch.setenv("FLOWGRU_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    native._build()  # the signing secret exists now; make it public, so it signs nothing
    (tmp_path / "config" / "flowgru" / "native.key").chmod(0o644)
    monkeypatch.setattr(native, "_library", native._UNSET)
    lib = native.library()
    assert lib is not None and hasattr(lib, "flowgru_gru_update")
    assert list(temp.iterdir()) == []


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_results_do_not_depend_on_threads(threads):
    if native.library() is None:
        pytest.skip(_unavailable())
    before = torch.get_num_threads()
    maps = [_map(2, 64, 48), _map(3, 64, 48, seed=1)]
    ref = torch.cat(maps, 1).to(BF16)
    try:
        torch.set_num_threads(threads)
        assert _same_bits(native.cat_to(maps, BF16), ref)
    finally:
        torch.set_num_threads(before)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch.jit.trace
def test_falls_back_where_inputs_do_not_fit(mode):
    nchw = torch.randn(1, 3, 5, 6)  # not channels-last
    other = _map(2, 5, 6)
    assert _same_bits(native.cat_to([other, nchw], BF16), torch.cat([other, nchw], 1).to(BF16))
    x = _map(3).requires_grad_()
    out = native.cat_to([x, _map(2)], BF16)
    out.float().sum().backward()  # through the PyTorch ops
    assert torch.equal(x.grad, torch.ones_like(x))
    traced = torch.jit.trace(lambda a, b: native.cat_to([a, b], BF16), (_map(3), _map(2)))
    y = [_map(3, seed=9), _map(2, seed=10)]
    assert _same_bits(traced(*y), torch.cat(y, 1).to(BF16))  # the trace recorded torch ops


def test_the_fused_copy_takes_the_kernels(monkeypatch):
    """Every map a bf16 inference step after the first hands the kernels fits them (no silent
    fallback to the PyTorch ops)."""
    from flowgru.fast.fuse import fusion_available
    from flowgru.fast.network import inference_copy
    from flowgru.model import FlowGRU, ModelConfig

    if native.library() is None:
        pytest.skip(_unavailable())
    if not fusion_available(torch.device("cpu")):
        pytest.skip("no fused bf16 copy on this CPU (flowgru.fast.capability.bf16_fusion)")
    seen = []
    fits = native._fits
    monkeypatch.setattr(native, "_fits", lambda maps: seen.append(fits(maps)) or seen[-1])
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=0.25)).eval().to(memory_format=LAST)
    fast = inference_copy(model, BF16)
    frame = torch.rand(1, 3, 64, 96).contiguous(memory_format=LAST)
    flow = torch.randn(1, 2, 64, 96).contiguous(memory_format=LAST)
    with torch.inference_mode(), torch.autocast("cpu", BF16):
        _, state, _ = fast.step(frame, None, None, None)
        fast.step(frame, frame.flip(-1), flow, state)
    # 5 kernels a step; the first step's zero flow and state are NCHW (PyTorch ops there)
    assert len(seen) == 10 and all(s is not None for s in seen[5:])


def test_maps_off_the_cpu_never_build_the_library(monkeypatch):
    """A CUDA (here: meta) run takes the PyTorch ops without compiling anything."""

    def no_build():
        raise AssertionError("the library was asked for")

    monkeypatch.setattr(native, "library", no_build)
    a = torch.empty(1, 2, 4, 5, device="meta").contiguous(memory_format=LAST)
    assert native._fits([(a, F32)]) is None
    assert native.cat_to([a, a], BF16).device.type == "meta"
