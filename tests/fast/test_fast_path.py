"""The fast default path of ``flowgru.engine.stream``: precision ``auto`` and its accuracy
cost, validation once per sequence, the jit backend, and the overlapped pipeline (the same
bytes as the sequential one, bounded look-ahead, clean shutdown on errors and interrupts)."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from flowgru.data.synthetic.frames import synthetic_frames
from flowgru.engine.sinks import DepthPngSink, NpySink
from flowgru.engine.stream import StreamJob, stream
from flowgru.engine.streamer import DepthStreamer, resolve_precision
from flowgru.errors import ConfigError, DataError
from flowgru.fast import capability
from flowgru.fast.int8 import int8_available
from flowgru.model import FlowGRU, ModelConfig
from flowgru.weights import load_model

CPU = torch.device("cpu")


def _tiny_model(seed: int = 0) -> FlowGRU:
    torch.manual_seed(seed)
    model = FlowGRU(ModelConfig(width=0.125, output_bias=8.0))
    with torch.no_grad():  # He init: the state and every layer matter
        for module in model.modules():
            if isinstance(module, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)):
                torch.nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
    return model.eval()


def _frames(count: int, width: int = 64, height: int = 40) -> list[np.ndarray]:
    return list(synthetic_frames(count, width, height, seed=1, speed=3.0))


def _job(frames, name: str = "x") -> StreamJob:
    return StreamJob(name, lambda: iter(frames), lambda i: Path("depth", f"{i:010d}.png"))


def _no_stage_threads() -> bool:
    return not [t for t in threading.enumerate() if t.name.startswith("flowgru-")]


# -- precision auto ------------------------------------------------------------------------
_BW = {"avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512dq"}


@pytest.mark.parametrize(
    ("flags", "cap", "expected"),
    [
        (_BW | {"amx_bf16", "amx_tile", "amx_int8"}, "", "bf16"),
        (_BW | {"avx512_bf16"}, "", "bf16"),
        (_BW | {"avx512_vnni"}, "", "fp32"),
        ({"avx2", "fma"}, "", "fp32"),
        (_BW | {"amx_bf16", "amx_tile", "amx_int8"}, "avx2", "fp32"),  # AMX emulating AVX2
        (_BW | {"amx_bf16", "amx_tile", "amx_int8"}, "avx512_core", "fp32"),
    ],
)
def test_precision_auto_follows_cpu_flags_and_the_isa_cap(monkeypatch, flags, cap, expected):
    monkeypatch.setattr(capability, "_cpuinfo", lambda: ("test CPU", frozenset(flags)))
    monkeypatch.setattr(capability, "_mkldnn_bf16", lambda: "avx512bw" in flags)
    monkeypatch.setattr(capability, "is_x86", lambda: True)
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA", raising=False)  # CI's emulation: not this test's
    monkeypatch.delenv("DNNL_MAX_CPU_ISA", raising=False)
    monkeypatch.setenv("FLOWGRU_CPU", cap)
    assert resolve_precision("auto", CPU) == expected
    assert resolve_precision("fp32", CPU) == "fp32" and resolve_precision("bf16", CPU) == "bf16"
    with pytest.raises(ConfigError):
        resolve_precision("fp16", CPU)


def test_precision_auto_on_this_machine_says_why():
    streamer = DepthStreamer(_tiny_model(), precision="auto")
    choice = capability.choose_precision(CPU)
    assert streamer.precision == choice.precision and streamer.channels_last
    assert streamer.precision_reason == choice.reason and choice.reason
    assert DepthStreamer(_tiny_model(), precision="fp32").precision_reason == "requested"


def test_bf16_abs_rel_within_one_percent_of_fp32_on_synthetic_drives():
    """The accuracy cost that lets ``auto`` pick bf16: the bundled model on two small
    synthetic drives (rendered here), Abs Rel (median-scaled, Garg crop) changes < 1 %."""
    from flowgru.data.synthetic import render
    from flowgru.data.synthetic.scene import build_scene
    from flowgru.evaluate.accuracy import frame_accuracy

    width, height, frames = 384, 128, 4
    cam = render.PinholeGrid(render.Intrinsics.kitti(width, height))
    drives = []
    for seed in (3, 4):
        scene = build_scene(seed, frames)
        hits = [render.cast_camera(scene, cam, f) for f in range(frames)]
        rgbs = [np.ascontiguousarray(render.shade(scene, cam, h)) for h in hits]
        gts = [np.where(np.isfinite(h["t"]), h["t"], 0.0).astype(np.float32) for h in hits]
        drives.append((rgbs, gts))
    abs_rel = {}
    for precision in ("fp32", "bf16"):
        streamer = DepthStreamer(load_model(None), precision=precision)
        values = []
        for rgbs, gts in drives:
            streamer.reset()
            for rgb, gt in zip(rgbs, gts):
                values.append(frame_accuracy(streamer(rgb), gt)["abs_rel"])
        abs_rel[precision] = float(np.mean(values))
    change = abs(abs_rel["bf16"] - abs_rel["fp32"]) / abs_rel["fp32"]
    assert abs_rel["fp32"] < 0.5  # a real prediction, so the comparison means something
    assert change < 0.01, abs_rel


# -- validation once per sequence, backends ------------------------------------------------
def test_inputs_checked_on_the_first_frame_of_each_sequence_only():
    streamer = DepthStreamer(_tiny_model())
    seen = []
    original = streamer.net.step

    def spy(*args, **kwargs):
        seen.append(streamer.net.check_inputs)
        return original(*args, **kwargs)

    streamer.net.step = spy
    for _ in range(2):
        stream(streamer, _job(_frames(3)), overlap=False)
    assert seen == [True, False, False, True, False, False]
    assert streamer.net.check_inputs is True  # restored


def test_jit_backend_matches_eager():
    frames = _frames(4)
    eager = DepthStreamer(_tiny_model(), precision="fp32")
    jit = DepthStreamer(_tiny_model(), precision="fp32", backend="jit")
    for rgb in frames:
        a, b = eager(rgb), jit(rgb)
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-4)
    assert len(jit._graphs) == 1
    with pytest.raises(ConfigError):
        DepthStreamer(_tiny_model(), backend="tensorrt")


# -- the overlapped pipeline ---------------------------------------------------------------
@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_overlapped_outputs_are_byte_identical_to_sequential(tmp_path, precision):
    frames = _frames(7, 50, 30)  # odd size: padding, resize to --size and back
    files = {}
    for overlap in (False, True):
        root = tmp_path / str(overlap)
        streamer = DepthStreamer(_tiny_model(), size=(48, 32), precision=precision)
        times = stream(streamer, _job(frames), [DepthPngSink(root), NpySink(root)], overlap=overlap)
        assert times.frames == 7 and times.wall_s > 0 and times.network_s > 0
        files[overlap] = {p.relative_to(root): p.read_bytes() for p in root.rglob("*.*")}
    assert len(files[True]) == 14
    assert files[True] == files[False]
    assert _no_stage_threads()


def test_overlapped_reads_ahead_a_bounded_number_of_frames():
    read, written, ahead = [0], [0], []

    def frames():
        for rgb in _frames(12, 32, 24):
            read[0] += 1
            ahead.append(read[0] - written[0])
            yield rgb

    def on_frame(i):
        written[0] = i

    streamer = DepthStreamer(_tiny_model())
    stream(streamer, _job_of(frames), on_frame=on_frame, overlap=True, queue_size=2)
    # queued (2) + one in the network + one with the writer (2 queued) + one being read
    assert max(ahead) <= 2 + 1 + 2 + 1 + 1
    assert written[0] == 12


def _job_of(frames_fn) -> StreamJob:
    return StreamJob("x", frames_fn, lambda i: Path("depth", f"{i:010d}.png"))


class _Recorder:
    def __init__(self, fail_at: int | None = None, exc: type[BaseException] = OSError):
        self.fail_at, self.exc = fail_at, exc
        self.written: list[int] = []
        self.ended: list[bool] = []

    def begin(self, job):
        pass

    def write(self, result):
        if result.index == self.fail_at:
            raise self.exc("disk full")
        self.written.append(result.index)

    def end(self, job, completed):
        self.ended.append(completed)


def test_overlapped_read_error_after_the_frames_before_it():
    def frames():
        yield from _frames(3, 32, 24)
        raise DataError("broken frame")

    sink = _Recorder()
    with pytest.raises(DataError, match="broken frame"):
        stream(DepthStreamer(_tiny_model()), _job_of(frames), [sink], overlap=True)
    assert sink.written == [0, 1, 2] and sink.ended == [False]
    assert _no_stage_threads()


def test_overlapped_sink_error_stops_the_stream():
    sink = _Recorder(fail_at=2)
    with pytest.raises(OSError, match="disk full"):
        stream(DepthStreamer(_tiny_model()), _job(_frames(10, 32, 24)), [sink], overlap=True)
    assert sink.written == [0, 1] and sink.ended == [False]
    assert _no_stage_threads()


@pytest.mark.parametrize("where", ["network", "read"])
def test_overlapped_keyboard_interrupt_shuts_down(where):
    streamer = DepthStreamer(_tiny_model())
    sink = _Recorder()

    def frames():
        for i, rgb in enumerate(_frames(10, 32, 24)):
            if where == "read" and i == 3:
                raise KeyboardInterrupt
            yield rgb

    if where == "network":
        original = streamer.infer

        def infer(prepared):
            if streamer.times.frames == 3:
                raise KeyboardInterrupt
            return original(prepared)

        streamer.infer = infer
    with pytest.raises(KeyboardInterrupt):
        stream(streamer, _job_of(frames), [sink], overlap=True)
    assert sink.ended == [False] and len(sink.written) <= 3
    assert _no_stage_threads()
    assert streamer.state is None  # reset for the next sequence


# -- the thread count ----------------------------------------------------------------------
@pytest.mark.parametrize("precision", ["bf16", "int8"])
def test_outputs_do_not_depend_on_the_thread_count(precision):
    """bf16 and int8 give the same bytes on 1, 2 or 3 threads: the overlapped stream may give
    the network a core less than the sequential one (``stream._CoreSplit``)."""
    if precision == "int8" and not int8_available(CPU):
        pytest.skip(capability.precision_refusal("int8", CPU))
    frames = _frames(4, 320, 128)  # large enough for the reductions to be split
    threads = torch.get_num_threads()
    model = load_model(None)
    depths = {}
    try:
        for count in (1, 2, 3):
            torch.set_num_threads(count)
            streamer = DepthStreamer(model, precision=precision)
            depths[count] = [streamer.step(f) for f in frames]
    finally:
        torch.set_num_threads(threads)
    for count in (2, 3):
        assert all(np.array_equal(a, b) for a, b in zip(depths[1], depths[count]))
