"""Split files of shared/splits, in all their formats."""

from __future__ import annotations

import pytest
from data_helpers import shared_dir

from flowgru.data.splits import SplitKey, read_split, split_keys
from flowgru.errors import DataError


@pytest.fixture
def splits():
    root = shared_dir() / "splits"
    if not root.is_dir():
        pytest.skip(f"split files not found at {root} (set FLOWGRU_SHARED to the shared folder)")
    return root


def test_real_split_counts(splits):
    mono = read_split(splits / "eigen_monodepth_style" / "test_files.txt")
    assert mono.format == "monodepth" and len(mono.entries) == 697 and len(mono.keys()) == 697
    train = read_split(splits / "flowgru_authors" / "eigen_train_video.txt")
    assert train.format == "train_video" and len(train.train_rows()) == 892
    assert train.train_rows()[1] == ("2011_09_26/2011_09_26_drive_0001_sync/image_03", 0)
    test = split_keys(splits / "flowgru_authors" / "eigen_test.txt")
    tmpr = split_keys(splits / "flowgru_authors" / "eigen_test_tmpr.txt")
    assert len(test) == 28 and len(tmpr) == 27 and tmpr <= test
    assert SplitKey("2011_09_26", "2011_09_26_drive_0002_sync", None, None) in test
    first = read_split(splits / "flowgru_authors" / "eigen_test_first_frame.txt")
    assert first.format == "image_paths" and len(first.keys()) == 675
    assert first.entries[0] == SplitKey("2011_09_26", "2011_09_26_drive_0002_sync", "image_02", 3)
    # every first-frame path lies in a test drive
    assert {(k.date, k.drive) for k in first.keys()} <= {(k.date, k.drive) for k in test}


def test_formats_from_text(tmp_path):
    path = tmp_path / "mono.txt"
    path.write_text(
        "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n\n2011_09_26/d_sync 12 r\n"
    )
    s = read_split(path)
    assert s.entries == [
        SplitKey("2011_09_26", "2011_09_26_drive_0002_sync", "image_02", 69),
        SplitKey("2011_09_26", "d_sync", "image_03", 12),
    ]
    assert s.contains("2011_09_26/d_sync/image_03", 12)
    assert not s.contains("2011_09_26/d_sync/image_02", 12)
    assert not s.contains("2011_09_26/d_sync/image_03", 13)
    drives = tmp_path / "drives.txt"
    drives.write_text("2011_09_26/d_sync/\n")
    assert read_split(drives).contains("2011_09_26/d_sync/image_03", 5)


def test_bad_split_lines(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text("2011_09_26/d_sync/image_02 0\n2011_09_26/d_sync 5 l\n")
    with pytest.raises(DataError, match=r"bad\.txt: line 2"):
        read_split(path)
    path.write_text("hello world again\n")
    with pytest.raises(DataError, match="bad.txt"):
        read_split(path)
