"""Where a sequence's predictions are: one place and one format, or a one-line refusal.

Two files for one sequence (``X.npz`` and ``X.npy``, a per-video array next to per-frame maps,
per-frame ``.png`` next to ``.npy``) used to be resolved by a fixed precedence that silently
ignored the other (issue 24, S4); each is now refused with both names in the message.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from flowgru.cli import main
from flowgru.data.sequence import Sequence
from flowgru.errors import DataError
from flowgru.evaluate.formats import open_predictions
from flowgru.io.depth_png import write_depth_png

DATE, DRIVE, CAM = "2011_09_26", "2011_09_26_drive_0001_sync", "image_02"
REL = Path(DATE, DRIVE, CAM)
H, W, FRAMES = 8, 12, 3


def _sequence() -> Sequence:
    return Sequence(
        key=str(REL),
        frames=list(range(FRAMES)),
        images={f: Path(f"{f:010d}.png") for f in range(FRAMES)},
        size=(H, W),
        rel_dir=REL,
        name_format="{frame:010d}",
    )


def _maps(pred: Path, ext: str, frames=range(FRAMES)) -> list[Path]:
    paths = []
    for f in frames:
        path = pred / REL / f"{f:010d}{ext}"
        path.parent.mkdir(parents=True, exist_ok=True)
        if ext == ".png":
            write_depth_png(path, np.full((H, W), 10.0, np.float32))
        else:
            np.save(path, np.full((H, W), 10.0, np.float32))
        paths.append(path)
    return paths


def _video(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    array = np.full((FRAMES, H, W), 0.1, np.float32)
    if path.suffix == ".npz":
        np.savez(path, depths=array)
    else:
        np.save(path, array)
    return path


def _refused(pred: Path, *names: object) -> str:
    with pytest.raises(DataError) as info:
        open_predictions(pred, _sequence())
    message = str(info.value)
    assert "\n" not in message and "keep one" in message
    for name in names:
        assert str(name) in message
    return message


def test_two_per_video_files_are_refused_naming_both(tmp_path):
    npz = _video(tmp_path / (str(REL) + ".npz"))
    npy = _video(tmp_path / (str(REL) + ".npy"))
    _refused(tmp_path, npz, npy)


def test_vda_name_next_to_plain_npz_is_refused(tmp_path):
    npz = _video(tmp_path / (str(REL) + ".npz"))
    vda = _video(tmp_path / (str(REL) + "_depths.npz"))
    _refused(tmp_path, npz, vda)


def test_per_video_file_next_to_per_frame_maps_is_refused(tmp_path):
    npy = _video(tmp_path / (str(REL) + ".npy"))
    first, *_ = _maps(tmp_path, ".png")
    _refused(tmp_path, npy, first, "3 per-frame .png map(s)")


def test_array_inside_the_folder_next_to_png_maps_is_refused(tmp_path):
    # formerly: the PNG maps won and the array was ignored
    first, *_ = _maps(tmp_path, ".png")
    inside = _video(tmp_path / REL / "depths.npz")
    _refused(tmp_path, inside, first)


def test_per_frame_maps_in_two_formats_are_refused_naming_folder_and_formats(tmp_path):
    _maps(tmp_path, ".png", frames=[0, 1])
    _maps(tmp_path, ".npy", frames=[2])  # formerly: frame 2 silently "missing"
    message = _refused(tmp_path, tmp_path / REL, ".png", ".npy", "0000000002.npy")
    assert "two formats" in message


@pytest.mark.parametrize("where", ["npz", "npy", "inside", "png", "npy-maps"])
def test_a_single_source_is_accepted(tmp_path, where):
    seq = _sequence()
    if where == "npz":
        expected = _video(tmp_path / (str(REL) + ".npz"))
    elif where == "npy":
        expected = _video(tmp_path / (str(REL) + ".npy"))
    elif where == "inside":
        expected = _video(tmp_path / REL / "depths.npz")
    else:
        ext = ".png" if where == "png" else ".npy"
        expected = _maps(tmp_path, ext)[0]
    preds = open_predictions(tmp_path, seq)
    assert preds.path(0) == expected
    value = 0.1 if where in ("npz", "npy", "inside") else 10.0
    assert preds.read(0) == pytest.approx(np.full((H, W), value, np.float32))


def test_per_frame_npy_maps_are_not_taken_for_a_video(tmp_path):
    # .npy maps named like frames (even of frames the data does not have) are per-frame maps
    _maps(tmp_path, ".npy", frames=[0, 1, 2, 7])
    preds = open_predictions(tmp_path, _sequence())
    assert preds.video is None and preds.ext == ".npy"


def test_evaluate_refuses_two_formats_in_one_line(tmp_path, capsys):
    data = tmp_path / "data"
    image = np.full((H, W, 3), 128, np.uint8)
    for f in range(FRAMES):
        (data / REL / "data").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(data / REL / "data" / f"{f:010d}.png"), image)
        gt = data / DATE / DRIVE / "proj_depth" / "groundtruth" / CAM / f"{f:010d}.png"
        write_depth_png(gt, np.full((H, W), 10.0, np.float32))
    pred = tmp_path / "pred"
    _maps(pred, ".png")
    npz = _video(pred / (str(REL) + ".npz"))
    argv = ["evaluate", "--pred", str(pred), "--data", str(data), "--quiet", "--crop", "none"]
    assert main(argv) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(npz) in err and "0000000000.png" in err and "keep one" in err


def test_monodepth2_shaped_maps_are_read_once_named_after_their_frames(tmp_path):
    """Monodepth2 saves 1×1×H×W disparities: read as H×W maps (named NNNNNNNNNN.npy; with its
    '_disp' suffix they are refused with that advice, not as two per-video files)."""
    from flowgru.evaluate.formats import read_map

    path = tmp_path / "0000000000.npy"
    np.save(path, np.arange(H * W, dtype=np.float32).reshape(1, 1, H, W))
    assert read_map(path).shape == (H, W)
    for f in range(FRAMES):
        folder = tmp_path / "md2" / REL
        folder.mkdir(parents=True, exist_ok=True)
        np.save(folder / f"{f:010d}_disp.npy", np.ones((1, 1, H, W), np.float32))
    with pytest.raises(DataError, match=r"per-frame maps named with a suffix \('_disp'\)"):
        open_predictions(tmp_path / "md2", _sequence())


def test_a_predict_pair_with_depths_below_one_png_step_is_the_same_map(tmp_path):
    """A review's case: predict writes a positive depth below 1/256 m as 1/256 m in the PNG
    (never 0, "no depth"); the pair check ignored that floor and refused predict's own
    --npy output as two different formats."""
    from flowgru.engine.sinks import MIN_PNG_DEPTH
    from flowgru.evaluate.formats import same_maps

    depth = np.full((H, W), 10.0, np.float32)
    depth[0, :4] = 0.001  # --min-depth's default, below one PNG step
    png, npy = tmp_path / "0.png", tmp_path / "0.npy"
    write_depth_png(png, np.maximum(depth, MIN_PNG_DEPTH))  # as DepthPngSink writes it
    np.save(npy, depth)
    assert same_maps(png, npy)
    np.save(npy, depth * 2)
    assert not same_maps(png, npy)
