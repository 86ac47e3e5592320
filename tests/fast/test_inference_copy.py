"""The inference copy (flowgru.fast.network): the reference network's outputs, less work."""

import copy

import pytest
import torch

from flowgru.errors import InputError
from flowgru.fast.fuse import FusedGates
from flowgru.fast.network import FastFlowGRU, FastRefine, inference_copy
from flowgru.fast.subsample import conv_subsampled
from flowgru.model import FlowGRU
from flowgru.model.config import ModelConfig
from flowgru.model.layers import Conv
from flowgru.model.memory import FlowGuidedMemory
from flowgru.model.refine import FlowRefineNet


def _fast_refine(refine: FlowRefineNet) -> FastRefine:
    fast = copy.deepcopy(refine)
    fast.__class__ = FastRefine
    return fast


@pytest.mark.parametrize("hw", [(12, 20), (13, 19)], ids=["even", "odd"])
@pytest.mark.parametrize("relu", [True, False], ids=["relu", "linear"])
def test_subsampled_is_every_second_pixel_of_the_conv(hw, relu):
    torch.manual_seed(0)
    layer = Conv(4, 3, 3, relu=relu).eval()
    x = torch.randn(2, 4, *hw)
    with torch.no_grad():
        expected = layer(x)[..., ::2, ::2]
        got = conv_subsampled(layer.conv, x, layer.relu, layer.same_padding)
    assert got.shape == expected.shape
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)


def test_subsampled_refuses_a_strided_or_same_padded_conv():
    with pytest.raises(ValueError, match="stride-1"):
        layer = Conv(4, 3, 3, stride=2, same_padding=True)
        conv_subsampled(layer.conv, torch.zeros(1, 4, 8, 8), True, layer.same_padding)


def _pyramid(h: int, w: int, g: torch.Generator) -> list[torch.Tensor]:
    flow = 3 * torch.randn(1, 2, h, w, generator=g)
    return [flow, flow[..., ::2, ::2] * 0.5, flow[..., ::4, ::4] * 0.25]


@pytest.mark.parametrize("rescale", [False, True], ids=["release", "rescaled"])
def test_r3_only_gives_the_same_r3_without_r1_and_r2(rescale):
    torch.manual_seed(0)
    refine = FlowRefineNet(0.25, rescale_refined=rescale).eval()
    with torch.no_grad():
        for p in refine.parameters():
            p.add_(0.05 * torch.randn_like(p))  # the heads start at zero otherwise
    g = torch.Generator().manual_seed(1)
    frame, prev = torch.randn(1, 3, 24, 40, generator=g), torch.randn(1, 3, 24, 40, generator=g)
    flows = _pyramid(24, 40, g)
    with torch.no_grad():
        full = refine(frame, prev, flows)
        last = _fast_refine(refine)(frame, prev, flows)
    assert last[0] is None and last[1] is None
    assert all(r is not None for r in full)
    assert full[2].abs().max() > 0
    torch.testing.assert_close(last[2], full[2], rtol=0, atol=1e-5)


def test_r3_only_is_ignored_where_down_averages():
    # R1's every 2nd pixel is not what down() reads: all three
    refine = _fast_refine(FlowRefineNet(0.25, downsample="average").eval())
    g = torch.Generator().manual_seed(2)
    frame, prev = torch.randn(1, 3, 16, 24, generator=g), torch.randn(1, 3, 16, 24, generator=g)
    with torch.no_grad():
        out = refine(frame, prev, _pyramid(16, 24, g))
    assert [tuple(r.shape[-2:]) for r in out] == [(16, 24), (8, 12), (4, 6)]


def test_passing_back_the_standardised_frame_changes_nothing():
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=0.125)).eval()
    fast = inference_copy(model, torch.float32, fuse=False, r3_only=False)
    g = torch.Generator().manual_seed(2)
    frames = torch.rand(3, 1, 3, 18, 26, generator=g)  # padded to 20×28 inside
    flows = torch.randn(3, 1, 2, 18, 26, generator=g)
    state = reused = None
    plain_state = None
    for t in range(3):
        prev = frames[t - 1] if t else None
        depth, state, extras = fast.step(frames[t], prev, flows[t], state, reused)
        plain, plain_state, _ = model.step(frames[t], prev, flows[t], plain_state)
        assert torch.equal(depth, plain) and torch.equal(state, plain_state)
        reused = extras["standardised"]
        assert reused.shape == (1, 3, 20, 28)
    # a stand-in that is not the previous frame's changes the confidence M: it is used
    other = fast.step(frames[2], frames[1], flows[2], state, torch.zeros(1, 3, 20, 28))[0]
    assert not torch.equal(other, model.step(frames[2], frames[1], flows[2], state)[0])
    with pytest.raises(InputError, match="prev_standardised must be"):
        fast.step(frames[2], frames[1], flows[2], None, torch.zeros(1, 3, 18, 26))


def _run(net, frames, flows, autocast: bool):
    outputs, state, prev, reused = [], None, None, None
    kwargs = {}
    with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16, enabled=autocast):
        for t in range(len(frames)):
            if isinstance(net, FastFlowGRU) and reused is not None:
                kwargs = {"prev_standardised": reused}  # the copy's own reuse
            flow = flows[t] if t else None
            depth, state, extras = net.step(frames[t], prev, flow, state, **kwargs)
            reused = extras["standardised"]
            outputs.append((depth.float(), state.float()))
            prev = frames[t]
    return outputs


@pytest.mark.parametrize(
    "dtype,r3_only",
    [(torch.float32, False), (torch.float32, True), (torch.bfloat16, True)],
    ids=["fp32", "fp32-r3-only", "bf16-r3-only"],
)
def test_the_unfused_copy_gives_the_models_bits(dtype, r3_only):
    """Depth and state of the copy (one-pass cats, reused standardisation, R3 alone) equal
    the reference model's exactly, channels-last as a stream runs it, over a sequence."""
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=0.25)).eval().to(memory_format=torch.channels_last)
    with torch.no_grad():
        for p in model.refine.parameters():
            p.add_(0.05 * torch.randn_like(p))
    fast = inference_copy(model, dtype, fuse=False, r3_only=r3_only)
    g = torch.Generator().manual_seed(3)
    last = torch.channels_last
    frames = [torch.rand(1, 3, 50, 74, generator=g).contiguous(memory_format=last) for _ in "abcd"]
    flows = [(3 * torch.randn(1, 2, 50, 74, generator=g)).contiguous(memory_format=last)]
    flows = flows * 4
    autocast = dtype == torch.bfloat16
    expected = _run(model, frames, flows, autocast)
    got = _run(fast, frames, flows, autocast)
    for (d0, s0), (d1, s1) in zip(expected, got, strict=True):
        assert torch.equal(d0, d1) and torch.equal(s0, s1)


def test_align_written_channels_last_is_the_same_on_any_thread_count():
    # the fused gates warp the state of a single frame one band of rows per thread, written
    # channels-last, without autograd
    torch.manual_seed(0)
    memory = FlowGuidedMemory(8, 6)
    hidden_ch = memory.hidden_channels
    gates = FusedGates(memory)
    g = torch.Generator().manual_seed(5)
    hidden = torch.randn(1, hidden_ch, 12, 8, generator=g)
    hidden = hidden.contiguous(memory_format=torch.channels_last)
    frame, prev = torch.randn(2, 1, 3, 12, 8, generator=g)
    flow = 2 * torch.randn(1, 2, 12, 8, generator=g)
    reference, conf = memory.align(hidden, flow, frame, prev)
    before = torch.get_num_threads()
    try:
        for threads in (1, 2, 3, 4, 5):
            torch.set_num_threads(threads)
            with torch.no_grad():
                aligned, c = gates.align(hidden, flow, frame, prev)
            assert aligned.is_contiguous(memory_format=torch.channels_last)
            assert torch.equal(aligned, reference) and torch.equal(c, conf)
    finally:
        torch.set_num_threads(before)
