"""The docs and the source name no path outside the repository.

A user who clones the project has only the repository: the notes the project was designed from,
the maintainers' machines and their shared test-data folder are not part of it. So README.md,
docs/*.md and every file under src/ must cite the project's own docs (docs/release.md,
docs/contracts.md, docs/data.md "Test data", ...) instead of:

* the maintainers' shared folder (``../shared``, ``shared/data``, ``shared/splits``,
  ``shared/reference``, ``shared/paper``) or their working tree (``/work/``);
* the design notes kept outside the repository (``NOTES.md``, ``DESIGN.md``, ``METRICS.md``);
* someone's home directory (``/home/NAME``, ``/Users/NAME``, ``/root/``).

Not flagged, on purpose: ``~/.cache/flowgru`` (the user's own cache, a run-time default that
flowgru creates) and the ``$FLOWGRU_SHARED`` variable (where the user points the tests at data
they made themselves). Scanned: every file under src/ except build outputs that are not in the
repository (``__pycache__``, ``*.egg-info``, compiled ``.so``); for a ``.safetensors`` model
only its JSON header (the tensors are binary). tests/ may name the shared folder: its tests skip
where the data is absent.
"""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

OUTSIDE = re.compile(
    r"\.\./shared"
    r"|(?<![\w$])shared/(?:data|splits|reference|paper)\b"
    r"|/work/"
    r"|\b(?:NOTES|DESIGN|METRICS)\.md\b"
    r"|(?<![\w.~])/(?:home|Users)/[A-Za-z0-9_.-]+"
    r"|(?<![\w.~])/root/"
)


def _text(path: Path) -> str:
    data = path.read_bytes()
    if path.suffix == ".safetensors":  # 8-byte little-endian header length, then JSON
        (length,) = struct.unpack("<Q", data[:8])
        return json.dumps(json.loads(data[8 : 8 + length]), ensure_ascii=False)
    return data.decode("utf-8", errors="replace")


def _files() -> list[Path]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    for path in sorted((ROOT / "src").rglob("*")):
        parts = path.relative_to(ROOT).parts
        if not path.is_file() or path.suffix in (".so", ".pyc"):
            continue
        if any(p == "__pycache__" or p.endswith(".egg-info") for p in parts):
            continue
        files.append(path)
    return files


def _hits(files: list[Path]) -> list[str]:
    hits = []
    for path in files:
        for number, line in enumerate(_text(path).splitlines(), 1):
            for match in OUTSIDE.finditer(line):
                hits.append(
                    f"{path.relative_to(ROOT)}:{number}: {match.group(0)!r} in {line.strip()}"
                )
    return hits


def test_the_pattern_catches_what_it_should():
    for text in (
        "see ../shared/data",
        "paper/NOTES.md",
        "DESIGN.md, File contracts",
        "the rules of METRICS.md",
        "/work/data_issue26",
        "in shared/splits",
        "/home/alice/data",
        "/Users/bob/x",
        "/root/.cache",
    ):
        assert OUTSIDE.search(text), text
    for text in (
        "~/.cache/flowgru",
        "$FLOWGRU_SHARED/data/kitti_raw_snippet",
        "docs/release.md",
        "the shared KITTI layout",
        "ROOT/DATE/DRIVE",
        "metrics.md",
        "a shared/ host",
    ):
        assert not OUTSIDE.search(text), text


def test_docs_and_source_name_no_outside_path():
    hits = _hits(_files())
    assert not hits, (
        "paths outside the repository (cite the project's docs instead):\n" + "\n".join(hits)
    )
