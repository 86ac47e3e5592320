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
the epoch already done, so it ends with the same parameters as an uninterrupted one (bit for
bit on the CPU; on CUDA to rounding, :func:`flowgru.train.state.apply_determinism`).

Outputs in ``out_dir``: ``checkpoints/ckpt_STEP.pt``, ``log.jsonl`` (one JSON object per
line: ``event`` = ``start`` | ``train`` | ``val`` | ``checkpoint`` | ``end``), ``tb/``
(TensorBoard), ``config.yaml`` and, at the end, ``model.safetensors``.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
from torch.utils.data import DataLoader, DistributedSampler

from flowgru.atomic import write_text
from flowgru.errors import CheckpointError, ConfigError, InputError
from flowgru.losses import LossWeights, flowgru_loss
from flowgru.model import FlowGRU
from flowgru.train import checkpoint as ckpt
from flowgru.train import distributed as dist_utils
from flowgru.train.config import Config, dump_config
from flowgru.train.data import build_dataset, check_val_flow, clip_list
from flowgru.train.log import Meter, RunLog
from flowgru.train.state import TrainState, seed_everything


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

    def _autocast(self, device_type: str):
        if self.precision == "bf16":
            return torch.autocast(device_type, torch.bfloat16)
        return contextlib.nullcontext()  # no autocast at all (the meta device has none)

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
            with self._autocast(device_type):
                # the batch was checked on the CPU (_prepare_batch): no host sync per frame
                depth, state, extras = self.net.step(
                    frames[:, t], prev, flow, state, check_finite=False
                )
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


def check_batch(batch: dict) -> None:
    """InputError where the loader's batch holds NaN or Inf: one look per batch, on the CPU
    tensors before they move (no device sync; the network's per-frame checks are off)."""
    for name in ("frames", "flows", "prev_frame"):
        tensor = batch.get(name)
        if isinstance(tensor, torch.Tensor) and tensor.is_floating_point():
            if not bool(torch.isfinite(tensor).all()):
                raise InputError(f"a training batch's {name} contains NaN or Inf values")


def _prepare_batch(batch: dict, device: torch.device) -> dict:
    check_batch(batch)
    out = {k: batch[k].to(device, non_blocking=True) for k in ("frames", "flows", "depth")}
    if "prev_frame" in batch and "has_prev" in batch:
        has = torch.as_tensor(batch["has_prev"]).to(device, non_blocking=True).view(-1, 1, 1, 1)
        prev = batch["prev_frame"].to(device, non_blocking=True)
        out["prev_first"] = torch.where(has, prev, out["frames"][:, 0])
        out["flow_first"] = out["flows"][:, 0] * has.to(out["flows"].dtype)
    else:
        out["prev_first"] = out["frames"][:, 0]
        out["flow_first"] = torch.zeros_like(out["flows"][:, 0])
    return out


# ------------------------------------------------------------------------------- helpers
def epoch_batches(sampler: DistributedSampler, epoch: int, per_rank: int) -> list[list[int]]:
    """This rank's batches of dataset indices for 1-based ``epoch`` (incomplete ones dropped)."""
    sampler.set_epoch(epoch)
    indices = list(sampler)
    count = len(indices) // per_rank
    return [indices[i * per_rank : (i + 1) * per_rank] for i in range(count)]


def _init_weights(model: FlowGRU, path: str) -> None:
    from flowgru.weights import load_model, load_state

    source = load_model(path)
    load_state(model, source.state_dict(), path, source.config)


# ------------------------------------------------------------------------------- trainer
def train(
    cfg: Config,
    out_dir: str | os.PathLike,
    resume: bool = False,
    on_start: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """Train with ``cfg``, writing into ``out_dir``; returns a summary of the run.

    ``resume=True`` continues from the latest checkpoint in ``out_dir/checkpoints`` (a fresh
    start when there is none). ``on_start``: called by the main process once the run's
    checks have passed, just before its first file is written (``flowgru train`` records the
    run's entries then, so a run killed at once is still known as flowgru's). Works
    single-process and under ``torchrun``.
    """
    t = cfg.train
    info = dist_utils.init_distributed(t.device)
    try:
        return _train(cfg, Path(out_dir), resume, info, on_start)
    finally:
        dist_utils.cleanup()


def _train(
    cfg: Config, out_dir: Path, resume: bool, info: dist_utils.DistInfo, on_start=None
) -> dict:
    t, device = cfg.train, info.device
    if t.batch_size % info.world_size:
        raise ConfigError(
            f"train.batch_size {t.batch_size} must be divisible by the {info.world_size} processes"
        )
    per_rank = t.batch_size // info.world_size
    if info.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    dist_utils.barrier(info)

    run = TrainState.build(cfg, device)
    dataset = build_dataset(cfg.data, t.seed)
    check_val_flow(cfg)  # a val.flow of gt on drives without flow_gt: before any training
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
    run.clips = clip_list(dataset)  # in each checkpoint: a resume must see the same clips
    total_steps = batches_per_epoch * t.epochs
    if t.max_steps is not None:
        total_steps = min(total_steps, t.max_steps)
    resumed_from = _start(run, cfg, out_dir, resume, info, batches_per_epoch, on_start)

    runner = WindowRunner(run.net, cfg.loss_weights(), t.precision)
    if info.distributed:
        ids = [device.index] if device.type == "cuda" else None
        runner = nn.parallel.DistributedDataParallel(runner, device_ids=ids)
    log = RunLog(out_dir, info.is_main, t.tensorboard)
    if info.is_main and info.device_reason != "requested":
        print(f"train.device {info.device_reason}", file=sys.stderr)  # what auto chose
    if info.is_main and run.resume_changes:  # applied from here on: said, and in the log
        changes = ", ".join(f"{k}={a!r} -> {b!r}" for k, (a, b) in run.resume_changes.items())
        print(f"flowgru train: resuming with changed settings: {changes}", file=sys.stderr)
    log.event(
        "start",
        step=run.step,
        epoch=run.epoch,
        world_size=info.world_size,
        device=str(device),
        device_reason=info.device_reason,
        **run.settings,  # deterministic, cudnn_benchmark, reproducibility, tf32
        resumed_from=resumed_from,
        changed=run.resume_changes or None,  # settings a resume changed: {key: [was, now]}
        batches_per_epoch=batches_per_epoch,
        total_steps=total_steps,
    )
    loop = _Loop(cfg, info, run, runner, log, out_dir / "checkpoints", total_steps)
    loop.run(dataset, sampler, per_rank, batches_per_epoch)
    if info.is_main:
        from flowgru.weights import save_weights

        save_weights(out_dir / "model.safetensors", run.net, {"step": run.step})
    log.event(
        "end", step=run.step, updates=run.updates, **{k: round(v, 6) for k, v in loop.last.items()}
    )
    log.close()
    dist_utils.barrier(info)
    return {
        "step": run.step,
        "updates": run.updates,
        "epoch": run.epoch,
        "loss": loop.last,
        "rank": info.rank,
        "val": loop.val_metrics,
        "out_dir": str(out_dir),
    }


def _start(
    run: TrainState,
    cfg: Config,
    out_dir: Path,
    resume: bool,
    info: dist_utils.DistInfo,
    batches_per_epoch: int,
    on_start: Callable[[], None] | None = None,
) -> str | None:
    """Resume from the latest checkpoint (``resume``) or start fresh; returns its path."""
    t = cfg.train
    latest = dist_utils.broadcast_object(
        str(ckpt.latest_checkpoint(out_dir / "checkpoints") or "")
        if resume and info.is_main
        else "",
        info,
    )
    if latest:
        try:
            run.restore(Path(latest), cfg, info, batches_per_epoch)
        except CheckpointError as exc:
            raise CheckpointError(f"{exc}{_earlier_checkpoint(out_dir, Path(latest))}") from None
    else:
        if resume and info.is_main:  # said, so a mistyped --out is not a silent fresh start
            print(
                f"flowgru train: warning: {out_dir}: --resume found no checkpoint in "
                f"{out_dir / 'checkpoints'}; starting a new run",
                file=sys.stderr,
            )
        if t.init_from:
            _init_weights(run.net, t.init_from)
        seed_everything(t.seed + info.rank)
    if info.is_main:  # after the resume checks: a refused resume leaves the run as it was
        if on_start is not None:
            on_start()
        write_text(out_dir / "config.yaml", dump_config(cfg))
    return latest or None


def _earlier_checkpoint(out_dir: Path, latest: Path) -> str:
    """What to say of the checkpoint before ``latest`` when ``latest`` cannot be resumed."""
    found = [path for _, path in ckpt.list_checkpoints(out_dir / "checkpoints") if path != latest]
    if not found:
        return "; it is the run's only checkpoint"
    return (
        f"; the checkpoint before it, {found[-1].name}, is untouched: move {latest.name} out "
        "of the folder to resume from that one"
    )


class _Loop:
    """The epochs of a run: batches, truncated-BPTT windows, logging, checkpoints."""

    def __init__(self, cfg, info, run: TrainState, runner, log: RunLog, ckpt_dir, total_steps):
        self.cfg, self.info, self.run_state, self.runner = cfg, info, run, runner
        self.log, self.ckpt_dir, self.total_steps = log, ckpt_dir, total_steps
        self.meter = Meter()
        self.last: dict[str, float] = {}
        self.val_metrics: dict[str, float] = {}
        self.bar = None
        if info.is_main and cfg.train.progress:
            from tqdm import tqdm

            self.bar = tqdm(
                total=total_steps,
                initial=run.step,
                unit="step",
                dynamic_ncols=True,
                file=sys.stderr,
                desc="train",
            )

    def save(self) -> None:
        path = self.run_state.save(self.ckpt_dir, self.cfg, self.info)
        if path is not None:
            self.log.event(
                "checkpoint", step=self.run_state.step, epoch=self.run_state.epoch, path=str(path)
            )

    def run(self, dataset, sampler, per_rank: int, batches_per_epoch: int) -> None:
        run, t = self.run_state, self.cfg.train
        run.net.train()
        stop = run.step >= self.total_steps
        try:  # the bar closed before an error is said, not redrawn under it
            while not stop and run.epoch <= t.epochs:
                stop = self.epoch(dataset, sampler, per_rank)
                if run.batch >= batches_per_epoch:  # epoch complete
                    if self.cfg.val.root and run.epoch % self.cfg.val.every == 0:
                        self.val_metrics = _run_validation(
                            run.net, self.cfg, self.info, self.log, run.step, run.epoch
                        )
                    if run.step % t.ckpt_every != 0:
                        self.save()
                    run.epoch, run.batch = run.epoch + 1, 0
        finally:
            if self.bar is not None:
                self.bar.close()
        if run.step % t.ckpt_every != 0 and not (run.batch == 0 and run.epoch > 1):
            self.save()

    def epoch(self, dataset, sampler, per_rank: int) -> bool:
        """The remaining batches of this epoch; True when the run's last step is done."""
        run, t = self.run_state, self.cfg.train
        lr = run.schedule.set_epoch(run.epoch)
        if hasattr(dataset, "set_epoch"):
            dataset.set_epoch(run.epoch)
        loader = DataLoader(
            dataset,
            batch_sampler=epoch_batches(sampler, run.epoch, per_rank)[run.batch :],
            num_workers=self.cfg.data.workers,
            pin_memory=self.info.device.type == "cuda",
        )
        for batch in loader:
            tic = time.perf_counter()
            batch = _prepare_batch(batch, self.info.device)
            outputs = self.batch(batch)
            run.step += 1
            run.batch += 1
            reporting = run.step % t.log_every == 0 or run.step == self.total_steps
            if reporting:  # the queued GPU work counts in frames_per_s (the report reads anyway)
                _wait_for(self.info.device)
            self.meter.frames += self.cfg.data.clip_length * t.batch_size
            self.meter.seconds += time.perf_counter() - tic
            if self.bar is not None:
                self.bar.update(1)
            if reporting:
                self.report(lr)
            if self.info.is_main and run.step % t.image_every == 0:
                self.log.samples(outputs, batch["frames"], run.step)
            if run.step % t.ckpt_every == 0:
                _check_finite(self.meter.means(), run.step)  # never a diverged checkpoint
                self.save()
            if run.step >= self.total_steps:
                return True
        return False

    def batch(self, batch: dict) -> list:
        """One batch of clips: an optimiser update per window of ``bptt`` frames."""
        run, clip_length = self.run_state, self.cfg.data.clip_length
        window = max(1, min(self.cfg.train.bptt, clip_length))
        state, outputs = None, []
        for start in range(0, clip_length, window):
            loss, terms, state, outputs = self.runner(
                batch, start, min(start + window, clip_length), state
            )
            run.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if self.cfg.optim.grad_clip:
                nn.utils.clip_grad_norm_(run.net.parameters(), self.cfg.optim.grad_clip)
            run.optimizer.step()
            run.updates += 1
            self.meter.add_terms(terms)
        return outputs

    def report(self, lr: float) -> None:
        run = self.run_state
        means = dist_utils.all_reduce_dict(self.meter.means(), self.info)
        fps = self.meter.frames_per_second()
        self.last = means
        self.log.event(
            "train",
            step=run.step,
            epoch=run.epoch,
            updates=run.updates,
            lr=lr,
            frames_per_s=round(fps, 3),
            **{k: round(v, 6) for k, v in means.items()},
        )
        self.log.scalars("loss", means, run.step)
        self.log.scalars("train", {"lr": lr, "frames_per_s": fps, "epoch": run.epoch}, run.step)
        if self.bar is not None:
            self.bar.set_postfix(
                loss=f"{means.get('total', math.nan):.4f}", lr=f"{lr:.2e}", fps=f"{fps:.1f}"
            )
        self.meter.reset()
        _check_finite(means, run.step)  # logged first: the log shows the diverged step


def _check_finite(means: dict[str, float], step: int) -> None:
    """Stop a diverged run in one line (its loss went NaN or infinite: it ran on to its end,
    exit 0, and wrote NaN weights as its model); the checkpoints before it are kept."""
    bad = [k for k, v in means.items() if not math.isfinite(v)]
    if bad:
        raise ConfigError(
            f"training diverged by step {step}: the loss term {bad[0]!r} is {means[bad[0]]} "
            "(lower optim.lr or set optim.grad_clip); the checkpoints before it are kept, no "
            "model.safetensors is written"
        )


def _wait_for(device: torch.device) -> None:
    """Wait for the work queued on a CUDA ``device`` (a host sync: at logging steps only)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _run_validation(net, cfg: Config, info, log: RunLog, step: int, epoch: int) -> dict:
    metrics: dict[str, float] = {}
    if info.is_main:
        from flowgru.train.validate import validate

        metrics = validate(net, cfg, info.device, cfg.train.precision)
        log.event("val", step=step, epoch=epoch, **metrics)
        log.scalars("val", metrics, step)
    dist_utils.barrier(info)
    return metrics
