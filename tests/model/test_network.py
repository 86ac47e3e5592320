"""The assembled network: parameter count and layer shapes of the release, variants, inputs."""

import pytest
import torch

from flowgru import FlowGRU, ModelConfig
from flowgru.errors import CheckpointError, ConfigError, InputError
from flowgru.model.layers import Conv, UpConv
from flowgru.weights import load_model, save_weights


def _count(model):
    return sum(p.numel() for p in model.parameters())


def test_official_variant_has_exactly_5703805_parameters():
    assert _count(FlowGRU(ModelConfig(variant="official"))) == 5_703_805


def test_official_layer_shapes_follow_the_release():
    shapes = {k: tuple(v.shape) for k, v in FlowGRU(ModelConfig()).state_dict().items()}
    assert shapes["encoder.rgb.conv1a.conv.weight"] == (32, 3, 3, 3)
    assert shapes["encoder.flow.conv1a.conv.weight"] == (32, 2, 3, 3)
    assert shapes["encoder.rgb.conv8b.conv.weight"] == (64, 256, 3, 3)
    dilations = {
        f"conv{i}a": FlowGRU(ModelConfig()).encoder.rgb.get_submodule(f"conv{i}a").conv.dilation
        for i in range(3, 8)
    }
    assert [d[0] for d in dilations.values()] == [2, 4, 8, 16, 16]
    assert shapes["encoder.k"] == ()
    for gate in ("x_update", "x_reset", "x_candidate"):
        assert shapes[f"memory.{gate}.weight"] == (64, 128, 5, 5)
        assert shapes[f"memory.{gate}.bias"] == (64,)
    for gate in ("h_update", "h_reset", "h_candidate"):
        assert shapes[f"memory.{gate}.weight"] == (64, 64, 5, 5)
        assert f"memory.{gate}.bias" not in shapes
    assert shapes["refine.feat1.conv.weight"] == (32, 11, 3, 3)
    assert shapes["refine.residual2.conv.weight"] == (2, 34, 3, 3)
    assert shapes["refine.out3.conv.weight"] == (2, 4, 3, 3)
    assert shapes["decoder.up1.conv.weight"] == (64, 32, 3, 3)  # ConvTranspose: in, out
    assert shapes["decoder.conv1.conv.weight"] == (32, 96, 3, 3)
    assert shapes["decoder.up2.conv.weight"] == (32, 16, 3, 3)
    assert shapes["decoder.output.weight"] == (1, 16, 1, 1)
    assert "decoder.output.bias" not in shapes


def test_paper_variant_follows_table_one():
    model = FlowGRU(ModelConfig(variant="paper"))
    shapes = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert shapes["refine.feat1.conv.weight"] == (32, 8, 3, 3)  # no frame difference
    assert shapes["decoder.conv1.conv.weight"] == (32, 96, 5, 5)
    assert shapes["decoder.output.weight"] == (1, 16, 5, 5)
    # 5×5 decoder (+ output) minus 3 FRN input channels, relative to the release
    delta = (25 - 9) * (64 * 32 + 96 * 32 + 32 * 16 + 16 * 16) + (25 - 1) * 16 - 3 * 9 * 32
    assert _count(model) == 5_703_805 + delta


def test_width_multiplier_scales_channels():
    small = FlowGRU(ModelConfig(width=0.25))
    assert small.memory.hidden_channels == 16
    assert small.encoder.rgb.conv7b.conv.weight.shape[:2] == (64, 64)
    assert _count(small) < _count(FlowGRU()) / 10


def test_tf_same_padding_puts_the_extra_row_bottom_right():
    conv = Conv(1, 1, 3, stride=2, same_padding=True, relu=False, bias=False)
    with torch.no_grad():
        conv.conv.weight.zero_()
        conv.conv.weight[0, 0, 0, 0] = 1.0  # picks the top-left tap
    x = torch.arange(16.0).view(1, 1, 4, 4)
    # no padding on top/left: output (i, j) reads input (2i, 2j)
    assert torch.equal(conv(x)[0, 0], x[0, 0, ::2, ::2])


def test_upconv_is_the_adjoint_of_the_same_conv():
    torch.manual_seed(0)
    down = Conv(3, 4, 3, stride=2, same_padding=True, relu=False, bias=False)
    up = UpConv(4, 3, 3, same_padding=True)
    with torch.no_grad():
        up.conv.weight.copy_(down.conv.weight)
        up.conv.bias.zero_()
    x, y = torch.randn(1, 3, 8, 10), torch.randn(1, 4, 4, 5)
    # <down(x), y> == <x, up(y)>, ignoring the ReLU of UpConv by using the linear part
    lhs = (down(x) * y).sum()
    lin = torch.nn.functional.conv_transpose2d(y, up.conv.weight, stride=2)[..., :8, :10]
    assert torch.allclose(lhs, (x * lin).sum(), atol=1e-4)
    assert up(y, (8, 10)).shape == (1, 3, 8, 10)


@pytest.mark.parametrize("variant", ["official", "paper"])
@pytest.mark.parametrize("size", [(32, 64), (37, 53)])
def test_any_height_and_width(variant, size):
    model = FlowGRU(ModelConfig(variant=variant, width=0.125))
    frame = torch.rand(2, 3, *size)
    depth, state, extras = model.step(frame, frame, torch.zeros(2, 2, *size))
    h, w = size
    assert depth.shape == (2, 1, h, w)
    assert state.shape == (2, model.memory.hidden_channels, -(-h // 4), -(-w // 4))
    assert [f.shape[-2:] for f in extras["flows"]] == [
        (h, w),
        (-(-h // 2), -(-w // 2)),
        (-(-h // 4), -(-w // 4)),
    ]
    assert torch.isfinite(depth).all()


def test_first_frame_is_its_own_previous_with_zero_flow_and_state():
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=0.125)).eval()
    frame = torch.rand(1, 3, 16, 24)
    a = model.step(frame)[0]
    b = model.step(frame, frame, torch.zeros(1, 2, 16, 24), model.init_state(1, 16, 24))[0]
    assert torch.equal(a, b)


def test_state_carries_information_only_with_memory():
    g = torch.Generator().manual_seed(1)
    frame, prev = torch.rand(2, 1, 3, 16, 24, generator=g)
    flow = torch.randn(1, 2, 16, 24, generator=g)
    for memory, differs in (("flowgru", True), ("convgru", True), ("none", False)):
        torch.manual_seed(0)
        model = FlowGRU(ModelConfig(width=0.125, memory=memory)).eval()
        state = torch.randn(model.state_shape(1, 16, 24), generator=g)
        with_state = model.step(frame, prev, flow, state)[0]
        without = model.step(frame, prev, flow, torch.zeros_like(state))[0]
        gap = (with_state - without).abs().max().item()
        assert gap > 1e-4 if differs else gap == 0.0


def test_bptt_window_controls_gradient_reach():
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=0.125))
    frames = torch.rand(1, 3, 3, 16, 24, requires_grad=True)
    flows = torch.zeros(1, 3, 2, 16, 24)
    for bptt, reaches in ((3, True), (1, False)):
        frames.grad = None
        depths, _, _ = model.forward_sequence(frames, flows, bptt=bptt)
        depths[:, 2].sum().backward()
        grad0 = frames.grad[:, 0].abs().sum()
        # frame 0 also enters frame 1 as its previous frame, so only the state links it to 2
        assert (grad0 > 0) == reaches


def test_wrong_inputs_raise_clear_errors():
    model = FlowGRU(ModelConfig(width=0.125))
    frame = torch.rand(1, 3, 16, 16)
    with pytest.raises(InputError, match="N×3×H×W"):
        model.step(torch.rand(1, 4, 16, 16))
    with pytest.raises(InputError, match="flow must be 1×2×16×16"):
        model.step(frame, frame, torch.zeros(1, 3, 16, 16))
    with pytest.raises(InputError, match="prev_frame must be"):
        model.step(frame, torch.rand(1, 3, 8, 16))
    bad = frame.clone()
    bad[0, 0, 0, 0] = float("nan")
    with pytest.raises(InputError, match="NaN"):
        model.step(bad)
    with pytest.raises(InputError, match="flow contains NaN or Inf"):
        model.step(frame, frame, torch.full((1, 2, 16, 16), float("inf")))
    with pytest.raises(InputError, match="state must be"):
        model.step(frame, state=torch.zeros(1, 7, 4, 4))
    with pytest.raises(InputError, match="on meta"):
        model.step(frame, frame.to("meta"))
    # a review's cases, which ended in AttributeError / RuntimeError / IndexError
    with pytest.raises(InputError, match="frame must be a torch.Tensor, got ndarray"):
        model.step(frame.numpy())
    with pytest.raises(InputError, match="state must be a torch.Tensor, got str"):
        model.step(frame, state="abc")
    with pytest.raises(InputError, match=r"frame is float64, the model's weights torch.float32"):
        model.step(frame.double())
    for empty in (torch.rand(0, 3, 16, 16), torch.rand(1, 3, 16, 0)):
        with pytest.raises(InputError, match="N×3×H×W"):
            model.step(empty)
    with pytest.raises(InputError, match="init_state: batch must be a positive integer"):
        model.init_state(-1, 16, 16)
    double = FlowGRU(ModelConfig(width=0.125)).double()  # float64 weights take float64 frames
    assert double.step(frame.double())[0].dtype == torch.float64
    with pytest.raises(ConfigError, match="memory"):
        ModelConfig(memory="lstm")
    with pytest.raises(ConfigError, match="valid keys"):
        ModelConfig.from_dict({"widht": 1.0})


def test_checkpoint_round_trip_and_refusal(tmp_path):
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=0.125))
    path = tmp_path / "m.safetensors"
    save_weights(path, model)
    loaded = load_model(path)
    for (k, a), b in zip(model.state_dict().items(), loaded.state_dict().values()):
        assert torch.equal(a, b), k
    with pytest.raises(CheckpointError, match="width"):
        load_model(path, expect=ModelConfig(width=0.25))
    with pytest.raises(CheckpointError, match="variant"):
        load_model(path, expect=ModelConfig(width=0.125, variant="paper"))
    (tmp_path / "bad.safetensors").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.safetensors"):
        load_model(tmp_path / "bad.safetensors")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_model(tmp_path / "missing.safetensors")


def test_residual_init_starts_the_refine_network_as_the_identity():
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=0.125, init="residual", output_bias=10.0))
    g = torch.Generator().manual_seed(1)
    frame, prev = torch.rand(2, 1, 3, 16, 24, generator=g)
    flow = torch.randn(1, 2, 16, 24, generator=g)
    _, _, extras = model.step(frame, prev, flow)
    assert torch.allclose(extras["flows"][0], flow, atol=1e-6)
    assert torch.allclose(extras["flows"][2], flow[..., ::4, ::4] / 4, atol=1e-6)
    assert model.decoder.output.bias.item() == 10.0
    assert _count(model) == _count(FlowGRU(ModelConfig(width=0.125))) + 1
