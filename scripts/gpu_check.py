#!/usr/bin/env python
"""The prepared GPU check of issue 27 (``scripts/gpu_check.sh`` runs it): under 5 minutes on
one GPU, a ``PASS``/``FAIL``/``SKIP``/``INFO`` line per check and a JSON of every value.

On a machine without CUDA it runs what needs no GPU (the environment, the meta-device
host-sync pass) and skips the rest, saying so on each line; it exits 0 unless a check FAILs.

Checks (numbers are issue 27's targets):

- ``env``: torch, CUDA, every visible GPU (name, compute capability, native bf16, TF32) and
  PyTorch's TF32 flags;
- ``meta_step`` / ``meta_update``: the inference step and one training update on the meta
  device (no value read back: no host sync, no stray CPU tensor), on any machine;
- ``predict[P,cl,B]``: ``flowgru predict`` of a synthetic drive in fp32/bf16 × channels-last
  on/off × eager/jit (``--compile`` adds compile), summary.json checked (precision,
  channels_last, backend, device, tf32);
- ``gpu_vs_cpu_fp32``: the bundled model's depth on the GPU (TF32 off) against the CPU, the
  same frames and flows, max relative difference ≤ 1e-5;
- ``bf16_vs_fp32``: Abs Rel of bf16 against fp32 on the GPU, two synthetic drives, ≤ 1 %;
- ``syncs_inference`` / ``syncs_update``: host syncs counted with
  ``torch.cuda.set_sync_debug_mode`` over steady inference steps (fp32 and bf16) and one
  training update outside logging: 0 each;
- ``bench``: ``flowgru bench`` of the full model at 960×320 (fp32, bf16; eager), rows checked
  for device, provider and tf32; ``target_fps``: bf16 ≥ 100 frames/s on an A100/H100-class
  GPU (INFO on others);
- ``train_resume``: 3 training steps on the GPU, then ``--resume`` to step 4; the log's
  start event and the checkpoint's per-rank CUDA RNG checked;
- ``torchrun``: 2 ranks on the GPUs (on one GPU: the one-line refusal);
- ``onnx_export``: ``export_onnx`` of a CUDA model (checked against onnxruntime; the model
  stays on the GPU);
- ``train_throughput``: clips/s of training at the paper's 960×320 crop, K = 1, next to the
  data loader's own clips/s with 4 workers (toy clips: the loader's rate here is toy's).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
from pathlib import Path

import numpy as np
import torch

from flowgru.fast import capability

SIZE = (416, 128)  # predict and agreement checks: small and fast
DEV = "cuda"  # --dry-run-on-cpu: "cpu", to run this script's own logic where there is no GPU


class Report:
    def __init__(self, only: set[str] | None = None) -> None:
        self.only = only or set()
        self.rows: list[dict] = []
        self.gpus = capability.cuda_devices()
        self.no_cuda = None if self.gpus else capability.cuda_unavailable_reason()

    def add(self, name: str, status: str, detail: str, **values) -> None:
        print(f"{status} {name}: {detail}", flush=True)
        self.rows.append({"name": name, "status": status, "detail": detail, **values})

    def run(self, name: str, check, needs_cuda: bool = True) -> None:
        if self.only and name not in self.only:
            return
        if needs_cuda and self.no_cuda and DEV == "cuda":
            self.add(name, "SKIP", f"needs CUDA ({self.no_cuda})")
            return
        start = time.perf_counter()
        try:
            for row in check():
                status, detail, values = row if len(row) == 3 else (*row, {})
                values["seconds"] = round(time.perf_counter() - start, 2)
                self.add(values.pop("name", name), status, detail, **values)
        except Exception as exc:  # one check's failure is a FAIL line, the rest still run
            first = (str(exc).strip().splitlines() or [""])[0]
            self.add(name, "FAIL", f"{type(exc).__name__}: {first}", trace=traceback.format_exc())


def ok(condition: bool) -> str:
    return "PASS" if condition else "FAIL"


# -- checks that run anywhere --------------------------------------------------------------
def check_env():
    flags = {
        "matmul_allow_tf32": torch.backends.cuda.matmul.allow_tf32,
        "cudnn_allow_tf32": torch.backends.cudnn.allow_tf32,
    }
    gpus = [
        {
            "index": g.index,
            "name": g.name,
            "capability": list(g.capability),
            "bf16_native": g.bf16,
            "tf32_capable": g.tf32,
            "memory_gib": round(g.memory_bytes / 2**30, 1),
        }
        for g in capability.cuda_devices()
    ]
    where = (
        ", ".join(
            f"{capability.describe_cuda(g)} bf16 {'native' if g.bf16 else 'emulated'}, TF32 "
            f"{'yes' if g.tf32 else 'no'}"
            for g in capability.cuda_devices()
        )
        or f"no GPU: {capability.cuda_unavailable_reason()}"
    )
    yield (
        "INFO",
        f"torch {torch.__version__} (CUDA {torch.version.cuda}); {where}",
        {"torch": torch.__version__, "cuda": torch.version.cuda, "gpus": gpus, **flags},
    )


def _meta_model():
    from flowgru.model import FlowGRU, ModelConfig

    torch.manual_seed(0)
    return FlowGRU(ModelConfig(width=0.125)).to("meta")


def check_meta_step():
    from flowgru.fast import inference_copy

    model = _meta_model().eval()
    fast = inference_copy(model, fuse=False)  # what a stream runs
    frame = torch.empty(1, 3, 30, 42, device="meta")
    with torch.inference_mode():
        depth, state, extras = model.step(frame, check_finite=False)
        fast.step(
            frame,
            frame.clone(),
            frame[:, :2].clone(),
            state,
            extras["standardised"],
            check_finite=False,
        )
    yield "PASS", "the inference step reads nothing back (meta device)"


def check_meta_update():
    from flowgru.train import distributed as dist_utils
    from flowgru.train.config import config_from_dict
    from flowgru.train.log import RunLog
    from flowgru.train.loop import WindowRunner, _Loop, _prepare_batch
    from flowgru.train.state import TrainState

    meta = torch.device("meta")
    cfg = config_from_dict(_tiny_train_config("cpu", crop=[16, 24]))
    run = TrainState.build(cfg, meta)
    with tempfile.TemporaryDirectory() as tmp:
        log = RunLog(Path(tmp), enabled=False, tensorboard=False)
        loop = _Loop(
            cfg,
            dist_utils.DistInfo(device=meta),
            run,
            WindowRunner(run.net, cfg.loss_weights(), "fp32"),
            log,
            Path(tmp),
            1,
        )
        loop.batch(_prepare_batch(_toy_batch(2, 3, 16, 24), meta))
    yield "PASS", f"a training update ({run.updates} optimiser steps) reads nothing back"


# -- helpers ------------------------------------------------------------------------------
def _tiny_train_config(device: str, crop=(64, 128), **train) -> dict:
    return {
        "model": {"width": 0.125},
        "data": {
            "kind": "toy",
            "crop": list(crop),
            "clip_length": 3,
            "chunk_size": 3,
            "samples": 16,
            "workers": 0,
        },
        "optim": {"lr": 1e-3, "grad_clip": 10.0},
        "train": {
            "epochs": 4,
            "batch_size": 4,
            "log_every": 1,
            "ckpt_every": 2,
            "progress": False,
            "tensorboard": False,
            "seed": 3,
            "device": device,
            **train,
        },
    }


def _toy_batch(n: int, length: int, h: int, w: int) -> dict:
    g = torch.Generator().manual_seed(0)
    return {
        "frames": torch.rand(n, length, 3, h, w, generator=g),
        "flows": torch.randn(n, length, 2, h, w, generator=g),
        "depth": torch.rand(n, length, 1, h, w, generator=g) * 50 + 1,
    }


def _drive(seed: int, frames: int, size=SIZE):
    from flowgru.data.synthetic import render
    from flowgru.data.synthetic.scene import build_scene

    cam = render.PinholeGrid(render.Intrinsics.kitti(*size))
    scene = build_scene(seed, frames)
    hits = [render.cast_camera(scene, cam, f) for f in range(frames)]
    rgbs = [np.ascontiguousarray(render.shade(scene, cam, h)) for h in hits]
    gts = [np.where(np.isfinite(h["t"]), h["t"], 0.0).astype(np.float32) for h in hits]
    return rgbs, gts


def _flows(rgbs):
    from flowgru.flow.backends import get_backend

    dis = get_backend("dis")
    return [None] + [dis(a, b) for a, b in zip(rgbs, rgbs[1:])]


def _depths(device, precision, rgbs, flows, tf32=False):
    from flowgru.engine.streamer import DepthStreamer
    from flowgru.weights import load_model

    streamer = DepthStreamer(
        load_model(None), flow=None, precision=precision, device=device, tf32=tf32
    )
    return [streamer.step(rgb, flow) for rgb, flow in zip(rgbs, flows)], streamer


def _sync() -> None:
    if DEV == "cuda":
        torch.cuda.synchronize()


def _count_syncs(fn) -> int:
    if DEV != "cuda":  # a dry run: nothing to count
        fn()
        return 0
    torch.cuda.synchronize()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            fn()
        finally:
            torch.cuda.set_sync_debug_mode("default")
    torch.cuda.synchronize()
    return sum("synchroniz" in str(w.message).lower() for w in caught)


# -- GPU checks ---------------------------------------------------------------------------
def check_predict(args, tmp: Path):
    from flowgru.cli import main

    frames = tmp / "frames"
    frames.mkdir(exist_ok=True)
    import cv2

    for i, rgb in enumerate(_drive(11, 6)[0]):
        cv2.imwrite(str(frames / f"{i:010d}.png"), rgb[..., ::-1])
    backends = ["eager", "jit"] + (["compile"] if args.compile else [])
    tf32_capable = DEV == "cuda" and capability.cuda_device(torch.device("cuda")).tf32
    for precision in ("fp32", "bf16"):
        for cl in ("on", "off"):
            for backend in backends:
                name = f"predict[{precision},cl={cl},{backend}]"
                out = tmp / f"pred_{precision}_{cl}_{backend}"
                argv = [
                    "predict",
                    str(frames),
                    "--out",
                    str(out),
                    "--device",
                    "cuda",
                    "--precision",
                    precision,
                    "--channels-last",
                    cl,
                    "--backend",
                    backend,
                    "--no-video",
                    "--quiet",
                    "--force",
                ]
                argv[argv.index("cuda")] = DEV
                code = main(argv)
                if code != 0:
                    yield "FAIL", f"exit {code}", {"name": name}
                    continue
                s = json.loads((out / "summary.json").read_text())
                want_tf32 = precision != "fp32" and tf32_capable
                good = (
                    s["precision"] == precision
                    and s["channels_last"] == (cl == "on")
                    and s["backend"] == backend
                    and s["device"].startswith(DEV)
                    and s["tf32"] == want_tf32
                    and s["frames"] == 6
                )
                yield (
                    ok(good),
                    (
                        f"{s['frames']} frames, {s['frames_per_second']} fps, network "
                        f"{s['ms_per_frame_network']} ms, tf32 {s['tf32']}"
                    ),
                    {
                        "name": name,
                        "summary": {
                            k: s.get(k)
                            for k in (
                                "precision",
                                "channels_last",
                                "backend",
                                "device",
                                "device_name",
                                "tf32",
                                "frames_per_second",
                                "ms_per_frame_network",
                            )
                        },
                    },
                )


def check_gpu_vs_cpu():
    rgbs = _drive(5, 6)[0]
    flows = _flows(rgbs)
    gpu, streamer = _depths(DEV, "fp32", rgbs, flows, tf32=False)
    cpu, _ = _depths("cpu", "fp32", rgbs, flows)
    rel = [np.abs(g - c) / np.maximum(np.abs(c), 1e-3) for g, c in zip(gpu, cpu)]
    worst, median = (
        float(max(r.max() for r in rel)),
        float(np.median(np.concatenate([r.ravel() for r in rel]))),
    )
    yield (
        ok(worst <= 1e-5 and not streamer.tf32),
        (f"max relative {worst:.2e}, median {median:.2e} over 6 frames (TF32 off; target <= 1e-5)"),
        {"max_relative": worst, "median_relative": median},
    )


def check_bf16_vs_fp32():
    from flowgru.evaluate.accuracy import frame_accuracy

    values = {"fp32": [], "bf16": []}
    for seed in (3, 4):
        rgbs, gts = _drive(seed, 4, (384, 128))
        flows = _flows(rgbs)
        for precision in values:
            depths, _ = _depths(DEV, precision, rgbs, flows)
            values[precision] += [frame_accuracy(d, g)["abs_rel"] for d, g in zip(depths, gts)]
    a32, a16 = float(np.mean(values["fp32"])), float(np.mean(values["bf16"]))
    change = abs(a16 - a32) / a32
    yield (
        ok(change <= 0.01 and a32 < 0.5),
        (f"Abs Rel fp32 {a32:.4f}, bf16 {a16:.4f}: {100 * change:.2f} % apart (target <= 1 %)"),
        {"abs_rel_fp32": a32, "abs_rel_bf16": a16, "relative_change": change},
    )


def check_syncs_inference():
    from flowgru.weights import load_model

    model = load_model(None).to(DEV).eval().to(memory_format=torch.channels_last)
    w, h = (960, 320) if DEV == "cuda" else SIZE
    frame = torch.rand(1, 3, h, w, device=DEV).contiguous(memory_format=torch.channels_last)
    flow = torch.zeros(1, 2, h, w, device=DEV).contiguous(memory_format=torch.channels_last)
    from flowgru.fast import streaming_copy

    for precision in ("fp32", "bf16"):
        net = streaming_copy(model, precision)  # the inference copy a stream runs
        autocast = torch.autocast(DEV, torch.bfloat16, enabled=precision == "bf16")
        with torch.inference_mode(), autocast:
            _, state, extras = net.step(frame)  # the checked first frame
            std = extras["standardised"]

            def steady(state=state, std=std, net=net):
                for _ in range(5):
                    _, s, e = net.step(frame, frame.clone(), flow, state, std, check_finite=False)
                    state, std = s.float(), e["standardised"]

            steady()  # warm-up: cuDNN autotuning, allocator
            syncs = _count_syncs(steady)
        yield (
            ok(syncs == 0),
            f"{syncs} host syncs in 5 steady steps at {w}x{h}",
            {"name": f"syncs_inference[{precision}]", "syncs": syncs},
        )


def check_syncs_update():
    from flowgru.train import distributed as dist_utils
    from flowgru.train.config import config_from_dict
    from flowgru.train.log import RunLog
    from flowgru.train.loop import WindowRunner, _Loop, _prepare_batch
    from flowgru.train.state import TrainState

    device = torch.device(DEV, 0) if DEV == "cuda" else torch.device("cpu")
    for precision in ("fp32", "bf16"):
        cfg = config_from_dict(_tiny_train_config(DEV, crop=[128, 384], precision=precision))
        run = TrainState.build(cfg, device)
        with tempfile.TemporaryDirectory() as tmp:
            log = RunLog(Path(tmp), enabled=False, tensorboard=False)
            loop = _Loop(
                cfg,
                dist_utils.DistInfo(device=device),
                run,
                WindowRunner(run.net, cfg.loss_weights(), precision),
                log,
                Path(tmp),
                9,
            )
            batch = _prepare_batch(_toy_batch(4, 3, 128, 384), device)
            loop.batch(batch)  # warm-up
            syncs = _count_syncs(lambda loop=loop, batch=batch: loop.batch(batch))
        yield (
            ok(syncs == 0),
            f"{syncs} host syncs in one batch (3 updates, K=1)",
            {"name": f"syncs_update[{precision}]", "syncs": syncs},
        )


def check_bench(tmp: Path):
    from flowgru.cli import main

    path = tmp / "bench.json"
    argv = [
        "bench",
        "--size",
        "960x320" if DEV == "cuda" else "128x64",
        "--width",
        "1",
        "--precision",
        "fp32,bf16",
        "--backend",
        "eager",
        "--frames",
        "10",
        "--rounds",
        "2",
        "--warmup",
        "3",
        "--no-onnx",
        "--stream",
        "none",
        "--flow-size",
        "416x128",
        "--device",
        DEV,
        "--json",
        str(path),
    ]
    if main(argv) != 0:
        yield "FAIL", "flowgru bench failed"
        return
    data = json.loads(path.read_text())
    rows = data["network"]
    good = (
        bool(rows)
        and all(
            r["device"].startswith(DEV) and r["provider"] == "pytorch" and r["tf32"] is False
            for r in rows
        )
        and data["tf32"] is False
    )
    yield (
        ok(good),
        "; ".join(
            f"{r['precision']} {r['backend']} {r['ms_per_frame_median']:.2f} ms "
            f"({100 * (r['efficiency'] or 0):.0f} % of {r['efficiency_reference']})"
            for r in rows
        ),
        {"bench": data},
    )
    card = capability.cuda_device(torch.device("cuda")).name if DEV == "cuda" else "the CPU"
    bf16 = [r for r in rows if r["precision"] == "bf16"]
    fps = 1000.0 / bf16[0]["ms_per_frame_median"] if bf16 else None
    big = any(k in card for k in ("A100", "H100", "H200", "H800", "A800", "GH200", "B200"))
    status = ok(fps is not None and fps >= 100) if big else "INFO"
    yield (
        status,
        (
            f"full model {'x'.join(map(str, rows[0]['size']))} bf16 batch 1: {fps:.0f} "
            f"frames/s on {card} (target at 960x320: >= 100 "
            f"on A100/H100-class{'' if big else '; not this card'})"
            if fps
            else "no bf16 row"
        ),
        {"name": "target_fps", "fps": fps, "gpu": card},
    )


def _train_cli(config: Path, out: Path, *extra: str, nproc: int = 1, timeout: float = 240):
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE")
    }
    cmd = [
        sys.executable,
        "-m",
        "flowgru",
        "train",
        "--config",
        str(config),
        "--out",
        str(out),
        *extra,
    ]
    if nproc > 1:
        cmd = [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node",
            str(nproc),
            "--master_addr",
            "127.0.0.1",
            "--master_port",
            "29533",
            *cmd[1:],
        ]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def check_train_resume(tmp: Path):
    import yaml

    config = tmp / "tiny.yaml"
    config.write_text(yaml.safe_dump(_tiny_train_config(DEV, max_steps=3)))
    out = tmp / "run"
    first = _train_cli(config, out)
    if first.returncode != 0:
        yield "FAIL", "3 steps: " + (first.stderr.strip().splitlines() or ["?"])[-1]
        return
    second = _train_cli(config, out, "--resume", "--set", "train.max_steps=4")
    if second.returncode != 0:
        yield "FAIL", "resume: " + (second.stderr.strip().splitlines() or ["?"])[-1]
        return
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    starts = [r for r in records if r["event"] == "start"]
    steps = [r["step"] for r in records if r["event"] == "train"]
    state = torch.load(sorted((out / "checkpoints").iterdir())[-1], weights_only=True)
    cuda_rng = state["rng"][0].get("cuda")
    s = starts[0]
    if DEV == "cuda":
        settings = (
            s["tf32"] is False
            and s["deterministic"] is False
            and s["cudnn_benchmark"] is True
            and isinstance(cuda_rng, torch.Tensor)
        )
    else:
        settings = s["tf32"] is None and s["deterministic"] is True and cuda_rng is None
    good = steps == [1, 2, 3, 4] and len(starts) == 2 and s["device"].startswith(DEV) and settings
    yield (
        ok(good),
        (
            f"steps {steps}, resumed at {starts[-1]['step']}; device {s['device']}, tf32 "
            f"{s['tf32']}, deterministic {s['deterministic']}, cudnn_benchmark "
            f"{s['cudnn_benchmark']}; checkpoint CUDA RNG: the rank's own "
            f"({type(cuda_rng).__name__})"
        ),
        {"start": s},
    )


def check_torchrun(tmp: Path):
    import yaml

    config = tmp / "tiny_ddp.yaml"
    config.write_text(yaml.safe_dump(_tiny_train_config(DEV, max_steps=2)))
    result = _train_cli(config, tmp / "ddp", nproc=2)
    count = torch.cuda.device_count() if DEV == "cuda" else 2
    if count >= 2:
        yield (
            ok(result.returncode == 0),
            (
                f"2 ranks on {count} {'GPUs (NCCL)' if DEV == 'cuda' else 'CPU processes (gloo)'}: "
                f"exit {result.returncode}"
                + ("" if result.returncode == 0 else ": " + result.stderr.strip()[-300:])
            ),
        )
        return
    wanted = "2 processes on this machine but 1 visible CUDA device"
    lines = [line for line in result.stderr.splitlines() if wanted in line]
    yield (
        ok(result.returncode != 0 and bool(lines)),
        (f"1 GPU: refused, exit {result.returncode}: {lines[0].strip() if lines else 'no line'}"),
    )


def check_onnx_export(tmp: Path):
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        yield "SKIP", "onnx/onnxruntime not installed (pip install 'flowgru[onnx]')"
        return
    from flowgru.apps.export import export_onnx
    from flowgru.weights import load_model

    model = load_model(None).to(DEV).to(memory_format=torch.channels_last).eval()
    report = export_onnx(model, tmp / "step.onnx", width=416, height=128)
    still = all(p.device.type == DEV for p in model.parameters())
    diff = max(report["max_abs_diff"].values())
    yield (
        ok(still and diff < 1e-3),
        (
            f"exported from a {DEV} model, which stays on {next(model.parameters()).device}; "
            f"max |onnxruntime - torch| {diff:.2e}"
        ),
        {"max_abs_diff": report["max_abs_diff"]},
    )


def check_train_throughput():
    from torch.utils.data import DataLoader

    from flowgru.train import distributed as dist_utils
    from flowgru.train.config import config_from_dict
    from flowgru.train.data import build_dataset
    from flowgru.train.log import RunLog
    from flowgru.train.loop import WindowRunner, _Loop, _prepare_batch
    from flowgru.train.state import TrainState

    device = torch.device("cuda", 0) if DEV == "cuda" else torch.device("cpu")
    # the paper's setting (kitti_paper): 960x320 crops, batch 16, clips of 20 frames, K = 1
    batch_size, length, (h, w), width = 16, 20, (320, 960), 1.0
    if DEV != "cuda":
        batch_size, length, (h, w), width = 4, 3, (64, 128), 0.125
    results = {}
    for precision in ("bf16",):
        cfg = config_from_dict(
            {
                "model": {"width": width},
                "data": {
                    "kind": "toy",
                    "crop": [h, w],
                    "clip_length": length,
                    "chunk_size": length,
                    "samples": 4 * batch_size,
                    "workers": 4,
                },
                "train": {
                    "batch_size": batch_size,
                    "precision": precision,
                    "device": DEV,
                    "progress": False,
                    "tensorboard": False,
                },
            }
        )
        dataset = build_dataset(cfg.data, 0)
        loader = DataLoader(
            dataset,
            batch_size=batch_size,
            num_workers=4,
            pin_memory=DEV == "cuda",
            shuffle=False,
            drop_last=True,
        )
        batches, start = 0, None
        for i, _ in enumerate(loader):
            if i == 1:
                start = time.perf_counter()  # the first batch includes the workers' start
            batches = i
        loader_rate = batches * batch_size / (time.perf_counter() - start)
        run = TrainState.build(cfg, device)
        with tempfile.TemporaryDirectory() as tmp:
            log = RunLog(Path(tmp), enabled=False, tensorboard=False)
            loop = _Loop(
                cfg,
                dist_utils.DistInfo(device=device),
                run,
                WindowRunner(run.net, cfg.loss_weights(), precision),
                log,
                Path(tmp),
                99,
            )
            batch = _prepare_batch(next(iter(DataLoader(dataset, batch_size=batch_size))), device)
            loop.batch(batch)  # warm-up: cuDNN autotuning, the allocator
            _sync()
            t0, timed = time.perf_counter(), 3
            for _ in range(timed):
                loop.batch(batch)
            _sync()
            train_rate = timed * batch_size / (time.perf_counter() - t0)
        results[precision] = {
            "train_clips_per_s": train_rate,
            "train_frames_per_s": train_rate * length,
            "loader_clips_per_s": loader_rate,
            "setting": {
                "crop": [h, w],
                "batch": batch_size,
                "clip_length": length,
                "bptt": 1,
                "width": width,
            },
        }
        yield (
            ok(loader_rate > train_rate),
            (
                f"{precision} width {width:g}, {w}x{h} crops, clips of {length}, K=1, batch "
                f"{batch_size}: training {train_rate:.2f} clips/s ({train_rate * length:.1f} "
                f"frames/s); toy loader, 4 workers: "
                f"{loader_rate:.1f} clips/s (the loader must not be the bottleneck)"
            ),
            {"name": f"train_throughput[{precision}]", **results[precision]},
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", default="gpu_check.json", help="where the results go")
    parser.add_argument("--compile", action="store_true", help="also predict with compile")
    parser.add_argument("--quick", action="store_true", help="skip bench and throughput")
    parser.add_argument(
        "--dry-run-on-cpu",
        action="store_true",
        help="run the GPU checks' logic on the CPU (to test this script; the values mean "
        "nothing, no sync is counted)",
    )
    parser.add_argument("--only", default="", metavar="NAME[,NAME]", help="run these checks")
    args = parser.parse_args()
    only = {n for n in args.only.split(",") if n}
    if args.dry_run_on_cpu:
        global DEV
        DEV = "cpu"
    start = time.perf_counter()
    report = Report(only)
    with tempfile.TemporaryDirectory(prefix="flowgru_gpu_check_") as name:
        tmp = Path(name)
        report.run("env", check_env, needs_cuda=False)
        report.run("meta_step", check_meta_step, needs_cuda=False)
        report.run("meta_update", check_meta_update, needs_cuda=False)
        report.run("predict", lambda: check_predict(args, tmp))
        report.run("gpu_vs_cpu_fp32", check_gpu_vs_cpu)
        report.run("bf16_vs_fp32", check_bf16_vs_fp32)
        report.run("syncs_inference", check_syncs_inference)
        report.run("syncs_update", check_syncs_update)
        quick = lambda: [("SKIP", "--quick")]  # noqa: E731
        report.run("bench", quick if args.quick else lambda: check_bench(tmp))
        report.run("train_resume", lambda: check_train_resume(tmp))
        report.run("torchrun", lambda: check_torchrun(tmp))
        report.run("onnx_export", lambda: check_onnx_export(tmp))
        report.run("train_throughput", quick if args.quick else check_train_throughput)
    counts = {
        s: sum(r["status"] == s for r in report.rows) for s in ("PASS", "FAIL", "SKIP", "INFO")
    }
    seconds = round(time.perf_counter() - start, 1)
    result = {
        "host": platform.node(),
        "device": report.gpus[0].name if report.gpus else f"none: {report.no_cuda}",
        "seconds": seconds,
        "counts": counts,
        "checks": report.rows,
    }
    Path(args.json).write_text(json.dumps(result, indent=2, default=str) + "\n")
    print(
        f"gpu_check: {counts['PASS']} PASS, {counts['FAIL']} FAIL, {counts['SKIP']} SKIP, "
        f"{counts['INFO']} INFO in {seconds} s; {args.json}"
    )
    return 1 if counts["FAIL"] else 0


if __name__ == "__main__":
    sys.exit(main())
