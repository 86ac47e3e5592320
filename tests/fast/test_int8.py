"""The AMX-INT8 encoder (``--precision int8``): the quantised conv against the float conv,
the calibration against the percentile it is defined by, and the whole copy against fp32."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from flowgru.data.synthetic.frames import synthetic_frames
from flowgru.engine.streamer import DepthStreamer, resolve_precision
from flowgru.errors import ConfigError
from flowgru.fast import capability, int8
from flowgru.model import FlowGRU, ModelConfig
from flowgru.model.layers import Conv
from flowgru.weights import load_model

CPU = torch.device("cpu")
pytestmark = pytest.mark.skipif(
    not capability.int8_convs(), reason="this PyTorch build has no oneDNN int8 convolutions"
)
needs_int8_inference = pytest.mark.skipif(
    not int8.int8_available(CPU), reason=str(capability.precision_refusal("int8", CPU))
)


def _relu_input(*shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.relu(torch.randn(*shape, generator=g)).contiguous(
        memory_format=torch.channels_last
    )


def test_quantise_rounds_and_saturates():
    x = torch.tensor([0.0, 0.24, 0.26, 1.0, 63.0, 64.0, 1e6]).view(1, 1, 1, 7)
    assert int8.quantise(x, 0.25).flatten().tolist() == [0, 1, 1, 4, 252, 255, 255]


@pytest.mark.parametrize(
    ("stride", "dilation", "same"), [(1, 1, False), (1, 4, False), (2, 1, True)]
)
def test_quant_conv_matches_the_float_conv_within_quantisation_error(stride, dilation, same):
    torch.manual_seed(0)
    layer = Conv(32, 48, 3, stride=stride, dilation=dilation, same_padding=same).eval()
    with torch.no_grad():
        layer.conv.bias.normal_(0, 0.1)
    x = _relu_input(1, 32, 21, 30)
    expected = layer(x).detach()
    in_scale = float(x.max()) / 255
    out_scale = float(expected.max()) / 255
    as_bf16 = int8.QuantConv(layer, in_scale, None)(int8.quantise(x, in_scale))
    as_uint8 = int8.QuantConv(layer, in_scale, out_scale)(int8.quantise(x, in_scale))
    assert as_bf16.shape == expected.shape and as_bf16.dtype == torch.bfloat16
    assert as_uint8.dtype == torch.uint8
    for got in (as_bf16.float(), as_uint8.float() * out_scale):
        error = (got - expected).norm() / expected.norm()
        assert error < 0.02  # 8-bit inputs and weights: ~1 % here
    # a wrong scale convention (dividing instead of multiplying) would be off by far more
    assert ((as_uint8.float() / out_scale - expected).norm() / expected.norm()) > 1


def test_calibration_is_the_percentile_of_each_conv_input():
    torch.manual_seed(0)
    model = FlowGRU(ModelConfig(width=0.125)).eval()
    g = torch.Generator().manual_seed(1)
    frames = [torch.rand(1, 3, 32, 48, generator=g) for _ in range(3)]
    sequence = [(frames[0], None)] + [
        (f, torch.randn(1, 2, 32, 48, generator=g)) for f in frames[1:]
    ]
    seen: dict[str, list[torch.Tensor]] = {}
    hook = model.encoder.rgb.conv5a.register_forward_pre_hook(
        lambda m, inputs: seen.setdefault("conv5a", []).append(inputs[0].detach().clone())
    )
    model.train()  # calibration runs in eval mode and gives the caller's mode back
    scales = int8.calibrate(model, sequence)
    hook.remove()
    assert model.training
    assert len(seen["conv5a"]) == 3
    expected = max(
        float(torch.quantile(x.flatten(), int8.PERCENTILE / 100)) for x in seen["conv5a"]
    )
    index = int8.QUANTISED.index("conv5a")
    assert scales["rgb"][index] == pytest.approx(expected / 255, rel=1e-6)
    assert len(scales["flow"]) == len(int8.QUANTISED) == 14


@needs_int8_inference
def test_int8_streamer_runs_the_int8_encoder_close_to_fp32():
    model = load_model(None)
    frames = list(synthetic_frames(4, 96, 64, seed=2))
    streamer = DepthStreamer(model, precision="int8")
    assert isinstance(streamer.net.encoder.rgb, int8.Int8EncoderStream)
    # the flow stream stays bf16: statically calibrated, it put this slow pan 4-10 % off fp32
    assert not isinstance(streamer.net.encoder.flow, int8.Int8EncoderStream)
    fp32 = DepthStreamer(model, precision="fp32")
    bf16 = DepthStreamer(model, precision="bf16")
    got = [streamer(f) for f in frames]
    expected = [fp32(f) for f in frames]
    halfway = [bf16(f) for f in frames]
    for a, b, c in zip(got, expected, halfway):
        assert np.abs(a - b).mean() < 0.02 * np.abs(b).mean()
        assert not np.array_equal(a, c)  # the int8 encoder did run
    assert all(p.dtype == torch.float32 for p in model.parameters())  # the model is untouched


def test_int8_is_refused_where_it_cannot_run():
    with pytest.raises(ConfigError, match="int8"):
        resolve_precision("int8", torch.device("cuda"))
    with pytest.raises(ConfigError, match="eager"):  # on every CPU, before its abilities
        DepthStreamer(load_model(None), precision="int8", backend="jit")
    if int8.int8_available(CPU):
        assert resolve_precision("int8", CPU) == "int8"
    else:  # one line: what the CPU lacks and what to use instead (AVX2: no fused bf16 copy)
        with pytest.raises(ConfigError) as refused:
            DepthStreamer(load_model(None), precision="int8")
        message = str(refused.value)
        assert "\n" not in message and "AVX-512" in message and "--precision fp32" in message


def test_float_conv_reference_is_what_layers_conv_computes():
    """The float reference above is the conv + ReLU of layers.Conv (same padding rule)."""
    torch.manual_seed(0)
    layer = Conv(4, 4, 3, dilation=2).eval()
    x = _relu_input(1, 4, 9, 9)
    expected = F.relu(F.conv2d(x, layer.conv.weight, layer.conv.bias, padding=2, dilation=2))
    assert torch.allclose(layer(x), expected)
