"""How an overlapped stream shares the CPU cores between the network and the side stages.

The overlapped stream (:func:`flowgru.engine.stream.stream`) decodes and computes flow in one
thread, runs the network in another and writes in a third. The network's torch threads and
the side threads compete for the cores. When the network is small (the bundled width-0.25
model) the stream is faster if the side stages get a core of their own: the network one torch
thread less, OpenCV (DIS flow) one thread. When the network is large (the full model) it
needs every core. Measured on 2 cores, 640×272, in alternating segments of one process: the
bundled model 21.5 against 20.0 fps, a width-0.5 model 13.9 against 15.0, the full model at
960×320 3.5 against 5.2. Which split wins depends on the model, the frame size, the machine
and its load, so :class:`CoreSplit` tries each on the stream's own frames, keeps the faster,
and tries again every ``EVERY_FRAMES`` frames.

OpenCV's thread count is never changed while a stage thread runs: ``cv2.setNumThreads`` while
another thread is inside DIS crashed the process (a segmentation fault in about one of three
1-second stress runs, AMD EPYC, AVX2, opencv-python-headless 5.1). The overlapped stream of a
bf16/int8 model therefore gives OpenCV the cores torch does not use (at least one) before its
stages start, keeps that count throughout, and restores it after they have joined
(:meth:`CoreSplit.start`, :meth:`CoreSplit.restore`); the trials change torch's threads only.
An fp32 stream keeps every thread count as it is (DIS on one thread cost it more than the
contention it saved: 28 against 16 ms a frame on AVX2).

The overlapped stream is not always the faster one: on a quiet 2-core AVX2 host the fp32
network's two OpenMP threads lost more to the flow and writer threads than the overlap won
(9.6 against 10.2 fps sequential, the bundled model at 640×272). So the trials also run the
stages *gated*, taking turns as the sequential stream does (frame t+1 is read only once frame
t is written), and the faster of the two is kept: the overlapped stream is then no slower than
the sequential one wherever the trials measure right.

It changes only the speed. A different torch thread count is tried only where the outputs are
the same bytes on any thread count (bf16 and int8, eager, on the CPU;
``tests/fast/test_fast_path.py``, which checks it on the machine it runs on: 1, 2 and 3
threads; fp32 differs in the last bits, so it is tried with its threads fixed, free or gated),
and the thread counts come back when the stream ends. ``--no-overlap``
(``stream(overlap=False)``) keeps the thread counts fixed throughout.
"""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import torch

from flowgru.fast import capability

WARM_FRAMES = 3  # frames before the first trial (start-up: allocations, first flows)
TRIAL_FRAMES = 8  # frames per trial; the first ``settle`` of each are the switch-over, not timed
ROUNDS = 2  # the splits are tried in turn this many times (A B A B): a change of load
#             on a shared machine then weighs on each alike
EVERY_FRAMES = 500  # the trials run again this many frames after a choice: the load changes
_OWNER = threading.Lock()  # the thread counts are the process's: one CoreSplit changes them


@dataclass(frozen=True)
class Split:
    """Threads of torch (the network) and of OpenCV (DIS flow in the read thread), and whether
    the stages take turns (``gated``: frame t+1 is read only once frame t is written, the
    sequential stream's order on the overlapped stream's threads)."""

    torch_threads: int
    cv_threads: int
    gated: bool = False

    @classmethod
    def current(cls) -> Split:
        return cls(torch.get_num_threads(), cv2.getNumThreads())

    def apply(self) -> None:
        if torch.get_num_threads() != self.torch_threads:
            torch.set_num_threads(self.torch_threads)
        if cv2.getNumThreads() != self.cv_threads:
            cv2.setNumThreads(self.cv_threads)


def thread_invariant(streamer) -> bool:
    """The streamer's outputs do not depend on the thread count (tested for these)."""
    return (
        streamer.device.type == "cpu"
        and streamer.precision in ("bf16", "int8")
        and streamer.backend_name == "eager"
    )


class CoreSplit:
    """Tries each of ``options`` in turn for ``trial`` frames, ``rounds`` times, after
    ``warm`` frames, then keeps the one whose frames followed each other fastest (median
    interval between finished frames: the stream's throughput, whichever stage limits it),
    and tries again ``every`` frames later. With a ``choice`` known from an earlier stream it
    starts with that and tries first after ``every`` frames. Call :meth:`before` before the
    network runs frame ``index``, :meth:`done` after it, :meth:`restore` at the end. While one
    CoreSplit changes the process's thread counts, others (streams run at the same time in
    other threads) leave them alone."""

    def __init__(
        self,
        options: list[Split],
        warm: int | None = None,
        trial: int | None = None,
        choice: Split | None = None,
        rounds: int | None = None,
        every: int | None = None,
        cv_threads: int | None = None,
        settle: int = 1,
    ) -> None:
        self.original = Split.current()
        wants = bool(options) or cv_threads is not None
        self.owner = wants and _OWNER.acquire(blocking=False)
        self.cv_threads = cv_threads  # OpenCV's, fixed for the whole stream (start())
        self.options = options if self.owner else []
        self.settle = max(1, settle)  # untimed frames at a trial's start: those in flight
        self.trial = max(self.settle + 1, TRIAL_FRAMES if trial is None else trial)
        self.trials = len(self.options) * max(1, ROUNDS if rounds is None else rounds)
        self.every = max(1, EVERY_FRAMES if every is None else every)
        self.choice = choice if self.owner else None  # kept from the last trials
        warm = WARM_FRAMES if warm is None else warm
        self._start = warm if self.choice is None else self.every  # of the next trials
        self.intervals: list[list[float]] = [[] for _ in self.options]
        self._last: float | None = None
        self.gate: Callable[[bool], None] | None = None  # the stream's: turns taken or not

    @classmethod
    def for_streamer(cls, streamer, choice: Split | None = None, **kwargs) -> CoreSplit:
        """On the CPU: the stages overlapped freely or taking turns (gated); where the outputs
        do not depend on the thread count also the network on one torch thread less, with
        OpenCV on the cores torch does not use (at least one) for the whole stream. Where
        they do (fp32), the thread counts stay as they are, OpenCV's included. Nothing is
        tried on CUDA or for a processor without a device (the stabiliser). An earlier
        ``choice`` (:func:`flowgru.engine.stream.chosen_split`) starts the stream, and the
        trials run only ``every`` frames in."""
        now = Split.current()
        device = getattr(streamer, "device", None)
        if device is None or device.type != "cpu":  # a CUDA network leaves the CPU as it is
            return cls([], **kwargs)
        n = now.torch_threads
        if not thread_invariant(streamer) or n < 2:  # the threads stay as they are
            options = [now, Split(n, now.cv_threads, gated=True)]
            return cls(options, choice=choice if choice in options else None, **kwargs)
        cv = max(1, capability.cpu_cores() - n)
        options = [Split(n, cv), Split(n - 1, cv), Split(n, cv, gated=True)]
        return cls(options, choice=choice if choice in options else None, cv_threads=cv, **kwargs)

    def start(self) -> None:
        """Before the stream's stages start: the turns of its first frames, and OpenCV's thread
        count for the whole stream (by the one CoreSplit that owns the thread counts; call
        :meth:`restore` after)."""
        first = self.choice or (self.options[0] if self.options and self._start == 0 else None)
        if self.gate is not None:
            self.gate(bool(first and first.gated))
        if self.cv_threads is None:
            return
        if self.owner and cv2.getNumThreads() != self.cv_threads:
            cv2.setNumThreads(self.cv_threads)

    def _trial(self, index: int) -> int | None:
        """The trial frame ``index`` runs in (counted from the present round of trials)."""
        offset = index - self._start
        return offset // self.trial if 0 <= offset < self.trials * self.trial else None

    def before(self, index: int) -> None:
        if not self.options:
            return
        if index == 0 and self.choice is not None:
            self._use(self.choice)
        offset = index - self._start
        if offset < 0 or offset % self.trial:
            return
        k = offset // self.trial
        if k == 0:
            self.intervals = [[] for _ in self.options]
        if k < self.trials:
            self._use(self.options[k % len(self.options)])
        elif k == self.trials:
            medians = [statistics.median(v) for v in self.intervals]
            self.choice = self.options[medians.index(min(medians))]
            self._use(self.choice)
            self._start = index + self.every

    def _use(self, option: Split) -> None:
        option.apply()
        if self.gate is not None:
            self.gate(option.gated)

    def done(self, index: int) -> None:
        now = time.perf_counter()
        k = self._trial(index)
        settled = (index - self._start) % self.trial >= self.settle
        if k is not None and self._last is not None and settled:
            self.intervals[k % len(self.options)].append(now - self._last)
        self._last = now

    def restore(self) -> None:
        """The thread counts as they were; call it after the stages' threads have joined."""
        if self.owner:
            self.original.apply()
            self.owner = False
            _OWNER.release()
