"""Metrics JSON, paper-style tables, per-frame CSV and the TDT plot."""

from __future__ import annotations

import csv
import io
import json

import pytest

from flowgru.evaluate.report import (
    PER_FRAME_COLUMNS,
    RESULT_KEYS,
    accuracy_table,
    cap_label,
    format_json,
    markdown_report,
    per_frame_csv,
    plot_tdt,
    result_dict,
    tdt_series,
    tdt_table,
    write_json,
    write_per_frame_csv,
)

CONTRACT = {
    "abs_rel",
    "sq_rel",
    "rmse",
    "rmse_log",
    "a1",
    "a2",
    "a3",
    "tdt",
    "tdt_lt1",
    "tdt_lt2",
    "tdt_lt3",
    "frames",
    "tdt_frames",
}
METRICS = {
    "abs_rel": 0.1171,
    "sq_rel": 0.7264,
    "rmse": 4.5371,
    "rmse_log": 0.1924,
    "a1": 0.8651,
    "a2": 0.9581,
    "a3": 0.9832,
    "tdt": 0.9404,
    "tdt_lt1": 0.8351,
    "tdt_lt2": 0.9512,
    "tdt_lt3": 0.9794,
    "frames": 697,
    "tdt_frames": 1000,
}


def test_result_keys_are_the_contract():
    assert set(RESULT_KEYS) == CONTRACT
    out = result_dict(METRICS, {"cap": 80.0, "min_depth": 1e-3})
    assert set(out) == CONTRACT | {"settings"}
    assert out["frames"] == 697 and out["settings"]["cap"] == 80.0


def test_missing_and_nan_values_become_null(tmp_path):
    out = result_dict({"abs_rel": float("nan"), "frames": 3}, {"x": float("inf")})
    assert set(out) == CONTRACT | {"settings"}
    assert out["abs_rel"] is None and out["tdt"] is None and out["tdt_frames"] == 0
    path = tmp_path / "m.json"
    write_json(path, out)
    loaded = json.loads(path.read_text())
    assert loaded == json.loads(format_json(out))
    assert loaded["settings"]["x"] is None
    assert not list(tmp_path.glob(".*part*"))  # atomic: no temporary left


@pytest.mark.parametrize(
    ("low", "cap", "label"), [(1e-3, 80, "0-80m"), (1.0, 50.0, "1-50m"), (0.5, 80, "0.5-80m")]
)
def test_cap_label(low, cap, label):
    assert cap_label(low, cap) == label


def test_accuracy_table_layout():
    result = result_dict(METRICS, {"cap": 80.0, "min_depth": 1e-3})
    lines = accuracy_table([("Ours", result)]).splitlines()
    header = "| Method | cap | Abs Rel | Sq Rel | RMSE | RMSE (log) | δ<1.25 | δ<1.25² | δ<1.25³ |"
    assert header in lines
    assert "| Ours | 0-80m | 0.117 | 0.726 | 4.537 | 0.192 | 0.865 | 0.958 | 0.983 |" in lines
    assert "lower is better" in lines[0] and "higher is better" in lines[0]


def test_tdt_table_layout():
    result = result_dict(METRICS, {})
    text = tdt_table([("Ours", result), ("Other", result_dict({}, {}))])
    lines = text.splitlines()
    assert "| Method | TDT | TDT<1 | TDT<2 | TDT<3 |" in lines
    assert "| Ours | 0.940 | 0.835 | 0.951 | 0.979 |" in lines
    assert "| Other | - | - | - | - |" in lines
    assert "TDT: lower is better" in text and "TDT<3: higher is better" in text


def test_markdown_report_has_both_tables():
    text = markdown_report(
        result_dict(METRICS, {"crop": "garg", "protocol": "paper", "tdt_flow": "dis"}), "FlowGRU"
    )
    assert text.count("| FlowGRU |") == 2
    assert "697 frames" in text and "flow dis" in text


ROWS = [
    {"sequence": "a/b/image_02", "frame": 0, "abs_rel": 0.1, "scale": 2.0},
    {"sequence": "a/b/image_02", "frame": 2, "abs_rel": 0.2, "tdt": 0.5, "tdt_lt1": 0.9},
    {"sequence": "a/b/image_02", "frame": 1, "tdt": 0.25},
    {"sequence": "c/d/image_03", "frame": 1, "tdt": float("nan")},
]


def test_per_frame_csv(tmp_path):
    path = tmp_path / "frames.csv"
    write_per_frame_csv(path, ROWS)
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    assert tuple(rows[0]) == PER_FRAME_COLUMNS
    assert PER_FRAME_COLUMNS[:3] == ("sequence", "frame", "abs_rel")
    assert rows[0]["abs_rel"] == "0.1" and rows[0]["tdt"] == ""
    assert rows[1]["tdt"] == "0.5" and rows[3]["tdt"] == ""
    assert per_frame_csv([]).strip() == ",".join(PER_FRAME_COLUMNS)


def test_tdt_series_sorted_per_sequence():
    assert tdt_series(ROWS) == {"a/b/image_02": ([1, 2], [0.25, 0.5])}


def test_plot_writes_png(tmp_path):
    path = tmp_path / "plots" / "tdt.png"
    assert plot_tdt(path, ROWS) == 1
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plot_tdt(tmp_path / "empty.png", []) == 0
    assert (tmp_path / "empty.png").is_file()
    assert not list(tmp_path.rglob(".*part*"))


def test_a_label_with_a_pipe_or_a_newline_stays_one_cell():
    from flowgru.evaluate.report import accuracy_table

    table = accuracy_table([("a\nb|c", {"abs_rel": 0.1, "settings": {}})])
    rows = [line for line in table.splitlines() if line.startswith("|")]
    assert len(rows) == 3  # header, rule, one row: the newline split nothing
    assert rows[2].startswith("| a b\\|c |")
    assert rows[2].count(" | ") == rows[0].count(" | ")  # as many cells as the header


def test_csv_text_cells_never_read_as_formulas():
    """A method or folder name starting with = + - @ (``=HYPERLINK(...)``) is written with a
    leading ' so a spreadsheet shows it as text (a review's note); numbers are untouched."""
    from flowgru.evaluate.report import comparison_csv

    rows = [{"sequence": '=HYPERLINK("x")', "frame": 3, "abs_rel": -0.5}]
    (row,) = csv.DictReader(io.StringIO(per_frame_csv(rows)))
    assert row["sequence"] == '\'=HYPERLINK("x")' and row["frame"] == "3"
    assert row["abs_rel"] == "-0.5"
    text = comparison_csv([("@SUM(A1)", {"abs_rel": 0.1}), ("ours", {"abs_rel": 0.2})])
    methods = [r[0] for r in csv.reader(io.StringIO(text)) if r and not r[0].startswith("#")]
    assert methods == ["method", "'@SUM(A1)", "ours"]
