"""The trainer: truncated back-propagation through time over clips, as the authors' release.

Each batch holds clips of L consecutive frames. The clip is run frame by frame with the hidden
state carried; every ``bptt`` = K frames the mean of the per-frame losses (eq. 7) is
back-propagated, the gradient clipped (``optim.grad_clip``) and one Adam step taken, and the
state enters the next window detached. K = 1 is the release: one optimiser step per frame.

A *step* is one batch of clips (``L / K`` optimiser updates). Under ``torchrun`` the window
runner is wrapped in DistributedDataParallel (one forward per backward), each process takes
``batch_size / world_size`` clips of a DistributedSampler's share, and only rank 0 logs and
writes checkpoints. Runs are deterministic for a seed: the clips are a function of (seed,
epoch, index), the model is initialised from the seed, and a resumed run skips the batches of
the epoch already done, so it ends with the same parameters as an uninterrupted one.

Outputs in ``out_dir``: ``checkpoints/ckpt_STEP.pt``, ``log.jsonl`` (one JSON object per
line: ``event`` = ``start`` | ``train`` | ``val`` | ``checkpoint`` | ``end``), ``tb/``
(TensorBoard), ``config.yaml`` and, at the end, ``model.safetensors``.
"""

from __future__ import annotations

import json
import math
import os
import random
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn
from torch.utils.data import DataLoader, DistributedSampler

from flowgru.atomic import write_text
from flowgru.errors import ConfigError
from flowgru.losses import LossWeights, flowgru_loss
from flowgru.model import FlowGRU
from flowgru.train import checkpoint as ckpt
from flowgru.train import distributed as dist_utils
from flowgru.train.config import Config, dump_config
from flowgru.train.data import build_dataset
from flowgru.train.schedule import StepSchedule


# ---------------------------------------------------------------------------- window runner
def _to_float(tree: Any) -> Any:
    if isinstance(tree, torch.Tensor):
        return tree.float() if tree.is_floating_point() else tree
    if isinstance(tree, dict):
        return {k: _to_float(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(_to_float(v) for v in tree)
    return tree


class WindowRunner(nn.Module):
    """Runs frames [start, stop) of a batch of clips and returns their mean loss.

    Wrapping this (not the network) in DDP gives exactly one forward per backward, whatever K.
    The state enters detached; frame 0 of a clip starts from a zero state, with the clip's
    real previous frame and flow where the dataset provides one (``prev_frame``/``has_prev``)
    and otherwise the frame itself and zero flow, like ``FlowGRU.iter_windows``.
    """

    def __init__(self, net: FlowGRU, weights: LossWeights, precision: str = "fp32") -> None:
        super().__init__()
        self.net = net
        self.weights = weights
        self.precision = precision

    def forward(self, batch: dict, start: int, stop: int, state: torch.Tensor | None):
        frames, flows, target = batch["frames"], batch["flows"], batch["depth"]
        state = None if state is None else state.detach()
        totals, terms_sum, outputs = [], {}, []
        device_type = frames.device.type
        for t in range(start, stop):
            if t == 0:
                prev, flow = batch.get("prev_first"), batch.get("flow_first")
            else:
                prev, flow = frames[:, t - 1], flows[:, t]
            with torch.autocast(device_type, torch.bfloat16, enabled=self.precision == "bf16"):
                depth, state, extras = self.net.step(frames[:, t], prev, flow, state)
            depth, extras = depth.float(), _to_float(extras)
            state = state.float()
            terms = flowgru_loss(
                depth, target[:, t], extras, self.weights, self.net.config.smoothness
            )
            totals.append(terms["total"])
            for k, val in terms.items():
                terms_sum[k] = terms_sum.get(k, 0.0) + val.detach()
            outputs.append((depth.detach(), extras["flows"][0].detach()))
        loss = torch.stack(totals).mean()
        n = stop - start
        return loss, {k: v / n for k, v in terms_sum.items()}, state, outputs


def _prepare_batch(batch: dict, device: torch.device) -> dict:
    out = {k: batch[k].to(device, non_blocking=True) for k in ("frames", "flows", "depth")}
    if "prev_frame" in batch and "has_prev" in batch:
        has = torch.as_tensor(batch["has_prev"], device=device).view(-1, 1, 1, 1)
        prev = batch["prev_frame"].to(device)
        out["prev_first"] = torch.where(has, prev, out["frames"][:, 0])
        out["flow_first"] = out["flows"][:, 0] * has.to(out["flows"].dtype)
    else:
        out["prev_first"] = out["frames"][:, 0]
        out["flow_first"] = torch.zeros_like(out["flows"][:, 0])
    return out


# ------------------------------------------------------------------------------- helpers
def seed_everything(seed: int, deterministic: bool = True) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False


def epoch_batches(sampler: DistributedSampler, epoch: int, per_rank: int) -> list[list[int]]:
    """This rank's batches of dataset indices for 1-based ``epoch`` (incomplete ones dropped)."""
    sampler.set_epoch(epoch)
    indices = list(sampler)
    count = len(indices) // per_rank
    return [indices[i * per_rank : (i + 1) * per_rank] for i in range(count)]


def depth_image(depth: torch.Tensor) -> np.ndarray:
    """H×W depth → H×W×3 uint8 (inverse depth, normalised, a blue-to-yellow ramp)."""
    inv = 1.0 / depth.float().clamp_min(1e-3)
    lo, hi = torch.quantile(inv.flatten(), 0.02), torch.quantile(inv.flatten(), 0.98)
    x = ((inv - lo) / (hi - lo).clamp_min(1e-6)).clamp(0, 1).cpu().numpy()
    rgb = np.stack([x, x**0.5 * 0.9, (1 - x) * 0.8 + 0.2 * x], axis=-1)
    return (rgb * 255).astype(np.uint8)


def flow_image(flow: torch.Tensor) -> np.ndarray:
    """2×H×W flow → H×W×3 uint8: hue = direction, saturation = magnitude (max-normalised)."""
    u, v = flow[0].float().cpu().numpy(), flow[1].float().cpu().numpy()
    mag = np.hypot(u, v)
    hue = (np.arctan2(-v, -u) / (2 * np.pi) + 0.5) * 6.0
    sat = np.clip(mag / max(float(mag.max()), 1e-6), 0, 1)
    i = np.floor(hue).astype(int) % 6
    f = hue - np.floor(hue)
    p, q, t = 1 - sat, 1 - sat * f, 1 - sat * (1 - f)
    one = np.ones_like(sat)
    table = [(one, t, p), (q, one, p), (p, one, t), (p, q, one), (t, p, one), (one, p, q)]
    rgb = np.zeros((*sat.shape, 3))
    for k, (r, g, b) in enumerate(table):
        m = i == k
        rgb[m] = np.stack([r[m], g[m], b[m]], axis=-1)
    return (rgb * 255).astype(np.uint8)


class _Log:
    """JSON lines (rank 0) and TensorBoard scalars and images."""

    def __init__(self, out_dir: Path, enabled: bool, tensorboard: bool) -> None:
        self.enabled = enabled
        self.file = open(out_dir / "log.jsonl", "a", encoding="utf-8") if enabled else None
        self.tb = None
        if enabled and tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(out_dir / "tb"))

    def event(self, event: str, **fields: Any) -> None:
        if self.file is None:
            return
        record = {"event": event, "time": round(time.time(), 3), **fields}
        self.file.write(json.dumps(record) + "\n")
        self.file.flush()

    def scalars(self, prefix: str, values: dict[str, float], step: int) -> None:
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{prefix}/{k}", v, step)

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        if self.tb is not None:
            self.tb.add_image(tag, image, step, dataformats="HWC")

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
        if self.tb is not None:
            self.tb.close()


def _init_weights(model: FlowGRU, path: str) -> None:
    from flowgru.model.checkpoint import load_model, load_state

    source = load_model(path)
    load_state(model, source.state_dict(), path, source.config)


# ------------------------------------------------------------------------------- trainer
def train(cfg: Config, out_dir: str | os.PathLike, resume: bool = False) -> dict[str, Any]:
    """Train with ``cfg``, writing into ``out_dir``; returns a summary of the run.

    ``resume=True`` continues from the latest checkpoint in ``out_dir/checkpoints`` (a fresh
    start when there is none). Works single-process and under ``torchrun``.
    """
    t = cfg.train
    info = dist_utils.init_distributed(t.device)
    try:
        return _train(cfg, Path(out_dir), resume, info)
    finally:
        dist_utils.cleanup()


def _train(cfg: Config, out_dir: Path, resume: bool, info: dist_utils.DistInfo) -> dict:
    t, device = cfg.train, info.device
    if t.batch_size % info.world_size:
        raise ConfigError(
            f"train.batch_size {t.batch_size} must be divisible by the {info.world_size} processes"
        )
    per_rank = t.batch_size // info.world_size
    ckpt_dir = out_dir / "checkpoints"
    if info.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    dist_utils.barrier(info)

    seed_everything(t.seed, t.deterministic)  # the same initial weights on every rank
    net = FlowGRU(cfg.model).to(device)
    optimizer = torch.optim.Adam(
        net.parameters(),
        lr=cfg.optim.lr,
        betas=tuple(cfg.optim.betas),
        eps=cfg.optim.eps,
        weight_decay=cfg.optim.weight_decay,
    )
    schedule = StepSchedule(optimizer, cfg.optim.lr, cfg.optim.milestones, cfg.optim.gamma)
    dataset = build_dataset(cfg.data, t.seed)
    sampler = DistributedSampler(
        dataset,
        num_replicas=info.world_size,
        rank=info.rank,
        shuffle=True,
        seed=t.seed,
        drop_last=True,
    )
    batches_per_epoch = len(sampler) // per_rank
    if batches_per_epoch == 0:
        raise ConfigError(
            f"the dataset has {len(dataset)} clips, fewer than one batch of {t.batch_size}"
        )
    total_steps = batches_per_epoch * t.epochs
    if t.max_steps is not None:
        total_steps = min(total_steps, t.max_steps)

    epoch, batch_in_epoch, step, updates = 1, 0, 0, 0
    latest = dist_utils.broadcast_object(
        str(ckpt.latest_checkpoint(ckpt_dir) or "") if resume and info.is_main else "", info
    )
    resumed_from = None
    if latest:
        state = ckpt.load_checkpoint(latest)
        ckpt.check_resume_config(state, cfg.model.to_dict(), Path(latest))
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["schedule"])
        pos = state["position"]
        epoch, batch_in_epoch, step, updates = (
            pos["epoch"],
            pos["batch"],
            pos["step"],
            pos["updates"],
        )
        if batch_in_epoch >= batches_per_epoch:
            epoch, batch_in_epoch = epoch + 1, 0
        rngs = state.get("rng") or []
        if state.get("world_size") == info.world_size and info.rank < len(rngs):
            ckpt.set_rng_state(rngs[info.rank])
        else:
            seed_everything(t.seed + 7919 * step + info.rank, t.deterministic)
        resumed_from = latest
    else:
        if t.init_from:
            _init_weights(net, t.init_from)
        seed_everything(t.seed + info.rank, t.deterministic)

    if info.is_main:  # after the resume checks: a refused resume leaves the run as it was
        write_text(out_dir / "config.yaml", dump_config(cfg))

    runner = WindowRunner(net, cfg.loss_weights(), t.precision)
    if info.distributed:
        ids = [device.index] if device.type == "cuda" else None
        runner = nn.parallel.DistributedDataParallel(runner, device_ids=ids)

    log = _Log(out_dir, info.is_main, t.tensorboard)
    log.event(
        "start",
        step=step,
        epoch=epoch,
        world_size=info.world_size,
        device=str(device),
        resumed_from=resumed_from,
        batches_per_epoch=batches_per_epoch,
        total_steps=total_steps,
    )

    def save(epoch_: int, batch_: int) -> None:
        rngs = dist_utils.all_gather_object(ckpt.rng_state(), info)
        if not info.is_main:
            return
        payload = {
            "model": net.state_dict(),
            "optimizer": optimizer.state_dict(),
            "schedule": schedule.state_dict(),
            "rng": rngs,
            "position": {"epoch": epoch_, "batch": batch_, "step": step, "updates": updates},
            "config": cfg.to_dict(),
            "world_size": info.world_size,
        }
        path = ckpt.save_checkpoint(ckpt_dir / ckpt.checkpoint_name(step), payload)
        ckpt.prune(ckpt_dir, t.keep_last)
        log.event("checkpoint", step=step, epoch=epoch_, path=str(path))

    bar = None
    if info.is_main and t.progress:
        from tqdm import tqdm

        bar = tqdm(
            total=total_steps,
            initial=step,
            unit="step",
            dynamic_ncols=True,
            file=sys.stderr,
            desc="train",
        )

    clip_length = cfg.data.clip_length
    window = max(1, min(t.bptt, clip_length))
    meter: dict[str, float] = {}
    meter_n, meter_frames, meter_time = 0, 0, 0.0
    last_terms: dict[str, float] = {}
    val_metrics: dict[str, float] = {}
    net.train()
    stop = step >= total_steps
    while not stop and epoch <= t.epochs:
        lr = schedule.set_epoch(epoch)
        if hasattr(dataset, "set_epoch"):
            dataset.set_epoch(epoch)
        batches = epoch_batches(sampler, epoch, per_rank)[batch_in_epoch:]
        loader = DataLoader(
            dataset,
            batch_sampler=batches,
            num_workers=cfg.data.workers,
            pin_memory=device.type == "cuda",
        )
        for batch in loader:
            tic = time.perf_counter()
            batch = _prepare_batch(batch, device)
            state, outputs = None, []
            for start in range(0, clip_length, window):
                loss, terms, state, outs = runner(
                    batch, start, min(start + window, clip_length), state
                )
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.optim.grad_clip:
                    nn.utils.clip_grad_norm_(net.parameters(), cfg.optim.grad_clip)
                optimizer.step()
                updates += 1
                outputs = outs
                for k, v in terms.items():
                    meter[k] = meter.get(k, 0.0) + float(v)
                meter_n += 1
            step += 1
            batch_in_epoch += 1
            meter_frames += clip_length * t.batch_size
            meter_time += time.perf_counter() - tic
            if bar is not None:
                bar.update(1)
            if step % t.log_every == 0 or step == total_steps:
                means = dist_utils.all_reduce_dict(
                    {k: v / max(meter_n, 1) for k, v in meter.items()}, info
                )
                fps = meter_frames / max(meter_time, 1e-9)
                last_terms = means
                log.event(
                    "train",
                    step=step,
                    epoch=epoch,
                    updates=updates,
                    lr=lr,
                    frames_per_s=round(fps, 3),
                    **{k: round(v, 6) for k, v in means.items()},
                )
                log.scalars("loss", means, step)
                log.scalars("train", {"lr": lr, "frames_per_s": fps, "epoch": epoch}, step)
                if bar is not None:
                    bar.set_postfix(
                        loss=f"{means.get('total', math.nan):.4f}", lr=f"{lr:.2e}", fps=f"{fps:.1f}"
                    )
                meter, meter_n, meter_frames, meter_time = {}, 0, 0, 0.0
            if info.is_main and log.tb is not None and step % t.image_every == 0 and outputs:
                depth, flow = outputs[-1]
                log.image("sample/depth", depth_image(depth[0, 0]), step)
                log.image("sample/refined_flow", flow_image(flow[0]), step)
                log.image(
                    "sample/frame",
                    (batch["frames"][0, -1].permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8),
                    step,
                )
            if step % t.ckpt_every == 0:
                save(epoch, batch_in_epoch)
            if step >= total_steps:
                stop = True
                break
        if batch_in_epoch >= batches_per_epoch:  # epoch complete
            if cfg.val.root and epoch % cfg.val.every == 0:
                val_metrics = _run_validation(net, cfg, info, log, step, epoch)
            if step % t.ckpt_every != 0:
                save(epoch, batch_in_epoch)
            epoch, batch_in_epoch = epoch + 1, 0
    if bar is not None:
        bar.close()
    if step % t.ckpt_every != 0 and not (batch_in_epoch == 0 and epoch > 1):
        save(epoch, batch_in_epoch)
    if info.is_main:
        from flowgru.model.checkpoint import save_weights

        save_weights(out_dir / "model.safetensors", net, {"step": step})
    log.event("end", step=step, updates=updates, **{k: round(v, 6) for k, v in last_terms.items()})
    log.close()
    dist_utils.barrier(info)
    return {
        "step": step,
        "updates": updates,
        "epoch": epoch,
        "loss": last_terms,
        "rank": info.rank,
        "val": val_metrics,
        "out_dir": str(out_dir),
    }


def _run_validation(net, cfg: Config, info, log: _Log, step: int, epoch: int) -> dict:
    metrics: dict[str, float] = {}
    if info.is_main:
        from flowgru.train.validate import validate

        metrics = validate(net, cfg, info.device, cfg.train.precision)
        log.event("val", step=step, epoch=epoch, **metrics)
        log.scalars("val", metrics, step)
    dist_utils.barrier(info)
    return metrics
