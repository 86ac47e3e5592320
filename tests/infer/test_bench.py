"""``flowgru bench`` on a tiny setting: every requested row is timed and written."""

from __future__ import annotations

import json

from flowgru.cli import main


def test_bench_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["bench", "--size", "48x32", "--width", "0.125,0.25", "--frames", "2", "--warmup", "1"]
    assert main([*argv, "--flow-size", "48x32", "--device", "cpu", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    rows = [(r["width"], r["precision"], r["channels_last"]) for r in data["network"]]
    assert rows == [
        (0.125, "fp32", True),
        (0.125, "bf16", True),
        (0.25, "fp32", True),
        (0.25, "bf16", True),
    ]
    assert all(r["ms_per_frame"] > 0 and r["size"] == [48, 32] for r in data["network"])
    assert data["network"][0]["params"] < data["network"][2]["params"]
    assert data["flow"][0]["method"] == "dis" and data["flow"][0]["ms_per_frame"] > 0
    assert "width 0.25" in capsys.readouterr().out
    assert main(["bench", "--precision", "fp16"]) == 1
