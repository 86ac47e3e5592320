"""The tensor-bundle reader against checkpoints written by TensorFlow itself."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from flowgru.errors import CheckpointError
from flowgru.tfimport.bundle import TFCheckpoint, resolve_prefix


def _arrays(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    arrays = {
        "conv/kernel": rng.normal(size=(3, 3, 5, 7)).astype(np.float32),
        "f64": rng.normal(size=(4, 2)),
        "i32": rng.integers(-1000, 1000, size=(6,), dtype=np.int32),
        "i64": rng.integers(-(2**40), 2**40, size=(2, 3), dtype=np.int64),
        "f16": rng.normal(size=(5,)).astype(np.float16),
        "u8": rng.integers(0, 255, size=(3, 4), dtype=np.uint8),
        "flags": rng.random(7) > 0.5,
        "scalar": np.float32(0.5),
        "empty": np.zeros((0, 3), np.float32),
    }
    # enough names that the index spans several 4 KiB data blocks (prefix-shared keys)
    for i in range(300):
        arrays[f"layer_{i:03d}/bias"] = rng.normal(size=(i % 5 + 1,)).astype(np.float32)
    return arrays


def test_reader_matches_tensorflow_for_every_dtype(tmp_path, write_checkpoint, tf):
    arrays = _arrays()
    prefix = write_checkpoint(tmp_path / "model.ckpt", arrays)
    ckpt = TFCheckpoint(prefix)
    assert set(ckpt.entries) == set(arrays)
    tf_reader = tf.train.load_checkpoint(str(prefix))
    for name, want in arrays.items():
        got = ckpt.read(name)
        assert got.dtype == np.asarray(want).dtype, name
        assert got.shape == np.shape(want), name
        np.testing.assert_array_equal(got, want, err_msg=name)
        np.testing.assert_array_equal(got, tf_reader.get_tensor(name), err_msg=name)


def test_reader_reads_the_release_reference_checkpoint(release_dir):
    ckpt = TFCheckpoint(release_dir / "model.ckpt")
    assert ckpt.num_shards == 1
    assert len(ckpt.entries) == 105
    assert ckpt.entries["appr_W1_1"].shape == (3, 3, 3, 32)
    assert ckpt.entries["dec_W2_1"].shape == (3, 3, 32, 64)  # transposed conv: [kh, kw, out, in]
    assert ckpt.read("k").shape == ()
    total = sum(int(np.prod(e.shape)) for n, e in ckpt.entries.items() if "/" not in n)
    assert total - 2 == 5_703_805  # minus beta1_power, beta2_power


def test_prefix_resolution(tmp_path, release_dir):
    shutil.copy(release_dir / "model.ckpt.index", tmp_path / "model.ckpt.index")
    assert resolve_prefix(tmp_path) == tmp_path / "model.ckpt"
    assert resolve_prefix(tmp_path / "model.ckpt.index") == tmp_path / "model.ckpt"
    assert resolve_prefix(tmp_path / "model.ckpt") == tmp_path / "model.ckpt"
    shutil.copy(release_dir / "model.ckpt.index", tmp_path / "other.ckpt.index")
    with pytest.raises(CheckpointError, match="expected one TensorFlow checkpoint"):
        resolve_prefix(tmp_path)
    (tmp_path / "checkpoint").write_text('model_checkpoint_path: "other.ckpt"\n')
    assert resolve_prefix(tmp_path) == tmp_path / "other.ckpt"
    # the trainer's machine wrote an absolute path: the same name in this folder is used
    (tmp_path / "checkpoint").write_text('model_checkpoint_path: "/home/a/run/other.ckpt"\n')
    assert resolve_prefix(tmp_path) == tmp_path / "other.ckpt"
    (tmp_path / "checkpoint").write_text('model_checkpoint_path: "/home/a/run/gone.ckpt"\n')
    with pytest.raises(CheckpointError, match="neither there nor in"):
        resolve_prefix(tmp_path)
    (tmp_path / "checkpoint").unlink()
    with pytest.raises(CheckpointError, match="not a TensorFlow checkpoint"):
        resolve_prefix(tmp_path / "missing.ckpt")


def _copy(release_dir, tmp_path):
    for name in ("model.ckpt.index", "model.ckpt.data-00000-of-00001"):
        shutil.copy(release_dir / name, tmp_path / name)
    return tmp_path / "model.ckpt"


def test_flipped_data_byte_fails_the_crc(tmp_path, release_dir):
    prefix = _copy(release_dir, tmp_path)
    ckpt = TFCheckpoint(prefix)
    entry = ckpt.entries["W_hh_"]
    data = tmp_path / "model.ckpt.data-00000-of-00001"
    raw = bytearray(data.read_bytes())
    raw[entry.offset + 10] ^= 0x40
    data.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match=r"data-00000-of-00001: W_hh_ fails its CRC-32C"):
        ckpt.read("W_hh_")


def test_truncated_data_file_is_named(tmp_path, release_dir):
    prefix = _copy(release_dir, tmp_path)
    data = tmp_path / "model.ckpt.data-00000-of-00001"
    data.write_bytes(data.read_bytes()[:1_000_000])
    ckpt = TFCheckpoint(prefix)
    last = max(ckpt.entries.values(), key=lambda e: e.offset)
    with pytest.raises(CheckpointError, match="truncated data file"):
        ckpt.read(last.name)


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "empty"])
def test_damaged_index_is_refused(tmp_path, release_dir, damage):
    prefix = _copy(release_dir, tmp_path)
    index = tmp_path / "model.ckpt.index"
    raw = bytearray(index.read_bytes())
    if damage == "truncate":
        raw = raw[: len(raw) // 2]
    elif damage == "flip":
        raw[100] ^= 0x01
    elif damage == "garbage":
        raw = bytearray(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8))
    else:
        raw = bytearray()
    index.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match=r"model\.ckpt\.index: not a readable checkpoint"):
        TFCheckpoint(prefix)


def test_a_header_claiming_too_many_shards_is_refused(tmp_path, write_checkpoint, monkeypatch):
    """A review's blow-up: a 4 KB index whose header claims 10**12 data shards made
    import-tf build a path for each (no end). The count is bounded by MAX_SHARDS and by the
    shards the entries use; here the bound is lowered below a real checkpoint's one shard."""
    from flowgru.tfimport import bundle

    prefix = write_checkpoint(tmp_path / "model.ckpt", _arrays())
    assert TFCheckpoint(prefix).num_shards == 1
    monkeypatch.setattr(bundle, "MAX_SHARDS", 0)
    with pytest.raises(CheckpointError, match=r"the header claims 1 data shards \(entries use 1"):
        TFCheckpoint(prefix)
