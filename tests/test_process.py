"""The one process-setup call (flowgru.process): the OpenMP spin bound, set before torch loads,
and freed memory kept; a user's own environment setting wins."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from flowgru import process

SPIN_VARS = ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")


@pytest.fixture
def clean_env(monkeypatch):
    for name in SPIN_VARS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.delitem(sys.modules, "torch", raising=False)  # as before torch loads
    monkeypatch.setattr(process, "_kept", False)  # no mallopt call in the test process
    return monkeypatch


def test_sets_the_bounded_spin_count(clean_env):
    setup = process.setup_process()
    assert setup == process.ProcessSetup("10000", False)
    assert os.environ["GOMP_SPINCOUNT"] == str(process.SPIN_COUNT) == "10000"


def test_without_openmp_the_spin_count_is_left_alone(clean_env):
    assert process.setup_process(openmp=False).openmp_spin_count is None
    assert "GOMP_SPINCOUNT" not in os.environ


@pytest.mark.parametrize(
    ("name", "value"), [("OMP_WAIT_POLICY", "ACTIVE"), ("GOMP_SPINCOUNT", "5")]
)
def test_a_users_setting_wins(clean_env, name, value):
    clean_env.setenv(name, value)
    process.setup_process()
    assert os.environ[name] == value
    if name == "OMP_WAIT_POLICY":
        assert "GOMP_SPINCOUNT" not in os.environ


def test_nothing_is_set_once_torch_has_loaded(monkeypatch):
    for name in SPIN_VARS:
        monkeypatch.delenv(name, raising=False)
    import torch  # noqa: F401  (the runtime has read the environment)

    assert process.bound_openmp_spinning() is None


def _run(code: str, **env) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in SPIN_VARS} | env
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)


def test_importing_it_loads_no_torch_and_the_memory_setting_reports_its_outcome():
    code = (
        "import sys\n"
        "from flowgru.process import setup_process\n"
        "assert 'torch' not in sys.modules\n"
        "print(setup_process().freed_memory_kept, setup_process().freed_memory_kept)\n"
    )
    declined = _run(code, FLOWGRU_KEEP_FREED_MEMORY="0")
    assert declined.returncode == 0, declined.stderr
    assert declined.stdout.split() == ["False", "False"]  # declined, and the same when asked again


@pytest.mark.parametrize(
    ("argv", "spin"),
    [
        (["predict", "/nonexistent/input", "--out", "/nonexistent/out", "--quiet"], "10000"),
        (["bench", "--precision", "fp16"], "10000"),
        (["train", "--config", "/nonexistent/config.yaml"], "10000"),
        (["demo", "--out", "/nonexistent/demo", "--frames", "1"], None),  # memory only
    ],
)
def test_each_command_sets_it_before_torch_loads(argv, spin):
    code = (
        "import os\n"
        "from flowgru.cli import main\n"
        f"assert main({argv!r}) != 0\n"  # refused after the setup, before any work
        "print(os.environ.get('GOMP_SPINCOUNT'))\n"
    )
    result = _run(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split()[-1] == str(spin)
