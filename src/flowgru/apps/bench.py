"""The measurements behind ``flowgru bench``.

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
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from flowgru.choices import DEFAULT_X264_PRESET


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


def _stats(samples: list[float]) -> dict[str, float]:
    return {
        "ms_per_frame": round(statistics.fmean(samples), 3),
        "ms_per_frame_median": round(statistics.median(samples), 3),
        "ms_per_frame_min": round(min(samples), 3),
    }


def _model(width: float, variant: str):
    import torch

    from flowgru.model import FlowGRU, ModelConfig

    torch.manual_seed(0)
    return FlowGRU(ModelConfig(variant=variant, width=width))


class _NetworkCase:
    """One network row: a streamer (or an onnxruntime session) and its prepared frames."""

    def __init__(self, width, variant, precision, backend, size, device, frames) -> None:
        from flowgru.data.synthetic.frames import synthetic_frames
        from flowgru.engine.streamer import DepthStreamer

        self.width, self.variant, self.backend = width, variant, backend
        model = _model(width, variant)
        self.params = sum(p.numel() for p in model.parameters())
        onnx = backend.startswith("onnxruntime")
        self.streamer = DepthStreamer(
            model,
            flow="dis",
            precision="fp32" if onnx else precision,
            device=device,
            backend="eager" if onnx else backend,
            tf32=False,  # IEEE fp32 (CUDA), as the fp32 conv peak it is scored against
        )
        self.precision = precision if onnx else self.streamer.precision
        self.device = str(self.streamer.device)  # where the row runs: onnxruntime's on the CPU
        self.provider = "pytorch"
        # the first frame (no flow) starts the sequence; later rounds cycle through the rest
        prepared = [self.streamer.prepare(f) for f in synthetic_frames(frames + 1, *size, seed=1)]
        self.first, self.prepared = prepared[0], prepared[1:]
        self.samples: list[float] = []
        self.probe_rates: list[float] = []  # FLOP/s of the probe conv just before each sample
        self.session = None
        self._i = 0
        if backend.startswith("onnxruntime"):
            self._onnx(model, size, int8=backend.endswith("int8"))

    def _onnx(self, model, size, int8: bool) -> None:
        import numpy as np

        from flowgru.apps.export import OUTPUT_NAMES, export_onnx, onnx_session, quantize_int8

        self.tmp = tempfile.TemporaryDirectory()
        path = Path(self.tmp.name, "step.onnx")
        export_onnx(model, path, width=size[0], height=size[1], check=False)
        if int8:
            path = quantize_int8(path, Path(self.tmp.name, "step.int8.onnx"))
        self.session = onnx_session(path)
        self.provider = self.session.get_providers()[0]  # CPUExecutionProvider
        w, h = size
        self.feed = {
            "frame": np.random.default_rng(0).random((1, 3, h, w), np.float32),
            "prev_frame": np.random.default_rng(1).random((1, 3, h, w), np.float32),
            "flow": np.zeros((1, 2, h, w), np.float32),
            "state": np.zeros(model.state_shape(1, h, w), np.float32),
        }
        self.outputs = OUTPUT_NAMES

    def once(self) -> float:
        t0 = time.perf_counter()
        if self.session is not None:
            _, state = self.session.run(self.outputs, self.feed)
            self.feed["state"] = state
        elif self._i == 0:
            self.streamer.infer(self.first)
        else:
            self.streamer.infer(self.prepared[(self._i - 1) % len(self.prepared)])
        self._i += 1
        return 1000.0 * (time.perf_counter() - t0)


def time_network(
    width: float,
    size: tuple[int, int],
    precision: str,
    frames: int = 5,
    warmup: int = 2,
    device: str = "cpu",
    variant: str = "official",
    backend: str = "eager",
) -> dict[str, Any]:
    """ms per frame of the streamer's network stage for a randomly initialised model."""
    case = _NetworkCase(width, variant, precision, backend, size, device, warmup + frames)
    for _ in range(warmup):
        case.once()
    samples = [case.once() for _ in range(frames)]
    return {
        "width": width,
        "variant": variant,
        "params": case.params,
        "precision": case.precision,
        "backend": backend,
        "channels_last": case.streamer.channels_last,
        "size": list(size),
        "frames": frames,
        **_stats(samples),
    }


def time_flow(
    size: tuple[int, int], method: str, params: dict, frames: int = 5, warmup: int = 1
) -> dict[str, Any]:
    from flowgru.data.synthetic.frames import synthetic_frames
    from flowgru.flow.backends import get_backend

    backend = get_backend(method, **params)
    samples, prev = [], None
    for i, rgb in enumerate(synthetic_frames(warmup + frames + 1, *size, seed=2)):
        if prev is not None:
            t0 = time.perf_counter()
            backend(prev, rgb)
            if i > warmup:
                samples.append(1000.0 * (time.perf_counter() - t0))
        prev = rgb
    return {
        "method": method,
        **params,
        "size": list(size),
        "frames": len(samples),
        "ms_per_frame": round(statistics.fmean(samples), 3),
        "ms_per_frame_median": round(statistics.median(samples), 3),
    }


def _width(model: str) -> float | None:
    try:
        return float(model)
    except ValueError:
        return None


def bench_model(name: str, variant: str = "official"):
    """The model a benchmark names: a width (``1``, ``0.25``: a seeded random model of that
    width), ``bundled`` (the default checkpoint), a bundled name, a weights file or a TF
    checkpoint."""
    from flowgru.model.checkpoint import load_model

    width = _width(name)
    if width is not None:
        return _model(width, variant)
    return load_model(None if name == "bundled" else name)


def _parse_stream(text: str) -> list[tuple[str, tuple[int, int]]]:
    from flowgru.errors import ConfigError
    from flowgru.size import parse_size

    if str(text).strip().lower() in ("", "none", "off"):
        return []
    specs = []
    for item in _list(text, str, "--stream"):
        model, _, size = item.rpartition("@")
        parsed = parse_size(size)
        if parsed is None or not model:
            raise ConfigError(f"--stream: {item!r} is not MODEL@WxH (e.g. bundled@640x272)")
        if model != "bundled" and _width(model) is None:
            from flowgru.model.checkpoint import resolve_checkpoint

            resolve_checkpoint(model)  # a checkpoint file, TF checkpoint or bundled name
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


def _cpu_seconds() -> tuple[float, float]:
    """CPU seconds (user + system) of this process and of its exited children (ffmpeg)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


def synthetic_video_job(folder: str | os.PathLike, width: int, height: int, frames: int, take: int):
    """A random-texture pan of ``frames`` frames encoded as ``folder/input.mp4`` (H.264, as a
    user's video is read) and its job, each run of which reads the first ``take`` frames."""
    from flowgru.data.synthetic.frames import synthetic_frames
    from flowgru.engine.jobs import discover_jobs
    from flowgru.engine.sinks import h264_writer

    video = Path(folder, "input.mp4")
    writer = h264_writer(video, width, height, 10.0, 8.0)
    for rgb in synthetic_frames(frames, width, height, seed=3):
        writer.send(rgb.tobytes())
    writer.close()
    (job,) = discover_jobs(video, ("image_02",))[1]
    return dataclasses.replace(job, frames=lambda: itertools.islice(iter(job.frames()), take))


def time_stream(
    model_name: str,
    size: tuple[int, int],
    frames: int,
    precision: str,
    backend: str,
    device: str,
    variant: str = "official",
    flow_params: dict | None = None,
    segments: int = 4,
    video_preset: str = DEFAULT_X264_PRESET,
) -> dict[str, Any]:
    """End to end as ``flowgru predict VIDEO --out DIR`` runs it: ``frames`` frames each
    sequential and overlapped, in ``segments`` alternating segments."""
    from flowgru.engine.sinks import DepthPngSink, VideoSink
    from flowgru.engine.stream import stream
    from flowgru.engine.streamer import DepthStreamer, StageTimes

    model = bench_model(model_name, variant)
    streamer = DepthStreamer(
        model,
        flow="dis",
        flow_params=flow_params or {"preset": "medium"},
        precision=precision,
        device=device,
        backend=backend,
    )
    result: dict[str, Any] = {
        "model": model_name,
        "width": model.config.width,
        "size": list(size),
        "frames": frames,
        "precision": streamer.precision,
        "backend": backend,
        "device": str(streamer.device),
        "tf32": streamer.tf32,
        "video_preset": video_preset,
    }
    with tempfile.TemporaryDirectory() as tmp:
        # sequential and overlapped alternate, segment by segment, so that a change of load
        # on a shared machine hits both alike; each segment is a sequence of its own
        per_segment = max(2, -(-frames // segments))
        segment = synthetic_video_job(tmp, size[0], size[1], frames, per_segment)
        totals = {False: StageTimes(), True: StageTimes()}
        cpu = {False: [0.0, 0.0], True: [0.0, 0.0]}  # seconds: this process, ffmpeg children
        for k in range(segments):
            for overlap in (False, True):
                out = Path(tmp, f"out_{overlap}_{k}")
                sinks = [DepthPngSink(out), VideoSink(out / "depth.mp4", preset=video_preset)]
                before = _cpu_seconds()
                totals[overlap].add(stream(streamer, segment, sinks, overlap=overlap))
                after = _cpu_seconds()  # ffmpeg (decode, encode) has exited: it is counted
                cpu[overlap] = [c + a - b for c, a, b in zip(cpu[overlap], after, before)]
                shutil.rmtree(out, ignore_errors=True)
        for overlap, times in totals.items():
            stages = {
                s: round(times.ms_per_frame(s), 3) for s in ("read", "flow", "network", "write")
            }
            result["overlapped" if overlap else "sequential"] = {
                "frames": times.frames,
                "fps_end_to_end": round(times.fps, 3),
                "ms_per_frame_wall": round(times.ms_per_frame("wall"), 3),
                "ms_per_frame_stage": stages,
                "network_threads": times.network_threads,  # overlapped: the kept core split
                "stages_gated": times.stages_gated,  # overlapped: the stages took turns
                "cpu_ms_per_frame": {
                    name: round(1000.0 * seconds / times.frames, 3)
                    for name, seconds in zip(("process", "ffmpeg"), cpu[overlap])
                },
            }
        result["segments"] = segments
    result["fps_end_to_end"] = result["overlapped"]["fps_end_to_end"]
    result["overlap_speedup"] = round(
        result["overlapped"]["fps_end_to_end"] / result["sequential"]["fps_end_to_end"], 3
    )
    return result


def _host(device=None) -> dict[str, Any]:
    from flowgru.fast import capability

    info = capability.describe(device)
    info["load_average"] = (
        [round(v, 2) for v in os.getloadavg()] if hasattr(os, "getloadavg") else None
    )
    info["omp_wait_policy"] = os.environ.get("OMP_WAIT_POLICY")
    info["gomp_spincount"] = os.environ.get("GOMP_SPINCOUNT")
    return info


def run_bench(args) -> dict[str, Any]:
    """Every measurement of ``flowgru bench``; ``args`` holds its flags (an argparse
    Namespace). Prints a line per row and returns (and with ``args.json`` writes) the results."""
    import torch

    from flowgru.atomic import write_text
    from flowgru.choices import BACKENDS, PRECISION_CHOICES
    from flowgru.engine.streamer import resolve_device_with_reason
    from flowgru.errors import ConfigError
    from flowgru.size import parse_size

    size = parse_size(args.size)
    if size is None:
        raise ConfigError("bench needs --size WxH")
    widths = _list(args.width, float, "--width")
    precisions = _list(args.precision, str, "--precision")
    for p in precisions:
        if p not in PRECISION_CHOICES:
            raise ConfigError(f"--precision: {p!r} is not one of {PRECISION_CHOICES}")
    backends = _list(args.backend, str, "--backend")
    for b in backends:
        if b not in BACKENDS:
            raise ConfigError(f"--backend: {b!r} is not one of {BACKENDS}")
    flow_sizes = [parse_size(s) for s in _list(args.flow_size, str, "--flow-size")]
    streams = _parse_stream(args.stream)
    if args.frames < 1 or args.warmup < 0 or args.rounds < 1 or args.stream_frames < 2:
        raise ConfigError("--frames and --rounds must be >= 1, --warmup >= 0, --stream-frames >= 2")
    if args.threads is not None and not 1 <= args.threads <= 4096:
        raise ConfigError(f"--threads must be between 1 and 4096, got {args.threads}")
    _check_memory(size, widths, flow_sizes, streams)
    if args.threads:
        torch.set_num_threads(args.threads)
    device, device_reason = resolve_device_with_reason(args.device)
    if device_reason != "requested":
        print(f"device {device_reason}")  # what auto chose, and why
    onnx = args.onnx
    if onnx is None:
        try:
            import onnxruntime  # noqa: F401

            onnx = device.type == "cpu"
        except ImportError:
            onnx = False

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

    precisions = _runnable_precisions(precisions, device, results)
    _network_rows(args, size, widths, precisions, backends, device, onnx, results)
    flow_params = {"preset": args.dis_preset} if args.flow == "dis" else {}
    for flow_size in flow_sizes:
        r = time_flow(flow_size, args.flow, flow_params, frames=args.frames)
        results["flow"].append(r)
        print(f"flow {args.flow} {flow_size[0]}x{flow_size[1]}: {r['ms_per_frame']:.1f} ms/frame")
    _stream_rows(args, streams, device, flow_params, results)
    if results["stream"]:
        results["fps_end_to_end"] = results["stream"][0]["fps_end_to_end"]
    results["host"]["load_average_end"] = [round(v, 2) for v in os.getloadavg()]
    if args.json:
        write_text(args.json, json.dumps(results, indent=2) + "\n")
    return results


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


PROBE_BURST = 3  # probe conv calls before each timed network frame (efficiency_paired)


def paired_efficiency(flops: float, frame_seconds, probe_rates) -> float:
    """Median over frames of a frame's FLOP rate (``flops`` in ``frame_seconds[i]``) over the
    probe conv's rate measured beside it (``probe_rates[i]``, FLOP/s): ``efficiency_paired``."""
    return statistics.median(
        (flops / seconds) / rate for seconds, rate in zip(frame_seconds, probe_rates, strict=True)
    )


def _peak_key(precision: str, peaks) -> str:
    """The peak a network row is measured against: its own precision's, else fp32's."""
    return precision if precision in peaks else "fp32"


def _network_rows(args, size, widths, precisions, backends, device, onnx, results) -> None:
    """The conv peak and the network rows, interleaved round by round."""
    import torch

    from flowgru.apps.perf import ConvProbe, conv_peak, largest_conv, model_flops

    # the reference: the full model's own largest conv, and every width's FLOPs
    reference = largest_conv(_model(1.0, args.variant), *size)
    flops = {w: model_flops(_model(w, args.variant), *size) for w in widths}
    results["largest_conv"] = reference.to_dict()
    results["flops"] = {f"{w:g}": f for w, f in flops.items()}
    # fp32's peak always (the reference of rows without their own), bf16's and int8's where
    # rows of theirs are timed: an emulated bf16 probe (AVX2) runs ~10x longer than fp32's
    peak_precisions = ["fp32"] + [p for p in ("bf16", "int8") if p in precisions]

    cases = []
    for width in widths:
        for precision in precisions:
            for backend in backends:
                cases.append(
                    _NetworkCase(
                        width,
                        args.variant,
                        precision,
                        backend,
                        size,
                        str(device),
                        args.warmup + args.frames,
                    )
                )
        if onnx:
            cases.append(_NetworkCase(width, args.variant, "fp32", "onnxruntime", size, "cpu", 1))
            if args.int8:
                cases.append(
                    _NetworkCase(width, args.variant, "int8", "onnxruntime-int8", size, "cpu", 1)
                )
    for case in cases:
        for _ in range(args.warmup):
            case.once()

    peaks: dict[str, list[dict]] = {p: [] for p in peak_precisions}
    probes = {p: ConvProbe(reference, p, device) for p in peak_precisions}
    print(
        f"network, {size[0]}x{size[1]}, {device} ({torch.get_num_threads()} threads), "
        f"{args.rounds} interleaved rounds:"
    )
    for _ in range(args.rounds):
        for p in peak_precisions:
            peaks[p].append(conv_peak(reference, p, device=device, probe=probes[p]))
        for case in cases:
            probe = probes[_peak_key(case.precision, probes)]
            for _ in range(args.frames):  # each frame right after a burst of the probe conv
                case.probe_rates.append(
                    reference.flops / min(probe.time_call() for _ in range(PROBE_BURST))
                )
                case.samples.append(case.once())
    results["peak"] = {}
    for p, runs in peaks.items():
        best = max(r["tflops"] for r in runs)
        results["peak"][p] = {
            "tflops": best,
            "tflops_median": statistics.median(r["tflops_median"] for r in runs),
            "tflops_per_round": [r["tflops"] for r in runs],
            "conv": f"{reference.in_channels}->{reference.out_channels} {reference.kernel}x"
            f"{reference.kernel} on {reference.height}x{reference.width}, channels-last",
        }
    print(
        "  conv peak (largest conv of the full model, "
        f"{results['peak']['fp32']['conv']}): "
        + ", ".join(
            f"{p} {results['peak'][p]['tflops']:.3f} TFLOP/s (median "
            f"{results['peak'][p]['tflops_median']:.3f})"
            for p in peak_precisions
        )
    )
    _report_network(cases, flops, size, results)


def _report_network(cases, flops, size, results) -> None:
    for case in cases:
        stats = _stats(case.samples)
        flop = flops[case.width]
        peak_key = _peak_key(case.precision, results["peak"])
        achieved = flop / (stats["ms_per_frame_median"] / 1000.0)
        # a row on another device than the peak's (onnxruntime's CPU rows of a CUDA bench)
        # has no efficiency: its FLOP rate is not a fraction of that peak
        device = getattr(case, "device", None) or results.get("device")
        provider = getattr(case, "provider", "pytorch")
        peak = results["peak"][peak_key] if device == results.get("device") else None
        row = {
            "width": case.width,
            "variant": case.variant,
            "params": case.params,
            "precision": case.precision,
            "backend": case.backend,
            "device": device,
            "provider": provider,
            "tf32": case.session is None and bool(getattr(case.streamer, "tf32", False)),
            "channels_last": case.session is None and case.streamer.channels_last,
            "size": list(size),
            "frames": len(case.samples),
            **stats,
            "gflop": round(flop / 1e9, 3),
            "tflops": round(achieved / 1e12, 4),
            "efficiency": None if peak is None else round(achieved / (peak["tflops"] * 1e12), 6),
            "efficiency_median": None
            if peak is None
            else round(achieved / (peak["tflops_median"] * 1e12), 6),
            "efficiency_paired": None
            if peak is None
            else round(  # each frame against the probe burst before it
                paired_efficiency(flop, [ms / 1000.0 for ms in case.samples], case.probe_rates),
                6,
            ),
            "efficiency_reference": f"{peak_key} conv peak"
            if peak is not None
            else f"none: ran on {device} ({provider}), the peak is {results['device']}'s",
        }
        results["network"].append(row)
        if peak is None:
            print(
                f"  width {case.width:g} {case.precision} {case.backend} on {device} "
                f"({provider}): {stats['ms_per_frame_median']:.1f} ms, "
                f"{achieved / 1e12:.3f} TFLOP/s (not scored against {results['device']}'s peak)"
            )
            continue
        print(
            f"  width {case.width:g} ({case.params:,} params, {flop / 1e9:.1f} GFLOP) "
            f"{case.precision} {case.backend}: {stats['ms_per_frame_median']:.1f} ms, "
            f"{achieved / 1e12:.3f} TFLOP/s = {100 * row['efficiency']:.0f} % of {peak_key} peak "
            f"({100 * row['efficiency_median']:.0f} % of its median, "
            f"{100 * row['efficiency_paired']:.0f} % of the calls beside each frame)"
        )
        sys.stdout.flush()


def _stream_rows(args, streams, device, flow_params, results) -> None:
    """End-to-end runs, as ``flowgru predict VIDEO`` streams."""
    results["stream"] = []
    for model_name, stream_size in streams:
        r = time_stream(
            model_name,
            stream_size,
            args.stream_frames,
            args.stream_precision,
            args.stream_backend,
            str(device),
            args.variant,
            flow_params,
            max(1, args.stream_segments),
            args.stream_video_preset,
        )
        results["stream"].append(r)
        seq, ovl = r["sequential"], r["overlapped"]
        print(
            f"end to end {model_name} @ {stream_size[0]}x{stream_size[1]}, {r['precision']}, "
            f"{args.stream_frames} frames: {ovl['fps_end_to_end']:.2f} fps overlapped, "
            f"{seq['fps_end_to_end']:.2f} fps sequential (network threads "
            f"{ovl['network_threads']} / {seq['network_threads']}); ms/frame "
            + ", ".join(f"{k} {v:.1f}" for k, v in ovl["ms_per_frame_stage"].items())
            + "; CPU ms/frame "
            + ", ".join(f"{k} {v:.1f}" for k, v in ovl["cpu_ms_per_frame"].items())
        )
