"""The bf16 inference copy (weights cast once, conv + ReLU fused) gives the same numbers."""

import numpy as np
import pytest
import torch

from flowgru.data.synthetic.frames import synthetic_frames
from flowgru.engine.streamer import DepthStreamer
from flowgru.fast.fuse import (
    FusedConv,
    FusedGates,
    FusedUpConv,
    batch_to_space,
    fusion_available,
    onednn_uses_amx,
    space_to_batch,
)
from flowgru.fast.network import inference_copy
from flowgru.model import FlowGRU, ModelConfig
from flowgru.model.layers import Conv

needs_fusion = pytest.mark.skipif(
    not fusion_available(torch.device("cpu")),
    reason="oneDNN's fused bf16 convolutions need AVX-512 BW/VL/DQ or AVX-NE-CONVERT "
    "(flowgru.fast.capability.bf16_fusion); the unfused copy's test runs instead",
)


def _model(**overrides) -> FlowGRU:
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(**overrides)).eval()
    with torch.no_grad():  # biases away from zero, so a lost bias would show
        for p in model.parameters():
            p.add_(0.01 * torch.randn_like(p))
    return model.to(memory_format=torch.channels_last)


def _inputs(hw):
    """Three channels-last frames (a random one, then shifted) and their flows (None first)."""
    g = torch.Generator().manual_seed(1)
    frames = [torch.rand(1, 3, *hw, generator=g).contiguous(memory_format=torch.channels_last)]
    frames += [f.roll(2, dims=-1) for f in frames * 2]
    return frames, [None] + [torch.randn(1, 2, *hw, generator=g) for _ in range(2)]


def _steps(model, frames, flows):
    outputs, state, prev = [], None, None
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        for frame, flow in zip(frames, flows):
            depth, state, extras = model.step(frame, prev, flow, state)
            state = state.float()
            r3 = extras["flows"][2].float()
            outputs += [depth.float(), state, extras["confidence"].float(), r3]
            prev = frame
    return outputs


@needs_fusion
@pytest.mark.parametrize(
    ("overrides", "hw"),
    [
        ({"variant": "official", "width": 0.25}, (46, 70)),
        ({"variant": "official", "width": 0.25}, (48, 72)),  # no padding: the last rows count
        ({"variant": "official", "width": 0.25, "recurrence": "release_test"}, (46, 70)),
        ({"variant": "paper", "width": 0.25}, (46, 70)),
        ({"variant": "official", "width": 0.25, "memory": "convgru"}, (46, 70)),
        ({"variant": "official", "width": 0.25, "confidence": False}, (46, 70)),
        ({"variant": "official", "width": 0.25, "decoder_kernel": 5, "output_kernel": 5}, (48, 72)),
        ({"variant": "official", "width": 1.0}, (64, 128)),  # the full model's channels
    ],
    ids=[
        "official",
        "official-4n",
        "release-test-recurrence",
        "paper",
        "convgru",
        "no-confidence",
        "same-k5-4n",
        "full-width",
    ],
)
def test_bf16_copy_is_bit_identical_to_autocast_on_the_model(overrides, hw):
    model = _model(**overrides)
    fast = inference_copy(model, torch.bfloat16)
    fused = [m for m in fast.modules() if isinstance(m, (FusedConv, FusedUpConv))]
    assert len(fused) >= 30  # the encoder's, refine's and decoder's conv + ReLU layers
    undilated = sum(getattr(m, "undilated", False) for m in fused)
    assert undilated == (4 if onednn_uses_amx() else 0)  # Econv6a, 7a of each stream
    assert isinstance(fast.memory, FusedGates)  # the gates' convs stacked
    frames, flows = _inputs(hw)  # 46×70: the network pads to 48×72, stride-2 convs 'SAME'
    expected, got = _steps(model, frames, flows), _steps(fast, frames, flows)
    for a, b in zip(expected, got):
        assert torch.equal(a, b)
    assert (expected[0] != expected[4]).any()  # the frames differ, so the check means something
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        _, _, extras = fast.step(frames[1], frames[0], flows[1], None)
    if model.config.downsample == "subsample":  # R3 alone: R1, R2 at the pixels R3 needs
        assert extras["flows"][:2] == [None, None]


@pytest.mark.parametrize(
    ("overrides", "hw"),
    [
        ({"variant": "official", "width": 0.25}, (46, 70)),
        ({"variant": "paper", "width": 0.25, "recurrence": "release_test"}, (48, 72)),
        ({"variant": "official", "width": 0.25, "memory": "convgru"}, (46, 70)),
    ],
    ids=["official", "paper-release-test", "convgru"],
)
def test_unfused_bf16_copy_is_bit_identical_to_autocast_on_the_model(overrides, hw):
    """The copy a CPU without oneDNN's fused bf16 convs runs (``fuse=False``: weights cast
    once, R3 alone): the same depth and state as autocast on the model, on every CPU."""
    model = _model(**overrides)
    plain = inference_copy(model, torch.bfloat16, fuse=False)
    assert not [m for m in plain.modules() if isinstance(m, (FusedConv, FusedUpConv))]
    convs = [m for m in plain.modules() if isinstance(m, torch.nn.Conv2d)]
    assert convs and all(m.weight.dtype == torch.bfloat16 for m in convs)
    frames, flows = _inputs(hw)
    expected, got = _steps(model, frames, flows), _steps(plain, frames, flows)
    for a, b in zip(expected, got):
        assert torch.equal(a, b)
    assert (expected[0] != expected[4]).any()


@needs_fusion
@pytest.mark.parametrize("confidence", [True, False], ids=["confidence", "no-confidence"])
def test_the_gates_align_a_channels_last_state_into_a_channels_last_map(confidence):
    model = _model(width=0.25, confidence=confidence)
    gates = inference_copy(model, torch.bfloat16).memory
    g = torch.Generator().manual_seed(5)
    last = torch.channels_last
    hidden = torch.randn(1, 16, 12, 18, generator=g).contiguous(memory_format=last)
    flow = (3 * torch.randn(1, 2, 12, 18, generator=g)).contiguous(memory_format=last)
    frame, prev = (torch.randn(1, 3, 12, 18, generator=g) for _ in range(2))
    expected = model.memory.align(hidden, flow, frame, prev)
    got = gates.align(hidden, flow, frame, prev)
    assert not expected[0].is_contiguous(memory_format=last)  # grid_sample's NCHW map
    assert got[0].is_contiguous(memory_format=last)
    assert torch.equal(got[0], expected[0]) and torch.equal(got[1], expected[1])


@needs_fusion
def test_the_original_model_is_left_as_it_is():
    model = _model(width=0.25)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    inference_copy(model, torch.bfloat16)
    assert all(p.dtype == torch.float32 for p in model.parameters())
    assert not any(isinstance(m, (FusedConv, FusedUpConv)) for m in model.modules())
    assert any(isinstance(m, Conv) for m in model.modules())
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k])


@needs_fusion
def test_fused_conv_applies_the_relu_and_casts_a_float32_input_as_autocast_would():
    torch.manual_seed(0)
    layer = Conv(8, 16, 3, stride=2, same_padding=True).eval()
    fused = FusedConv(inference_copy(layer, torch.bfloat16))
    x = torch.randn(1, 8, 13, 17).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        expected = layer(x)
        cast = fused(x)  # float32 input, bf16 weights: cast first, as autocast would
        direct = fused(x.bfloat16())
    assert expected.shape == (1, 16, 7, 9)
    assert (expected == 0).any() and (expected > 0).any()
    assert torch.equal(cast, expected)
    assert torch.equal(direct, expected)


@needs_fusion
@pytest.mark.parametrize("hw", [(320, 960), (46, 70), (13, 19)], ids=["full", "small", "odd"])
def test_a_subsampled_fused_head_gives_every_second_pixel_of_the_conv(hw):
    torch.manual_seed(0)
    layer = Conv(4, 2, 3, relu=False).eval()
    with torch.no_grad():
        layer.conv.bias.add_(0.1)
    fused = FusedConv(inference_copy(layer, torch.bfloat16))
    x = torch.randn(1, 4, *hw).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        expected = layer(x)[..., ::2, ::2]
        got = [fused.subsampled(x), fused.subsampled(x.bfloat16())]
    for y in got:
        assert y.dtype == torch.bfloat16 and torch.equal(y, expected)


@needs_fusion
def test_space_to_batch_is_undone_by_batch_to_space():
    x = (
        torch.arange(2 * 3 * 8 * 12.0)
        .reshape(2, 3, 8, 12)
        .contiguous(memory_format=torch.channels_last)
    )
    batch = space_to_batch(x, 4)
    assert batch.shape == (32, 3, 2, 3) and batch.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(batch[(1 * 4 + 2) * 4 + 3], x[1, :, 2::4, 3::4])  # image 1, offset (2, 3)
    assert torch.equal(batch_to_space(batch, 4), x)


amx = pytest.mark.skipif(not onednn_uses_amx(), reason="undilated convs run on AMX only")


@needs_fusion
@amx
@pytest.mark.parametrize("hw", [(32, 48), (20, 37), (5, 9)], ids=["multiple", "padded", "small"])
@pytest.mark.parametrize("relu", [True, False], ids=["relu", "linear"])
def test_a_dilated_conv_run_undilated_on_sub_grids_gives_the_same_values(hw, relu):
    torch.manual_seed(0)
    layer = Conv(24, 40, 3, dilation=16, relu=relu).eval()
    with torch.no_grad():
        layer.conv.bias.add_(0.1)
    fused = FusedConv(inference_copy(layer, torch.bfloat16))
    assert fused.undilated
    x = torch.randn(2, 24, *hw).relu().contiguous(memory_format=torch.channels_last)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        expected = layer(x)
        got = [fused(x), fused(x)]  # the second from the kept zero-padded buffer
    assert (expected != 0).all() if not relu else ((expected == 0).any() and (expected > 0).any())
    for y in got:
        assert y.shape == expected.shape and y.is_contiguous(memory_format=torch.channels_last)
        assert torch.equal(y, expected)


@needs_fusion
@pytest.mark.parametrize(
    ("layer", "sizes"),
    [
        (lambda: Conv(8, 8, 3, dilation=16), [(30, 20), (20, 20), (30, 20)]),  # pad to 32 × 32
        (lambda: Conv(8, 8, 3, stride=2, same_padding=True), [(6, 6), (5, 5), (6, 6)]),  # 7 × 7
    ],
    ids=["undilated", "same-pad"],
)
def test_a_kept_pad_buffer_is_zeroed_again_for_a_new_input_size(layer, sizes):
    """Two input sizes can pad to one buffer shape: the border left by the larger input must
    not be read as padding for the smaller one."""
    torch.manual_seed(0)
    layer = layer().eval()
    fused = FusedConv(inference_copy(layer, torch.bfloat16))
    for hw in sizes:
        x = (torch.rand(1, 8, *hw) + 1).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            assert torch.equal(fused(x), layer(x)), hw


@needs_fusion
@pytest.mark.parametrize("relu", [True, False], ids=["relu", "linear"])
def test_packed_weight_follows_the_input_size_and_the_weight(relu):
    """A conv keeps its weight packed for the last input size: another size, or weights
    changed in place, give a new packing (the numbers of the plain conv, not stale ones)."""
    torch.manual_seed(0)
    layer = Conv(8, 16, 3, relu=relu).eval()
    fused = FusedConv(inference_copy(layer, torch.bfloat16))
    plain = inference_copy(layer, torch.bfloat16, fuse=False)
    g = torch.Generator().manual_seed(2)

    def check(h: int, w: int) -> None:
        x = torch.randn(1, 8, h, w, generator=g).contiguous(memory_format=torch.channels_last)
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            expected, got = plain(x), fused(x.bfloat16())
        assert torch.equal(got, expected)
        assert (got < 0).any() != relu  # a linear layer keeps its negative values

    check(12, 20)
    first = fused._packed._packed
    check(12, 20)
    assert fused._packed._packed is first  # kept for the same size
    check(16, 24)  # another input size: packed again (oneDNN may choose another layout)
    assert fused._packed._packed is not first
    with torch.no_grad():
        for conv in (fused.conv, plain.conv):
            conv.weight.mul_(-2.0)
    check(16, 24)  # the same size, new weights


@needs_fusion
def test_a_copy_made_in_inference_mode_runs():
    """Weights made under inference_mode are inference tensors (no version counter)."""
    model = _model(width=0.25)
    with torch.inference_mode():
        streamer = DepthStreamer(model, precision="bf16")
        fast = inference_copy(model, torch.bfloat16)
    assert any(torch.is_inference(p) for p in fast.parameters())
    frames = list(synthetic_frames(2, 64, 48, seed=4))
    assert all(np.isfinite(streamer(f)).all() for f in frames)
    x = torch.rand(1, 3, 48, 64).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        depth, _, _ = fast.step(x, None, None, None)
    assert depth.shape == (1, 1, 48, 64)


@needs_fusion
def test_bf16_streamer_runs_a_fused_copy_with_the_models_numbers():
    model = _model(width=0.25)
    streamer = DepthStreamer(model, precision="bf16")
    assert streamer.net is not streamer.model
    assert any(isinstance(m, FusedConv) for m in streamer.net.modules())
    frames = list(synthetic_frames(3, 64, 48, seed=3))
    got = [streamer(f) for f in frames]
    reference = DepthStreamer(model, precision="bf16")
    reference.net = reference.model  # the unfused path: autocast on the model itself
    expected = [reference(f) for f in frames]
    for a, b in zip(expected, got):
        np.testing.assert_array_equal(a, b)
    fp32 = DepthStreamer(model, precision="fp32")  # unfused (fused fp32 measured slower)
    assert not any(isinstance(m, FusedConv) for m in fp32.net.modules())
