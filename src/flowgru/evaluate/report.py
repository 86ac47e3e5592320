"""Evaluation outputs: the metrics JSON, paper-style Markdown tables, per-frame CSV, TDT plot.

All files are written atomically (``flowgru.atomic``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence

from flowgru.atomic import atomic_path, write_text
from flowgru.evaluate.accuracy import ACCURACY_KEYS
from flowgru.evaluate.temporal import TDT_KEYS

# The metrics JSON has exactly these keys, plus "settings".
RESULT_KEYS = (*ACCURACY_KEYS, *TDT_KEYS, "frames", "tdt_frames")
PER_FRAME_COLUMNS = ("sequence", "frame", *ACCURACY_KEYS, "scale", *TDT_KEYS)

ACCURACY_HEADERS = (
    "Method",
    "cap",
    "Abs Rel",
    "Sq Rel",
    "RMSE",
    "RMSE (log)",
    "δ<1.25",
    "δ<1.25²",
    "δ<1.25³",
)
TDT_HEADERS = ("Method", "TDT", "TDT<1", "TDT<2", "TDT<3")


def _clean(value):
    """JSON-safe value: NaN/Inf become None."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def result_dict(metrics: Mapping[str, object], settings: Mapping[str, object]) -> dict:
    """The metrics JSON object: every key of ``RESULT_KEYS`` (None where unavailable)."""
    out = {key: _clean(metrics.get(key)) for key in RESULT_KEYS}
    out["frames"] = int(metrics.get("frames") or 0)
    out["tdt_frames"] = int(metrics.get("tdt_frames") or 0)
    out["settings"] = {k: _clean(v) for k, v in settings.items()}
    return out


def format_json(result: Mapping[str, object]) -> str:
    return json.dumps(result, indent=2, ensure_ascii=False) + "\n"


def write_json(path: str | os.PathLike, result: Mapping[str, object]) -> None:
    write_text(path, format_json(result))


def cap_label(min_depth: float, cap: float) -> str:
    """The paper's cap column: ``0-80m`` for (1e-3, 80), ``1-50m`` for (1, 50)."""
    low = 0 if min_depth < 0.01 else min_depth
    return f"{low:g}-{cap:g}m"


def _fmt(value, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{float(value):.{digits}f}"


def _cell(text: object) -> str:
    """A table cell's text that stays one cell: ``|`` escaped, line breaks and other control
    characters as spaces (a ``--label`` may hold any of them)."""
    clean = "".join(" " if ord(c) < 32 or ord(c) == 127 else c for c in str(text))
    return clean.replace("|", "\\|")


def _table(headers: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(_cell(h) for h in headers) + " |"]
    lines.append("| " + " | ".join(["---"] + ["---:"] * (len(headers) - 1)) + " |")
    for row in rows:
        lines.append("| " + " | ".join(_cell(c) for c in row) + " |")
    return "\n".join(lines)


def accuracy_table(rows: Iterable[tuple[str, Mapping[str, object]]]) -> str:
    """Table II layout. ``rows``: ``(label, result)`` with result as from ``result_dict``."""
    body = []
    for label, result in rows:
        s = result.get("settings", {}) or {}
        cap = cap_label(float(s.get("min_depth", 1e-3)), float(s.get("cap", 80.0)))
        body.append([label, cap, *(_fmt(result.get(k)) for k in ACCURACY_KEYS)])
    return (
        "Depth accuracy (Table II): Abs Rel, Sq Rel, RMSE, RMSE (log): lower is better; "
        "δ<1.25, δ<1.25², δ<1.25³: higher is better.\n\n" + _table(ACCURACY_HEADERS, body)
    )


def tdt_table(rows: Iterable[tuple[str, Mapping[str, object]]]) -> str:
    """Table III layout: TDT (lower is better), TDT<1, TDT<2, TDT<3 (higher is better)."""
    body = [[label, *(_fmt(result.get(k)) for k in TDT_KEYS)] for label, result in rows]
    return (
        "Temporal consistency (Table III): TDT: lower is better; TDT<1, TDT<2, TDT<3: "
        "higher is better.\n\n" + _table(TDT_HEADERS, body)
    )


TAE_DESCRIPTIONS = {
    "flowgru": "protocol flowgru: pose reprojection of the TDT depths, mean over pairs",
    "vda": "protocol vda: Video Depth Anything's TAE x100, one scale and shift per clip, "
    "mean over clips",
}
OPW_DESCRIPTIONS = {
    "flowgru": "protocol flowgru: min-max normalised disparity, masked mean over pairs",
    "nvds": "protocol nvds: NVDS's OPW x10, sum over pairs / N frames, mean over videos",
}


def consistency_line(result: Mapping[str, object]) -> str:
    """One sentence naming TAE's and OPW's values, protocols, pair counts and OPW's flow."""
    s = result.get("settings", {}) or {}
    tae_p = result.get("tae_protocol") or s.get("tae_protocol") or "flowgru"
    opw_p = result.get("opw_protocol") or s.get("opw_protocol") or "flowgru"
    flow = result.get("opw_flow") or s.get("opw_flow") or s.get("tdt_flow")
    parts = []
    if result.get("tae") is not None:
        align = "" if tae_p == "vda" else f", alignment {s.get('align', 'median-frame')}"
        parts.append(
            f"TAE ({TAE_DESCRIPTIONS.get(str(tae_p), tae_p)}{align}): "
            f"{_fmt(result.get('tae'), 4)} over {result.get('tae_frames', 0)} pairs"
        )
    if result.get("opw") is not None:
        parts.append(
            f"OPW ({OPW_DESCRIPTIONS.get(str(opw_p), opw_p)}; flow {flow}): "
            f"{_fmt(result.get('opw'), 4)} over {result.get('opw_frames', 0)} pairs"
        )
    return "; ".join(parts) + ". Lower is better."


def _scaling_words(s: Mapping[str, object]) -> str:
    """How the predictions were scaled, in the report's one line: ``median scaling`` only for
    the per-frame median alignment (it read "median scaling, alignment none" for unscaled
    scores)."""
    align = s.get("align", "median-frame")
    if not s.get("median_scaling", True) or align == "none":
        return "no scaling (alignment none)"
    if align == "median-frame":
        return "median scaling per frame"
    return f"alignment {align}"


def markdown_report(result: Mapping[str, object], label: str = "Ours") -> str:
    """Both tables for one method, with a line naming the settings that produced them."""
    s = result.get("settings", {}) or {}
    flow = s.get("tdt_flow")
    note = (
        f"{result.get('frames', 0)} frames for accuracy (crop {s.get('crop')}, "
        f"{_scaling_words(s)}), "
        f"{result.get('tdt_frames', 0)} frames for TDT (protocol {s.get('protocol')}, "
        f"flow {flow})."
    )
    other = ""
    if result.get("tae") is not None or result.get("opw") is not None:
        other = consistency_line(result) + "\n"
    return (
        accuracy_table([(label, result)])
        + "\n\n"
        + tdt_table([(label, result)])
        + "\n\n"
        + note
        + "\n"
        + other
    )


def _text_cell(text: str) -> str:
    """A text cell a spreadsheet shows as text: one starting with ``=``, ``+``, ``-``, ``@``
    or a tab/return (a method name or a folder name such as ``=HYPERLINK(...)``) would be
    run as a formula, so it gets a leading ``'`` (OWASP's advice for CSV injection)."""
    return "'" + text if text[:1] in ("=", "+", "-", "@", "\t", "\r") else text


def per_frame_csv(rows: Iterable[Mapping[str, object]]) -> str:
    """CSV text with ``PER_FRAME_COLUMNS``; empty cells where a frame lacks a value."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(PER_FRAME_COLUMNS)
    for row in rows:
        cells = []
        for col in PER_FRAME_COLUMNS:
            value = row.get(col)
            if value is None or (isinstance(value, float) and not math.isfinite(value)):
                cells.append("")
            elif isinstance(value, float):
                cells.append(f"{value:.6g}")
            else:
                cells.append(str(value) if isinstance(value, int) else _text_cell(str(value)))
        writer.writerow(cells)
    return buf.getvalue()


def write_per_frame_csv(path: str | os.PathLike, rows: Iterable[Mapping[str, object]]) -> None:
    write_text(path, per_frame_csv(rows))


def tdt_series(rows: Iterable[Mapping[str, object]]) -> dict[str, tuple[list[int], list[float]]]:
    """Per sequence, the frames and TDT values of the rows that have a TDT (in frame order)."""
    series: dict[str, list[tuple[int, float]]] = {}
    for row in rows:
        value = row.get("tdt")
        if value is None or not math.isfinite(float(value)):
            continue
        series.setdefault(str(row["sequence"]), []).append((int(row["frame"]), float(value)))
    return {
        key: ([f for f, _ in sorted(pts)], [v for _, v in sorted(pts)])
        for key, pts in series.items()
    }


def plot_tdt(
    path: str | os.PathLike, rows: Iterable[Mapping[str, object]], label: str = "Ours"
) -> int:
    """TDT over time, one panel per sequence (the paper's Fig. 5); returns the panel count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = tdt_series(rows)
    n = max(len(series), 1)
    cols = min(n, 3)
    nrows = math.ceil(n / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(5 * cols, 3 * nrows), squeeze=False)
    try:
        flat = axes.ravel()
        if not series:
            flat[0].text(0.5, 0.5, "no frames with TDT", ha="center", va="center")
        for ax, (key, (frames, values)) in zip(flat, series.items(), strict=False):
            ax.plot(frames, values, label=label, linewidth=1.2)
            ax.set_title(key, fontsize=8)
            ax.set_xlabel("frame")
            ax.set_ylabel("TDT")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
        for ax in flat[len(series) or 1 :]:
            ax.set_visible(False)
        fig.tight_layout()
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=100)
    finally:
        plt.close(fig)
    return len(series)


# --------------------------------------------------------------------------- several methods
COMPARISON_KEYS = (*ACCURACY_KEYS, "tdt", "tae", "opw")
COMPARISON_HEADERS = (
    "Method",
    "Abs Rel",
    "Sq Rel",
    "RMSE",
    "RMSE (log)",
    "δ<1.25",
    "δ<1.25²",
    "δ<1.25³",
    "TDT",
    "TAE",
    "OPW",
)


def comparison_caption(results: Sequence[tuple[str, Mapping[str, object]]]) -> str:
    """What produced the table's numbers: the benchmark, alignment, crop, cap, protocols and
    the flow (from the first method; a setting that differs between methods is listed per
    method)."""

    def describe(result: Mapping[str, object]) -> dict[str, str]:
        s = result.get("settings", {}) or {}
        return {
            "benchmark": str(s.get("benchmark") or "none"),
            "alignment": str(s.get("align", "median-frame")),
            "crop": str(s.get("crop")),
            "depth": cap_label(float(s.get("min_depth", 1e-3)), float(s.get("cap", 80.0))),
            "TDT protocol": str(s.get("protocol")) if result.get("tdt") is not None else "-",
            "TAE protocol": str(result.get("tae_protocol") or "-"),
            "OPW protocol": str(result.get("opw_protocol") or "-"),
            "OPW flow": str(result.get("opw_flow") or "-"),
            "frames scored": str(result.get("frames", "-")),  # differ under --allow-missing
        }

    described = [(label, describe(r)) for label, r in results]
    first = described[0][1]
    parts = []
    for key, value in first.items():
        values = {d[key] for _, d in described}
        if len(values) == 1:
            parts.append(f"{key} {value}")
        else:
            parts.append(f"{key} " + ", ".join(f"{label}: {d[key]}" for label, d in described))
    return (
        "Depth accuracy and temporal consistency. Abs Rel, Sq Rel, RMSE, RMSE (log), TDT, "
        "TAE, OPW: lower is better; δ: higher is better. " + "; ".join(parts) + "."
    )


def comparison_markdown(results: Sequence[tuple[str, Mapping[str, object]]]) -> str:
    """One Markdown table of every method × metric, its caption above it."""
    body = [
        [label, *(_fmt(r.get(k), 4 if k in ("tae", "opw") else 3) for k in COMPARISON_KEYS)]
        for label, r in results
    ]
    return comparison_caption(results) + "\n\n" + _table(COMPARISON_HEADERS, body) + "\n"


def comparison_csv(results: Sequence[tuple[str, Mapping[str, object]]]) -> str:
    """The same table as CSV (full precision, empty cells where a metric was not computed),
    the caption as a first ``#`` comment line."""
    buf = io.StringIO()
    buf.write("# " + comparison_caption(results) + "\n")
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(("method", *COMPARISON_KEYS, "frames", "tae_frames", "opw_frames"))
    for label, r in results:
        cells = [_text_cell(label)]
        for key in (*COMPARISON_KEYS, "frames", "tae_frames", "opw_frames"):
            value = _clean(r.get(key))
            cells.append(
                "" if value is None else repr(value) if isinstance(value, float) else str(value)
            )
        writer.writerow(cells)
    return buf.getvalue()
