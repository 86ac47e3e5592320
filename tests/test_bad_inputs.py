"""A catalogue of bad inputs and faults, each run through the CLI in-process.

Every case asserts: the exit code is non-zero, stderr is one line (no traceback) that names
the file (or option) and the problem, and nothing under the test folder was written, changed
or lost. A positive control shows the same setup succeeds when nothing is wrong.
"""

from __future__ import annotations

import errno
import pickle
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

sys.path.insert(0, str(Path(__file__).parent / "reliability"))
from reliability_helpers import (  # noqa: E402
    DATE,
    DRIVE,
    SEQ,
    kitti_root,
    snapshot,
    write_frames,
    write_predictions,
)

from flowgru.cli import main  # noqa: E402
from flowgru.io.flo import encode_flo  # noqa: E402
from flowgru.model import FlowGRU, ModelConfig  # noqa: E402
from flowgru.weights import save_weights  # noqa: E402

TINY_TRAIN = {
    "model": {"width": 0.125},
    "data": {"kind": "toy", "crop": [32, 64], "clip_length": 2, "chunk_size": 2, "samples": 4},
    "train": {"epochs": 1, "batch_size": 4, "max_steps": 1, "progress": False},
}


@dataclass
class Case:
    """``setup(tmp) -> (argv, expected)``: ``expected`` are substrings of the one-line error
    (the file or option named, and the problem); ``{tmp}`` in them is the test folder."""

    name: str
    setup: Callable[[Path], tuple[list[str], list[str]]]
    code: int = 1


def _ckpt(tmp: Path) -> Path:
    path = tmp / "model.safetensors"
    torch.manual_seed(0)
    save_weights(path, FlowGRU(ModelConfig(width=0.125)))
    return path


def _predict(tmp: Path, *extra: str, frames: Path | None = None, ckpt: Path | None = None):
    frames = frames if frames is not None else write_frames(tmp / "frames")
    ckpt = ckpt if ckpt is not None else _ckpt(tmp)
    argv = ["predict", str(frames), "--checkpoint", str(ckpt), "--quiet", "--no-video"]
    return argv + ["--device", "cpu", *extra]


def _evaluate(tmp: Path, *extra: str, root: Path | None = None, pred: Path | None = None):
    root = root if root is not None else kitti_root(tmp / "data")
    pred = pred if pred is not None else write_predictions(tmp / "pred")
    return ["evaluate", "--pred", str(pred), "--data", str(root), "--quiet", *extra]


def _train(tmp: Path, cfg: dict | str | None = None, *extra: str):
    path = tmp / "cfg.yaml"
    if isinstance(cfg, str):
        path.write_text(cfg, encoding="utf-8")
    else:
        path.write_text(yaml.safe_dump(cfg if cfg is not None else TINY_TRAIN))
    return ["train", "--config", str(path), "--out", str(tmp / "run"), *extra]


class _Exploit:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


# ------------------------------------------------------------------------------ predict
def p_missing_input(t):
    return _predict(t, frames=t / "nope") + ["--out", str(t / "o")], [f"{t}/nope", "not found"]


def p_out_is_input(t):
    f = write_frames(t / "frames")
    return _predict(t, "--out", str(f), frames=f), [f"{t}/frames", "input folder"]


def p_out_inside_input(t):
    f = write_frames(t / "frames")
    return _predict(t, "--out", str(f / "d"), frames=f), [f"{t}/frames", "inside the input"]


def p_out_is_file(t):
    (t / "o").write_text("keep")
    return _predict(t, "--out", str(t / "o")), [f"{t}/o", "not a folder"]


def p_out_under_file(t):
    (t / "o").write_text("keep")
    return _predict(t, "--out", str(t / "o" / "x")), [f"{t}/o", "is a file"]


def p_ckpt_missing(t):
    return _predict(t, "--out", str(t / "o"), ckpt=t / "none.pt"), [f"{t}/none.pt", "no such"]


def p_ckpt_pickle_exploit(t):
    path = t / "evil.pt"
    path.write_bytes(pickle.dumps({"model": _Exploit(t / "PWNED")}, protocol=2))
    return _predict(t, "--out", str(t / "o"), ckpt=path), [str(path), "refused to load"]


def p_ckpt_empty(t):
    (t / "e.pt").write_bytes(b"")
    return _predict(t, "--out", str(t / "o"), ckpt=t / "e.pt"), [f"{t}/e.pt", "empty (0 bytes)"]


def p_ckpt_safetensors_renamed(t):
    (t / "m.pt").write_bytes(_ckpt(t).read_bytes())
    (t / "model.safetensors").unlink()
    argv = _predict(t, "--out", str(t / "o"), ckpt=t / "m.pt")
    return argv, [f"{t}/m.pt", "without the .safetensors extension"]


def p_ckpt_truncated_safetensors(t):
    path = _ckpt(t)
    path.write_bytes(path.read_bytes()[:100])
    return _predict(t, "--out", str(t / "o"), ckpt=path), [str(path), "not a readable"]


def p_ckpt_other_file(t):
    (t / "c.pt").write_bytes(b"\x00" * 64)
    return _predict(t, "--out", str(t / "o"), ckpt=t / "c.pt"), [f"{t}/c.pt", "not a readable"]


def p_ckpt_onnx(t):
    """A review's case: an ONNX model as --checkpoint read as "Unsupported operand 8"."""
    (t / "m.onnx").write_bytes(b"\x08\x07\x12\x07pytorch" + b"\x00" * 32)
    argv = _predict(t, "--out", str(t / "o"), ckpt=t / "m.onnx")
    return argv, [f"{t}/m.onnx", "it is an ONNX model"]


def p_ckpt_json(t):
    (t / "m.json").write_text('{"weights": 1}\n')
    argv = _predict(t, "--out", str(t / "o"), ckpt=t / "m.json")
    return argv, [f"{t}/m.json", "it is a JSON file"]


def p_cuts_device(t):
    """A review's case: ``--cuts /dev/zero`` was called a folder."""
    return _predict(t, "--out", str(t / "o"), "--cuts", "/dev/zero"), [
        "/dev/zero: --cuts is not a regular file"
    ]


def p_cameras_for_an_image_folder(t):
    """A review's case: ``--cameras 3`` on an image folder was ignored without a word."""
    return _predict(t, "--out", str(t / "o"), "--cameras", "3"), [
        "--cameras 3",
        "is a folder of images, of one camera",
    ]


def t_width_below_one_channel(t):
    """A review's case: ``model.width=1e-9`` built a network of one-channel layers."""
    cfg = {**TINY_TRAIN, "model": {"width": 1e-9}}
    return _train(t, cfg), ["model.width must be a number in [0.03125, 4]"]


def b_stream_options_before_the_timings(t):
    """A review's case: --stream-backend turbo was refused after the network timings."""
    argv = ["bench", "--size", "64x32", "--stream", "bundled@64x32", "--stream-backend", "turbo"]
    return argv, ["--stream-backend: 'turbo' is not one of"]


def b_stream_segments_past_the_frames(t):
    argv = ["bench", "--size", "64x32", "--stream", "bundled@64x32", "--stream-frames", "3"]
    return argv + ["--stream-segments", "10"], ["--stream-segments must be between 1 and"]


def b_width_below_one_channel(t):
    return ["bench", "--width", "1e-9", "--size", "64x32"], ["--width", "[0.03125, 4]"]


def p_folder_without_images(t):
    (t / "empty").mkdir()
    argv = _predict(t, "--out", str(t / "o"), frames=t / "empty")
    return argv, [f"{t}/empty", "not a video, an image folder"]


def p_corrupt_first_frame(t):
    f = write_frames(t / "frames")
    (f / "0.png").write_bytes((f / "0.png").read_bytes()[:60])
    return _predict(t, "--out", str(t / "o"), frames=f), [f"{t}/frames/0.png", "not a readable"]


def p_frames_of_two_sizes(t):
    f = write_frames(t / "frames")
    cv2.imwrite(str(f / "0.png"), np.zeros((40, 40, 3), np.uint8))
    return _predict(t, "--out", str(t / "o"), frames=f), [f"{t}/frames/1.png", "the first frame"]


def p_frames_too_small_for_dis(t):
    f = write_frames(t / "frames", size=(8, 40))
    return _predict(t, "--out", str(t / "o"), frames=f), [f"{t}/frames/0.png", "12x12"]


def p_frame_in_a_format_not_read(t):
    f = write_frames(t / "frames")
    cv2.imwrite(str(f / "9.webp"), cv2.imread(str(f / "0.png")))  # the last frame, left out
    return _predict(t, "--out", str(t / "o"), frames=f), [
        f"{t}/frames/9.webp",
        ".webp images are not read as frames here",
    ]


def p_folder_of_images_in_a_format_not_read(t):
    (t / "webp").mkdir()
    for i in range(3):
        cv2.imwrite(str(t / "webp" / f"{i}.webp"), np.zeros((32, 48, 3), np.uint8))
    argv = _predict(t, "--out", str(t / "o"), frames=t / "webp")
    return argv, [f"{t}/webp/0.webp and 2 more", ".webp images are not read"]


def e_kitti_frames_not_png(t):
    root = kitti_root(t / "data")
    data = root / DATE / DRIVE / "image_02" / "data"
    cv2.imwrite(str(data / "0000000004.jpg"), cv2.imread(str(data / "0000000000.png")))
    return _evaluate(t, root=root), [f"{data}/0000000004.jpg", "(read: .png)"]


def p_frames_too_thin_for_dis(t):
    # 100x12 passed the 12x12 check and segfaulted OpenCV's DIS (exit 139, no line at all)
    f = write_frames(t / "frames", size=(12, 100))
    return _predict(t, "--out", str(t / "o"), frames=f), [
        f"{t}/frames/0.png",
        "too thin for DIS flow",
        "or the farneback flow",
    ]


def s_frames_too_thin_for_dis(t):
    frames = write_frames(t / "frames", size=(12, 100))
    pred = _stab_maps(t, [np.full((12, 100), 5.0)] * 3)
    return _stab(t, t / "o", pred=pred, frames=frames), [
        f"{t}/frames/0.png",
        "too thin for DIS flow",
        "this command's flow is DIS",
    ]


def p_ckpt_a_device(t):
    # /dev/null exists: it was called "no such checkpoint file"
    return _predict(t, "--out", str(t / "o"), ckpt=Path("/dev/null")), [
        "/dev/null: is a device, not a checkpoint file"
    ]


def p_not_a_video(t):
    (t / "clip.mp4").write_bytes(b"definitely not a video" * 10)
    argv = _predict(t, "--out", str(t / "o"), frames=t / "clip.mp4")
    return argv, [f"{t}/clip.mp4", "not a readable video"]


def p_unknown_extension(t):
    (t / "notes.txt").write_text("hello")
    argv = _predict(t, "--out", str(t / "o"), frames=t / "notes.txt")
    return argv, [f"{t}/notes.txt", "not a video"]


def p_bad_cameras(t):
    return _predict(t, "--out", str(t / "o"), "--cameras", "two"), ["--cameras", "numbers"]


def x_synth_frames_beyond_reason(t):
    argv = ["synth", "--out", str(t / "s"), "--frames", "100000000000", "--size", "64x32"]
    return argv, ["--frames", "100000000000"]


def x_synth_drives_beyond_reason(t):
    argv = ["synth", "--out", str(t / "s"), "--drives", "1000000000", "--size", "64x32"]
    return argv, ["--drives must be between 1 and 100000"]


def x_synth_drives_beyond_the_disk(t):
    # it rendered drive after drive until the disk was full: 10¹¹ frames need 10¹⁷ bytes
    argv = ["synth", "--out", str(t / "s"), "--drives", "100000", "--frames", "1000000"]
    return argv, [f"{t}/s", "need at least", "GB free"]


def x_export_size_beyond_memory(t):
    argv = ["export", "--size", "16384x16384", "--no-check", "--onnx", str(t / "x.onnx")]
    return argv, ["--size 16384x16384", "GiB of memory"]


def x_bench_size_beyond_memory(t):
    argv = ["bench", "--size", "16384x16384", "--width", "0.25", "--no-onnx", "--stream", "none"]
    return argv, ["--size 16384x16384", "GiB of memory"]


def x_bench_threads_out_of_range(t):
    return ["bench", "--size", "64x32", "--threads", "100000"], ["--threads", "100000"]


def p_int8_on_jit(t):
    argv = _predict(t, "--out", str(t / "o"), "--precision", "int8", "--backend", "jit")
    return argv, ["int8", "eager"]


def _tensors(width: float = 0.125) -> dict:
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=width))
    return {k: v.contiguous() for k, v in model.state_dict().items()}, model.config.to_dict()


def _raw_ckpt(t: Path, tensors: dict, config: dict) -> Path:
    import json

    from safetensors.torch import save_file

    path = t / "raw.safetensors"
    save_file(tensors, str(path), metadata={"flowgru_config": json.dumps(config)})
    return path


def p_ckpt_bool_weights(t):
    tensors, config = _tensors()
    name = next(iter(tensors))
    tensors[name] = tensors[name] > 0
    path = _raw_ckpt(t, tensors, config)
    return _predict(t, "--out", str(t / "o"), ckpt=path), [str(path), name, "is bool"]


def p_ckpt_shapes_of_another_width(t):
    tensors, _ = _tensors(0.25)
    _, config = _tensors(0.125)
    path = _raw_ckpt(t, tensors, config)
    return _predict(t, "--out", str(t / "o"), ckpt=path), [str(path), "tensor shapes differ"]


def p_ckpt_config_kernel_float(t):
    tensors, config = _tensors()
    path = _raw_ckpt(t, tensors, {**config, "decoder_kernel": 3.0})
    argv = _predict(t, "--out", str(t / "o"), ckpt=path)
    return argv, [str(path), "model.decoder_kernel must be an integer"]


def p_ckpt_nan_weights(t):
    tensors, config = _tensors()
    name = [k for k, v in tensors.items() if v.is_floating_point()][-1]
    tensors[name] = torch.full_like(tensors[name], float("nan"))
    path = _raw_ckpt(t, tensors, config)
    return _predict(t, "--out", str(t / "o"), ckpt=path), [str(path), name, "NaN"]


def p_ckpt_pt_model_is_list(t):
    _, config = _tensors()
    torch.save({"model": [1, 2], "config": {"model": config}}, t / "l.pt")
    return _predict(t, "--out", str(t / "o"), ckpt=t / "l.pt"), [f"{t}/l.pt", "'model' is a list"]


def p_duplicate_frame_numbers(t):
    f = write_frames(t / "frames")
    (f / "0000000001.png").write_bytes((f / "2.png").read_bytes())
    argv = _predict(t, "--out", str(t / "o"), frames=f)
    return argv, [f"{t}/frames/1.png", "same frame as", "0000000001.png"]


def p_jpeg_header_60000_square(t):
    (t / "jf").mkdir()
    ok, buf = cv2.imencode(".jpg", np.zeros((32, 48, 3), np.uint8))
    data = bytearray(buf.tobytes())
    sof = data.find(b"\xff\xc0")
    data[sof + 5 : sof + 9] = (60000).to_bytes(2, "big") * 2  # height, width
    (t / "jf" / "0.jpg").write_bytes(bytes(data))
    argv = _predict(t, "--out", str(t / "o"), frames=t / "jf")
    return argv, [f"{t}/jf/0.jpg", "60000x60000", "more than"]


def p_min_depth_beyond_png(t):
    return _predict(t, "--out", str(t / "o"), "--min-depth", "1e9"), [
        "--min-depth",
        "[0, 255.996)",
        "1000000000.0",
    ]


def p_min_depth_nan(t):
    return _predict(t, "--out", str(t / "o"), "--min-depth", "nan"), ["--min-depth", "finite"]


def p_fps_nan(t):
    return _predict(t, "--out", str(t / "o"), "--fps", "nan"), ["--fps", "finite", "nan"]


def p_fps_negative(t):
    return _predict(t, "--out", str(t / "o"), "--fps", "-5"), ["--fps", "(0, 1000]", "-5"]


def p_image_folder_gap_strict(t):
    f = write_frames(t / "frames", count=4)
    (f / "3.png").rename(f / "5.png")
    argv = _predict(t, "--out", str(t / "o"), "--strict", frames=f)
    return argv, [f"{t}/frames", "1 gap", "between 2.png and 5.png", "(--strict)"]


def p_image_folder_that_is_also_a_root(t):
    root = kitti_root(t / "data", velodyne=False)
    write_frames(root)  # 0.png, 1.png, 2.png beside DATE/
    argv = _predict(t, "--out", str(t / "o"), frames=root)
    return argv, [f"{t}/data", "both an image folder (0.png and 2 more)", "KITTI raw", "ambiguous"]


def p_drive_folder_that_is_also_an_image_folder(t):
    root = kitti_root(t / "data", velodyne=False)
    drive = root / DATE / DRIVE
    write_frames(drive, count=1)  # a stray 0.png beside image_02/
    argv = _predict(t, "--out", str(t / "o"), frames=drive)
    return argv, [str(drive), "both an image folder (0.png)", "a drive folder of the KITTI root"]


def p_cuts_file_missing_inside_out(t):
    (t / "o").mkdir()
    argv = _predict(t, "--out", str(t / "o"), "--cuts", str(t / "o" / "cuts.txt"))
    return argv, [f"{t}/o/cuts.txt", "--cuts file not found"]


def p_cuts_key_of_no_sequence_strict(t):
    (t / "cuts.txt").write_text("1\nframez 2\n")
    argv = _predict(t, "--out", str(t / "o"), "--cuts", str(t / "cuts.txt"), "--strict")
    return argv, [f"{t}/cuts.txt", "line 2 (framez 2) names no sequence", "(--strict)"]


def p_cuts_past_the_last_frame_strict(t):
    (t / "cuts.txt").write_text("frames 7\n")
    argv = _predict(t, "--out", str(t / "o"), "--cuts", str(t / "cuts.txt"), "--strict")
    return argv, [f"{t}/cuts.txt", "line 1 (frames 7) lies past frames's last frame (position 2)"]


# ------------------------------------------------------------------------------ train
def t_existing_run(t):
    (t / "run").mkdir()
    (t / "run" / "config.yaml").write_text("old: run\n")
    # a run of a flowgru from before .flowgru_outputs.json: the trainer's start event
    (t / "run" / "log.jsonl").write_text('{"event": "start", "world_size": 1}\n')
    return _train(t), [f"{t}/run", "--resume", "--force"]


def t_run_like_files_of_the_users(t):
    (t / "run").mkdir()
    (t / "run" / "config.yaml").write_text("old: run\n")  # no log of flowgru's: the user's
    return _train(t, None, "--force"), [f"{t}/run/config.yaml", "was not written by flowgru train"]


def t_out_is_file(t):
    (t / "run").write_text("keep")
    return _train(t), [f"{t}/run", "not a folder"]


def t_config_missing(t):
    return ["train", "--config", str(t / "no.yaml"), "--out", str(t / "r")], [
        f"{t}/no.yaml",
        "no such config",
    ]


def t_invalid_yaml(t):
    return _train(t, "model: [1\n"), [f"{t}/cfg.yaml", "not valid YAML", "line 2"]


def t_yaml_not_mapping(t):
    return _train(t, "- 1\n- 2\n"), [f"{t}/cfg.yaml", "mapping"]


def t_yaml_not_utf8(t):
    (t / "cfg.yaml").write_bytes(b"\xff\xfe\x00model: 1")
    return ["train", "--config", str(t / "cfg.yaml"), "--out", str(t / "r")], [
        f"{t}/cfg.yaml",
        "UTF-8",
    ]


def t_unknown_key(t):
    return _train(t, {"train": {"epochz": 3}}), [f"{t}/cfg.yaml", "train.epochz"]


def t_wrong_type(t):
    return _train(t, {"train": {"epochs": "many"}}), [f"{t}/cfg.yaml", "train.epochs", "integer"]


def t_lr_nan(t):
    return _train(t, None, "--set", "optim.lr=.nan"), ["optim.lr", "finite"]


def t_lr_inf(t):
    return _train(t, None, "--set", "optim.lr=.inf"), ["optim.lr", "finite"]


def t_grad_clip_negative(t):
    # clip_grad_norm_ with a negative norm flips every gradient: the loss climbed, exit 0
    return _train(t, None, "--set", "optim.grad_clip=-10"), ["optim.grad_clip must be null or > 0"]


def t_eps_negative(t):
    return _train(t, None, "--set", "optim.eps=-1"), ["optim.eps must be > 0"]


def t_lr_huge(t):
    return _train(t, None, "--set", "optim.lr=1e300"), ["optim.lr must be at most 1000"]


def t_lr_text_nan(t):
    return _train(t, None, "--set", "optim.lr=nan"), ["optim.lr", "must be a number"]


def t_set_without_equals(t):
    return _train(t, None, "--set", "optim.lr"), ["--set", "key.sub=value"]


def t_resume_and_force(t):
    return _train(t, None, "--resume", "--force"), ["--resume", "--force", "exclude"]


def t_resume_other_width(t):
    run = t / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "log.jsonl").write_text('{"event": "start", "world_size": 1}\n')  # flowgru's run
    cfg = {"model": {"width": 0.25}}
    torch.save(
        {"model": {}, "optimizer": {}, "position": {}, "config": cfg},
        run / "checkpoints" / "ckpt_00000001.pt",
    )
    return _train(t, None, "--resume"), ["ckpt_00000001.pt", "cannot resume", "model.width=0.25"]


def t_foreign_checkpoints_folder(t):
    (t / "run" / "checkpoints").mkdir(parents=True)
    (t / "run" / "checkpoints" / "notes.txt").write_text("mine")
    return _train(t), [f"{t}/run/checkpoints", "not written by flowgru train", "move it"]


def t_foreign_checkpoints_folder_resume(t):
    (t / "run" / "checkpoints").mkdir(parents=True)
    (t / "run" / "checkpoints" / "notes.txt").write_text("mine")
    argv = _train(t, None, "--resume")
    return argv, [f"{t}/run/checkpoints", "not written by flowgru train", "another --out"]


def t_resume_other_lr(t):
    run = t / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "log.jsonl").write_text('{"event": "start", "world_size": 1}\n')  # flowgru's run
    cfg = {"model": {"width": 0.125}, "optim": {"lr": 1e-3, "milestones": [100, 140, 170]}}
    torch.save(
        {"model": {}, "optimizer": {}, "position": {}, "config": cfg},
        run / "checkpoints" / "ckpt_00000001.pt",
    )
    argv = _train(t, None, "--resume", "--set", "optim.lr=0.0005")
    return argv, ["ckpt_00000001.pt", "optim.lr=0.001 in the checkpoint (config asks 0.0005)"]


def t_init_from_blocked_pickle(t):
    import os

    class Call:
        def __reduce__(self):
            return (os.system, ("touch " + str(t / "PWNED"),))

    (t / "p5.pt").write_bytes(pickle.dumps({"model": Call()}, protocol=5))
    argv = _train(t, None, "--set", f"train.init_from={t / 'p5.pt'}")
    return argv, [f"{t}/p5.pt", "refused to load: the file asks to run code"]


def t_resume_other_batch_size(t):
    run = t / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "log.jsonl").write_text('{"event": "start", "world_size": 1}\n')  # flowgru's run
    cfg = {"model": {"width": 0.125}, "train": {"batch_size": 2, "seed": 0}}
    torch.save(
        {"model": {}, "optimizer": {}, "position": {}, "config": cfg},
        run / "checkpoints" / "ckpt_00000001.pt",
    )
    argv = _train(t, None, "--resume", "--set", "train.batch_size=4")
    return argv, ["ckpt_00000001.pt", "train.batch_size=2 in the checkpoint (config asks 4)"]


def t_duplicate_yaml_key(t):
    text = "train:\n  epochs: 1\n  epochs: 5\n"
    return _train(t, text), [f"{t}/cfg.yaml", "'epochs' given twice", "line 3"]


def t_yaml_key_not_a_name(t):
    return _train(t, "train:\n  1: 2\n"), [f"{t}/cfg.yaml", "key 1 is not a name"]


def t_yaml_nested_too_deeply(t):
    return _train(t, "a: " + "[" * 20000 + "]" * 20000 + "\n"), [f"{t}/cfg.yaml", "too deeply"]


def t_yaml_alias_bomb(t):
    # nine nested levels of ten aliases: 10⁹ values from 1 KB (it hung expanding them)
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    text = "\n".join(lines) + "\nmodel:\n  memory: *a9\n"
    return _train(t, text), [f"{t}/cfg.yaml", "more than 100,000 values", "aliases"]


def t_yaml_alias_inside_itself(t):
    return _train(t, "model:\n  memory: &m [*m]\n"), [
        f"{t}/cfg.yaml",
        "refers to a value that holds it",
    ]


def t_set_duplicate_key(t):
    argv = _train(t, None, "--set", "optim.betas={a: 1, a: 2}")
    return argv, ["--set optim.betas", "'a' given twice"]


def t_gt_root_missing(t):
    # a typo in data.gt_root trained on Velodyne depth (gt auto), or with no depth loss
    root = kitti_root(t / "data", velodyne=False)
    cfg = {**TINY_TRAIN, "data": {**TINY_TRAIN["data"], "kind": "kitti", "root": str(root)}}
    cfg["data"]["gt_root"] = str(t / "gt_typo")
    return _train(t, cfg), ["data.gt_root", f"{t}/gt_typo is not a folder"]


def t_gt_annotated_without_annotations(t):
    root = kitti_root(t / "data")
    cfg = {**TINY_TRAIN, "data": {**TINY_TRAIN["data"], "kind": "kitti", "root": str(root)}}
    cfg["data"]["gt"] = "annotated"
    return _train(t, cfg), ["data.gt is annotated, but no sequence", "without a depth loss"]


def t_flow_gt_without_flow_gt(t):
    # advice named evaluate's --tdt-flow; for val.flow it came after the first epoch
    root = kitti_root(t / "data")
    cfg = {**TINY_TRAIN, "data": {**TINY_TRAIN["data"], "kind": "kitti", "root": str(root)}}
    cfg["data"]["flow"] = "gt"
    return _train(t, cfg), ["data.flow is gt, but", "has no flow_gt folder", "set data.flow to"]


def t_workers_negative(t):
    return _train(t, None, "--set", "data.workers=-1"), ["data.workers", "in [0, 256]", "-1"]


def t_val_every_zero(t):
    return _train(t, None, "--set", "val.every=0"), ["val.every", ">= 1", "got 0"]


def t_crop_huge(t):
    return _train(t, None, "--set", "data.crop=[1000000,64]"), ["data.crop", "16384"]


# ------------------------------------------------------------------------------ evaluate
def e_kitti_duplicate_frame(t):
    root = kitti_root(t / "data")
    data = root / DATE / DRIVE / "image_02" / "data"
    (data / "1.png").write_bytes((data / "0000000002.png").read_bytes())
    return _evaluate(t, root=root), [f"{data}/1.png", "same frame as", "0000000001.png"]


def e_pred_missing(t):
    return _evaluate(t, pred=t / "nopred"), [f"{t}/nopred", "not found"]


def e_data_missing(t):
    return _evaluate(t, root=t / "nodata"), [f"{t}/nodata", "not found"]


def e_split_missing(t):
    return _evaluate(t, "--split", str(t / "s.txt")), [f"{t}/s.txt", "not found"]


def e_split_empty(t):
    (t / "s.txt").write_text("\n\n")
    return _evaluate(t, "--split", str(t / "s.txt")), [f"{t}/s.txt", "empty"]


def e_split_chunk_past_the_sequence(t):
    """A review's case: a train_video row whose 50-frame chunk lies past its 4-frame sequence
    was dropped without a word (absent frame and drive rows are refused)."""
    (t / "s.txt").write_text(f"{DATE}/{DRIVE}/image_02 0\n{DATE}/{DRIVE}/image_02 1\n")
    return _evaluate(t, "--split", str(t / "s.txt")), [
        f"{t}/s.txt",
        "1 entry names a frame",
        "image_02 chunk 1",
        "--allow-missing",
    ]


def e_split_bad_line(t):
    (t / "s.txt").write_text(f"{DATE}/{DRIVE} 1 l\nnot a split line\n")
    return _evaluate(t, "--split", str(t / "s.txt")), [f"{t}/s.txt", "line 2"]


def e_split_names_absent_frames(t):
    (t / "s.txt").write_text(f"{DATE}/{DRIVE} 1 l\n{DATE}/{DRIVE} 7 l\n{DATE}/{DRIVE} 9 l\n")
    return _evaluate(t, "--split", str(t / "s.txt")), [f"{t}/s.txt", "2 entries", "--allow-missing"]


def e_gt_all_invalid(t):
    return _evaluate(t, "--min-depth", "30", "--cap", "40"), [f"{t}/data", "no valid pixel"]


def e_no_gt_no_pairs(t):
    root = kitti_root(t / "data", velodyne=False)
    pred = write_predictions(t / "pred", frames=1)
    argv = _evaluate(t, "--allow-missing", root=root, pred=pred)
    return argv, [f"{t}/pred", "no frame was scored"]


def e_aspect_ratio(t):
    root = kitti_root(t / "data")
    pred = write_predictions(t / "pred", size=(32, 32))
    return _evaluate(t, root=root, pred=pred), [f"{t}/pred/{SEQ}/0000000000.png", "aspect"]


def _prediction_files(t: Path, write: Callable[[Path, int], object]) -> Path:
    """``t/pred/SEQ/``: ``write(folder, frame)`` for each of ``kitti_root``'s four frames."""
    folder = t / "pred" / SEQ
    folder.mkdir(parents=True)
    for f in range(4):
        write(folder, f)
    return folder


def e_integer_tiff_predictions(t):
    # uint16 TIFFs were read as raw metres (x256 against the same values as PNG), exit 0
    root = kitti_root(t / "data")
    map16 = np.full((32, 48), 2560, np.uint16)
    folder = _prediction_files(t, lambda d, f: cv2.imwrite(str(d / f"{f:010d}.tif"), map16))
    return _evaluate(t, root=root, pred=t / "pred"), [
        f"{folder}/0000000000.tif",
        "expected a float TIFF (depth in metres), got uint16",
    ]


def e_per_frame_maps_with_a_suffix(t):
    # Monodepth2's NNNNNNNNNN_disp.npy was called "two per-video prediction files; keep one"
    root = kitti_root(t / "data")
    disp = np.ones((1, 1, 32, 48), np.float32)
    folder = _prediction_files(t, lambda d, f: np.save(d / f"{f:010d}_disp.npy", disp))
    return _evaluate(t, root=root, pred=t / "pred"), [
        f"{folder}/0000000000_disp.npy and 3 more",
        "per-frame maps named with a suffix ('_disp')",
        "0000000000.npy",
    ]


def e_png_scale_for_npy_predictions(t):
    # --png-scale 1000 for millimetre .npy maps did nothing, without a word
    root = kitti_root(t / "data")
    depth = np.full((32, 48), 10.0, np.float32)
    _prediction_files(t, lambda d, f: np.save(d / f"{f:010d}.npy", depth))
    argv = _evaluate(t, "--png-scale", "1000", root=root, pred=t / "pred")
    return argv, ["--png-scale 1000 applies to PNG predictions", f"{t}/pred holds none"]


def p_fps_under_no_video(t):
    return _predict(t, "--out", str(t / "o"), "--fps", "3"), [
        "--fps is a setting of the video, and --no-video writes none"
    ]


def s_png_scale_for_npy_maps(t):
    pred = _stab_maps(t, [np.full((32, 48), 5.0)] * 3)
    argv = _stab(t, t / "o", pred=pred) + ["--png-scale", "1000"]
    return argv, ["--png-scale 1000 applies to PNG maps", f"{t}/maps holds none"]


def e_nan_flow(t):
    flows = t / "flows" / SEQ
    flows.mkdir(parents=True)
    for f in range(1, 4):
        flow = np.zeros((32, 48, 2), np.float32)
        if f == 2:
            flow[3, 4, 0] = np.nan
        (flows / f"{f:010d}.flo").write_bytes(encode_flo(flow))
    argv = _evaluate(t, "--tdt-flow", str(t / "flows"))
    return argv, [f"{t}/flows/{SEQ}/0000000002.flo", "NaN"]


def e_truncated_flow(t):
    flows = t / "flows" / SEQ
    flows.mkdir(parents=True)
    for f in range(1, 4):
        data = encode_flo(np.zeros((32, 48, 2), np.float32))
        (flows / f"{f:010d}.flo").write_bytes(data[:-8] if f == 1 else data)
    argv = _evaluate(t, "--tdt-flow", str(t / "flows"))
    return argv, [f"{t}/flows/{SEQ}/0000000001.flo", "needs"]


def e_empty_velodyne(t):
    root = kitti_root(t / "data")
    (root / DATE / DRIVE / "velodyne_points" / "data" / "0000000001.bin").write_bytes(b"")
    return _evaluate(t, root=root), ["0000000001.bin", "empty (0 bytes)"]


def e_truncated_velodyne(t):
    root = kitti_root(t / "data")
    velo = root / DATE / DRIVE / "velodyne_points" / "data" / "0000000002.bin"
    velo.write_bytes(velo.read_bytes()[:-3])
    return _evaluate(t, root=root), ["0000000002.bin", "not a multiple of 16"]


def e_calib_unparseable(t):
    root = kitti_root(t / "data")
    calib = root / DATE / "calib_cam_to_cam.txt"
    calib.write_text(calib.read_text().replace("P_rect_02: 50 0 24", "P_rect_02: 50 O 24"))
    return _evaluate(t, root=root), [f"{calib}", "'P_rect_02'", "unparseable"]


def e_calib_missing_key(t):
    root = kitti_root(t / "data")
    calib = root / DATE / "calib_velo_to_cam.txt"
    calib.write_text("R: 0 -1 0 0 0 -1 1 0 0\n")
    return _evaluate(t, root=root), [f"{calib}", "'T'", "missing"]


def e_calib_file_missing(t):
    root = kitti_root(t / "data")
    (root / DATE / "calib_cam_to_cam.txt").unlink()
    return _evaluate(t, root=root), ["calib_cam_to_cam.txt", "not found"]


def e_out_is_folder(t):
    (t / "m.json").mkdir()
    return _evaluate(t, "--out", str(t / "m.json")), [f"{t}/m.json", "is a folder"]


def e_out_under_file(t):
    (t / "f").write_text("keep")
    return _evaluate(t, "--plot", str(t / "f" / "p.png")), [f"{t}/f", "is a file"]


def e_corrupt_prediction(t):
    pred = write_predictions(t / "pred")
    path = pred / SEQ / "0000000001.png"
    path.write_bytes(path.read_bytes()[:50])
    return _evaluate(t, pred=pred), [str(path), "not a readable PNG"]


def e_rgb_prediction(t):
    pred = write_predictions(t / "pred")
    path = pred / SEQ / "0000000002.png"
    cv2.imwrite(str(path), np.full((32, 48, 3), 9, np.uint8))
    return _evaluate(t, pred=pred), [str(path), "uint16"]


def e_missing_prediction(t):
    pred = write_predictions(t / "pred")
    (pred / SEQ / "0000000003.png").unlink()
    return _evaluate(t, pred=pred), [f"{SEQ}/0000000003.png", "no prediction"]


def e_cap_below_min(t):
    return _evaluate(t, "--cap", "1", "--min-depth", "5"), ["cap > min_depth"]


def _npy_predictions(t: Path) -> Path:
    pred = write_predictions(t / "pred")
    for png in (pred / SEQ).glob("*.png"):
        np.save(png.with_suffix(".npy"), np.full((32, 48), 10.0, np.float32))
        png.unlink()
    return pred


def e_complex_prediction(t):
    pred = _npy_predictions(t)
    path = pred / SEQ / "0000000001.npy"
    np.save(path, np.full((32, 48), 10 + 1j, np.complex64))
    return _evaluate(t, pred=pred), [str(path), "complex64", "real numbers"]


def e_npy_header_claims_2_48_elements(t):
    pred = _npy_predictions(t)
    path = pred / SEQ / "0000000001.npy"
    with open(path, "wb") as f:  # a valid header claiming 2^48 float32, 1 KiB of data
        header = {"descr": "<f4", "fortran_order": False, "shape": (1 << 24, 1 << 24)}
        np.lib.format.write_array_header_1_0(f, header)
        f.write(b"\0" * 1024)
    return _evaluate(t, pred=pred), [str(path), "header claims", "truncated"]


def e_png_header_60000_square(t):
    import struct
    import zlib

    pred = write_predictions(t / "pred")
    path = pred / SEQ / "0000000002.png"
    ihdr = struct.pack(">IIBBBBB", 60000, 60000, 16, 0, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    png = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + chunk
    path.write_bytes(png + struct.pack(">I", zlib.crc32(chunk)))
    return _evaluate(t, pred=pred), [str(path), "60000x60000", "more than"]


def s_string_array(t):
    (t / "v.npy").parent.mkdir(exist_ok=True)
    np.save(t / "v.npy", np.array([[["1.5"] * 48] * 32] * 3))
    return _stab(t, t / "o", pred=t / "v.npy"), [f"{t}/v.npy", "<U3", "real numbers"]


def s_frames_of_another_aspect(t):
    frames = write_frames(t / "frames", size=(32, 32))
    return _stab(t, t / "o", frames=frames), [f"{t}/frames", "aspect ratios differ"]


def s_missing_frames_no_empty_bar(t):
    argv = _stab(t, t / "o", frames=t / "none")[:-1]  # without --quiet: still one line
    return argv, [f"{t}/none", "not found"]


def s_cuts_file_missing_inside_out(t):
    (t / "o").mkdir()
    argv = _stab(t, t / "o") + ["--cuts", str(t / "o" / "cuts.txt")]
    return argv, [f"{t}/o/cuts.txt", "--cuts file not found"]


def s_png_scale_zero(t):
    return _stab(t, t / "o") + ["--png-scale", "0"], ["--png-scale", "> 0", "got 0"]


def s_png_scale_huge(t):
    return _stab(t, t / "o") + ["--png-scale", "1e300"], ["--png-scale", "1e+06]", "1e+300"]


def _stab_maps(t: Path, maps) -> Path:
    """A folder of .npy maps 0000.npy.. for ``_stab``'s three frames."""
    pred = t / "maps"
    pred.mkdir()
    for i, m in enumerate(maps):
        np.save(pred / f"{i:04d}.npy", np.asarray(m, np.float32))
    return pred


def s_millimetre_maps(t):
    # maps in millimetres (1.6 m .. 28 m): every PNG pixel was written as 65535, exit 0
    mm = np.linspace(1.6e3, 2.8e4, 32 * 48, dtype=np.float32).reshape(32, 48)
    pred = _stab_maps(t, [mm] * 3)
    return _stab(t, t / "o", pred=pred), [
        f"{t}/maps/0000.npy",
        "1,536 of the 1,536 pixels with depth are beyond the 255.996 m",
        "largest depth 28000",
        "millimetres?",
    ]


def s_negative_depth(t):
    # the left half negative: written as PNG value 1 (0.0039 m), exit 0
    depth = np.full((32, 48), 5.0, np.float32)
    depth[:, :24] = -5.0
    pred = _stab_maps(t, [depth] * 3)
    return _stab(t, t / "o", pred=pred), [f"{t}/maps/0000.npy", "768 of 1,536 pixels", "negative"]


def s_all_zero_maps(t):
    pred = _stab_maps(t, [np.zeros((32, 48))] * 3)
    return _stab(t, t / "o", pred=pred), [f"{t}/maps/0000.npy", "no depth to stabilise"]


def s_all_zero_disparity(t):
    pred = _stab_maps(t, [np.zeros((32, 48))] * 3)
    argv = _stab(t, t / "o", pred=pred) + ["--pred-kind", "disparity"]
    return argv, [f"{t}/maps/0000.npy", "all zero or negative", "no depth to stabilise"]


def s_disparity_too_small_for_float32(t):
    disp = np.full((32, 48), 0.5, np.float32)
    disp[0, :3] = 1e-40  # 1/x is inf in float32: was a NaN/Inf error blamed on an output
    pred = _stab_maps(t, [disp] * 3)
    argv = _stab(t, t / "o", pred=pred) + ["--pred-kind", "disparity"]
    return argv, [f"{t}/maps/0000.npy", "3 disparity value(s)", "1/disparity is infinite"]


def forged_npz(path: Path, shape: tuple[int, ...], key: str = "depth") -> Path:
    """An .npz whose member's header claims ``shape`` (float32) and whose zip directory
    claims the bytes to match, with 4 KiB of data: as a 40 MB file of deflated zeros would
    be read, without writing gigabytes."""
    import io
    import zipfile

    head = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        head, {"descr": "<f4", "fortran_order": False, "shape": shape}
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        with z.open(f"{key}.npy", "w", force_zip64=True) as f:
            f.write(head.getvalue() + b"\0" * 4096)
        claimed = 4 * int(np.prod(shape, dtype=np.int64))
        z.getinfo(f"{key}.npy").file_size = len(head.getvalue()) + claimed  # the directory's
    return path


def s_npz_of_16000x32000_maps(t):
    # 4 x 16000 x 32000 float32 (7.6 GiB) was inflated: _ArrayMemoryError, a traceback
    npz = forged_npz(t / "v.npz", (4, 16000, 32000))
    return _stab(t, t / "o", pred=npz), [f"{npz} [depth]", "32000x16000", "268,435,456"]


def s_npz_of_more_maps_than_frames(t):
    # refused from the header: the member holds 4 KiB, so reading it would fail otherwise
    npz = forged_npz(t / "v.npz", (300, 32, 48))
    return _stab(t, t / "o", pred=npz), [f"{t}/frames", "3 frames", f"{npz} 300 predictions"]


# ------------------------------------------------------------------------------ flow
def f_workers_zero(t):
    root = kitti_root(t / "data", velodyne=False)
    return ["flow", "--data", str(root), "--workers", "0", "--no-progress"], ["--workers"]


def f_root_missing(t):
    return ["flow", "--data", str(t / "none"), "--no-progress"], [f"{t}/none", "not found"]


def f_tiny_frames(t):
    root = kitti_root(t / "data", size=(10, 48), velodyne=False)
    cache = t / "cache"
    argv = ["flow", "--data", str(root), "--workers", "1", "--cache", str(cache), "--no-progress"]
    return argv, ["0000000000.png", "12x12"]


# ------------------------------------------------------------------------------ messages
def m_newline_in_folder_name(t):
    argv = _predict(t, "--out", str(t / "o"), frames=t / "a\nb")
    return argv, [f"{t}/a\\nb", "not found"]


def m_pickle_of_a_blocked_module(t):
    import os

    class Call:
        def __reduce__(self):
            return (os.system, ("touch " + str(t / "PWNED"),))

    (t / "s.pt").write_bytes(pickle.dumps({"model": Call()}, protocol=2))
    argv = _predict(t, "--out", str(t / "o"), ckpt=t / "s.pt")
    return argv, [f"{t}/s.pt", "refused to load: the file asks to run code", "system"]


def m_pickle_of_protocol_zero_code(t):
    (t / "p0.pt").write_bytes(b"(S'true'\nios\nsystem\n.")
    argv = _predict(t, "--out", str(t / "o"), ckpt=t / "p0.pt")
    return argv, [f"{t}/p0.pt", "refused to load: the file asks to run code"]


def m_pickle_protocol_4_is_one_line(t):
    import os

    class Call:
        def __reduce__(self):
            return (os.system, ("touch " + str(t / "PWNED"),))

    (t / "p4.pt").write_bytes(pickle.dumps({"model": Call()}, protocol=4))
    argv = _predict(t, "--out", str(t / "o"), ckpt=t / "p4.pt")
    return argv, [f"{t}/p4.pt", "refused to load: the file asks to run code"]


def m_checkpoint_is_a_folder(t):
    (t / "weights").mkdir()
    argv = _predict(t, "--out", str(t / "o"), ckpt=t / "weights")
    return argv, [f"{t}/weights", "is a folder", "no TensorFlow checkpoint"]


def m_cap_inf(t):
    return _evaluate(t, "--cap", "inf"), ["--cap", "finite", "inf"]


def m_evaluate_png_scale_zero(t):
    return _evaluate(t, "--png-scale", "0"), ["--png-scale", "> 0"]


def m_evaluate_png_scale_huge(t):
    # numpy's overflow warnings, then "prediction is all zero" blamed on a prediction
    return _evaluate(t, "--png-scale", "1e300"), ["--png-scale", "[1e-06, 1e+06]", "1e+300"]


def e_npz_of_16000x32000_maps(t):
    pred = t / "pred"
    npz = forged_npz(pred / f"{SEQ}.npz", (4, 16000, 32000))
    return _evaluate(t, pred=pred), [f"{npz} [depth]", "32000x16000", "268,435,456"]


def e_npz_of_more_maps_than_frames(t):
    pred = t / "pred"
    npz = forged_npz(pred / f"{SEQ}.npz", (300, 32, 48))
    return _evaluate(t, pred=pred), [f"{npz}: holds 300 depth maps", "has 4 frames"]


def m_demo_frames_zero(t):
    return ["demo", "--out", str(t / "d"), "--frames", "0"], ["--frames", "[2, 100000]", "got 0"]


def m_flow_workers_huge(t):
    root = kitti_root(t / "data", velodyne=False)
    argv = ["flow", "--data", str(root), "--workers", "100000", "--no-progress"]
    return argv, ["--workers", "[1, 256]"]


def m_export_opset_too_high(t):
    ckpt = _ckpt(t)
    argv = ["export", "--checkpoint", str(ckpt), "--onnx", str(t / "m.onnx"), "--opset", "99"]
    return argv + ["--size", "32x32"], ["--opset must be an integer in [16, ", "got 99"]


# ------------------------------------------------------------------------------ outputs
# one rule (flowgru.outputs): no output is, lies inside or contains an input; nothing flowgru
# did not write is replaced


def _stab(tmp: Path, out: Path, pred: Path | None = None, frames: Path | None = None):
    frames = frames if frames is not None else write_frames(tmp / "frames")
    if pred is None:
        pred = tmp / "maps"
        pred.mkdir()
        for i in range(3):
            np.save(pred / f"{i:04d}.npy", np.full((32, 48), 5.0 + i, np.float32))
    argv = ["stabilize", "--pred", str(pred), "--frames", str(frames), "--out", str(out)]
    return argv + ["--quiet"]


def o_predict_out_dangling_symlink(t):
    (t / "dang").symlink_to(t / "nowhere" / "deep")
    argv = _predict(t, "--out", str(t / "dang"))
    return argv, [f"{t}/dang", "symbolic link to", "does not exist"]


def x_bench_width_zero(t):
    return ["bench", "--size", "64x32", "--width", "0"], ["--width", "not a channel multiplier"]


def o_predict_depth_symlink_to_input(t):
    f = write_frames(t / "frames")
    (t / "o").mkdir()
    (t / "o" / "depth").symlink_to(f)
    return _predict(t, "--out", str(t / "o"), frames=f), [f"{t}/o/depth", "is the input"]


def o_predict_out_parent_of_input(t):
    f = write_frames(t / "in" / "frames")
    argv = _predict(t, "--out", str(t / "in"), frames=f)
    return argv, [f"{t}/in", "contains the input folder", f"{t}/in/frames"]


def o_predict_out_holds_checkpoint(t):
    ckpt = _ckpt(t)
    (t / "w").mkdir()
    ckpt = ckpt.rename(t / "w" / "m.safetensors")
    argv = _predict(t, "--out", str(t / "w"), ckpt=ckpt)
    return argv, [f"{t}/w", "contains the input checkpoint"]


def o_predict_out_dotdot_is_input(t):
    f = write_frames(t / "frames")
    (t / "x").mkdir()
    return _predict(t, "--out", str(t / "x" / ".." / "frames"), frames=f), ["is the input"]


def o_predict_foreign_depth_file(t):
    (t / "o" / "depth").mkdir(parents=True)
    (t / "o" / "depth" / "0000000001.png").write_bytes(b"someone else's")
    argv = _predict(t, "--out", str(t / "o"))
    return argv, [f"{t}/o/depth/0000000001.png", "not written by flowgru"]


def o_stabilize_out_parent_of_pred(t):
    (t / "p").mkdir()
    pred = t / "p" / "maps"
    pred.mkdir()
    for i in range(3):
        np.save(pred / f"{i:04d}.npy", np.full((32, 48), 5.0, np.float32))
    return _stab(t, t / "p", pred=pred), [f"{t}/p", "contains the input --pred"]


def o_stabilize_out_parent_of_frames(t):
    frames = write_frames(t / "v" / "frames")
    return _stab(t, t / "v", frames=frames), [f"{t}/v", "contains the input --frames"]


def o_stabilize_foreign_depth_folder(t):
    (t / "o" / "depth").mkdir(parents=True)
    (t / "o" / "depth" / "mine.txt").write_text("keep")
    return _stab(t, t / "o"), [f"{t}/o/depth", "not written by flowgru"]


def _calib(t):
    return t / "data" / DATE / "calib_cam_to_cam.txt"


def o_evaluate_out_is_calibration(t):
    argv = _evaluate(t, "--out", str(_calib(t)))
    return argv, [str(_calib(t)), "--out lies inside the input --data"]


def o_evaluate_per_frame_is_prediction(t):
    path = t / "pred" / SEQ / "0000000001.png"
    return _evaluate(t, "--per-frame", str(path)), [str(path), "--per-frame lies inside"]


def o_evaluate_plot_is_frame(t):
    path = t / "data" / DATE / DRIVE / "image_02" / "data" / "0000000000.png"
    return _evaluate(t, "--plot", str(path)), [str(path), "--plot lies inside the input --data"]


def o_evaluate_table_is_split(t):
    (t / "s.txt").write_text(f"{DATE}/{DRIVE} 1 l\n")
    argv = _evaluate(t, "--split", str(t / "s.txt"), "--table", str(t / "s.txt"))
    return argv, [f"{t}/s.txt", "--table is the input --split"]


def o_evaluate_symlink_to_split(t):
    (t / "s.txt").write_text(f"{DATE}/{DRIVE} 1 l\n")
    (t / "m.json").symlink_to(t / "s.txt")
    argv = _evaluate(t, "--split", str(t / "s.txt"), "--out", str(t / "m.json"))
    return argv, [f"{t}/m.json", "--out is the input --split"]


def o_evaluate_two_outputs_one_file(t):
    argv = _evaluate(t, "--out", str(t / "r.txt"), "--table", str(t / "r.txt"))
    return argv, [f"{t}/r.txt", "--out and --table are the same file"]


def o_export_onnx_is_checkpoint(t):
    ckpt = _ckpt(t)
    argv = ["export", "--checkpoint", str(ckpt), "--onnx", str(ckpt), "--size", "64x32"]
    return argv, [str(ckpt), "--onnx is the input --checkpoint"]


def o_bench_json_is_its_checkpoint(t):
    ckpt = _ckpt(t)
    argv = ["bench", "--stream", f"{ckpt}@64x32", "--json", str(ckpt)]
    return argv, [str(ckpt), "--json is the input --stream checkpoint"]


def o_train_out_holds_config(t):
    (t / "run").mkdir()
    (t / "run" / "my.yaml").write_text(yaml.safe_dump(TINY_TRAIN))
    argv = ["train", "--config", str(t / "run" / "my.yaml"), "--out", str(t / "run")]
    return argv, [f"{t}/run", "contains the input --config"]


def o_train_force_on_foreign_tb(t):
    (t / "run" / "tb").mkdir(parents=True)
    (t / "run" / "tb" / "events.x").write_text("not flowgru's")
    return _train(t, None, "--force"), [f"{t}/run/tb", "not written by flowgru"]


def o_demo_foreign_metrics(t):
    (t / "d").mkdir()
    (t / "d" / "metrics.json").write_text("{}")
    return ["demo", "--out", str(t / "d"), "--frames", "2"], [f"{t}/d/metrics.json", "not written"]


def o_synth_foreign_date_folder(t):
    (t / "s" / "2000_01_01").mkdir(parents=True)
    (t / "s" / "2000_01_01" / "x.txt").write_text("mine")
    argv = ["synth", "--out", str(t / "s"), "--frames", "2", "--size", "32x24"]
    return argv, [f"{t}/s/2000_01_01", "not written by flowgru"]


def o_evaluate_table_over_a_users_file(t):
    (t / "thesis.md").write_text("# my thesis\n")
    argv = _evaluate(t, "--table", str(t / "thesis.md"))
    return argv, [f"{t}/thesis.md", "--table already exists and was not written by flowgru"]


def o_evaluate_per_frame_over_a_users_file(t):
    (t / "frames.csv").write_text("mine\n")
    argv = _evaluate(t, "--per-frame", str(t / "frames.csv"))
    return argv, [f"{t}/frames.csv", "--per-frame already exists", "pass --overwrite"]


def o_evaluate_plot_over_a_users_file(t):
    (t / "figure.png").write_bytes(b"a user's figure")
    argv = _evaluate(t, "--plot", str(t / "figure.png"))
    return argv, [f"{t}/figure.png", "--plot already exists", "--overwrite"]


def o_evaluate_out_written_by_another_command(t):
    import json

    (t / "r.json").write_text("{}\n")
    (t / ".flowgru_outputs.json").write_text(json.dumps({"created": {"r.json": "export"}}))
    argv = _evaluate(t, "--out", str(t / "r.json"))
    return argv, [f"{t}/r.json", "was written by flowgru export, not flowgru evaluate"]


def o_evaluate_out_edited_since_written(t):
    import json

    (t / "m.json").write_text('{"edited": true}\n')
    marker = {"created": {"m.json": "evaluate"}, "sha256": {"m.json": "0" * 64}}
    (t / ".flowgru_outputs.json").write_text(json.dumps(marker))
    argv = _evaluate(t, "--out", str(t / "m.json"))
    return argv, [f"{t}/m.json", "--out was changed since flowgru evaluate wrote it"]


def o_export_onnx_over_a_users_file(t):
    (t / "model.onnx").write_bytes(b"a user's graph")
    argv = ["export", "--onnx", str(t / "model.onnx"), "--size", "64x32", "--no-check"]
    return argv, [f"{t}/model.onnx", "--onnx already exists and was not written by flowgru"]


def o_export_json_over_a_users_file(t):
    (t / "report.json").write_text("{}")
    argv = ["export", "--onnx", str(t / "m.onnx"), "--json", str(t / "report.json")]
    return argv + ["--size", "64x32"], [f"{t}/report.json", "--json already exists"]


def o_bench_json_over_a_users_file(t):
    (t / "b.json").write_text("{}")
    argv = ["bench", "--size", "64x32", "--stream", "none", "--json", str(t / "b.json")]
    return argv, [f"{t}/b.json", "--json already exists and was not written by flowgru bench"]


def o_export_int8_copy_over_a_users_file(t):
    (t / "m.int8.onnx").write_bytes(b"a user's graph")
    argv = ["export", "--onnx", str(t / "m.onnx"), "--int8", "--size", "64x32", "--no-check"]
    return argv, [f"{t}/m.int8.onnx", "--int8 copy already exists", "choose another path"]


def o_evaluate_out_beside_a_damaged_marker(t):
    (t / "res").mkdir()
    (t / "res" / ".flowgru_outputs.json").write_text('{"created": 5}')
    argv = _evaluate(t, "--out", str(t / "res" / "m.json"))
    return argv, [f"{t}/res/.flowgru_outputs.json", "unreadable record"]


def o_flow_cache_is_root(t):
    root = kitti_root(t / "data", velodyne=False)
    argv = ["flow", "--data", str(root), "--cache", str(root), "--no-progress"]
    return argv, [f"{t}/data", "--cache is the input --data"]


def o_flow_cache_among_frames(t):
    root = kitti_root(t / "data", velodyne=False)
    frames = root / DATE / DRIVE / "image_02" / "data"
    argv = ["flow", "--data", str(root), "--cache", str(frames / "c"), "--no-progress"]
    return argv, ["--cache lies inside the input frames folder"]


CASES = [
    Case(n.__name__, n)
    for n in (
        p_missing_input,
        p_out_is_input,
        p_out_inside_input,
        p_out_is_file,
        p_out_under_file,
        p_ckpt_missing,
        p_ckpt_pickle_exploit,
        p_ckpt_empty,
        p_ckpt_safetensors_renamed,
        p_ckpt_truncated_safetensors,
        p_ckpt_other_file,
        p_folder_without_images,
        p_corrupt_first_frame,
        p_frames_of_two_sizes,
        p_frames_too_small_for_dis,
        p_not_a_video,
        p_frame_in_a_format_not_read,
        p_frames_too_thin_for_dis,
        p_ckpt_a_device,
        s_frames_too_thin_for_dis,
        p_folder_of_images_in_a_format_not_read,
        p_unknown_extension,
        p_bad_cameras,
        p_int8_on_jit,
        x_synth_frames_beyond_reason,
        x_synth_drives_beyond_reason,
        x_bench_width_zero,
        o_predict_out_dangling_symlink,
        x_synth_drives_beyond_the_disk,
        x_export_size_beyond_memory,
        x_bench_size_beyond_memory,
        x_bench_threads_out_of_range,
        p_ckpt_bool_weights,
        p_ckpt_shapes_of_another_width,
        p_ckpt_config_kernel_float,
        p_ckpt_nan_weights,
        p_ckpt_pt_model_is_list,
        p_duplicate_frame_numbers,
        p_jpeg_header_60000_square,
        p_min_depth_beyond_png,
        p_min_depth_nan,
        p_fps_nan,
        p_fps_negative,
        p_image_folder_gap_strict,
        p_image_folder_that_is_also_a_root,
        p_drive_folder_that_is_also_an_image_folder,
        p_cuts_file_missing_inside_out,
        p_cuts_key_of_no_sequence_strict,
        p_cuts_past_the_last_frame_strict,
        t_existing_run,
        t_run_like_files_of_the_users,
        t_out_is_file,
        t_config_missing,
        t_invalid_yaml,
        t_yaml_not_mapping,
        t_yaml_not_utf8,
        t_unknown_key,
        t_wrong_type,
        t_lr_nan,
        t_lr_inf,
        t_grad_clip_negative,
        t_eps_negative,
        t_lr_huge,
        t_lr_text_nan,
        t_set_without_equals,
        t_resume_and_force,
        t_resume_other_width,
        t_resume_other_lr,
        t_resume_other_batch_size,
        t_init_from_blocked_pickle,
        t_foreign_checkpoints_folder,
        t_foreign_checkpoints_folder_resume,
        t_duplicate_yaml_key,
        t_yaml_key_not_a_name,
        t_yaml_nested_too_deeply,
        t_yaml_alias_bomb,
        t_yaml_alias_inside_itself,
        t_set_duplicate_key,
        t_workers_negative,
        t_gt_root_missing,
        t_flow_gt_without_flow_gt,
        t_gt_annotated_without_annotations,
        t_val_every_zero,
        t_crop_huge,
        e_pred_missing,
        e_kitti_duplicate_frame,
        e_kitti_frames_not_png,
        e_integer_tiff_predictions,
        e_per_frame_maps_with_a_suffix,
        e_png_scale_for_npy_predictions,
        p_fps_under_no_video,
        s_png_scale_for_npy_maps,
        e_data_missing,
        e_split_missing,
        e_split_empty,
        e_split_bad_line,
        e_split_names_absent_frames,
        e_gt_all_invalid,
        e_no_gt_no_pairs,
        e_aspect_ratio,
        e_nan_flow,
        e_truncated_flow,
        e_empty_velodyne,
        e_truncated_velodyne,
        e_calib_unparseable,
        e_calib_missing_key,
        e_calib_file_missing,
        e_out_is_folder,
        e_out_under_file,
        e_corrupt_prediction,
        e_rgb_prediction,
        e_missing_prediction,
        e_cap_below_min,
        e_complex_prediction,
        e_npy_header_claims_2_48_elements,
        e_png_header_60000_square,
        s_string_array,
        s_frames_of_another_aspect,
        s_png_scale_zero,
        s_png_scale_huge,
        s_millimetre_maps,
        s_negative_depth,
        s_all_zero_maps,
        s_all_zero_disparity,
        s_disparity_too_small_for_float32,
        s_npz_of_16000x32000_maps,
        s_npz_of_more_maps_than_frames,
        s_cuts_file_missing_inside_out,
        s_missing_frames_no_empty_bar,
        f_workers_zero,
        f_root_missing,
        f_tiny_frames,
        m_newline_in_folder_name,
        m_pickle_of_a_blocked_module,
        m_pickle_of_protocol_zero_code,
        m_pickle_protocol_4_is_one_line,
        m_checkpoint_is_a_folder,
        m_cap_inf,
        m_evaluate_png_scale_zero,
        m_evaluate_png_scale_huge,
        e_npz_of_16000x32000_maps,
        e_npz_of_more_maps_than_frames,
        m_demo_frames_zero,
        m_flow_workers_huge,
        m_export_opset_too_high,
        o_predict_depth_symlink_to_input,
        o_predict_out_parent_of_input,
        o_predict_out_holds_checkpoint,
        o_predict_out_dotdot_is_input,
        o_predict_foreign_depth_file,
        o_stabilize_out_parent_of_pred,
        o_stabilize_out_parent_of_frames,
        o_stabilize_foreign_depth_folder,
        o_evaluate_out_is_calibration,
        o_evaluate_per_frame_is_prediction,
        o_evaluate_plot_is_frame,
        o_evaluate_table_is_split,
        o_evaluate_symlink_to_split,
        o_evaluate_two_outputs_one_file,
        o_export_onnx_is_checkpoint,
        o_bench_json_is_its_checkpoint,
        o_train_out_holds_config,
        o_train_force_on_foreign_tb,
        o_demo_foreign_metrics,
        o_synth_foreign_date_folder,
        o_evaluate_table_over_a_users_file,
        o_evaluate_per_frame_over_a_users_file,
        o_evaluate_plot_over_a_users_file,
        o_evaluate_out_written_by_another_command,
        o_evaluate_out_edited_since_written,
        o_export_onnx_over_a_users_file,
        o_export_json_over_a_users_file,
        o_bench_json_over_a_users_file,
        o_export_int8_copy_over_a_users_file,
        o_evaluate_out_beside_a_damaged_marker,
        o_flow_cache_is_root,
        o_flow_cache_among_frames,
        p_ckpt_onnx,
        p_ckpt_json,
        p_cuts_device,
        p_cameras_for_an_image_folder,
        e_split_chunk_past_the_sequence,
        t_width_below_one_channel,
        b_width_below_one_channel,
        b_stream_options_before_the_timings,
        b_stream_segments_past_the_frames,
    )
]


def test_catalogue_has_at_least_40_cases():
    assert len(CASES) >= 40
    assert len({c.name for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input(case, tmp_path, capsys):
    argv, expected = case.setup(tmp_path)
    before = snapshot(tmp_path)
    capsys.readouterr()
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == case.code, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"flowgru {argv[0]}: error: "), err
    for text in expected:
        assert text in lines[0], (text, lines[0])
    assert snapshot(tmp_path) == before  # nothing written, changed or lost
    assert not (tmp_path / "PWNED").exists()


# ------------------------------------------------------------------------------ controls
def test_positive_control_evaluate(tmp_path, capsys):
    """The evaluate cases' setup is sound: unchanged, it scores every frame."""
    assert main(_evaluate(tmp_path, "--out", str(tmp_path / "m.json"))) == 0
    assert '"frames": 4' in (tmp_path / "m.json").read_text()


def test_positive_control_predict(tmp_path):
    assert main(_predict(tmp_path, "--out", str(tmp_path / "o"))) == 0
    assert len(list((tmp_path / "o" / "depth").glob("*.png"))) == 3


def test_allow_missing_reports_what_was_scored(tmp_path, capsys):
    (tmp_path / "s.txt").write_text(f"{DATE}/{DRIVE} 1 l\n{DATE}/{DRIVE} 2 l\n{DATE}/{DRIVE} 9 l\n")
    argv = _evaluate(tmp_path, "--split", str(tmp_path / "s.txt"), "--allow-missing")
    assert main(argv + ["--out", str(tmp_path / "m.json")]) == 0
    err = capsys.readouterr().err
    assert "scored 2 frame(s)" in err and "1 split entry absent" in err
    assert '"absent_split_entries": 1' in (tmp_path / "m.json").read_text()


@pytest.mark.parametrize("code,hint", [(errno.ENOSPC, "disk is full"), (errno.EROFS, "read-only")])
def test_full_or_read_only_disk_is_one_line_and_leaves_no_part_file(
    tmp_path, capsys, monkeypatch, code, hint
):
    argv = _evaluate(tmp_path, "--out", str(tmp_path / "m.json"))
    before = snapshot(tmp_path)
    import flowgru.atomic

    def fail(fd):
        raise OSError(code, "simulated", None)

    monkeypatch.setattr(flowgru.atomic.os, "fsync", fail)
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and hint in err and "Traceback" not in err
    assert snapshot(tmp_path) == before  # no metrics.json, no .part left


def test_an_npz_member_is_refused_from_its_header_without_allocating(tmp_path):
    """The 7.6 GiB member of a forged .npz is refused before anything of it is inflated:
    Python's allocations stay under 64 MiB (np.load would ask for 7.6 GiB)."""
    import tracemalloc

    from flowgru.errors import DataError
    from flowgru.evaluate.formats import read_video_array

    npz = forged_npz(tmp_path / "v.npz", (4, 16000, 32000))
    tracemalloc.start()
    try:
        with pytest.raises(DataError, match="more than the 268,435,456 flowgru reads"):
            read_video_array(npz)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 * 2**20, peak
