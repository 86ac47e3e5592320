"""Host syncs and stray CPU tensors, caught without a GPU: meta tensors have shapes and dtypes
but no values, so anything that reads a value back (``.item()``, ``bool()``, ``float()``,
boolean indexing) or mixes in a CPU tensor raises. The inference step and a training update
run here on ``device="meta"``: on a GPU they queue their work without waiting for it."""

from __future__ import annotations

import pytest
import torch

from flowgru.fast.network import inference_copy
from flowgru.losses import flowgru_loss, scale_invariant_loss
from flowgru.model import FlowGRU, ModelConfig
from flowgru.train import distributed as dist_utils
from flowgru.train.config import config_from_dict
from flowgru.train.log import Meter, RunLog
from flowgru.train.loop import WindowRunner, _Loop, _prepare_batch
from flowgru.train.state import TrainState

META = torch.device("meta")


def _meta_model(**overrides) -> FlowGRU:
    torch.manual_seed(0)
    return FlowGRU(ModelConfig(width=0.125, **overrides)).to(META)


def test_meta_tensors_refuse_host_reads():  # what the tests below rely on
    x = torch.zeros(2, device=META)
    for read in (lambda: bool(x.all()), lambda: x.sum().item(), lambda: x[x > 0]):
        with pytest.raises((RuntimeError, NotImplementedError)):
            read()


@pytest.mark.parametrize("recurrence", ["paper", "release_test"])
def test_inference_steps_on_meta(recurrence):
    model = _meta_model(recurrence=recurrence).eval().to(memory_format=torch.channels_last)
    fast = inference_copy(model, fuse=False)  # what a stream runs
    frame = torch.empty(1, 3, 30, 42, device=META)  # pads to a multiple of 4 and crops back
    flow = torch.empty(1, 2, 30, 42, device=META)
    with torch.inference_mode():
        depth, state, extras = model.step(frame, check_finite=False)
        depth, state, extras = model.step(frame, frame.clone(), flow, state, check_finite=False)
        for _ in range(2):  # steady steps: previous frame, flow, state, standardised frame
            prev_std = extras["standardised"]
            depth, state, extras = fast.step(
                frame, frame.clone(), flow, state, prev_std, check_finite=False
            )
    assert depth.device == META and depth.shape == (1, 1, 30, 42)
    assert state.shape == model.state_shape(1, 30, 42)
    # the finite check is a host read: on by default, so a streamer turns it off after the
    # first frame of a sequence (and this is how the meta device sees it)
    with pytest.raises((RuntimeError, NotImplementedError)):
        model.step(frame)


def test_streamer_graph_step_is_unchecked():
    from flowgru.model.network import StepGraph

    model = _meta_model().eval()
    assert model.check_inputs  # the caller's model keeps its checks
    frame = torch.empty(1, 3, 16, 24, device=META)
    state = torch.zeros(model.state_shape(1, 16, 24), device=META)
    with torch.inference_mode():
        depth, new_state = StepGraph(model)(frame, frame, torch.zeros_like(frame[:, :2]), state)
    assert depth.shape == (1, 1, 16, 24) and new_state.shape == state.shape


def _cpu_batch(n=2, length=3, h=16, w=24) -> dict:
    g = torch.Generator().manual_seed(0)
    return {
        "frames": torch.rand(n, length, 3, h, w, generator=g),
        "flows": torch.randn(n, length, 2, h, w, generator=g),
        "depth": torch.rand(n, length, 1, h, w, generator=g) * 50,
        "prev_frame": torch.rand(n, 3, h, w, generator=g),
        "has_prev": torch.tensor([True, False]),
    }


@pytest.mark.parametrize("bptt", [1, 3])
def test_training_update_on_meta(tmp_path, bptt):
    cfg = config_from_dict(
        {
            "model": {"width": 0.125},
            "data": {"kind": "toy", "crop": [16, 24], "clip_length": 3, "workers": 0},
            "optim": {"grad_clip": 1.0},
            "train": {"batch_size": 2, "bptt": bptt, "progress": False, "tensorboard": False},
        }
    )
    run = TrainState.build(cfg, META)
    info = dist_utils.DistInfo(device=META)
    runner = WindowRunner(run.net, cfg.loss_weights(), "fp32")
    log = RunLog(tmp_path, enabled=False, tensorboard=False)
    loop = _Loop(cfg, info, run, runner, log, tmp_path / "checkpoints", total_steps=1)
    batch = _prepare_batch(_cpu_batch(), META)  # checked on the CPU, then moved
    assert all(v.device == META for v in batch.values())
    outputs = loop.batch(batch)  # forward, loss, backward, clipping, Adam: no host read
    assert run.updates == 3 // bptt and len(outputs) == bptt
    assert all(p.device == META for p in run.net.parameters())
    assert all(v.device == META for v in loop.meter.sums.values())  # kept on the device
    with pytest.raises((RuntimeError, NotImplementedError)):
        loop.meter.means()  # the one read, at the logging interval


def test_training_batch_with_nan_is_refused_on_the_cpu():
    from flowgru.errors import InputError

    batch = _cpu_batch()
    batch["flows"][1, 2, 0, 3, 4] = float("nan")
    with pytest.raises(InputError, match="flows contains NaN"):
        _prepare_batch(batch, META)


def test_losses_on_meta():
    model = _meta_model()
    frame = torch.empty(2, 3, 16, 24, device=META)
    depth, _, extras = model.step(frame, check_finite=False)
    terms = flowgru_loss(depth, torch.empty(2, 1, 16, 24, device=META), extras)
    assert terms["total"].device == META and terms["total"].shape == ()


@pytest.mark.parametrize("valid", ["all", "some", "one_sample", "none"])
def test_masked_si_loss_equals_the_boolean_indexed_mean(valid):
    g = torch.Generator().manual_seed(4)
    depth = torch.randn(4, 1, 6, 7, generator=g) + 2  # some outputs <= 1e-3 too
    target = torch.rand(4, 1, 6, 7, generator=g) * 80
    mask = {
        "all": torch.ones(4, 1, 1, 1),
        "some": (torch.rand(4, 1, 6, 7, generator=g) > 0.5).float(),
        "one_sample": torch.tensor([0.0, 1.0, 0.0, 0.0]).view(4, 1, 1, 1),
        "none": torch.zeros(4, 1, 1, 1),
    }[valid]
    target = target * mask
    depth.requires_grad_(True)
    new = scale_invariant_loss(depth, target, 0.5)
    (new_grad,) = torch.autograd.grad(new, depth)

    def old_formula(depth):  # the indexed version this replaced
        pred = depth.clamp_min(1e-3)
        v = (target > 0).to(pred.dtype)
        s = (torch.log(pred) - torch.log(target.clamp_min(1e-3))) * v
        count = v.sum(dim=(1, 2, 3))
        has, n = count > 0, count.clamp_min(1)
        per = (s**2).sum(dim=(1, 2, 3)) / n - 0.5 * s.sum(dim=(1, 2, 3)) ** 2 / n**2
        return per[has].mean() if bool(has.any()) else per.sum() * 0

    old = old_formula(depth)
    (old_grad,) = torch.autograd.grad(old, depth)
    assert torch.equal(new, old) and torch.equal(new_grad, old_grad)


def test_meter_means_equal_float_sums():
    meter = Meter()
    for i in range(3):
        meter.add_terms({"total": torch.tensor(0.1 * (i + 1)), "si": torch.tensor(float(i))})
    means = meter.means()
    assert means["total"] == pytest.approx(0.2) and means["si"] == pytest.approx(1.0)
    assert isinstance(means["total"], float)
    meter.reset()
    assert meter.means() == {}


def test_a_bf16_step_off_the_cpu_never_builds_the_c_kernels(monkeypatch):
    from flowgru.fast import native

    def build():
        raise AssertionError("the C kernels were asked for on a non-CPU step")

    monkeypatch.setattr(native, "library", build)
    model = _meta_model().to(torch.bfloat16)  # the refine input is cast to bf16 as it is cat
    frame = torch.empty(1, 3, 16, 24, device=META, dtype=torch.bfloat16)
    with torch.inference_mode():
        depth, _, _ = model.step(frame, frame.clone(), frame[:, :2].clone(), check_finite=False)
    assert depth.dtype == torch.bfloat16
