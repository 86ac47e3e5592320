"""The rows and printed lines of ``flowgru bench``: each network case's figures against its conv
peak (what each is: :mod:`flowgru.apps.bench`), and a line per peak, flow and stream row."""

from __future__ import annotations

import sys
from typing import Any

from flowgru.apps.bench_peak import paired_efficiency, peak_key
from flowgru.apps.bench_rows import ms_stats


def report_peaks(peaks: dict[str, dict]) -> None:
    """The conv peak line: each precision's best call and median."""
    print(
        "  conv peak (largest conv of the full model, "
        f"{peaks['fp32']['conv']}): "
        + ", ".join(
            f"{p} {peak['tflops']:.3f} TFLOP/s (median {peak['tflops_median']:.3f})"
            for p, peak in peaks.items()
        )
    )


def report_network(cases, flops, size, results) -> None:
    """A row in ``results["network"]`` and a printed line per timed case."""
    for case in cases:
        row = network_row(case, flops[case.width], size, results)
        results["network"].append(row)
        _print_network_row(case, row, flops[case.width], results)


def network_row(case, flop: float, size, results: dict) -> dict[str, Any]:
    """One case's figures: its times, FLOP rate and efficiencies against its precision's conv
    peak in ``results["peak"]``, none for a case on another device than the peak's."""
    stats = ms_stats(case.samples)
    key = peak_key(case.precision, results["peak"])
    achieved = flop / (stats["ms_per_frame_median"] / 1000.0)
    # a row on another device than the peak's (onnxruntime's CPU rows of a CUDA bench)
    # has no efficiency: its FLOP rate is not a fraction of that peak
    device = getattr(case, "device", None) or results.get("device")
    provider = getattr(case, "provider", "pytorch")
    peak = results["peak"][key] if device == results.get("device") else None
    return {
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
        "efficiency_reference": f"{key} conv peak"
        if peak is not None
        else f"none: ran on {device} ({provider}), the peak is {results['device']}'s",
    }


def _print_network_row(case, row: dict, flop: float, results: dict) -> None:
    median = row["ms_per_frame_median"]
    achieved = flop / (median / 1000.0)
    if row["efficiency"] is None:  # not scored: another device than the peak's
        print(
            f"  width {case.width:g} {case.precision} {case.backend} on {row['device']} "
            f"({row['provider']}): {median:.1f} ms, "
            f"{achieved / 1e12:.3f} TFLOP/s (not scored against {results['device']}'s peak)"
        )
        return
    print(
        f"  width {case.width:g} ({case.params:,} params, {flop / 1e9:.1f} GFLOP) "
        f"{case.precision} {case.backend}: {median:.1f} ms, "
        f"{achieved / 1e12:.3f} TFLOP/s = {100 * row['efficiency']:.0f} % of "
        f"{peak_key(case.precision, results['peak'])} peak "
        f"({100 * row['efficiency_median']:.0f} % of its median, "
        f"{100 * row['efficiency_paired']:.0f} % of the calls beside each frame)"
    )
    sys.stdout.flush()


def report_flow(r: dict) -> None:
    """The line of a flow row."""
    w, h = r["size"]
    print(f"flow {r['method']} {w}x{h}: {r['ms_per_frame']:.1f} ms/frame")


def report_stream(r: dict) -> None:
    """The line of an end-to-end row: fps overlapped and sequential, ms and CPU ms per stage."""
    seq, ovl = r["sequential"], r["overlapped"]
    print(
        f"end to end {r['model']} @ {r['size'][0]}x{r['size'][1]}, {r['precision']}, "
        f"{r['frames']} frames: {ovl['fps_end_to_end']:.2f} fps overlapped, "
        f"{seq['fps_end_to_end']:.2f} fps sequential (network threads "
        f"{ovl['network_threads']} / {seq['network_threads']}); ms/frame "
        + ", ".join(f"{k} {v:.1f}" for k, v in ovl["ms_per_frame_stage"].items())
        + "; CPU ms/frame "
        + ", ".join(f"{k} {v:.1f}" for k, v in ovl["cpu_ms_per_frame"].items())
    )
