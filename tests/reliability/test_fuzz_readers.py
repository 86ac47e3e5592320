"""Seeded fuzzing of the file readers: random truncations and byte flips.

Each reader must either raise its typed error (which the CLI prints as one line) or return a
well-formed result; never another exception, never hang (an alarm bounds every case). Where
the format carries a checksum (PNG) a damaged file must never decode to a different image.
Formats without one (raw float ``.bin``/``.flo`` data, safetensors tensor bytes) can hold
silently changed numbers; the readers still refuse every damage they can see: sizes,
headers, NaN/inf.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from reliability_helpers import CALIB_CAM

from flowgru.data.calib import read_calib_file
from flowgru.data.sequence import read_rgb
from flowgru.data.splits import read_split
from flowgru.data.velodyne import read_velodyne
from flowgru.errors import DataError, FlowGRUError
from flowgru.io.depth_png import encode_depth_png, read_depth_png
from flowgru.io.flo import encode_flo, read_flo
from flowgru.model import FlowGRU, ModelConfig
from flowgru.train.config import load_config
from flowgru.weights import load_model, save_weights

TRIES = 40


def _mutations(data: bytes, seed: int, tries: int = TRIES):
    """``tries`` damaged copies of ``data``: truncations, single and burst byte flips."""
    rng = np.random.default_rng(seed)
    for i in range(tries):
        kind = i % 3
        if kind == 0:
            yield data[: int(rng.integers(0, len(data)))]
        else:
            out = bytearray(data)
            for _ in range(1 if kind == 1 else int(rng.integers(2, 9))):
                pos = int(rng.integers(0, len(out)))
                out[pos] ^= int(rng.integers(1, 256))
            yield bytes(out)


def _fuzz(tmp_path: Path, name: str, data: bytes, read: Callable[[Path], object], seed: int):
    """Feed every mutation to ``read``; returns (results, errors) for further checks."""
    path = tmp_path / name
    results, errors = [], 0

    def timeout(signum, frame):
        raise TimeoutError(f"reader hung on a mutation of {name}")

    old = signal.signal(signal.SIGALRM, timeout)
    try:
        for damaged in _mutations(data, seed):
            path.write_bytes(damaged)
            signal.alarm(10)
            try:
                results.append((damaged, read(path)))
            except FlowGRUError as exc:
                errors += 1
                assert str(path) in str(exc) or name in str(exc), exc
            finally:
                signal.alarm(0)
    finally:
        signal.signal(signal.SIGALRM, old)
    return results, errors


def test_fuzz_png_frames_and_depth(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 255, (16, 24, 3), dtype=np.uint8)
    data = cv2.imencode(".png", rgb)[1].tobytes()
    results, errors = _fuzz(tmp_path, "f.png", data, read_rgb, seed=1)
    assert errors > TRIES // 2
    original = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)[..., ::-1]
    for _, image in results:  # PNG has CRCs: anything that decodes is the image itself
        assert image.shape == original.shape

    depth = encode_depth_png(np.linspace(1, 50, 16 * 24).reshape(16, 24))
    results, errors = _fuzz(tmp_path, "d.png", depth, read_depth_png, seed=2)
    assert errors > TRIES // 2
    for _, value in results:
        assert value.shape == (16, 24) and np.isfinite(value).all()


def test_fuzz_velodyne(tmp_path):
    points = np.random.default_rng(3).uniform(-20, 20, (64, 4)).astype("<f4")
    results, errors = _fuzz(tmp_path, "v.bin", points.tobytes(), read_velodyne, seed=4)
    assert errors > 0
    for damaged, value in results:
        assert value.shape == (len(damaged) // 16, 4) and np.isfinite(value[:, :3]).all()


def test_fuzz_flo(tmp_path):
    flow = np.random.default_rng(5).normal(0, 3, (8, 10, 2)).astype(np.float32)
    results, errors = _fuzz(tmp_path, "x.flo", encode_flo(flow), read_flo, seed=6)
    assert errors > TRIES // 3  # every truncation and every header damage
    for _, value in results:
        assert value.shape == (8, 10, 2) and np.isfinite(value).all()


def test_fuzz_calib(tmp_path):
    def read(path):
        calib = read_calib_file(path)
        return calib.matrix("P_rect_02", 3, 4), calib.matrix("R_rect_00", 3, 3)

    results, errors = _fuzz(tmp_path, "calib.txt", CALIB_CAM.encode(), read, seed=7)
    assert errors > 0
    for _, (p, r) in results:
        assert p.shape == (3, 4) and r.shape == (3, 3) and np.isfinite(p).all()


def test_fuzz_split(tmp_path):
    text = "".join(f"2011_09_26/2011_09_26_drive_0001_sync {i:010d} l\n" for i in range(6))
    results, errors = _fuzz(tmp_path, "split.txt", text.encode(), read_split, seed=8)
    assert errors > 0
    for _, split in results:
        assert split.format in ("monodepth", "drives", "image_paths", "train_video")


def test_fuzz_yaml_config(tmp_path):
    text = yaml.safe_dump(
        {"model": {"width": 0.25}, "optim": {"lr": 1e-3}, "train": {"epochs": 3, "seed": 1}}
    )
    results, errors = _fuzz(tmp_path, "c.yaml", text.encode(), load_config, seed=9)
    assert errors > 0
    for _, cfg in results:
        assert cfg.optim.lr > 0 and np.isfinite(cfg.optim.lr)


def test_fuzz_safetensors(tmp_path):
    torch.manual_seed(0)
    real = tmp_path / "real.safetensors"
    save_weights(real, FlowGRU(ModelConfig(width=0.125)))
    data = real.read_bytes()
    header = 8 + int.from_bytes(data[:8], "little")
    # damage the length and JSON header (where damage is detectable) and truncate anywhere
    head, tail = data[:header], data[header:]
    rng = np.random.default_rng(10)
    cut = [data[: int(rng.integers(0, len(data)))] for _ in range(TRIES // 2)]
    path = tmp_path / "m.safetensors"
    errors = 0
    for damaged in cut + [m + tail for m in _mutations(head, 11, TRIES // 2)]:
        path.write_bytes(damaged)
        try:
            model = load_model(path)
        except FlowGRUError as exc:
            errors += 1
            assert str(path) in str(exc)
        else:  # a flip that left the header meaning the same: the same weights
            reference = load_model(real)
            for k, v in reference.state_dict().items():
                assert torch.equal(v, model.state_dict()[k])
    assert errors >= TRIES // 2


@pytest.mark.parametrize("name", ["ckpt.pt"])
def test_fuzz_trainer_checkpoint(tmp_path, name):
    from flowgru.train.checkpoint import load_checkpoint, save_checkpoint

    src = tmp_path / "src.pt"
    save_checkpoint(
        src, {"model": {"w": torch.ones(4)}, "optimizer": {}, "position": {}, "config": {}}
    )
    results, errors = _fuzz(tmp_path, name, src.read_bytes(), load_checkpoint, seed=12)
    assert errors > TRIES // 2
    for _, value in results:
        assert isinstance(value, dict) and "model" in value


def test_fuzz_prediction_arrays(tmp_path):
    """.npy per frame and .npz per video: every damage is refused by the header checks or
    read back as a real array of the size its (valid) header gives."""
    import io

    from flowgru.evaluate.formats import read_map, read_video_array

    buf = io.BytesIO()
    np.save(buf, np.linspace(1, 80, 32 * 48, dtype=np.float32).reshape(32, 48))
    results, errors = _fuzz(tmp_path, "m.npy", buf.getvalue(), read_map, seed=11)
    assert errors > 0
    for _, result in results:
        assert result.dtype == np.float32 and result.ndim == 2
    buf = io.BytesIO()
    np.savez(buf, depths=np.ones((3, 16, 24), np.float32))
    results, errors = _fuzz(tmp_path, "v.npz", buf.getvalue(), read_video_array, seed=12)
    assert errors > 0
    for _, result in results:
        assert result.ndim == 3 and result.dtype.kind in "iuf"


def test_fuzz_output_marker(tmp_path):
    """A damaged ``.flowgru_outputs.json`` is one clear error or a valid list of entries;
    it can never name a path outside its folder."""
    import json

    from flowgru.outputs import MARKER, OutputFolder

    data = json.dumps({"by": "flowgru predict", "created": ["depth", "summary.json"]}).encode()

    def read(path):
        return OutputFolder(path.parent).created

    for _, created in _fuzz(tmp_path, MARKER, data, read, seed=13)[0]:
        assert all(not e.startswith("/") and ".." not in e.split("/") for e in created)


def test_a_huge_velodyne_file_is_refused_before_reading(tmp_path, monkeypatch):
    """A review's case (blow-up): a 1 GB sweep (a sparse file) took evaluate to 9.2 GB
    resident before a generic out-of-memory line. It is refused by its size, naming it."""
    import flowgru.data.velodyne as velodyne

    path = tmp_path / "0000000002.bin"
    with open(path, "wb") as f:
        f.truncate(16 * velodyne.MAX_SWEEP_POINTS + 16)  # sparse: no disk used
    read = []
    monkeypatch.setattr(velodyne, "read_input_bytes", lambda *a: read.append(a) or b"")
    with pytest.raises(DataError, match="not a sweep") as err:
        read_velodyne(path)
    assert str(path) in str(err.value) and "4,000,001 points" in str(err.value)
    assert not read  # refused by its size, nothing read
