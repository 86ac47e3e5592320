"""Flow files with NaN, inf or absurd values are refused by name, or recomputed in a cache."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from reliability_helpers import SEQ, kitti_root

from flowgru.cli import main
from flowgru.data.groundtruth import list_sequences
from flowgru.errors import ConfigError, DataError
from flowgru.flow.backends import get_backend
from flowgru.flow.cache import FlowProvider, cache_path
from flowgru.io.flo import encode_flo, read_flo


def _flow_args(root, cache):
    return ["flow", "--data", str(root), "--cache", str(cache), "--workers", "1", "--no-progress"]


def _cached_root(tmp_path):
    """A tiny KITTI root whose DIS flows ``flowgru flow`` cached in ``tmp_path/cache``:
    ``(root, cache, its sequence, the DIS backend)``."""
    root = kitti_root(tmp_path / "root", velodyne=False)
    cache = tmp_path / "cache"
    assert main(_flow_args(root, cache)) == 0
    return root, cache, list_sequences(root, gt="none")[0], get_backend("dis", preset="medium")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_read_flo_names_non_finite_file(tmp_path, bad):
    flow = np.zeros((4, 5, 2), np.float32)
    flow[2, 3, 1] = bad
    path = tmp_path / "x.flo"
    path.write_bytes(encode_flo(flow))
    with pytest.raises(DataError, match="NaN or infinite") as err:
        read_flo(path)
    assert str(path) in str(err.value) and "x=3, y=2" in str(err.value)


def test_flow_command_recomputes_corrupt_cached_files(tmp_path, capsys):
    root, cache, seq, backend = _cached_root(tmp_path)
    paths = [cache_path(cache, backend, seq, f) for f in (1, 2, 3)]
    good = [read_flo(p) for p in paths]
    nan = good[0].copy()
    nan[0, 0, 0] = np.nan
    paths[0].write_bytes(encode_flo(nan))  # valid header and size, NaN inside
    paths[1].write_bytes(encode_flo(np.full_like(good[1], 1e9)))  # absurd magnitude
    capsys.readouterr()
    assert main(_flow_args(root, cache)) == 0
    assert "computed 2 of 2" in capsys.readouterr().out
    for path, expected in zip(paths, good):
        np.testing.assert_array_equal(read_flo(path), expected)
    # the training-side provider does the same
    paths[2].write_bytes(encode_flo(np.full_like(good[2], np.inf)))
    provider = FlowProvider(root, backend, cache)
    np.testing.assert_array_equal(provider.flow(seq, 3), good[2])
    assert provider.computed == 1


def test_file_backend_names_a_nan_flow(tmp_path):
    root = kitti_root(tmp_path / "root", velodyne=False)
    seq = list_sequences(root, gt="none")[0]
    folder = tmp_path / "flows"
    flow = np.zeros((*seq.size, 2), np.float32)
    flow[5, 5] = np.nan
    path = folder / SEQ / "0000000001.flo"
    path.parent.mkdir(parents=True)
    path.write_bytes(encode_flo(flow))
    with pytest.raises(DataError, match="NaN") as err:
        get_backend("file", folder=folder).frame_flow(seq, 1, None, None)
    assert str(path) in str(err.value)


def _frame_flows(root, backend):
    """The backend's flow of frames 1..3 of ``root``'s sequence, computed afresh."""
    seq = list_sequences(root, gt="none")[0]
    return [backend(seq.read_image(f - 1), seq.read_image(f)) for f in (1, 2, 3)]


def test_a_frame_changed_since_its_flow_was_cached_is_recomputed(tmp_path, capsys):
    """A frame overwritten with other pixels of the same size kept its cached flows: the key
    was the method and the frame numbers only, so training read the flow of the old frames."""
    import os

    import cv2

    from flowgru.flow.cache import record_path

    root, cache, seq, backend = _cached_root(tmp_path)
    paths = [cache_path(cache, backend, seq, f) for f in (1, 2, 3)]
    assert all(record_path(p).is_file() for p in paths)
    frame = seq.image_path(2)
    stat = frame.stat()
    other = cv2.flip(cv2.imread(str(frame)), 1)  # same size, other content
    assert cv2.imwrite(str(frame), other)
    os.utime(frame, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # even with its old mtime
    capsys.readouterr()
    assert main(_flow_args(root, cache)) == 0
    out = capsys.readouterr().out
    assert "computed 2 of 2" in out and "skipped 1 already cached" in out  # flows 2 and 3
    fresh = _frame_flows(root, backend)
    for path, expected in zip(paths, fresh):
        np.testing.assert_array_equal(read_flo(path), expected)
    # the training side's reader: a stale entry is recomputed, never used
    assert cv2.imwrite(str(frame), cv2.flip(other, 0))
    fresh = _frame_flows(root, backend)
    provider = FlowProvider(root, backend, cache)
    for f, expected in zip((1, 2, 3), fresh):
        np.testing.assert_array_equal(provider.flow(seq, f), expected)
    assert provider.computed == 2
    again = FlowProvider(root, backend, cache)
    assert all(again.flow(seq, f) is not None for f in (1, 2, 3)) and again.computed == 0


def test_cache_entries_without_a_record_or_of_another_writer_are_recomputed(tmp_path, capsys):
    """Entries of a flowgru without records (a cache a running trainer reads now) are read
    without error and recomputed once; a damaged record or a .flo another writer replaced
    after the record was written is stale too. The .flo files keep the Middlebury layout."""
    from flowgru.flow.cache import record_path

    root, cache, seq, backend = _cached_root(tmp_path)
    paths = [cache_path(cache, backend, seq, f) for f in (1, 2, 3)]
    good = [read_flo(p) for p in paths]
    record_path(paths[0]).unlink()  # as an older flowgru left it
    record_path(paths[1]).write_text("{not json")
    paths[2].write_bytes(encode_flo(good[2] + 0.5))  # a sane .flo, not the recorded one
    provider = FlowProvider(root, backend, cache)
    for f, expected in zip((1, 2, 3), good):
        np.testing.assert_array_equal(provider.flow(seq, f), expected)
    assert provider.computed == 3 and all(record_path(p).is_file() for p in paths)
    capsys.readouterr()
    assert main(_flow_args(root, cache)) == 0
    assert "computed 0 of 0" in capsys.readouterr().out
    record_path(paths[0]).unlink()
    assert main(_flow_args(root, cache)) == 0
    assert "computed 1 of 1 missing or stale" in capsys.readouterr().out
    for path, expected in zip(paths, good):
        assert path.stat().st_size == 12 + expected.size * 4
        np.testing.assert_array_equal(read_flo(path), expected)


def test_a_cache_folder_flowgru_did_not_write_is_not_written_into(tmp_path, capsys):
    """A review's case (data loss): a folder named as the cache's backend folder, holding a
    user's file at a ``.flo`` path but no params.json, had that file replaced by ``flowgru
    flow --cache``. It is refused in one line, for train's provider too, and nothing changes;
    validation's provider (no option) computes without caching."""
    from flowgru.flow.cache import backend_tag, cache_folder

    root = kitti_root(tmp_path / "root", velodyne=False)
    seq = list_sequences(root, gt="none")[0]
    backend = get_backend("dis", preset="medium")
    cache = tmp_path / "cache"
    mine = cache_path(cache, backend, seq, 3)
    mine.parent.mkdir(parents=True)
    mine.write_text("mine\n")
    capsys.readouterr()
    assert main(_flow_args(root, cache)) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(cache / backend_tag(backend)) in err
    assert "no params.json" in err and "--cache" in err
    assert mine.read_text() == "mine\n"
    with pytest.raises(ConfigError, match="data.flow_cache"):
        FlowProvider(root, backend, cache, option="data.flow_cache")
    provider = FlowProvider(root, backend, cache)
    assert provider.flow(seq, 3).shape == (*seq.size, 2) and mine.read_text() == "mine\n"
    files = [p for p in cache_folder(cache, backend).rglob("*") if p.is_file()]
    assert files == [mine]  # no params.json, .flo or record written beside it
    # flowgru's own cache folder (params.json written before the first .flo) is reused
    own = tmp_path / "own"
    assert main(_flow_args(root, own)) == 0
    assert main(_flow_args(root, own)) == 0 and "skipped" in capsys.readouterr().out


def test_a_dis_preset_with_another_flow_method_is_refused(tmp_path, capsys):
    """A review's case: ``--preset ultrafast`` with ``--method farneback`` ran (exit 0) as if
    it meant something; predict's ``--dis-preset`` with ``--flow farneback`` alike."""
    root = kitti_root(tmp_path / "root", velodyne=False)
    argv = [*_flow_args(root, tmp_path / "cache"), "--method", "farneback", "--preset", "fast"]
    assert main(argv) == 1
    assert capsys.readouterr().err == (
        "flowgru flow: error: --preset is a DIS setting: --method farneback has none\n"
    )
    argv = ["predict", str(root), "--out", str(tmp_path / "o"), "--flow", "farneback"]
    assert main([*argv, "--dis-preset", "fast", "--quiet"]) == 1
    assert "--dis-preset is a DIS setting" in capsys.readouterr().err
    assert not (tmp_path / "cache").exists() and not (tmp_path / "o").exists()
    assert main(_flow_args(root, tmp_path / "cache") + ["--method", "farneback"]) == 0


def test_a_cached_flow_of_other_frames_is_refused_by_the_file_backend(tmp_path):
    """A review's case: ``evaluate --tdt-flow DIR`` with another drive's flow cache copied
    under this drive's name scored TDT with those flows, exit 0, although each .flo.json
    record names the frames it was computed from. The record is checked; flows without one
    are read as they are."""
    import shutil

    from flowgru.flow.cache import cache_folder

    root, cache, seq, dis = _cached_root(tmp_path)
    folder = cache_folder(cache, dis)
    files = get_backend("file", folder=folder)
    expected = read_flo(cache_path(cache, dis, seq, 2))
    np.testing.assert_array_equal(files.frame_flow(seq, 2, None, None), expected)
    other = tmp_path / "other"
    shutil.copytree(root, other)
    frame = list_sequences(other, gt="none")[0].image_path(2)
    image = cv2.imread(str(frame))
    cv2.imwrite(str(frame), 255 - image)  # another frame under the same name
    seq_other = list_sequences(other, gt="none")[0]
    with pytest.raises(DataError, match="computed from other frames") as err:
        files.frame_flow(seq_other, 2, None, None)
    assert str(frame) in str(err.value)
    for record in folder.rglob("*.flo.json"):
        record.unlink()  # flows without records: read as they are
    np.testing.assert_array_equal(files.frame_flow(seq_other, 2, None, None), expected)
