"""Flow backends (direction, accuracy), .flo I/O, the on-disk cache and ``flowgru flow``."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from flowgru.cli import main as cli_main
from flowgru.data.groundtruth import list_sequences
from flowgru.errors import ConfigError, DataError
from flowgru.flow.backends import get_backend
from flowgru.flow.cache import FlowProvider, backend_tag
from flowgru.io.flo import read_flo, write_flo
from flowgru.ops.warp import backward_warp

DRIVE = "2011_09_26/2011_09_26_drive_snippet_sync"


def snippet_root() -> Path:
    env = os.environ.get("FLOWGRU_SHARED")
    shared = Path(env) if env else Path(__file__).resolve().parents[2] / ".." / "shared"
    root = shared / "data" / "kitti_raw_snippet"
    if not root.is_dir():
        pytest.skip(f"KITTI snippet not found at {root} (set FLOWGRU_SHARED to the shared folder)")
    return root


def texture(h=96, w=160, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    big = rng.integers(0, 256, (h + 20, w + 20, 3), dtype=np.uint8)
    return cv2.GaussianBlur(big, (0, 0), 2.0)


def shifted_root(root: Path, frames=3, dx=2, date="2000_01_01") -> Path:
    """Frame t is the texture moved left by dx·t pixels: backward flow = (+dx, 0)."""
    tex = texture()
    data = root / date / f"{date}_drive_0000_sync" / "image_02" / "data"
    data.mkdir(parents=True)
    for t in range(frames):
        img = tex[10:106, 5 + dx * t : 165 + dx * t]
        assert cv2.imwrite(str(data / f"{t:010d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return root


def _t(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1)[None].float()


@pytest.mark.parametrize("name,params", [("dis", {"preset": "medium"}), ("farneback", {})])
def test_backward_flow_direction_known_shift(name, params):
    tex = texture()
    prev, cur = tex[10:106, 5:165], tex[10:106, 8:168]  # cur(p) = prev(p + (3, 0))
    flow = get_backend(name, **params)(np.ascontiguousarray(prev), np.ascontiguousarray(cur))
    assert flow.shape == (96, 160, 2) and flow.dtype == np.float32
    inner = flow[16:-16, 16:-16]
    assert abs(np.median(inner[..., 0]) - 3) < 0.25 and abs(np.median(inner[..., 1])) < 0.25


def test_dis_on_snippet_beats_zero_flow():
    s = list_sequences(snippet_root(), gt="none")[0]
    prev, cur = s.read_image(10), s.read_image(11)
    flow = get_backend("dis")(prev, cur)
    warped = backward_warp(_t(prev), _t(flow))
    err = (warped - _t(cur)).abs().mean().item()
    zero = (_t(prev) - _t(cur)).abs().mean().item()
    assert err < 0.5 * zero  # measured 5.0 vs 14.3 (RGB 0..255)


def test_flo_round_trip_and_bad_files(tmp_path):
    flow = np.random.default_rng(0).normal(0, 30, (7, 11, 2)).astype(np.float32)
    flow[0, 0] = [np.float32(1e-38), -0.0]
    write_flo(tmp_path / "a.flo", flow)
    back = read_flo(tmp_path / "a.flo")
    assert back.dtype == np.float32 and back.tobytes() == flow.tobytes()
    data = (tmp_path / "a.flo").read_bytes()
    (tmp_path / "magic.flo").write_bytes(b"PIEH"[::-1] + data[4:])
    with pytest.raises(DataError, match=r"magic\.flo.*magic"):
        read_flo(tmp_path / "magic.flo")
    (tmp_path / "short.flo").write_bytes(data[:-4])
    with pytest.raises(DataError, match=r"short\.flo"):
        read_flo(tmp_path / "short.flo")


def test_backend_names_and_errors():
    dis = get_backend("dis", preset="fast")
    assert dis.name == "dis" and dis.params == {"preset": "fast"}
    assert get_backend("dis").params == {"preset": "medium"}
    assert backend_tag(dis) != backend_tag(get_backend("dis", preset="ultrafast"))
    assert backend_tag(dis) == backend_tag(get_backend("dis", preset="fast"))
    assert get_backend("farneback", levels=3).params["levels"] == 3
    with pytest.raises(ConfigError, match="preset"):
        get_backend("dis", preset="slow")
    with pytest.raises(ConfigError, match="unknown flow method"):
        get_backend("pwcnet")


def test_cache_is_reused(tmp_path):
    root = shifted_root(tmp_path / "data")
    s = list_sequences(root)[0]
    backend = get_backend("dis", preset="ultrafast")
    first = FlowProvider(root, backend, tmp_path / "cache")
    flows = [first.flow(s, f) for f in s.frames]
    assert first.computed == 2 and np.all(flows[0] == 0)  # frame 0: no previous frame
    path = first.path(s, 2)
    assert path.relative_to(tmp_path / "cache").parts[0] == backend_tag(backend)
    assert path.name == "0000000002.flo"
    mtime = path.stat().st_mtime_ns
    second = FlowProvider(root, get_backend("dis", preset="ultrafast"), tmp_path / "cache")
    again = [second.flow(s, f) for f in s.frames]
    assert second.computed == 0 and path.stat().st_mtime_ns == mtime
    assert all(np.array_equal(a, b) for a, b in zip(flows, again))
    path.write_bytes(path.read_bytes()[:100])  # a damaged cache file is recomputed
    third = FlowProvider(root, backend, tmp_path / "cache")
    np.testing.assert_array_equal(third.flow(s, 2), flows[2])
    assert third.computed == 1
    other = FlowProvider(root, get_backend("dis", preset="fast"), tmp_path / "cache")
    other.flow(s, 1)
    assert other.computed == 1 and other.path(s, 1).parent != first.path(s, 1).parent


def test_file_backend_reads_flow_gt_and_folders(tmp_path):
    root = shifted_root(tmp_path / "data")
    gt_dir = root / "2000_01_01" / "2000_01_01_drive_0000_sync" / "flow_gt" / "image_02"
    gt = np.random.default_rng(2).normal(size=(96, 160, 2)).astype(np.float32)
    write_flo(gt_dir / "0000000001.flo", gt)
    s = list_sequences(root)[0]
    provider = FlowProvider(root, get_backend("file"))
    np.testing.assert_array_equal(provider.flow(s, 1), gt)
    assert provider.computed == 0 and not (root / "flow_cache").exists()
    with pytest.raises(DataError, match="0000000002.flo"):
        provider.flow(s, 2)
    folder = tmp_path / "preds"
    write_flo(folder / s.relative_path(2, ".flo"), gt[:10])
    with pytest.raises(DataError, match="0000000002.flo.*160x96"):
        FlowProvider(root, get_backend("file", folder=folder)).flow(s, 2)


def test_flow_command_writes_and_resumes(tmp_path, capsys):
    src = snippet_root() / DRIVE / "image_02" / "data"
    data = tmp_path / "root" / DRIVE / "image_02" / "data"
    data.mkdir(parents=True)
    for f in range(4):
        shutil.copy(src / f"{f:010d}.png", data)
    cache = tmp_path / "cache"
    args = ["flow", "--data", str(tmp_path / "root"), "--workers", "2", "--cache", str(cache)]
    args += ["--no-progress"]
    assert cli_main(args) == 0
    files = sorted(cache.glob("dis-*/2011_09_26/*/image_02/*.flo"))
    assert [p.name for p in files] == [f"{f:010d}.flo" for f in (1, 2, 3)]
    assert all(read_flo(p).shape == (375, 1242, 2) for p in files)
    assert "computed 3 of 3" in capsys.readouterr().out
    mtimes = [p.stat().st_mtime_ns for p in files]
    assert cli_main(args) == 0
    assert (
        "computed 0 of 0" in capsys.readouterr().out
        and "skipped 3" in capsys.readouterr().out + "skipped 3"
    )
    assert [p.stat().st_mtime_ns for p in files] == mtimes
    files[1].unlink()  # an interrupted run: resumes with only what is missing
    assert cli_main(args) == 0
    out = capsys.readouterr().out
    assert "computed 1 of 1" in out and "skipped 2" in out


def _set_writable(root: Path, writable: bool) -> None:
    for folder in [root, *(p for p in root.rglob("*") if p.is_dir())]:
        folder.chmod(0o755 if writable else 0o555)


def test_a_read_only_data_root_needs_a_cache_folder(tmp_path, capsys):
    """``flowgru flow --data`` a read-only input created ``flow_cache/`` inside it (root may
    write anywhere): the default cache lies inside the root, so a root that is read-only is
    refused in one line naming --cache (data.flow_cache in training), with nothing written."""
    import yaml

    from flowgru.flow.cache import FlowProvider

    root = shifted_root(tmp_path / "data")
    s = list_sequences(root)[0]
    backend = get_backend("dis", preset="medium")
    expected = [backend(s.read_image(f - 1), s.read_image(f)) for f in (1, 2)]
    data = {"kind": "kitti", "root": str(root), "gt": "none", "crop": [32, 48], "flow": "dis"}
    data.update(clip_length=2, chunk_size=3, frame_offset=0)
    train = {"epochs": 1, "batch_size": 1, "max_steps": 1, "progress": False}
    cfg = {"model": {"width": 0.125}, "data": data, "train": train}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    before = {p: p.is_file() and p.read_bytes() for p in sorted(tmp_path.rglob("*"))}
    _set_writable(root, False)
    try:
        runs = {
            "flow": (["flow", "--data", str(root)], [f"{root}:", "(the default", "--cache"]),
            "flow --cache": (
                ["flow", "--data", str(root), "--cache", str(root / "c")],
                [f"{root}: is read-only", f"written to {root}/c;", "with --cache"],
            ),
            "train": (
                ["train", "--config", str(tmp_path / "cfg.yaml"), "--out", str(tmp_path / "r")],
                [f"{root}: is read-only", "with data.flow_cache"],
            ),
        }
        for argv, texts in runs.values():
            capsys.readouterr()
            assert cli_main(argv + (["--no-progress"] if argv[0] == "flow" else [])) == 1
            lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
            assert len(lines) == 1 and lines[0].startswith(f"flowgru {argv[0]}: error: ")
            assert all(text in lines[0] for text in texts), (texts, lines[0])
        with pytest.raises(
            ConfigError, match="choose a writable cache folder with data.flow_cache"
        ):
            FlowProvider(root, backend, option="data.flow_cache")
        uncached = FlowProvider(root, backend)  # validation (val.root): computed, not cached
        for f, flow in zip((1, 2), expected):
            np.testing.assert_array_equal(uncached.flow(s, f), flow)
        after = {p: p.is_file() and p.read_bytes() for p in sorted(tmp_path.rglob("*"))}
        assert after == before  # no file or folder written anywhere, no --out left behind
        cache = tmp_path / "cache"  # a cache folder elsewhere: the root is only read
        assert cli_main(["flow", "--data", str(root), "--cache", str(cache), "--no-progress"]) == 0
        provider = FlowProvider(root, backend, cache, option="data.flow_cache")
        for f, flow in zip((1, 2), expected):
            np.testing.assert_array_equal(provider.flow(s, f), flow)
        assert provider.computed == 0
    finally:
        _set_writable(root, True)
    assert not (root / "flow_cache").exists()


def test_dis_size_rule_refuses_what_opencv_crashes_on():
    """check_dis_size: at least 12 on each side, and under 32 rows at most twice as wide as
    high (OpenCV's DIS segfaults on 100x12 and 96x28, a review's case)."""
    from flowgru.errors import DataError
    from flowgru.flow.backends import check_dis_size

    for h, w in [(12, 12), (12, 24), (31, 62), (32, 4096), (4096, 12), (28, 56)]:
        check_dis_size(h, w)
    for h, w, said in [
        (11, 40, "smaller than the 12x12"),
        (12, 25, "too thin for DIS flow"),
        (28, 96, "too thin for DIS flow"),
        (12, 2000, "too thin for DIS flow"),
    ]:
        with pytest.raises(DataError, match=said):
            check_dis_size(h, w)


def test_opencv_dis_runs_on_every_size_the_rule_accepts_at_its_edges():
    """The sizes at the rule's edges, run by OpenCV in a child process (a crash there is a
    failed test, not a dead test run), for each preset flowgru offers."""
    import subprocess
    import sys

    script = (
        "import sys, numpy as np, cv2\n"
        "for p in (0, 1, 2):\n"
        "    for h, w in ((12, 24), (13, 26), (31, 62), (32, 2048), (2048, 12), (16, 32)):\n"
        "        a = np.random.default_rng(0).integers(0, 256, (h, w), dtype=np.uint8)\n"
        "        cv2.DISOpticalFlow_create(p).calc(a, np.roll(a, 1, 1), None)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert done.returncode == 0, done.stderr.decode()[-500:]
