"""Fixtures for the data tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from data_helpers import shared_dir


@pytest.fixture
def snippet() -> Path:
    """The shared KITTI raw snippet; the test is skipped where it is absent."""
    root = shared_dir() / "data" / "kitti_raw_snippet"
    if not root.is_dir():
        pytest.skip(f"KITTI snippet not found at {root} (set FLOWGRU_SHARED to the shared folder)")
    return root
