"""The OpenMP spin bound the commands set before torch loads (flowgru.process)."""

import subprocess
import sys

import pytest

from flowgru import process as omp


@pytest.fixture
def clean_env(monkeypatch):
    for name in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.delitem(sys.modules, "torch", raising=False)  # as before torch loads
    return monkeypatch


def test_sets_a_bounded_spin_count(clean_env):
    assert omp.bound_openmp_spinning() == str(omp.SPIN_COUNT)
    assert omp.workers_yield_soon()


@pytest.mark.parametrize(
    ("name", "value"), [("OMP_WAIT_POLICY", "ACTIVE"), ("GOMP_SPINCOUNT", "5")]
)
def test_a_users_setting_wins(clean_env, name, value):
    clean_env.setenv(name, value)
    omp.bound_openmp_spinning()
    assert omp.os.environ.get(name) == value
    if name == "OMP_WAIT_POLICY":
        assert "GOMP_SPINCOUNT" not in omp.os.environ
        assert not omp.workers_yield_soon()  # spinning for ever: no overlap by default


def test_nothing_is_set_once_torch_has_loaded(monkeypatch):
    for name in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY"):
        monkeypatch.delenv(name, raising=False)
    import torch  # noqa: F401  (the runtime has read the environment)

    assert omp.bound_openmp_spinning() is None


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({"OMP_WAIT_POLICY": "passive"}, True),
        ({"GOMP_SPINCOUNT": "100000"}, True),
        ({"GOMP_SPINCOUNT": "300000"}, False),
        ({"GOMP_SPINCOUNT": "infinity"}, False),
        ({}, False),
    ],
)
def test_workers_yield_soon(clean_env, env, expected):
    for name, value in env.items():
        clean_env.setenv(name, value)
    assert omp.workers_yield_soon() is expected


def test_the_predict_command_sets_it_before_torch_loads():
    code = (
        "import os, sys\n"
        "os.environ.pop('GOMP_SPINCOUNT', None); os.environ.pop('OMP_WAIT_POLICY', None)\n"
        "from flowgru.cli import main\n"
        "main(['predict', '/nonexistent/input', '--out', '/nonexistent/out', '--quiet'])\n"
        "assert os.environ['GOMP_SPINCOUNT'] == '10000'\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
