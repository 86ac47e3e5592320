"""The overlapped stream's split of the cores (flowgru.fast.cores): the faster split is kept,
the thread counts come back, and the outputs are the bytes of the sequential stream."""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import pytest
import torch

from flowgru.data.synthetic.frames import synthetic_frames
from flowgru.engine.sinks import DepthPngSink
from flowgru.engine.stream import StreamJob, chosen_split, stream
from flowgru.engine.streamer import DepthStreamer
from flowgru.fast import cores
from flowgru.fast.cores import CoreSplit, Split
from flowgru.weights import load_model


@pytest.fixture
def two_threads(monkeypatch):
    """A 2-core machine: torch on 2 threads and OpenCV on 2 for the test (a split needs 2),
    then as before."""
    monkeypatch.setattr(cores.capability, "cpu_cores", lambda: 2)
    before = Split.current()
    Split(2, 2).apply()
    yield
    before.apply()


def _run(split: CoreSplit, seconds: list[float], clock) -> None:
    """Frames whose network steps take ``seconds`` in turn, as the overlapped loop calls."""
    for index, dt in enumerate(seconds):
        split.before(index)
        clock.now += dt
        split.done(index)


class _Clock:
    now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.mark.parametrize(("slow", "kept"), [(1, 0), (0, 1)])
def test_the_faster_split_is_kept_and_the_threads_come_back(monkeypatch, two_threads, slow, kept):
    clock = _Clock()
    monkeypatch.setattr(cores.time, "perf_counter", clock)
    options = [Split(2, 2), Split(1, 1)]
    split = CoreSplit(options, warm=2, trial=3, rounds=2)
    seen = []
    monkeypatch.setattr(Split, "apply", lambda self: seen.append(self))
    # frames 0-1 warm; trials of 3 frames: 2-4 option 0, 5-7 option 1, 8-10 option 0,
    # 11-13 option 1; then the choice. The first frame of each trial spans the switch: a
    # spike there must not count
    step = [0.05] * 16
    for first in (2, 5, 8, 11):
        step[first] = 9.0
    slow_frames = {0: (3, 4, 9, 10), 1: (6, 7, 12, 13)}[slow]
    for i in slow_frames:
        step[i] = 0.08
    step[9] = 0.05 if slow == 0 else step[9]  # one fast frame in a slow trial: the median holds
    _run(split, step, clock)
    assert seen == [options[0], options[1], options[0], options[1], options[kept]]
    assert split.choice == options[kept]
    assert [len(v) for v in split.intervals] == [4, 4]
    split.restore()
    assert seen[-1] == split.original


def test_only_where_the_outputs_do_not_depend_on_threads(two_threads):
    model = load_model(None)
    bf16 = CoreSplit.for_streamer(DepthStreamer(model, precision="bf16"))
    assert bf16.options == [Split(2, 1), Split(1, 1), Split(2, 1, gated=True)]
    bf16.restore()
    fixed = [Split(2, 2), Split(2, 2, gated=True)]  # fp32 and jit: no thread count changes
    fp32 = CoreSplit.for_streamer(DepthStreamer(model, precision="fp32"))
    assert fp32.options == fixed
    fp32.restore()
    jit = CoreSplit.for_streamer(DepthStreamer(model, precision="bf16", backend="jit"))
    assert jit.options == fixed
    jit.restore()


def test_split_stream_gives_the_sequential_bytes(monkeypatch, tmp_path, two_threads):
    monkeypatch.setattr(cores, "WARM_FRAMES", 1)
    monkeypatch.setattr(cores, "TRIAL_FRAMES", 2)
    monkeypatch.setattr(cores, "ROUNDS", 1)  # 1 warm, 3 trials of 4 (3 settle): chosen at 13
    applied, cv_calls = [], []
    original_apply, set_cv = Split.apply, cv2.setNumThreads
    monkeypatch.setattr(Split, "apply", lambda self: (applied.append(self), original_apply(self)))

    def record_cv(n: int) -> None:  # which stage threads were alive when OpenCV's count changed
        cv_calls.append([t.name for t in threading.enumerate() if t.name.startswith("flowgru-")])
        set_cv(n)

    monkeypatch.setattr(cv2, "setNumThreads", record_cv)
    frames = list(synthetic_frames(14, 160, 64, seed=1, speed=2.0))
    job = StreamJob("x", lambda: iter(frames), lambda i: Path("depth", f"{i:010d}.png"))
    files = {}
    for overlap in (False, True):
        streamer = DepthStreamer(load_model(None), precision="bf16")
        root = tmp_path / str(overlap)
        times = stream(streamer, job, [DepthPngSink(root)], overlap=overlap)
        files[overlap] = {p.relative_to(root): p.read_bytes() for p in root.rglob("*.png")}
        assert times.network_threads in (1, 2)
        if overlap:
            options = (Split(2, 1), Split(1, 1), Split(2, 1, gated=True))
            assert chosen_split(streamer) in options  # for later streams
    assert Split(1, 1) in applied  # the stream ran frames on one torch thread
    assert len(files[True]) == 14 and files[True] == files[False]
    assert (torch.get_num_threads(), cv2.getNumThreads()) == (2, 2)  # restored
    # OpenCV's threads: set once before the stages started and restored after they joined,
    # never while a stage thread could be inside DIS (that crashed OpenCV)
    assert cv_calls == [[], []]


def test_a_later_stream_starts_with_the_streamers_choice(monkeypatch, two_threads):
    streamer = DepthStreamer(load_model(None), precision="bf16")
    split = CoreSplit.for_streamer(streamer, every=40, choice=Split(1, 1))
    assert split.choice == Split(1, 1)
    applied = []
    monkeypatch.setattr(Split, "apply", lambda self: applied.append(self))
    for index in range(40):
        split.before(index)
        split.done(index)
    split.restore()
    assert applied == [Split(1, 1), split.original]  # at frame 0; no trials before 40
    torch.set_num_threads(4)  # the threads changed since the choice: it is tried again
    try:
        again = CoreSplit.for_streamer(streamer)
        assert again.options == [Split(4, 1), Split(3, 1), Split(4, 1, gated=True)]
        again.restore()
    finally:
        torch.set_num_threads(2)


def test_one_split_at_a_time_changes_the_threads(two_threads):
    first = CoreSplit([Split(2, 2), Split(1, 1)], warm=0, trial=2)
    second = CoreSplit([Split(2, 2), Split(1, 1)], warm=0, trial=2)
    assert first.owner and not second.owner and second.options == []
    first.before(0)
    first.before(2)  # first's second trial: one thread
    second.before(2)
    second.restore()  # leaves first's split alone
    assert torch.get_num_threads() == 1
    first.restore()
    assert (torch.get_num_threads(), cv2.getNumThreads()) == (2, 2)
    third = CoreSplit([Split(2, 2), Split(1, 1)])
    assert third.owner  # free again
    third.restore()


def test_the_trials_run_again_later_and_may_change_the_choice(monkeypatch, two_threads):
    clock = _Clock()
    monkeypatch.setattr(cores.time, "perf_counter", clock)
    options = [Split(2, 2), Split(1, 1)]
    split = CoreSplit(options, warm=0, trial=3, rounds=1, every=10)
    seen = []
    monkeypatch.setattr(Split, "apply", lambda self: seen.append(self))
    # trials 0-2 (option 0) and 3-5 (option 1), choice at 6; again at 16: 16-18, 19-21, 22
    step = [0.05] * 24
    step[1] = step[2] = 0.09  # option 0 slow at first: option 1 kept
    step[20] = step[21] = 0.09  # option 1 slow later: option 0 kept
    _run(split, step, clock)
    assert seen == [options[0], options[1], options[1], options[0], options[1], options[0]]
    assert split.choice == options[0]
    split.restore()


def test_gated_stages_take_turns_and_give_the_same_bytes(monkeypatch, tmp_path, two_threads):
    """Gated, the overlapped stream reads frame i only after frame i - 1 is written (the
    sequential stream's order on its threads), and writes the sequential stream's bytes."""
    events: list[tuple[str, int]] = []
    gated = Split(2, 1, gated=True)
    monkeypatch.setattr(
        CoreSplit,
        "for_streamer",
        classmethod(lambda cls, s, **kw: cls([gated], warm=0, cv_threads=1, **kw)),
    )
    frames = list(synthetic_frames(6, 96, 64, seed=2, speed=3.0))

    def reading():
        for i, frame in enumerate(frames):
            events.append(("read", i))
            yield frame

    class Log(DepthPngSink):
        def write(self, result):
            super().write(result)
            events.append(("written", result.index))

    job = StreamJob("x", reading, lambda i: Path("depth", f"{i:010d}.png"))
    files = {}
    for overlap in (True, False):
        events.clear()
        streamer = DepthStreamer(load_model(None), precision="fp32")
        root = tmp_path / str(overlap)
        times = stream(streamer, job, [Log(root)], overlap=overlap)
        assert times.stages_gated is overlap  # reported (summary.json, bench)
        files[overlap] = {p.relative_to(root): p.read_bytes() for p in root.rglob("*.png")}
        order = {event: k for k, event in enumerate(events)}
        assert all(order[("read", i)] > order[("written", i - 1)] for i in range(1, 6)), events
    assert len(files[True]) == 6 and files[True] == files[False]
