"""The layering and size rules of docs/architecture.md, checked on the source.

Each package sits in a layer; a module may import (at the top or inside a function) only from
its own layer or below, and packages of one layer form no cycle. ``model/`` is the reference
network: it imports nothing of the fast path. No module is over 500 lines and no function over
80, except the argparse tables (``register``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "flowgru"

LAYERS = [
    # file formats, errors, numbers, output safety: used by everything
    {"errors", "numbers", "arrays", "atomic", "size", "choices", "budget", "safeload",
     "process", "io", "viz", "outputs", "folder_lock", "yamlfile", "__version__"},
    {"ops", "data"},  # differentiable image ops; datasets, synthetic drives
    {"flow"},  # optical flow of the datasets' sequences
    {"model", "losses"},  # the reference network and its losses
    {"tfimport", "fast"},  # the release's checkpoints; the inference copy and the CPU's kernels
    {"weights"},  # loading weights: safetensors, .pt, TF checkpoints
    {"engine", "evaluate", "stabilize", "train"},
    {"apps"},  # predict, demo, bench, export
    {"commands", "cli", "__main__", "__init__"},
]  # fmt: skip
LAYER = {name: i for i, names in enumerate(LAYERS) for name in names}
ARGPARSE_TABLES = {"register"}


def _modules() -> list[Path]:
    return sorted(p for p in SRC.rglob("*.py") if "__pycache__" not in p.parts)


def _package(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return parts[0]


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, top-level flowgru name) of every flowgru import in ``path``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            parts = node.module.split(".")
            if parts[0] != "flowgru":
                continue
            if len(parts) > 1:
                found.append((node.lineno, parts[1]))
            else:
                found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "flowgru" and len(parts) > 1:
                    found.append((node.lineno, parts[1]))
    return found


def test_every_package_has_a_layer():
    names = {_package(p) for p in _modules()}
    assert names - set(LAYER) == set()


def test_no_import_runs_up_a_layer():
    upward = []
    for path in _modules():
        me = _package(path)
        for line, target in _imports(path):
            if target != me and LAYER.get(target, -1) > LAYER[me]:
                upward.append(f"{path.relative_to(SRC)}:{line} ({me}) imports {target}")
    assert upward == []


def test_packages_of_one_layer_form_no_cycle():
    edges: dict[str, set[str]] = {}
    for path in _modules():
        me = _package(path)
        for _, target in _imports(path):
            if target != me and LAYER.get(target) == LAYER[me]:
                edges.setdefault(me, set()).add(target)
    cycles = [(a, b) for a, targets in edges.items() for b in targets if a in edges.get(b, ())]
    assert cycles == []


def test_the_model_imports_nothing_of_the_fast_path():
    offenders = [
        f"{path.name}:{line}"
        for path in (SRC / "model").glob("*.py")
        for line, target in _imports(path)
        if target in {"fast", "engine", "apps", "weights", "tfimport"}
    ]
    assert offenders == []


@pytest.mark.parametrize("limit", [500])
def test_no_module_is_over_500_lines(limit):
    long = [
        f"{p.relative_to(SRC)}: {n}"
        for p in _modules()
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > limit
    ]
    assert long == []


def test_no_function_is_over_80_lines():
    long = []
    for path in _modules():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > 80 and node.name not in ARGPARSE_TABLES:
                    long.append(f"{path.relative_to(SRC)}:{node.lineno} {node.name} ({length})")
    assert long == []


def test_the_rules_catch_what_they_should(tmp_path):
    bad = tmp_path / "m.py"
    bad.write_text("def f():\n    from flowgru.apps import predict\n    import flowgru.fast.cat\n")
    assert _imports(bad) == [(2, "apps"), (3, "fast")]
