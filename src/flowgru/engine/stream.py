"""Constant-memory streaming of whole sequences: ``stream(processor, job, sinks)``.

The one engine for every stream. A job's frames go one at a time through a per-frame
processor (:class:`FrameProcessor`: the model's :class:`~flowgru.engine.streamer.DepthStreamer`
(flow, network, resize back) or the stabiliser of :mod:`flowgru.stabilize.run`) into sinks
(``flowgru.engine.sinks``); the engine owns the sequence's shot-cut policy, the sinks' begin and
end, and the timings of each stage, which come back. With ``overlap`` (the CLI's default)
three stages run at once, joined by bounded queues: reading + flow of frame t+1 in one
thread while the network runs frame t in the caller's thread, and the sinks (PNG encoding,
video) in a third. OpenCV and torch release the
GIL, so the stages really overlap; the outputs are the same, byte for byte, as the sequential
path (the same functions run on the same data in the same order, and in bf16/int8 the
network's numbers do not depend on the thread count that ``flowgru.fast.cores`` picks).
"""

from __future__ import annotations

import contextlib
import itertools
import queue
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from flowgru.engine.streamer import StageTimes
from flowgru.errors import DataError
from flowgru.fast import capability
from flowgru.fast.cores import CoreSplit
from flowgru.process import workers_yield_soon


# -- sequences and sinks --------------------------------------------------------------------
@dataclass
class StreamJob:
    """One sequence to stream: frames (lazy) and where each frame's outputs go.

    ``frames`` is a callable returning a fresh iterator of H×W×3 uint8 RGB frames, or of
    ``(rgb, flow)`` pairs when the flow comes with them (a streamer built with ``flow=None``);
    ``rel_path(i)`` is the output path of frame ``i`` (0-based) relative to the output root,
    with ``.png`` (sinks swap the suffix); ``count`` the number of frames where known.
    """

    key: str
    frames: Callable[[], Iterable[np.ndarray]]
    rel_path: Callable[[int], Path]
    count: int | None = None
    fps: float | None = None
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class FrameResult:
    job: StreamJob
    index: int
    rgb: np.ndarray
    depth: np.ndarray

    @property
    def rel_path(self) -> Path:
        return self.job.rel_path(self.index)


class Sink(Protocol):
    def begin(self, job: StreamJob) -> None: ...

    def write(self, result: FrameResult) -> None: ...

    def end(self, job: StreamJob, completed: bool) -> None: ...


class FrameProcessor(Protocol):
    """What :func:`stream` runs: two stages per frame and the timings of both.

    ``prepare(rgb, flow)`` (stage 1: the frame's flow and whatever else needs the previous
    frame; in its own thread when overlapped) returns an object with the frame as read
    (``.rgb``); ``infer(prepared)`` (stage 2) returns the frame's H×W output map; ``reset(cuts)``
    starts a sequence with its shot-cut policy (or ``None``); ``times`` accumulates
    ``frames``, ``flow_s`` and ``network_s``."""

    times: StageTimes

    def reset(self, cuts: Any = None) -> None: ...

    def prepare(self, rgb: np.ndarray, flow: np.ndarray | None = None) -> Any: ...

    def infer(self, prepared: Any) -> np.ndarray: ...


_CHOSEN_SPLITS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def chosen_split(processor: FrameProcessor) -> Any:
    """The thread split an overlapped stream of ``processor`` chose (:mod:`flowgru.fast.cores`),
    with which its later streams start; ``None`` before one chose."""
    return _CHOSEN_SPLITS.get(processor)


def start_with_split(processor: FrameProcessor, split: Any) -> None:
    """Make ``processor``'s next overlapped streams start with ``split`` (benchmarks)."""
    if split is None:
        _CHOSEN_SPLITS.pop(processor, None)
    else:
        _CHOSEN_SPLITS[processor] = split


class _End:
    """Queue item: the stage before finished (``error`` set when it failed)."""

    def __init__(self, error: BaseException | None = None) -> None:
        self.error = error


class _Stage(threading.Thread):
    """A daemon thread that runs ``work(put)`` and ends its output queue with an ``_End``.

    ``put`` blocks while the (bounded) queue is full and raises ``_Stopped`` once ``stop`` is
    set, so a stuck consumer never leaves the thread hanging.
    """

    def __init__(self, name: str, work: Callable, out: queue.Queue, stop: threading.Event):
        super().__init__(name=name, daemon=True)
        self.work, self.out, self.stop = work, out, stop

    def put(self, item: Any) -> None:
        while True:
            if self.stop.is_set():
                raise _Stopped
            try:
                self.out.put(item, timeout=0.05)
                return
            except queue.Full:
                continue

    def run(self) -> None:
        error: BaseException | None = None
        try:
            self.work(self.put)
        except _Stopped:
            pass
        except BaseException as exc:  # handed to the consumer, raised there
            error = exc
        with contextlib.suppress(_Stopped):
            self.put(_End(error))


class _Stopped(Exception):
    pass


def _get(q: queue.Queue, *threads: threading.Thread) -> Any:
    """Next item of ``q``; waits in short slices so that KeyboardInterrupt gets through."""
    while True:
        try:
            return q.get(timeout=0.05)
        except queue.Empty:
            if not any(t.is_alive() for t in threads) and q.empty():
                return _End(RuntimeError("a streaming stage ended without a result"))


def _close(iterator: Any) -> None:
    close = getattr(iterator, "close", None)
    if close is not None:
        with contextlib.suppress(Exception):
            close()


def overlap_by_default() -> bool:
    """Overlap the stages unless they would fight spinning OpenMP workers for the cores: on
    when idle workers yield soon (``flowgru.process``: a bounded ``GOMP_SPINCOUNT``, which
    the CLI sets, or ``OMP_WAIT_POLICY=PASSIVE``) or when a core is left over beside torch's
    threads for the flow and writer threads."""
    if workers_yield_soon():
        return True
    return capability.cpu_cores() > torch.get_num_threads() + 1


def stream(
    streamer: FrameProcessor,
    job: StreamJob,
    sinks: Sequence[Sink] = (),
    progress: Any = None,
    on_frame: Callable[[int], None] | None = None,
    overlap: bool | None = None,
    queue_size: int = 2,
    cuts: Any = None,
) -> StageTimes:
    """Run one sequence through ``streamer`` (a :class:`FrameProcessor`, reset first) into
    ``sinks``.

    ``cuts``: the shot-cut policy (:class:`flowgru.engine.cuts.Cuts`), begun for ``job`` and
    handed to the processor, which resets its state at each cut; ``cuts.end()`` lists them.

    ``progress``: an object with ``update(n)`` (a tqdm bar); ``on_frame(i)`` is called after
    each frame is written (benchmarks hook memory probes there). Sinks see
    ``end(completed=False)`` when the stream fails or is interrupted, so they can discard
    partial files; frames before a failure are written, as on the sequential path. With
    ``overlap`` reading + flow, the network and the sinks run in three threads joined by
    queues of ``queue_size`` frames (constant memory); the outputs are the same as without.
    An overlapped CPU stream also tries its stages taking turns (as the sequential stream
    does, on the same threads) and, in bf16/int8, the network on one torch thread less, and
    keeps the fastest (:mod:`flowgru.fast.cores`); the outputs do not depend on it, and the
    thread counts are restored at the end.
    ``overlap=None``: :func:`overlap_by_default`.
    Returns the timings of this sequence (also accumulated in ``streamer.times``).
    """
    if cuts is not None:
        cuts.begin(job.key)
    streamer.reset(cuts)
    before = StageTimes(**vars(streamer.times))
    times = StageTimes()
    start = time.perf_counter()
    for sink in sinks:
        sink.begin(job)
    completed = False
    try:
        if overlap is None:
            overlap = overlap_by_default()
        run = _run_overlapped if overlap else _run_sequential
        index = run(streamer, job, sinks, times, progress, on_frame, max(1, queue_size))
        if index == 0:
            raise DataError(f"{job.key}: the input holds no frames")
        completed = True
    finally:
        for sink in sinks:
            sink.end(job, completed)
        streamer.reset()
    times.wall_s = time.perf_counter() - start
    times.frames = streamer.times.frames - before.frames
    times.flow_s = streamer.times.flow_s - before.flow_s
    times.network_s = streamer.times.network_s - before.network_s
    streamer.times.read_s += times.read_s
    streamer.times.write_s += times.write_s
    streamer.times.wall_s += times.wall_s
    return times


def _frame_and_flow(item: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """A job's frame item: an RGB frame, or an ``(rgb, flow)`` pair."""
    if isinstance(item, tuple):
        return item[0], item[1]
    return item, None


def _write(result: FrameResult, sinks, times: StageTimes, progress, on_frame) -> None:
    t0 = time.perf_counter()
    for sink in sinks:
        sink.write(result)
    times.write_s += time.perf_counter() - t0
    if progress is not None:
        progress.update(1)
    if on_frame is not None:
        on_frame(result.index + 1)


def _timed(
    frames: Iterator[Any], times: StageTimes, before: Callable[[int], None] | None = None
) -> Iterator[Any]:
    """The items of ``frames``, the time spent reading each added to ``times.read_s``;
    ``before(i)`` (untimed) runs before item ``i`` is read."""
    for index in itertools.count():
        if before is not None:
            before(index)
        t0 = time.perf_counter()
        try:
            item = next(frames)
        except StopIteration:
            return
        times.read_s += time.perf_counter() - t0
        yield item


def _run_sequential(streamer, job, sinks, times, progress, on_frame, queue_size) -> int:
    times.network_threads = torch.get_num_threads()
    frames: Iterator[np.ndarray] = iter(job.frames())
    index = 0
    try:
        for rgb in _timed(frames, times):
            prepared = streamer.prepare(*_frame_and_flow(rgb))
            depth = streamer.infer(prepared)
            _write(FrameResult(job, index, prepared.rgb, depth), sinks, times, progress, on_frame)
            del depth
            index += 1
    finally:
        _close(frames)
    return index


class _Gate:
    """Whether the overlapped stream's stages take turns (:class:`flowgru.fast.cores.Split`'s
    ``gated``): while gated, frame ``i`` is read only after frame ``i - 1`` was written, the
    order of the sequential stream."""

    def __init__(self) -> None:
        self._changed = threading.Condition()
        self.gated = False
        self.written = 0
        self.open = True

    def set(self, gated: bool) -> None:
        with self._changed:
            self.gated = gated
            self._changed.notify_all()

    def wrote(self) -> None:
        with self._changed:
            self.written += 1
            self._changed.notify_all()

    def close(self) -> None:
        """Let a waiting reader go (the stream ends)."""
        with self._changed:
            self.open = False
            self._changed.notify_all()

    def wait(self, index: int) -> None:
        with self._changed:
            self._changed.wait_for(lambda: not (self.open and self.gated and self.written < index))


class _Overlapped:
    """The three stages of an overlapped stream and what joins them (:func:`_run_overlapped`)."""

    def __init__(self, streamer, job, sinks, times, progress, on_frame, queue_size) -> None:
        self.streamer, self.job = streamer, job
        self.stop = threading.Event()
        self.writer_stop = threading.Event()  # set on interrupt: pending frames are not written
        self.prepared_q: queue.Queue = queue.Queue(maxsize=queue_size)
        self.results_q: queue.Queue = queue.Queue(maxsize=queue_size)
        self.writer_out: queue.Queue = queue.Queue()
        self.gate = _Gate()

        def read_and_flow(put: Callable[[Any], None]) -> None:
            frames: Iterator[np.ndarray] = iter(job.frames())
            try:
                for rgb in _timed(frames, times, before=self.gate.wait):
                    if self.stop.is_set():
                        return
                    put(streamer.prepare(*_frame_and_flow(rgb)))
                    if self.stop.is_set():
                        return
            finally:
                _close(frames)

        def write_all(put: Callable[[Any], None]) -> None:
            while True:
                item = _get(self.results_q, threading.main_thread())
                if isinstance(item, _End):
                    return
                try:
                    if not self.writer_stop.is_set():
                        _write(item, sinks, times, progress, on_frame)
                finally:
                    self.gate.wrote()

        self.producer = _Stage("flowgru-read-flow", read_and_flow, self.prepared_q, self.stop)
        self.writer = _Stage("flowgru-write", write_all, self.writer_out, threading.Event())

    def hand_over(self, result: FrameResult) -> bool:
        """Queue ``result`` for the writer; False when the writer stopped early (it failed)."""
        while self.writer.is_alive() and self.writer_out.empty():
            try:
                self.results_q.put(result, timeout=0.05)
                break
            except queue.Full:
                continue
        return self.writer_out.empty()

    def shut_down(self) -> _End | None:
        """Stop the reader, let the writer drain what the network finished; the writer's end."""
        self.stop.set()
        self.gate.close()
        while self.producer.is_alive():  # unblock a producer waiting on a full queue
            with contextlib.suppress(queue.Empty):
                self.prepared_q.get(timeout=0.05)
        self.producer.join()
        while self.writer.is_alive():
            try:
                self.results_q.put(_End(), timeout=0.05)
                break
            except queue.Full:
                continue
        self.writer.join()
        return self.writer_out.get_nowait() if not self.writer_out.empty() else None


def _run_overlapped(streamer, job, sinks, times, progress, on_frame, queue_size) -> int:
    run = _Overlapped(streamer, job, sinks, times, progress, on_frame, queue_size)
    # threads and turns: tried, the faster kept; a trial's first frames are those in flight
    split = CoreSplit.for_streamer(streamer, settle=queue_size + 1, choice=chosen_split(streamer))
    split.gate = run.gate.set
    split.start()  # OpenCV's threads, fixed before any stage runs OpenCV
    run.producer.start()
    run.writer.start()
    index = 0
    error: BaseException | None = None
    try:
        while True:
            item = _get(run.prepared_q, run.producer)
            if isinstance(item, _End):
                if item.error is not None:
                    raise item.error
                break
            split.before(index)
            depth = streamer.infer(item)
            result = FrameResult(job, index, item.rgb, depth)
            del item, depth
            if not run.hand_over(result):
                break
            del result
            split.done(index)
            index += 1
    except BaseException as exc:
        error = exc
        if not isinstance(exc, Exception):  # KeyboardInterrupt and the like: stop at once
            run.writer_stop.set()
        raise
    finally:
        times.network_threads = torch.get_num_threads()
        times.stages_gated = run.gate.gated
        if split.choice is not None:  # later streams start with it
            start_with_split(streamer, split.choice)
        ended = run.shut_down()
        split.restore()  # after the stages: no thread is inside OpenCV now
        if error is None and ended is not None and ended.error is not None:
            raise ended.error
    return index
