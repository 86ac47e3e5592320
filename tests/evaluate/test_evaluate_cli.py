"""``flowgru evaluate`` end to end on tiny KITTI-layout roots written in the test."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from flowgru.cli import main
from flowgru.errors import DataError
from flowgru.evaluate.runner import evaluate, evaluate_detailed
from flowgru.io.depth_png import read_depth_png, write_depth_png
from flowgru.io.flo import write_flo

DATE, DRIVE, CAM = "2011_09_26", "2011_09_26_drive_0001_sync", "image_02"
H, W, FRAMES = 40, 96, 4
CONTRACT = {
    "abs_rel",
    "sq_rel",
    "rmse",
    "rmse_log",
    "a1",
    "a2",
    "a3",
    "tdt",
    "tdt_lt1",
    "tdt_lt2",
    "tdt_lt3",
    "frames",
    "tdt_frames",
}


def _name(frame: int, ext: str) -> str:
    return f"{frame:010d}{ext}"


def _depth() -> np.ndarray:
    """A dense depth map whose values are exact in uint16 PNG (multiples of 1/256 m)."""
    yy, xx = np.mgrid[0:H, 0:W]
    return (np.round((5.0 + 0.3 * yy + 0.1 * xx) * 256) / 256).astype(np.float32)


@pytest.fixture
def kitti_root(tmp_path: Path) -> Path:
    """A static scene: the same textured frame and the same dense GT (with holes) 4 times."""
    root = tmp_path / "data"
    drive = root / DATE / DRIVE
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (5, 5), 0)
    gt = _depth()
    gt[::3, ::2] = 0  # holes
    for frame in range(FRAMES):
        (drive / CAM / "data").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(drive / CAM / "data" / _name(frame, ".png")), image[..., ::-1])
        write_depth_png(drive / "proj_depth" / "groundtruth" / CAM / _name(frame, ".png"), gt)
    return root


def write_predictions(pred: Path, depth_of_frame, frames=range(FRAMES)) -> Path:
    for frame in frames:
        write_depth_png(pred / DATE / DRIVE / CAM / _name(frame, ".png"), depth_of_frame(frame))
    return pred


def zero_flows(folder: Path, frames=range(1, FRAMES)) -> Path:
    for frame in frames:
        write_flo(folder / DATE / DRIVE / CAM / _name(frame, ".flo"), np.zeros((H, W, 2)))
    return folder


def test_cli_end_to_end_perfect_prediction(kitti_root, tmp_path, capsys):
    pred = write_predictions(tmp_path / "pred", lambda f: _depth() * 2)  # median scaling fixes
    flows = zero_flows(tmp_path / "flows")
    out = tmp_path / "out"
    rc = main(
        [
            "evaluate",
            "--pred",
            str(pred),
            "--data",
            str(kitti_root),
            "--tdt-flow",
            str(flows),
            "--out",
            str(out / "m.json"),
            "--per-frame",
            str(out / "f.csv"),
            "--plot",
            str(out / "tdt.png"),
            "--table",
            str(out / "t.md"),
            "--label",
            "GTx2",
        ]
    )
    assert rc == 0
    result = json.loads((out / "m.json").read_text())
    extra = {"tae", "tae_frames", "opw", "opw_frames", "tae_protocol", "opw_protocol"}
    assert set(result) == CONTRACT | extra | {
        "settings",
        "opw_flow",
        "scenes",
        "tdt_unscaled_pairs",
    }
    assert result["opw_protocol"] == "flowgru" and result["scenes"]
    assert result["tdt_unscaled_pairs"] == 0  # every frame has ground truth
    assert result["frames"] == FRAMES and result["tdt_frames"] == FRAMES - 1
    assert result["abs_rel"] < 1e-6 and result["a1"] == 1.0 and result["rmse"] < 1e-4
    assert result["tdt"] == pytest.approx(0.0, abs=1e-6) and result["tdt_lt1"] == 1.0
    s = result["settings"]
    assert s["crop"] == "garg" and s["protocol"] == "paper" and s["cap"] == 80.0
    assert s["median_scaling"] is True and s["tdt_flow"] == str(flows)
    assert s["label"] == "GTx2" and "version" in s
    rows = list(csv.DictReader((out / "f.csv").open()))
    assert [int(r["frame"]) for r in rows] == list(range(FRAMES))
    assert rows[0]["tdt"] == "" and float(rows[1]["scale"]) == pytest.approx(0.5)
    assert (out / "tdt.png").read_bytes()[:4] == b"\x89PNG"
    stdout = capsys.readouterr().out
    assert "| GTx2 | 0-80m | 0.000 |" in stdout
    assert stdout == (out / "t.md").read_text()


def test_known_tdt_without_median_scaling(kitti_root, tmp_path):
    # frame 2 is 1.5 m further than the rest: |D1-D0| = 0, |D2-D1| = |D3-D2| = 1.5 on every
    # (confident: static) pixel, so TDT = (0 + 1.5 + 1.5) / 3 and TDT<1 = (1 + 0 + 0) / 3.
    pred = write_predictions(tmp_path / "pred", lambda f: _depth() + (1.5 if f == 2 else 0.0))
    flows = zero_flows(tmp_path / "flows")
    common = dict(tdt_flow=str(flows), median_scaling=False, crop="none")
    result = evaluate(pred, kitti_root, **common)
    assert result["tdt"] == pytest.approx(1.0)
    assert result["tdt_lt1"] == pytest.approx(1 / 3)
    assert result["tdt_lt2"] == 1.0
    # the official script scores frames 2..N-2 only: here frame 2, |D2 - D1| = 1.5
    official = evaluate(pred, kitti_root, protocol="official", **common)
    assert official["tdt"] == pytest.approx(1.5) and official["tdt_frames"] == 1
    assert official["settings"]["protocol"] == "official"
    assert official["settings"]["tdt_frame_range"] == "2..N-2"


def test_default_farneback_flow_and_1_50_cap(kitti_root, tmp_path, capsys):
    pred = write_predictions(tmp_path / "pred", lambda f: _depth() * 3)
    rc = main(
        [
            "evaluate",
            "--pred",
            str(pred),
            "--data",
            str(kitti_root),
            "--cap",
            "50",
            "--min-depth",
            "1",
            "--out",
            str(tmp_path / "m.json"),
            "--crop",
            "eigen",
            "--tdt-raw-without-gt",
        ]
    )
    assert rc == 0
    result = json.loads((tmp_path / "m.json").read_text())
    assert result["settings"]["tdt_flow"] == "farneback" and result["tdt_frames"] == 3
    assert result["settings"]["tdt_borrow_scale"] is False
    assert result["settings"]["crop"] == "eigen" and result["settings"]["min_depth"] == 1.0
    assert result["tdt"] < 0.05  # static scene: Farneback finds (almost) no motion
    assert result["a1"] == 1.0
    assert "| Ours | 1-50m |" in capsys.readouterr().out


def test_split_restricts_frames_and_uses_previous_prediction(kitti_root, tmp_path):
    pred = write_predictions(tmp_path / "pred", lambda f: _depth())
    split = tmp_path / "split.txt"
    split.write_text(f"{DATE}/{DRIVE} 0000000002 l\n")
    result = evaluate(pred, kitti_root, split=str(split), tdt_flow=str(zero_flows(tmp_path / "f")))
    assert result["frames"] == 1 and result["tdt_frames"] == 1
    other = tmp_path / "other.txt"
    other.write_text(f"{DATE}/{DRIVE} 0000000002 r\n")  # image_03: not in the data
    with pytest.raises(DataError, match="selects no frame"):
        evaluate(pred, kitti_root, split=str(other))


def test_ground_truth_flow_folder(kitti_root, tmp_path):
    for frame in range(1, FRAMES):
        write_flo(
            kitti_root / DATE / DRIVE / "flow_gt" / CAM / _name(frame, ".flo"), np.zeros((H, W, 2))
        )
    pred = write_predictions(tmp_path / "pred", lambda f: _depth())
    result = evaluate(pred, kitti_root, tdt_flow="gt")
    assert result["tdt_frames"] == 3 and result["tdt"] == pytest.approx(0.0, abs=1e-6)


def test_missing_predictions_are_listed(kitti_root, tmp_path, capsys):
    pred = write_predictions(tmp_path / "pred", lambda f: _depth(), frames=[0, 1])
    args = ["evaluate", "--pred", str(pred), "--data", str(kitti_root), "--no-tdt"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "2 frame(s) with ground truth have no prediction" in err
    assert _name(2, ".png") in err and "--allow-missing" in err
    assert main([*args, "--allow-missing", "--out", str(tmp_path / "m.json")]) == 0
    result = json.loads((tmp_path / "m.json").read_text())
    assert result["frames"] == 2 and result["tdt"] is None and result["tdt_frames"] == 0
    assert result["settings"]["missing_predictions"] == 2


def test_no_matching_predictions(kitti_root, tmp_path):
    (tmp_path / "pred" / "elsewhere").mkdir(parents=True)
    with pytest.raises(DataError, match="no prediction matches"):
        evaluate(tmp_path / "pred", kitti_root)
    with pytest.raises(DataError, match="prediction folder not found"):
        evaluate(tmp_path / "nope", kitti_root)


def test_bad_prediction_files_name_the_file(kitti_root, tmp_path, capsys):
    pred = write_predictions(tmp_path / "pred", lambda f: _depth())
    bad = pred / DATE / DRIVE / CAM / _name(1, ".png")
    cv2.imwrite(str(bad), np.full((H, W), 7, np.uint8))  # 8-bit, not uint16
    args = ["evaluate", "--pred", str(pred), "--data", str(kitti_root), "--no-tdt"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "uint16" in err
    write_depth_png(bad, np.zeros((H, W)))
    assert main(args) == 1
    err = capsys.readouterr().err
    assert str(bad) in err and "all zero" in err
    bad.write_bytes(b"\x89PNG truncated")
    assert main(args) == 1
    assert str(bad) in capsys.readouterr().err


def test_bad_options(kitti_root, tmp_path, capsys):
    pred = write_predictions(tmp_path / "pred", lambda f: _depth())
    assert (
        main(
            [
                "evaluate",
                "--pred",
                str(pred),
                "--data",
                str(kitti_root),
                "--tdt-flow",
                str(tmp_path / "no_such_dir"),
            ]
        )
        == 1
    )
    assert "tdt_flow" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["evaluate", "--pred", str(pred), "--data", str(kitti_root), "--crop", "x"])


def _shared() -> Path:
    env = os.environ.get("FLOWGRU_SHARED")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared"


SNIPPET = _shared() / "data" / "kitti_raw_snippet"


@pytest.mark.skipif(
    not SNIPPET.is_dir(), reason=f"KITTI snippet not found at {SNIPPET} (set FLOWGRU_SHARED)"
)
def test_kitti_snippet_with_velodyne_ground_truth(tmp_path):
    from flowgru.data.groundtruth import list_sequences

    (seq,) = list_sequences(SNIPPET)
    frames = seq.frames[:4]
    pred = tmp_path / "pred"
    for frame in frames:
        gt = seq.ground_truth(frame)
        assert gt is not None and (gt > 0).any()
        # GT-ish: 3 × GT where the Velodyne has a point, 3 × 20 m elsewhere
        write_depth_png(pred / seq.relative_path(frame), np.where(gt > 0, 3 * gt, 60.0))
    split = tmp_path / "split.txt"
    split.write_text("".join(f"{seq.key.rsplit('/', 1)[0]} {f:010d} l\n" for f in frames))
    ev = evaluate_detailed(pred, SNIPPET, split=str(split), tdt_flow="dis")
    result = ev.summary
    assert result["frames"] == 4 and result["tdt_frames"] == 3
    assert result["abs_rel"] < 2e-3 and result["a1"] == 1.0  # PNG rounding only
    assert all(r["scale"] == pytest.approx(1 / 3, rel=1e-3) for r in ev.records)
    assert 0 <= result["tdt"] < 80 and 0 <= result["tdt_lt3"] <= 1
    # the prediction written at the frame size is read back at the frame size
    assert read_depth_png(pred / seq.relative_path(frames[0])).shape == seq.size


def test_cityscapes_root(tmp_path):
    # frames 18..20 of one snippet; only frame 19 has a disparity map (depth = baseline·fx/d)
    root = tmp_path / "cs"
    rel = Path("val", "city")
    rng = np.random.default_rng(1)
    image = cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (5, 5), 0)
    for frame in (18, 19, 20):
        path = root / "leftImg8bit_sequence" / rel / f"city_000007_{frame:06d}_leftImg8bit.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), image)
    disp = np.where(np.arange(W)[None, :] < W // 2, 1.0, 2.0) * np.ones((H, 1))  # 20 m, 10 m
    raw = np.round(disp * 256 + 1).astype(np.uint16)
    (root / "disparity" / rel).mkdir(parents=True)
    cv2.imwrite(str(root / "disparity" / rel / "city_000007_000019_disparity.png"), raw)
    (root / "camera" / rel).mkdir(parents=True)
    (root / "camera" / rel / "city_000007_000019_camera.json").write_text(
        json.dumps({"extrinsic": {"baseline": 0.2}, "intrinsic": {"fx": 100.0}})
    )
    depth = (0.2 * 100.0 / disp).astype(np.float32)
    pred = tmp_path / "pred"
    for frame in (18, 19, 20):
        write_depth_png(pred / rel / f"city_000007_{frame:06d}.png", depth * 2)
    flows = tmp_path / "flows"
    for frame in (19, 20):
        write_flo(flows / rel / f"city_000007_{frame:06d}.flo", np.zeros((H, W, 2)))
    result = evaluate(pred, root, crop="none", tdt_flow=str(flows))
    assert result["frames"] == 1 and result["tdt_frames"] == 2
    assert result["abs_rel"] < 1e-6 and result["a1"] == 1.0
    # frames 18 and 20 borrow frame 19's ratio (1/2): every pair is on one scale
    assert result["tdt"] == pytest.approx(0.0, abs=1e-9)
    # raw frames 18, 20 (2·depth) against scaled 19 (depth): |2d - d| = d, mean (20 + 10) / 2
    raw = evaluate(pred, root, crop="none", tdt_flow=str(flows), tdt_borrow_scale=False)
    assert raw["tdt"] == pytest.approx(15.0, rel=1e-6)
    assert raw["tdt_lt3"] == 0.0
    assert evaluate(pred, root, crop="none", tdt_flow="farneback")["tdt"] < 0.5


def test_pair_ratios():
    from flowgru.evaluate.scoring import pair_ratios, tdt_depth

    assert pair_ratios(2.0, 3.0) == (2.0, 3.0)
    assert pair_ratios(None, 3.0) == (3.0, 3.0)
    assert pair_ratios(2.0, None) == (2.0, 2.0)
    assert pair_ratios(None, None) == (None, None)
    assert pair_ratios(None, 3.0, borrow=False) == (None, 3.0)
    pred = np.array([[10.0, 50.0]], np.float32)
    assert tdt_depth(pred, 2.0).tolist() == [[20.0, 80.0]]  # clamped to the cap
    assert tdt_depth(pred, None).tolist() == [[10.0, 50.0]]
