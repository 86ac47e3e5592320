"""The measurements behind ``flowgru bench``, run from one :class:`BenchOptions`.

All in one process, interleaved (every round times each setting once, so a change of load on a
shared machine hits all of them alike):

* ``peak``: a reference TFLOP/s of the model's own largest convolution (the full model at
  ``--size``), bf16 and fp32 (and int8, oneDNN's uint8 × int8 conv, with ``--precision
  int8``), channels-last, timed alone;
* ``network``: ms per frame of the streamer's network stage (frame to tensor, ``model.step``
  with the state carried, depth back to NumPy) for each width × precision × backend, on frames
  already at the model size; ``onnxruntime`` rows run the exported step graph (fp32, and int8
  with ``--int8``); ``efficiency`` = model FLOPs / median time / the peak of the row's
  precision (its best call over all rounds: the conservative figure), and
  ``efficiency_median`` the same against the peak conv's median call (one statistic for both:
  on a shared host the best call of a 20 ms conv is a lucky outlier a 200 ms step never gets);
  ``efficiency_paired`` pairs each timed frame with a burst of the peak conv run just before
  it (its best of 3 calls), so that both see the same load, and takes the median over frames
  of frame rate / burst rate (the frames are as fast with or without the burst before them);
* ``flow``: the backward-flow backend per frame;
* ``stream``: end to end, as ``flowgru predict VIDEO`` runs it (H.264 decoding, DIS flow,
  network, PNG + side-by-side video writing) over ``--stream-frames`` frames of a random-texture
  pan encoded first, sequential and overlapped in alternating segments; ``fps_end_to_end`` and
  ms per stage (with overlap the stages run at once: their sum exceeds the wall time), and the
  CPU ms per frame of this process and of the ffmpeg processes (decoding, x264 encoding) that
  the stage times do not see: their sum over the cores bounds the wall time from below.

Warm-up frames are not timed. Memory over long streams: ``benchmarks/bench_memory.py``.

Here: the options, their checks and the run (:func:`run_bench`). The measurements:
:mod:`~flowgru.apps.bench_rows` (network and flow rows, the models timed),
:mod:`~flowgru.apps.bench_peak` (the conv peak and the network rounds interleaved with it),
:mod:`~flowgru.apps.bench_stream` (end to end); the rows and printed lines:
:mod:`~flowgru.apps.bench_report`; FLOPs and the conv probe: :mod:`~flowgru.apps.perf`.
"""

from __future__ import annotations

import json
import math
import os
import platform
from dataclasses import dataclass
from typing import Any

from flowgru.apps.bench_peak import PROBE_BURST, measure_network, paired_efficiency
from flowgru.apps.bench_report import report_flow, report_network, report_peaks, report_stream
from flowgru.apps.bench_rows import (
    NetworkCase,
    bench_model,
    model_width,
    random_model,
    time_flow,
    time_network,
)
from flowgru.apps.bench_stream import synthetic_video_job, time_stream
from flowgru.choices import DEFAULT_X264_PRESET
from flowgru.model.config import MAX_WIDTH, MIN_WIDTH

# the names benchmarks/ and tests/engine import from here, under their former names
_model, _NetworkCase, _report_network = random_model, NetworkCase, report_network

__all__ = [
    "PROBE_BURST",
    "BenchOptions",
    "BenchPlan",
    "bench_model",
    "check_options",
    "paired_efficiency",
    "run_bench",
    "synthetic_video_job",
    "time_flow",
    "time_network",
    "time_stream",
]


@dataclass
class BenchOptions:
    """Every option of a bench run (the ``flowgru bench`` flags); lists are comma-separated
    text as given, parsed and checked by :func:`check_options`."""

    size: str = "960x320"  # WxH: the network rows' model size
    width: str = "1,0.5,0.25"  # channel multipliers timed (1: the full official model)
    variant: str = "official"  # the random models' variant (flowgru.model.config.VARIANTS)
    frames: int = 5  # timed frames per setting and round (>= 1)
    rounds: int = 2  # interleaved rounds (>= 1)
    warmup: int = 2  # untimed frames first (>= 0)
    precision: str = "auto,fp32"  # of PRECISION_CHOICES (auto: what predict picks here)
    backend: str = "eager,jit"  # of BACKENDS (PyTorch: eager, jit, compile)
    onnx: bool | None = None  # also onnxruntime rows (None: where installed, on the CPU)
    int8: bool = False  # also onnxruntime int8 rows (static QDQ)
    flow: str = "dis"  # the flow rows' backend (FLOW_METHODS)
    dis_preset: str = "medium"  # DIS's preset, flow rows and end-to-end runs (DIS_PRESETS)
    flow_size: str = "960x320,1242x375"  # WxH[,WxH]: frame sizes of the flow rows
    stream: str = "bundled@640x272"  # MODEL@WxH[,...] end-to-end runs; none: skip them
    stream_frames: int = 200  # frames per end-to-end run (>= 2)
    stream_segments: int = 4  # alternating sequential/overlapped segments (at least 1 used)
    stream_precision: str = "auto"  # precision of the end-to-end runs
    stream_video_preset: str = DEFAULT_X264_PRESET  # x264 preset of their side-by-side video
    stream_backend: str = "eager"  # backend of the end-to-end runs
    device: str = "auto"  # cpu | cuda | auto
    threads: int | None = None  # torch CPU threads (1-4096; None: torch's default)
    json: str | None = None  # FILE: the results written as JSON
    overwrite: bool = False  # --json may replace a file flowgru bench did not write


@dataclass(frozen=True)
class BenchPlan:
    """The options parsed: what a run measures."""

    size: tuple[int, int]
    widths: list[float]
    precisions: list[str]  # as asked (auto not resolved yet)
    backends: list[str]
    flow_sizes: list[tuple[int, int]]
    streams: list[tuple[str, tuple[int, int]]]  # (model, video size)


def check_options(o: BenchOptions) -> BenchPlan:
    """The options parsed, or a one-line ConfigError naming the flag that is wrong."""
    from flowgru.choices import BACKENDS, PRECISION_CHOICES
    from flowgru.errors import ConfigError
    from flowgru.size import parse_size

    size = parse_size(o.size, what="--size")
    if size is None:
        raise ConfigError("bench needs --size WxH")
    widths = _list(o.width, float, "--width")
    for w in widths:
        if not (math.isfinite(w) and MIN_WIDTH <= w <= MAX_WIDTH):
            raise ConfigError(
                f"--width: {w!r} is not a channel multiplier in [{MIN_WIDTH:g}, {MAX_WIDTH}]"
            )
    precisions = _list(o.precision, str, "--precision")
    for p in precisions:
        if p not in PRECISION_CHOICES:
            raise ConfigError(f"--precision: {p!r} is not one of {PRECISION_CHOICES}")
    backends = _list(o.backend, str, "--backend")
    for b in backends:
        if b not in BACKENDS:
            raise ConfigError(f"--backend: {b!r} is not one of {BACKENDS}")
    flow_sizes = [parse_size(s, what="--flow-size") for s in _list(o.flow_size, str, "--flow-size")]
    if o.flow != "dis" and o.dis_preset != "medium":  # as predict and flow refuse it
        raise ConfigError(f"--dis-preset is a DIS setting: --flow {o.flow} has none")
    if o.flow == "dis":  # before minutes of network timings, naming the flag
        from flowgru.errors import DataError
        from flowgru.flow.backends import check_dis_size

        for fw, fh in (s for s in flow_sizes if s):
            try:
                check_dis_size(fh, fw)
            except DataError as exc:
                raise ConfigError(f"--flow-size {fw}x{fh}: {exc}") from None
    streams = _parse_stream(o.stream)
    if o.frames < 1 or o.warmup < 0 or o.rounds < 1 or o.stream_frames < 2:
        raise ConfigError("--frames and --rounds must be >= 1, --warmup >= 0, --stream-frames >= 2")
    if o.threads is not None and not 1 <= o.threads <= 4096:
        raise ConfigError(f"--threads must be between 1 and 4096, got {o.threads}")
    if streams:  # the end-to-end runs' own options, before minutes of network timings
        if o.stream_precision not in PRECISION_CHOICES:
            raise ConfigError(
                f"--stream-precision: {o.stream_precision!r} is not one of {PRECISION_CHOICES}"
            )
        if o.stream_backend not in BACKENDS:
            raise ConfigError(f"--stream-backend: {o.stream_backend!r} is not one of {BACKENDS}")
        if not 1 <= o.stream_segments <= o.stream_frames:
            raise ConfigError(
                f"--stream-segments must be between 1 and --stream-frames ({o.stream_frames}): "
                f"each segment streams frames of its own, got {o.stream_segments}"
            )
    return BenchPlan(size, widths, precisions, backends, flow_sizes, streams)


def _list(text: str, kind, what: str) -> list:
    """``"a,b"`` → [kind(a), kind(b)]; a ConfigError naming ``what`` when bad or empty."""
    from flowgru.errors import ConfigError

    try:
        values = [kind(t) for t in str(text).replace(" ", "").split(",") if t]
    except ValueError:
        raise ConfigError(f"{what}: bad list {text!r}") from None
    if not values:
        raise ConfigError(f"{what} is empty")
    return values


def _parse_stream(text: str) -> list[tuple[str, tuple[int, int]]]:
    from flowgru.errors import ConfigError
    from flowgru.size import parse_size

    if str(text).strip().lower() in ("", "none", "off"):
        return []
    specs = []
    for item in _list(text, str, "--stream"):
        model, _, size = item.rpartition("@")
        parsed = parse_size(size, what="--stream") if model else None
        if parsed is None:
            raise ConfigError(f"--stream: {item!r} is not MODEL@WxH (e.g. bundled@640x272)")
        if model != "bundled" and model_width(model) is None:
            from flowgru.weights import load_model

            load_model(model)  # refused now, not after minutes of network timings
        specs.append((model, parsed))
    return specs


def _check_memory(size, widths, flow_sizes, streams) -> None:
    """Every size bench will run, against the memory available now, before any timing
    (:mod:`flowgru.budget`: lower bounds, so a refusal is right)."""
    from flowgru import budget

    for w in widths:
        budget.check_fits(
            budget.predict_bytes(*size, max(w, 1.0)),  # the full model's peak conv runs too
            f"bench at --size {size[0]}x{size[1]}",
            "give a smaller --size",
        )
    for fw, fh in [s for s in flow_sizes if s] + [s for _, s in streams]:
        budget.check_fits(
            budget.flow_bytes(fw, fh), f"bench's flow at {fw}x{fh}", "give a smaller size"
        )


def _host(device=None) -> dict[str, Any]:
    from flowgru.fast import capability

    info = capability.describe(device)
    info["load_average"] = (
        [round(v, 2) for v in os.getloadavg()] if hasattr(os, "getloadavg") else None
    )
    info["omp_wait_policy"] = os.environ.get("OMP_WAIT_POLICY")
    info["gomp_spincount"] = os.environ.get("GOMP_SPINCOUNT")
    return info


def run_bench(o: BenchOptions) -> dict[str, Any]:
    """Every measurement of ``flowgru bench`` (module docstring). Prints a line per row and
    returns (and with ``o.json`` writes) the results."""
    import torch

    from flowgru.atomic import write_text
    from flowgru.engine.streamer import resolve_device_with_reason

    plan = check_options(o)
    _check_memory(plan.size, plan.widths, plan.flow_sizes, plan.streams)
    if o.threads:
        torch.set_num_threads(o.threads)
    device, device_reason = resolve_device_with_reason(o.device)
    if device_reason != "requested":
        print(f"device {device_reason}")  # what auto chose, and why
    onnx = _onnx_rows(o.onnx, device)
    results: dict[str, Any] = {
        "device": str(device),
        "device_reason": device_reason,
        "device_name": torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "host": _host(device),
        # the network rows and the conv peak run with TF32 off: "fp32" is IEEE fp32 there
        # on every GPU; the stream rows run as predict does (each row's "tf32")
        "tf32": False,
        "network": [],
        "flow": [],
    }
    precisions = _runnable_precisions(plan.precisions, device, results)
    cases, flops = measure_network(
        o, plan.size, plan.widths, precisions, plan.backends, device, onnx, results
    )
    report_peaks(results["peak"])
    report_network(cases, flops, plan.size, results)
    flow_params = {"preset": o.dis_preset} if o.flow == "dis" else {}
    for flow_size in plan.flow_sizes:
        results["flow"].append(time_flow(flow_size, o.flow, flow_params, frames=o.frames))
        report_flow(results["flow"][-1])
    _stream_rows(o, plan.streams, device, flow_params, results)
    if results["stream"]:
        results["fps_end_to_end"] = results["stream"][0]["fps_end_to_end"]
    results["host"]["load_average_end"] = [round(v, 2) for v in os.getloadavg()]
    if o.json:
        write_text(o.json, json.dumps(results, indent=2) + "\n")
    return results


def _onnx_rows(asked: bool | None, device) -> bool:
    """Whether onnxruntime rows run: as asked, else where it is installed and on the CPU."""
    if asked is not None:
        return asked
    try:
        import onnxruntime  # noqa: F401

        return device.type == "cpu"
    except ImportError:
        return False


def _runnable_precisions(precisions: list[str], device, results: dict) -> list[str]:
    """The requested precisions this machine runs (``auto`` resolved); each refused one is
    printed and kept in ``results["refused"]`` with its reason, and ``results["precision"]``
    says what ``auto`` picks here and why (:mod:`flowgru.fast.capability`)."""
    from flowgru.fast import capability

    choice = capability.choose_precision(device)
    results["precision"] = {"auto": choice.precision, "reason": choice.reason}
    print(f"precision auto -> {choice.precision}: {choice.reason}")
    runnable, results["refused"] = [], {}
    for p in precisions:
        p = choice.precision if p == "auto" else p
        refusal = capability.precision_refusal(p, device)
        if refusal is not None:
            results["refused"][p] = refusal
            print(f"  {p}: skipped, {refusal}")
        elif p not in runnable:
            runnable.append(p)
    return runnable


def _stream_rows(o: BenchOptions, streams, device, flow_params, results) -> None:
    """End-to-end runs, as ``flowgru predict VIDEO`` streams."""
    results["stream"] = []
    for model_name, stream_size in streams:
        r = time_stream(
            model_name,
            stream_size,
            o.stream_frames,
            o.stream_precision,
            o.stream_backend,
            str(device),
            o.variant,
            flow_params,
            max(1, o.stream_segments),
            o.stream_video_preset,
        )
        results["stream"].append(r)
        report_stream(r)
