"""Middlebury .flo files: round trip and the errors of damaged files."""

from __future__ import annotations

import numpy as np
import pytest

from flowgru.errors import DataError
from flowgru.io.flo import encode_flo, read_flo


def test_flo_round_trip_is_exact(tmp_path):
    flow = np.random.default_rng(0).normal(size=(5, 7, 2)).astype(np.float32)
    path = tmp_path / "a.flo"
    path.write_bytes(encode_flo(flow))
    np.testing.assert_array_equal(read_flo(path), flow)


def test_a_wrong_magic_number_is_said_as_a_plain_number(tmp_path):
    """A review's case: the message printed ``np.float32(1.0)``."""
    data = bytearray(encode_flo(np.zeros((2, 3, 2), np.float32)))
    data[:4] = np.float32(1.5).tobytes()
    path = tmp_path / "b.flo"
    path.write_bytes(bytes(data))
    with pytest.raises(DataError) as err:
        read_flo(path)
    assert str(err.value) == f"{path}: wrong .flo magic number 1.5 (expected 202021.25)"
