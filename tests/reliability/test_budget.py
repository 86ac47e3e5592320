"""Peak memory is estimated before allocating (``flowgru.budget``): a run that cannot fit
is refused in one line with the estimate and what is available."""

from __future__ import annotations

import pytest
import yaml
from reliability_helpers import snapshot

from flowgru import budget
from flowgru.cli import main

EIGHT_GIB = 8 << 30


def test_estimates_grow_with_size_width_and_batch():
    assert budget.predict_bytes(960, 320, 1.0) > budget.predict_bytes(960, 320, 0.25)
    assert budget.predict_bytes(16384, 16384, 0.125) > 50 << 30  # tens of GiB: no guess
    small = budget.train_bytes((320, 960), 4, 1, 1.0)
    assert budget.train_bytes((320, 960), 8, 1, 1.0) == 2 * small
    assert budget.train_bytes((320, 960), 4, 3, 1.0) == 3 * small


def test_predict_size_that_cannot_fit_is_refused_first(
    tmp_path, frames, tiny_checkpoint, capsys, monkeypatch
):
    monkeypatch.setattr(budget, "available_memory", lambda: EIGHT_GIB)
    before = snapshot(tmp_path)
    argv = ["predict", str(frames), "--out", str(tmp_path / "o"), "--quiet", "--device", "cpu"]
    argv += ["--checkpoint", str(tiny_checkpoint), "--size", "16383x10922"]  # the frames' 3:2
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--size 16383x10922" in err
    assert "GiB of memory, 8.0 GiB are available" in err and "smaller --size" in err
    assert snapshot(tmp_path) == before


def test_training_crop_that_cannot_fit_is_refused_first(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(budget, "available_memory", lambda: EIGHT_GIB)
    cfg = {
        "model": {"width": 0.125},
        "data": {"kind": "toy", "crop": [8192, 8192], "clip_length": 2, "chunk_size": 2},
        "train": {"batch_size": 4, "max_steps": 1, "progress": False, "device": "cpu"},
    }
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    before = snapshot(tmp_path)
    assert main(["train", "--config", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "r")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "data.crop 8192x8192" in err and "4 clip(s)" in err
    assert "8.0 GiB are available" in err
    assert snapshot(tmp_path) == before


_MEASURE = """
import sys
from pathlib import Path
from flowgru.apps.bench import time_flow

def status(field):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024

time_flow((64, 48), "dis", {"preset": "medium"}, frames=1)  # the libraries warmed
Path("/proc/self/clear_refs").write_text("5")  # the peak RSS counts again from here
base = status("VmRSS")
w, h = int(sys.argv[1]), int(sys.argv[2])
time_flow((w, h), "dis", {"preset": "medium"}, frames=1)
print((status("VmHWM") - base) / (w * h))
"""


def test_flow_estimate_is_the_measured_peak_rounded_down():
    """bench's flow figure (DIS on a pair of synthetic pan frames) is at most the peak RSS it
    measures per pixel (a refusal is right) and not far under it (it was 32 B/px, about a
    quarter of the real 112: a size that could not fit passed, then OpenCV failed)."""
    import subprocess
    import sys
    from pathlib import Path

    if not Path("/proc/self/clear_refs").exists():
        pytest.skip("needs Linux's /proc/self/clear_refs to measure a peak RSS")
    out = subprocess.run(
        [sys.executable, "-c", _MEASURE, "1024", "1024"],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    measured = float(out.stdout.split()[-1])
    assert 0.8 * measured <= budget.FLOW_BYTES <= measured, measured


def test_an_allocation_that_fails_past_the_estimate_is_one_line(tmp_path, capsys, monkeypatch):
    import cv2

    import flowgru.apps.bench as bench

    def fail(*args, **kwargs):
        raise cv2.error(
            "OpenCV(5.1.0) /io/opencv/modules/core/src/alloc.cpp:73: error: (-4:Insufficient "
            "memory) Failed to allocate 40000000000 bytes in function 'OutOfMemoryError'\n"
        )

    monkeypatch.setattr(bench, "time_flow", fail)
    argv = ["bench", "--size", "64x32", "--width", "0.125", "--stream", "none", "--no-onnx"]
    argv += ["--backend", "eager", "--precision", "fp32", "--frames", "1", "--rounds", "1"]
    argv += ["--warmup", "0", "--flow-size", "64x48", "--json", str(tmp_path / "b.json")]
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines == [
        "flowgru bench: error: bench ran out of memory (OpenCV failed to allocate 37.3 GiB); "
        "the sizes asked (--size, --flow-size, --stream) need more than this process may "
        "allocate: give smaller ones"
    ], err
    assert not (tmp_path / "b.json").exists()


def test_a_process_memory_limit_counts_as_available(monkeypatch):
    """Under ``ulimit -v`` the host's free memory is not what the process may allocate."""
    import resource

    real = resource.getrlimit

    def limited(which):
        if which == resource.RLIMIT_AS:
            return (1 << 40, resource.RLIM_INFINITY)  # 1 TiB less what is mapped
        return real(which)

    monkeypatch.setattr(budget, "host_memory", lambda: 1 << 50)
    monkeypatch.setattr(resource, "getrlimit", limited)
    assert (1 << 40) - (64 << 30) < budget.available_memory() < 1 << 40


def test_a_refusal_shows_where_need_and_memory_differ():
    with pytest.raises(budget.ConfigError, match=r"needs about 7\.410 GiB .* 7\.390 GiB are av"):
        budget.check_fits(int(7.41 * 2**30), "x", "smaller", available=int(7.39 * 2**30))
