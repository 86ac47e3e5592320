"""``flowgru demo`` end to end on a short drive: every output is there and consistent."""

import json

import imageio_ffmpeg

from flowgru.cli import main


def test_demo_writes_video_plot_and_tables(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "6", "--seed", "777"]) == 0
    printed = capsys.readouterr().out
    assert str(out / "demo.mp4") in printed
    reader = imageio_ffmpeg.read_frames(str(out / "demo.mp4"))
    meta = next(reader)
    assert sum(1 for _ in reader) == 6
    assert meta["size"] == (2 * 416, 2 * 128)  # 2×2 panels at the models' size
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"per-frame", "FlowGRU", "ground truth"}
    assert metrics["ground truth"]["abs_rel"] < 1e-2  # the reference row scores (almost) 0
    for row in metrics.values():
        assert row["frames"] == 6 and row["tdt_frames"] == 5
    assert "| FlowGRU |" in (out / "metrics.md").read_text()
    assert (out / "tdt.png").stat().st_size > 1000
    pngs = sorted((out / "pred" / "flowgru").rglob("*.png"))
    assert len(pngs) == 6


def test_demo_refuses_an_unknown_flow_before_any_work(tmp_path, capsys):
    """``--flow evil`` rendered the 60-frame drive (~30 s), then failed naming choices that
    included ``file``, which demo cannot use, and left ``--out/data`` behind."""
    import pytest

    out = tmp_path / "demo"
    for bad in ("evil", "file"):
        with pytest.raises(SystemExit) as exit_:
            main(["demo", "--out", str(out), "--flow", bad])
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert f"argument --flow: invalid choice: '{bad}'" in err
        choices = err.split("choose from", 1)[1]  # only what demo can use
        assert "dis" in choices and "farneback" in choices and "file" not in choices
        assert "Traceback" not in err
        assert not out.exists()
