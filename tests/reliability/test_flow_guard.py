"""Flow files with NaN, inf or absurd values are refused by name, or recomputed in a cache."""

from __future__ import annotations

import numpy as np
import pytest
from reliability_helpers import SEQ, kitti_root

from flowgru.cli import main
from flowgru.data.groundtruth import list_sequences
from flowgru.errors import DataError
from flowgru.flow.backends import get_backend
from flowgru.flow.cache import FlowProvider, cache_path
from flowgru.io.flo import encode_flo, read_flo


def _flow_args(root, cache):
    return ["flow", "--data", str(root), "--cache", str(cache), "--workers", "1", "--no-progress"]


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
    root = kitti_root(tmp_path / "root", velodyne=False)
    cache = tmp_path / "cache"
    assert main(_flow_args(root, cache)) == 0
    seq = list_sequences(root, gt="none")[0]
    backend = get_backend("dis", preset="medium")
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
