"""``flowgru evaluate --benchmark NAME``: each benchmark end to end on a tiny fixture in the
dataset's own layout, and the ScanNet TAE equal to VDA's protocol computed on the arrays."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from flowgru.choices import BENCHMARKS as BENCHMARK_NAMES
from flowgru.cli import main
from flowgru.errors import ConfigError
from flowgru.evaluate.benchmarks import BENCHMARKS, benchmark_settings
from flowgru.evaluate.tae import vda_tae

DEPTH_HW = (40, 48)  # the crop 8/8/11/11 leaves 24 x 26


def _scannet(root: Path, frames: int, seed: int = 0):
    """One SensReader-layout scene: a plane tilted in depth seen by a camera moving sideways
    and forward, depth PNGs in millimetres with holes, 4x4 poses and intrinsics."""
    rng = np.random.default_rng(seed)
    scene = root / "scene0000_00"
    for sub in ("color", "depth", "pose", "intrinsic"):
        (scene / sub).mkdir(parents=True)
    K = np.array([[40.0, 0, 24.0, 0], [0, 40.0, 20.0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.savetxt(scene / "intrinsic" / "intrinsic_depth.txt", K)
    cols = np.arange(DEPTH_HW[1])[None, :]
    gts, poses = [], []
    for i in range(frames):
        mm = (2000 + 30 * cols + 10 * i + rng.integers(0, 50, DEPTH_HW)).astype(np.uint16)
        mm[rng.random(DEPTH_HW) < 0.05] = 0  # holes
        cv2.imwrite(str(scene / "depth" / f"{i}.png"), mm)
        cv2.imwrite(str(scene / "color" / f"{i}.jpg"), np.full((*DEPTH_HW, 3), 90, np.uint8))
        pose = np.eye(4)
        pose[:3, 3] = (0.02 * i, 0.0, 0.01 * i)
        np.savetxt(scene / "pose" / f"{i}.txt", pose)
        gts.append(mm.astype(np.float32) / np.float32(1000.0))
        poses.append(pose)
    return scene, K[:3, :3], np.stack(gts), poses


def _run(tmp_path: Path, *args: str) -> dict:
    out = tmp_path / "m.json"
    assert main(["evaluate", *args, "--quiet", "--out", str(out)]) == 0
    return json.loads(out.read_text())


def test_scannet_tae_equals_the_vda_protocol(tmp_path):
    """14 frames: the benchmark scores frames 10..13 (its 10..179 clipped to the scene), one
    VDA-style T x H x W disparity array for the scene (frames 0..13)."""
    _, K, gts, poses = _scannet(tmp_path / "scannet", 14)
    rng = np.random.default_rng(5)
    disp = (0.7 / np.maximum(gts, 0.5) + 0.02 + rng.normal(0, 0.003, gts.shape)).astype(np.float32)
    pred = tmp_path / "pred"
    pred.mkdir()
    np.savez(pred / "scene0000_00_depths.npz", depths=disp)  # as VDA's run.py names it
    m = _run(
        tmp_path,
        "--benchmark",
        "scannet-tae",
        "--data",
        str(tmp_path / "scannet"),
        "--pred",
        str(pred),
        "--pred-kind",
        "disparity",
    )
    expected = vda_tae(disp[10:14], gts[10:14], K, poses[10:14], max_depth=10.0)
    assert m["tae"] == pytest.approx(expected, rel=1e-9) and m["tae_frames"] == 3
    assert m["tae_protocol"] == "vda" and m["settings"]["benchmark"] == "scannet-tae"
    assert m["scenes"]["scene0000_00"]["tae"] == m["tae"]
    assert m["frames"] == 4 and m["opw"] is None  # accuracy on the clip; no OPW
    assert m["settings"]["crop"] == "scannet" and m["settings"]["cap"] == 10.0


def test_scannet_accuracy_benchmark_strides_and_crops(tmp_path):
    """The ``scannet`` benchmark takes every 3rd frame: 7 frames -> 0, 3, 6; a per-frame
    prediction named by the export's index; true depth scores Abs Rel ~ 0."""
    scene, _, gts, _ = _scannet(tmp_path / "scannet", 7)
    pred = tmp_path / "pred" / "scene0000_00"
    pred.mkdir(parents=True)
    for i in (0, 3, 6):
        np.save(pred / f"{i}.npy", np.where(gts[i] > 0, gts[i], 3.0))
    m = _run(
        tmp_path,
        "--benchmark",
        "scannet",
        "--data",
        str(tmp_path / "scannet"),
        "--pred",
        str(tmp_path / "pred"),
        "--no-tdt",
    )
    assert m["frames"] == 3 and m["abs_rel"] < 1e-3
    assert m["settings"]["align"] == "vda-clip" and m["settings"]["layout"] == "scannet"
    assert m["settings"]["accuracy_mean"] == "clips" and m["scenes"]["scene0000_00"]["a1"] == 1.0


def _tum(folder: Path, n: int = 4, hw=(24, 32)):
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    rng = np.random.default_rng(3)
    rgb, depth, gt, maps = [], [], [], []
    for i in range(n):
        t = f"{100.0 + i / 30:.6f}"
        cv2.imwrite(str(folder / "rgb" / f"{t}.png"), rng.integers(0, 255, (*hw, 3), np.uint8))
        raw = rng.integers(5000, 30000, hw).astype(np.uint16)
        cv2.imwrite(str(folder / "depth" / f"{t}.png"), raw)
        rgb.append(f"{t} rgb/{t}.png")
        depth.append(f"{t} depth/{t}.png")
        gt.append(f"{t} {0.01 * i} 0 0 0 0 0 1")
        maps.append(raw / 5000.0)
    for name, lines in (("rgb", rgb), ("depth", depth), ("groundtruth", gt)):
        (folder / f"{name}.txt").write_text("\n".join(lines) + "\n")
    return [f"{100.0 + i / 30:.6f}" for i in range(n)], np.stack(maps)


def test_bonn_benchmark_with_nvds_opw(tmp_path):
    stems, maps = _tum(tmp_path / "bonn" / "rgbd_bonn_balloon")
    pred = tmp_path / "pred" / "rgbd_bonn_balloon"
    pred.mkdir(parents=True)
    for stem, d in zip(stems, maps, strict=True):
        np.save(pred / f"{stem}.npy", (1.0 / d).astype(np.float32))
    m = _run(
        tmp_path,
        "--benchmark",
        "bonn",
        "--data",
        str(tmp_path / "bonn"),
        "--pred",
        str(tmp_path / "pred"),
        "--pred-kind",
        "disparity",
    )
    assert m["frames"] == 4 and m["abs_rel"] < 1e-3
    assert m["opw_protocol"] == "nvds" and m["opw_frames"] == 3 and m["opw"] is not None
    assert m["opw_flow"] == "farneback" and m["tae_protocol"] == "flowgru"


def test_sintel_benchmark(tmp_path):
    import struct

    train = tmp_path / "sintel" / "training"
    rng = np.random.default_rng(4)
    tag = struct.pack("<f", 202021.25)
    maps = []
    for f in (1, 2, 3):
        for sub in ("final", "depth", "camdata_left"):
            (train / sub / "market_6").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(
            str(train / "final/market_6" / f"frame_{f:04d}.png"),
            rng.integers(0, 255, (16, 24, 3), np.uint8),
        )
        d = rng.uniform(2, 60, (16, 24)).astype(np.float32)
        (train / "depth/market_6" / f"frame_{f:04d}.dpt").write_bytes(
            tag + struct.pack("<ii", 24, 16) + d.tobytes()
        )
        M, N = (
            np.array([[20.0, 0, 12], [0, 20, 8], [0, 0, 1]]),
            np.hstack([np.eye(3), np.zeros((3, 1))]),
        )
        (train / "camdata_left/market_6" / f"frame_{f:04d}.cam").write_bytes(
            tag + M.tobytes() + N.tobytes()
        )
        maps.append(d)
    pred = tmp_path / "pred"
    pred.mkdir()
    np.save(pred / "market_6.npy", np.stack(maps))
    m = _run(
        tmp_path,
        "--benchmark",
        "sintel",
        "--data",
        str(tmp_path / "sintel"),
        "--pred",
        str(pred),
        "--no-opw",
    )
    assert m["frames"] == 3 and m["abs_rel"] < 1e-3 and m["settings"]["cap"] == 70.0
    assert m["settings"]["layout_options"]["pass_name"] == "final"


def test_benchmark_fixed_settings_and_registry(tmp_path, capsys):
    assert tuple(BENCHMARKS) == BENCHMARK_NAMES
    with pytest.raises(ConfigError, match="fixes --cap"):
        benchmark_settings("scannet-tae", cap=80.0)
    s = benchmark_settings("kitti-eigen", pred_kind="disparity")
    assert s["split"] == "eigen-test-drives" and s["crop"] == "kitti-vda" and s["cap"] == 80.0
    assert s["clip_frames"] == 110 and s["pred_kind"] == "disparity"
    _scannet(tmp_path / "scannet", 2)
    args = ["evaluate", "--benchmark", "scannet-tae", "--data", str(tmp_path / "scannet")]
    assert main([*args, "--pred", str(tmp_path), "--cap", "80", "--quiet"]) != 0
    err = capsys.readouterr().err.strip()
    assert "fixes --cap" in err and len(err.splitlines()) == 1


def test_several_methods_in_one_table(tmp_path, capsys):
    """``--pred NAME=DIR`` twice: one Markdown table and one CSV of both methods with the
    alignment, protocols and flow in the caption; ``--out`` holds each method's JSON."""
    import csv

    stems, maps = _tum(tmp_path / "bonn" / "rgbd_bonn_balloon")
    rng = np.random.default_rng(6)
    for name, noise in (("exact", 0.0), ("noisy", 0.05)):
        folder = tmp_path / name / "rgbd_bonn_balloon"
        folder.mkdir(parents=True)
        for stem, d in zip(stems, maps, strict=True):
            disp = (1.0 / d) * (1 + noise * rng.standard_normal(d.shape))
            np.save(folder / f"{stem}.npy", disp.astype(np.float32))
    out, md, table_csv = tmp_path / "m.json", tmp_path / "t.md", tmp_path / "t.csv"
    args = ["evaluate", "--benchmark", "bonn", "--data", str(tmp_path / "bonn")]
    args += ["--pred", f"exact={tmp_path / 'exact'}", "--pred", f"noisy={tmp_path / 'noisy'}"]
    args += ["--pred-kind", "disparity", "--quiet", "--out", str(out), "--table", str(md)]
    assert main([*args, "--csv", str(table_csv)]) == 0
    text = md.read_text()
    assert "| exact |" in text and "| noisy |" in text and capsys.readouterr().out == text
    for phrase in ("benchmark bonn", "alignment vda-clip", "OPW protocol nvds"):
        assert phrase in text
    assert "OPW flow farneback" in text and "TAE protocol flowgru" in text
    lines = table_csv.read_text().splitlines()
    assert lines[0].startswith("# Depth accuracy")
    rows = list(csv.DictReader(lines[1:]))
    assert [r["method"] for r in rows] == ["exact", "noisy"]
    assert float(rows[0]["abs_rel"]) < 1e-3 < float(rows[1]["abs_rel"])
    saved = json.loads(out.read_text())
    assert set(saved["methods"]) == {"exact", "noisy"}
    assert saved["methods"]["noisy"]["opw_protocol"] == "nvds"
    assert main([*args, "--plot", str(tmp_path / "p.png")]) != 0
    err = capsys.readouterr().err.strip()
    assert "--plot take one --pred" in err and len(err.splitlines()) == 1
    args[args.index(f"noisy={tmp_path / 'noisy'}")] = f"exact={tmp_path / 'noisy'}"
    assert main(args) != 0
    assert "'exact' given twice" in capsys.readouterr().err


def test_nyu_benchmark(tmp_path):
    """NYU-v2 sync sequences: the nyu crop keeps rows 45:471, columns 41:601 (here 45:60,
    41:56 of a 60 x 56 frame); no poses, so TAE is skipped and says why."""
    scene = tmp_path / "nyu" / "sync" / "office_0001"
    scene.mkdir(parents=True)
    pred = tmp_path / "pred" / "office_0001"
    pred.mkdir(parents=True)
    rng = np.random.default_rng(8)
    for n in range(3):
        cv2.imwrite(str(scene / f"rgb_{n:05d}.jpg"), rng.integers(0, 255, (60, 56, 3), np.uint8))
        mm = rng.integers(800, 9000, (60, 56)).astype(np.uint16)
        cv2.imwrite(str(scene / f"sync_depth_{n:05d}.png"), mm)
        np.save(pred / f"rgb_{n:05d}.npy", mm.astype(np.float32) / 1000.0)
    m = _run(
        tmp_path,
        "--benchmark",
        "nyu",
        "--data",
        str(tmp_path / "nyu"),
        "--pred",
        str(tmp_path / "pred"),
    )
    assert m["frames"] == 3 and m["abs_rel"] < 1e-3 and m["settings"]["crop"] == "nyu"
    assert m["tae"] is None and "no camera poses" in m["settings"]["tae_skipped"]
    assert m["opw_protocol"] == "nvds" and m["opw_frames"] == 2


def test_kitti_eigen_benchmark_on_an_eigen_test_drive(tmp_path, capsys):
    """A synthetic drive renamed to one of the Eigen test drives: ``kitti-eigen`` selects it
    through the shipped split (the 27 others absent: an error naming the split, or scored
    with --allow-missing), 110-frame clips, the kitti-vda crop, and VDA's TAE on request."""
    from flowgru.data.synthetic import render, writer

    src = tmp_path / "synth"
    intr = render.Intrinsics.kitti(64, 24)
    writer.write_calib(src, intr)
    writer.write_drive(src, 1, 3, intr)
    root = tmp_path / "kitti"
    root.mkdir()
    (src / writer.DATE).rename(root / "2011_09_26")  # calibration and the drive
    (root / "2011_09_26" / writer.drive_name(1)).rename(
        root / "2011_09_26" / "2011_09_26_drive_0002_sync"
    )
    drive = root / "2011_09_26" / "2011_09_26_drive_0002_sync"
    gt = drive / "proj_depth" / "groundtruth" / "image_02"
    pred = tmp_path / "pred" / "2011_09_26" / "2011_09_26_drive_0002_sync" / "image_02"
    pred.mkdir(parents=True)
    for f in range(3):
        depth = cv2.imread(str(gt / f"{f:010d}.png"), cv2.IMREAD_UNCHANGED) / 256.0
        np.save(pred / f"{f:010d}.npy", np.where(depth > 0, depth, 50.0).astype(np.float32))
    args = ["evaluate", "--benchmark", "kitti-eigen", "--data", str(root)]
    args += ["--pred", str(tmp_path / "pred"), "--tdt-flow", "gt", "--quiet"]
    assert main(args) != 0
    err = capsys.readouterr().err.strip()
    assert "eigen-test-drives" in err and "--allow-missing" in err and len(err.splitlines()) == 1
    m = _run(tmp_path, *args[1:-1], "--allow-missing", "--tae-protocol", "vda")
    assert m["frames"] == 3 and m["abs_rel"] < 1e-3 and m["settings"]["crop"] == "kitti-vda"
    assert m["tae_protocol"] == "vda" and m["tae_frames"] == 2 and m["opw_protocol"] == "nvds"
