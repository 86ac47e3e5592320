"""Checkpoints are read as data: a pickle that would run code is refused before it runs."""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from flowgru.cli import main
from flowgru.errors import CheckpointError
from flowgru.model.config import ModelConfig
from flowgru.model.network import FlowGRU
from flowgru.train.checkpoint import (
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from flowgru.weights import load_model, save_weights


class _Exploit:
    """Unpickling this calls ``Path.touch(marker)``: the stand-in for a shell command."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _malicious_pt(tmp_path: Path) -> tuple[Path, Path]:
    marker = tmp_path / "PWNED"
    path = tmp_path / "evil.pt"
    payload = {"model": {}, "config": {}, "optimizer": {}, "position": {}, "x": _Exploit(marker)}
    with open(path, "wb") as f:
        pickle.dump(payload, f, protocol=2)
    # the payload is live: a plain unpickle would create the marker
    with open(path, "rb") as f:
        pickle.load(f)
    assert marker.exists()
    marker.unlink()
    return path, marker


@pytest.mark.parametrize("reader", [load_model, load_checkpoint], ids=["model", "trainer"])
def test_malicious_pickle_does_not_run(tmp_path, reader):
    path, marker = _malicious_pt(tmp_path)
    with pytest.raises(CheckpointError, match="refused to load") as err:
        reader(path)
    assert str(path) in str(err.value)
    assert not marker.exists()


def test_malicious_pickle_via_cli_is_one_line(tmp_path, capsys):
    path, marker = _malicious_pt(tmp_path)
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "0.png"), np.zeros((32, 32, 3), np.uint8))
    rc = main(["predict", str(frames), "--out", str(tmp_path / "out"), "--checkpoint", str(path)])
    err = capsys.readouterr().err
    assert rc == 1 and not marker.exists() and not (tmp_path / "out").exists()
    assert err.count("\n") == 1 and "refused to load" in err and "Traceback" not in err


def test_trainer_checkpoint_round_trips_with_weights_only(tmp_path):
    np.random.seed(3)
    torch.manual_seed(3)
    state = rng_state()
    expected = (np.random.rand(3), torch.rand(3))
    net = FlowGRU(ModelConfig(width=0.125))
    path = save_checkpoint(
        tmp_path / "ckpt_00000001.pt",
        {
            "model": net.state_dict(),
            "optimizer": {},
            "position": {"step": 1},
            "config": {},
            "rng": [state],
        },
    )
    data = load_checkpoint(path)
    set_rng_state(data["rng"][0])
    assert np.array_equal(np.random.rand(3), expected[0])
    assert torch.equal(torch.rand(3), expected[1])


def test_old_checkpoint_with_numpy_rng_still_loads(tmp_path):
    """Checkpoints written before the change hold ``np.random.get_state()`` (an ndarray)."""
    path = tmp_path / "ckpt_00000001.pt"
    torch.save(
        {
            "model": {},
            "optimizer": {},
            "position": {},
            "config": {},
            "rng": [{"numpy": np.random.get_state()}],
        },
        path,
    )
    data = load_checkpoint(path)
    assert data["rng"][0]["numpy"][1].dtype == np.uint32


def test_safetensors_without_extension_is_named(tmp_path):
    real = tmp_path / "model.safetensors"
    save_weights(real, FlowGRU(ModelConfig(width=0.125)))
    renamed = tmp_path / "model.bin"
    renamed.write_bytes(real.read_bytes())
    with pytest.raises(CheckpointError, match="safetensors file without the .safetensors") as err:
        load_model(renamed)
    assert str(renamed) in str(err.value)


@pytest.mark.parametrize("content", [b"", b"\x80\x02garbage", b"PK\x03\x04" + bytes(40)])
def test_corrupt_pt_is_a_checkpoint_error(tmp_path, content):
    path = tmp_path / "bad.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("protocol", [3, 4, 5])
def test_blocked_pickle_of_a_newer_protocol_gives_no_torch_warning(tmp_path, protocol):
    """torch warns of a pickle protocol above 2 (a UserWarning line on stderr) before its
    refusal: the refusal is the only thing said."""
    import os
    import warnings

    class Call:
        def __reduce__(self):
            return (os.system, ("true",))

    path = tmp_path / f"p{protocol}.pt"
    path.write_bytes(pickle.dumps({"model": Call()}, protocol=protocol))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(CheckpointError, match="refused to load"):
            load_model(path)
    assert [str(w.message) for w in caught] == []


def test_a_folder_without_a_checkpoint_is_named_as_a_folder(tmp_path):
    (tmp_path / "weights").mkdir()
    (tmp_path / "weights" / "notes.txt").write_text("no checkpoint here")
    with pytest.raises(CheckpointError) as err:
        load_model(tmp_path / "weights")
    message = str(err.value)
    assert str(tmp_path / "weights") in message and "is a folder" in message
    assert "TensorFlow checkpoint" in message and "no such checkpoint file" not in message


@pytest.mark.parametrize(
    "suffix,what",
    [(".png", "a PNG image"), (".npy", "a NumPy .npy array"), (".jpg", "a JPEG image")],
)
def test_another_format_given_as_a_checkpoint_is_named_not_called_code(tmp_path, suffix, what):
    """A review's case: a PNG or .npy given as --checkpoint read as "the file asks to run
    code" (its bytes as pickle opcodes: Unsupported operand 80 / 147): it is named as what it
    is, and a real code-asking pickle is still refused as code."""
    from flowgru.safeload import load_torch_file

    path = tmp_path / f"x{suffix}"
    if suffix == ".npy":
        np.save(path, np.zeros(3))
    else:
        cv2.imwrite(str(path), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(CheckpointError) as err:
        load_torch_file(path)
    assert str(err.value) == (
        f"{path}: not a readable checkpoint: it is {what}, not a PyTorch file (a zip archive or "
        "a pickle of tensors)"
    )
    assert "run code" not in str(err.value)
    code = tmp_path / "code.pt"
    code.write_bytes(pickle.dumps(_Exploit(tmp_path / "marker"), protocol=0))
    with pytest.raises(CheckpointError, match="asks to run code"):
        load_torch_file(code)
    assert not (tmp_path / "marker").exists()
