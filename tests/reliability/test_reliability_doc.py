"""docs/reliability.md names only tests that exist: every guarantee points at its proof."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_every_test_the_reliability_doc_names_exists():
    doc = (ROOT / "docs" / "reliability.md").read_text(encoding="utf-8")
    catalogue = (ROOT / "tests" / "test_bad_inputs.py").read_text(encoding="utf-8")
    named = re.findall(r"`([\w/.]+\.py)::(\w+)`", doc)
    assert len(named) >= 30
    for file, test in named:
        candidates = [ROOT / file, ROOT / "tests" / "reliability" / file, ROOT / "tests" / file]
        path = next((p for p in candidates if p.is_file()), candidates[0])
        assert path.is_file(), file
        assert re.search(rf"^def {test}\(", path.read_text(encoding="utf-8"), re.M), (file, test)
    cases = re.findall(r"`([peftmso]_\w+)`", doc)
    assert len(cases) >= 60
    for case in cases:
        assert re.search(rf"^def {case}\(t\)", catalogue, re.M), case
        assert re.search(rf"^        {case},$", catalogue, re.M), f"{case} not in CASES"
