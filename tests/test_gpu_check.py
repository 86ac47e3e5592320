"""``scripts/gpu_check.py`` on a machine without CUDA: the checks that need none pass, every
other one is a SKIP line saying why, the JSON holds them all, and the exit status is 0."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from flowgru.fast import capability

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "gpu_check.py"


@pytest.fixture
def gpu_check(monkeypatch):
    monkeypatch.setattr(capability, "cuda_devices", lambda: [])  # as on a CPU-only machine
    spec = importlib.util.spec_from_file_location("gpu_check", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_runs_clean_without_cuda_and_says_what_it_skipped(gpu_check, tmp_path, monkeypatch, capsys):
    out = tmp_path / "check.json"
    names = "env,meta_step,predict,syncs_update,torchrun"
    monkeypatch.setattr(sys, "argv", ["gpu_check.py", "--json", str(out), "--only", names])
    assert gpu_check.main() == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].startswith("INFO env: torch ")
    assert printed[1] == "PASS meta_step: the inference step reads nothing back (meta device)"
    skipped = [line for line in printed if line.startswith("SKIP")]
    assert [line.split(":")[0] for line in skipped] == [
        "SKIP predict",
        "SKIP syncs_update",
        "SKIP torchrun",
    ]
    assert all("needs CUDA (" in line for line in skipped)
    data = json.loads(out.read_text())
    assert data["counts"] == {"PASS": 1, "FAIL": 0, "SKIP": 3, "INFO": 1}
    assert [c["name"] for c in data["checks"]] == names.split(",")
    assert data["device"].startswith("none: ")


def test_a_failing_check_is_a_fail_line_and_exit_1(gpu_check, tmp_path, monkeypatch, capsys):
    def broken():
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(gpu_check, "check_meta_step", broken)
    out = tmp_path / "check.json"
    monkeypatch.setattr(sys, "argv", ["gpu_check.py", "--json", str(out), "--only", "meta_step"])
    assert gpu_check.main() == 1
    assert "FAIL meta_step: RuntimeError: boom" in capsys.readouterr().out
    assert json.loads(out.read_text())["counts"]["FAIL"] == 1
