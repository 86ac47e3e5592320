"""Importing the authors' release exactly: the shared reference graph outputs, both recurrences,
the ``import-tf`` command, on-the-fly conversion, and refusals of bad checkpoints."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
import torch

import flowgru
from flowgru.cli import main
from flowgru.tfimport.bundle import TFCheckpoint
from flowgru.tfimport.release import read_release_state, release_config, release_names

TOLERANCE = 1e-4  # of the reference's max |value|, float32


def _nchw(array: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(array).permute(2, 0, 1)[None].float()


def _hwc(tensor: torch.Tensor) -> np.ndarray:
    return tensor[0].permute(1, 2, 0).numpy()


def _run(model, reference, recurrence: str, steps: int = 4) -> float:
    """Worst relative error over every compared output and frame of one recurrence."""
    frames = [_nchw(f) / 255.0 for f in reference["frames"]]
    flows = [_nchw(f) for f in reference["flows"]]
    prefix = "test" if recurrence == "release_test" else "train"
    worst, state = 0.0, None
    with torch.no_grad():
        for t in range(steps):
            prev = frames[t - 1] if t > 0 else None
            depth, state, extras = model.step(frames[t], prev, flows[t], state)
            if prefix == "train" and t == 0:
                continue  # the training reference starts at frame 1, carrying zeros
            carried = state if prefix == "test" else extras["aligned"]
            outputs = {"depth": depth, "gru_out": extras["hidden"], "state": carried}
            outputs.update({f"frn{i}": r for i, r in enumerate(extras["flows"])})
            for name, value in outputs.items():
                ref = reference[f"{prefix}_{name}_{t}"]
                err = np.abs(_hwc(value) - ref).max() / np.abs(ref).max()
                worst = max(worst, float(err))
    return worst


@pytest.fixture(scope="module")
def release_state(release_dir):
    state, skipped = read_release_state(release_dir / "model.ckpt")
    return state, skipped


def _model(release_state, **changes):
    model = flowgru.FlowGRU(release_config().replace(**changes))
    model.load_state_dict(release_state[0], strict=True)
    return model.eval()


@pytest.mark.parametrize("recurrence", ["release_test", "release_train"])
def test_import_reproduces_the_release_graph(release_state, reference, recurrence):
    model = _model(release_state, recurrence=recurrence)
    worst = _run(model, reference, recurrence)
    assert worst <= TOLERANCE, f"{recurrence}: worst relative error {worst:.2e}"


@pytest.mark.parametrize(
    "change",
    [
        {"standardise_range": 1.0},  # [0, 1] standardisation: ~2e-3 off
        {"padding": "symmetric"},
        {"downsample": "average"},
        {"recurrence": "paper"},  # the training pairing against the test reference
    ],
)
def test_exactness_check_detects_each_numerics_difference(release_state, reference, change):
    model = _model(release_state, **change)
    assert _run(model, reference, "release_test", steps=2) > 10 * TOLERANCE


def test_mapping_covers_every_parameter_once(release_state):
    state, skipped = release_state
    names = release_names()
    assert len(set(names.values())) == len(names)
    assert set(state) == set(flowgru.FlowGRU(release_config()).state_dict())
    assert sum(v.numel() for v in state.values()) == 5_703_805
    assert all(n.endswith(("/Adam", "/Adam_1")) or n.startswith("beta") for n in skipped)


def test_release_test_pairs_the_frame_with_itself(release_state, reference):
    """release_test ignores prev_frame and carries M ⊙ W(GRU(x^t, c)), not h^t."""
    model = _model(release_state, recurrence="release_test")
    frame = _nchw(reference["frames"][1]) / 255.0
    other = _nchw(reference["frames"][0]) / 255.0
    flow = _nchw(reference["flows"][1])
    with torch.no_grad():
        a = model.step(frame, other, flow)
        b = model.step(frame, None, flow)
    torch.testing.assert_close(a[0], b[0], rtol=0, atol=0)
    assert not torch.equal(a[1], a[2]["hidden"])
    torch.testing.assert_close(a[1], a[2]["aligned"], rtol=0, atol=0)


def test_import_tf_command_and_load_model(tmp_path, release_dir, release_state, reference, capsys):
    out = tmp_path / "release.safetensors"
    assert main(["import-tf", str(release_dir), "--out", str(out)]) == 0
    assert "5,703,805 parameters" in capsys.readouterr().out
    model = flowgru.load_model(out)
    assert not model.training
    assert model.config.recurrence == "release_test"
    assert model.config.standardise_range == 255.0 and model.config.padding == "tf_same"
    assert _run(model, reference, "release_test") <= TOLERANCE
    train = flowgru.load_model(out, recurrence="release_train")
    assert _run(train, reference, "release_train") <= TOLERANCE
    # a TF checkpoint straight to load_model is converted on the fly, to the same weights
    direct = flowgru.load_model(release_dir / "model.ckpt")
    for name, value in direct.state_dict().items():
        assert torch.equal(value, model.state_dict()[name]), name


def test_predict_with_imported_checkpoint_end_to_end(tmp_path, release_dir, reference):
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, frame in enumerate(reference["frames"][:3]):
        cv2.imwrite(str(frames / f"{i:06d}.png"), frame[..., ::-1].astype(np.uint8))
    out_file = tmp_path / "release.safetensors"
    assert main(["import-tf", str(release_dir / "model.ckpt"), "--out", str(out_file)]) == 0
    for checkpoint, out in ((out_file, "pred_file"), (release_dir / "model.ckpt", "pred_tf")):
        code = main(
            [
                "predict",
                str(frames),
                "--out",
                str(tmp_path / out),
                "--checkpoint",
                str(checkpoint),
                "--no-video",
                "--quiet",
            ]
        )
        assert code == 0
    pngs = sorted((tmp_path / "pred_file").rglob("*.png"))
    assert len(pngs) == 3
    for png in pngs:
        a = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        b = cv2.imread(
            str(tmp_path / "pred_tf" / png.relative_to(tmp_path / "pred_file")),
            cv2.IMREAD_UNCHANGED,
        )
        assert a.dtype == np.uint16 and a.shape == (96, 320)
        np.testing.assert_array_equal(a, b)


# -- bad checkpoints: one line naming the file and the problem, nothing written ---------------
def _release_arrays(release_dir) -> dict[str, np.ndarray]:
    ckpt = TFCheckpoint(release_dir / "model.ckpt")
    return {name: ckpt.read(name) for name in ckpt.entries}


@pytest.fixture(scope="module")
def release_arrays(release_dir):
    return _release_arrays(release_dir)


def _refused(tmp_path, ckpt, capsys, *expected: str) -> None:
    out_dir = tmp_path / "out"
    out = out_dir / "model.safetensors"
    assert main(["import-tf", str(ckpt), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for text in expected:
        assert text in err, err
    assert not out_dir.exists() or not any(out_dir.iterdir())  # nothing written, no .part


def test_missing_variable_is_refused(tmp_path, release_arrays, write_checkpoint, capsys):
    arrays = {k: v for k, v in release_arrays.items() if k != "W_hz"}
    prefix = write_checkpoint(tmp_path / "ckpt" / "model.ckpt", arrays)
    _refused(tmp_path, prefix, capsys, "model.ckpt.index", "missing release variable", "W_hz")


def test_wrong_shape_is_refused(tmp_path, release_arrays, write_checkpoint, capsys):
    arrays = dict(release_arrays)
    arrays["dec_Wout"] = np.zeros((3, 3, 16, 1), np.float32)
    prefix = write_checkpoint(tmp_path / "ckpt" / "model.ckpt", arrays)
    _refused(tmp_path, prefix, capsys, "model.ckpt.index", "dec_Wout has shape [3, 3, 16, 1]")


def test_unknown_variable_is_refused(tmp_path, release_arrays, write_checkpoint, capsys):
    arrays = dict(release_arrays)
    arrays["extra_head/W"] = np.zeros((3,), np.float32)
    prefix = write_checkpoint(tmp_path / "ckpt" / "model.ckpt", arrays)
    _refused(
        tmp_path, prefix, capsys, "model.ckpt.index", "not the FlowGRU release", "extra_head/W"
    )


def test_truncated_data_file_is_refused(tmp_path, release_dir, capsys):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    shutil.copy(release_dir / "model.ckpt.index", ckpt / "model.ckpt.index")
    data = (release_dir / "model.ckpt.data-00000-of-00001").read_bytes()
    (ckpt / "model.ckpt.data-00000-of-00001").write_bytes(data[: len(data) // 3])
    _refused(tmp_path, ckpt / "model.ckpt", capsys, "model.ckpt.data-00000-of-00001", "truncated")


def test_not_a_checkpoint_is_refused(tmp_path, capsys):
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "weights.index").write_bytes(b"not an sstable" * 10)
    _refused(tmp_path, tmp_path / "ckpt", capsys, "weights.index", "not a readable checkpoint")
    _refused(tmp_path, tmp_path / "nothing", capsys, "nothing", "not a TensorFlow checkpoint")
