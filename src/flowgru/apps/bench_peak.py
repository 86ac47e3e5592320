"""The conv peak of ``flowgru bench`` and the network rows timed beside it, interleaved round by
round: every round times the full model's largest convolution alone (:mod:`flowgru.apps.perf`)
in each peak precision, then each network row, every frame right after a burst of the probe
conv (``efficiency_paired``). What each figure is: :mod:`flowgru.apps.bench`."""

from __future__ import annotations

import statistics
from typing import TYPE_CHECKING

from flowgru.apps.bench_rows import NetworkCase, random_model

if TYPE_CHECKING:
    from flowgru.apps.bench import BenchOptions

PROBE_BURST = 3  # probe conv calls before each timed network frame (efficiency_paired)


def paired_efficiency(flops: float, frame_seconds, probe_rates) -> float:
    """Median over frames of a frame's FLOP rate (``flops`` in ``frame_seconds[i]``) over the
    probe conv's rate measured beside it (``probe_rates[i]``, FLOP/s): ``efficiency_paired``."""
    return statistics.median(
        (flops / seconds) / rate for seconds, rate in zip(frame_seconds, probe_rates, strict=True)
    )


def peak_key(precision: str, peaks) -> str:
    """The peak a network row is measured against: its own precision's, else fp32's."""
    return precision if precision in peaks else "fp32"


def network_cases(
    o: BenchOptions, size, widths, precisions, backends, device, onnx: bool
) -> list[NetworkCase]:
    """A case per width × precision × backend (and onnxruntime's, on the CPU, where ``onnx``),
    each run for ``o.warmup`` untimed frames."""
    cases = []
    for width in widths:
        for precision in precisions:
            for backend in backends:
                cases.append(
                    NetworkCase(
                        width,
                        o.variant,
                        precision,
                        backend,
                        size,
                        str(device),
                        o.warmup + o.frames,
                    )
                )
        if onnx:
            cases.append(NetworkCase(width, o.variant, "fp32", "onnxruntime", size, "cpu", 1))
            if o.int8:
                cases.append(
                    NetworkCase(width, o.variant, "int8", "onnxruntime-int8", size, "cpu", 1)
                )
    for case in cases:
        for _ in range(o.warmup):
            case.once()
    return cases


def measure_network(
    o: BenchOptions, size, widths, precisions, backends, device, onnx: bool, results: dict
):
    """The conv peak and the network rows, interleaved round by round. ``results`` gets the
    largest conv, each width's FLOPs and the peaks; returns the timed cases and the FLOPs."""
    import torch

    from flowgru.apps.perf import ConvProbe, largest_conv, model_flops

    # the reference: the full model's own largest conv, and every width's FLOPs
    reference = largest_conv(random_model(1.0, o.variant), *size)
    flops = {w: model_flops(random_model(w, o.variant), *size) for w in widths}
    results["largest_conv"] = reference.to_dict()
    results["flops"] = {f"{w:g}": f for w, f in flops.items()}
    # fp32's peak always (the reference of rows without their own), bf16's and int8's where
    # rows of theirs are timed: an emulated bf16 probe (AVX2) runs ~10x longer than fp32's
    peak_precisions = ["fp32"] + [p for p in ("bf16", "int8") if p in precisions]
    cases = network_cases(o, size, widths, precisions, backends, device, onnx)
    probes = {p: ConvProbe(reference, p, device) for p in peak_precisions}
    print(
        f"network, {size[0]}x{size[1]}, {device} ({torch.get_num_threads()} threads), "
        f"{o.rounds} interleaved rounds:"
    )
    peaks = _interleaved_rounds(o, reference, cases, probes, device)
    results["peak"] = {p: _peak_figures(runs, reference) for p, runs in peaks.items()}
    return cases, flops


def _interleaved_rounds(
    o: BenchOptions, reference, cases: list, probes: dict, device
) -> dict[str, list]:
    """``o.rounds`` rounds, each timing the probe conv of every peak precision
    (:func:`~flowgru.apps.perf.conv_peak`), then ``o.frames`` frames of each case, every frame
    right after a burst of its peak's probe conv. Returns each precision's conv peak runs."""
    from flowgru.apps.perf import conv_peak

    peaks: dict[str, list[dict]] = {p: [] for p in probes}
    for _ in range(o.rounds):
        for p, probe in probes.items():
            peaks[p].append(conv_peak(reference, p, device=device, probe=probe))
        for case in cases:
            probe = probes[peak_key(case.precision, probes)]
            for _ in range(o.frames):  # each frame right after a burst of the probe conv
                case.probe_rates.append(
                    reference.flops / min(probe.time_call() for _ in range(PROBE_BURST))
                )
                case.samples.append(case.once())
    return peaks


def _peak_figures(runs: list[dict], reference) -> dict:
    """One precision's peak over the rounds: its best call, the median of the rounds' medians,
    each round's best, and the conv it is."""
    return {
        "tflops": max(r["tflops"] for r in runs),
        "tflops_median": statistics.median(r["tflops_median"] for r in runs),
        "tflops_per_round": [r["tflops"] for r in runs],
        "conv": f"{reference.in_channels}->{reference.out_channels} {reference.kernel}x"
        f"{reference.kernel} on {reference.height}x{reference.width}, channels-last",
    }
