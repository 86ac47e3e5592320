"""The refine network computing R3 alone gives the R3 of the full pyramid."""

import pytest
import torch

from flowgru.model.layers import Conv
from flowgru.model.refine import FlowRefineNet


@pytest.mark.parametrize("hw", [(12, 20), (13, 19)], ids=["even", "odd"])
@pytest.mark.parametrize("relu", [True, False], ids=["relu", "linear"])
def test_subsampled_is_every_second_pixel_of_the_conv(hw, relu):
    torch.manual_seed(0)
    layer = Conv(4, 3, 3, relu=relu).eval()
    x = torch.randn(2, 4, *hw)
    with torch.no_grad():
        expected = layer(x)[..., ::2, ::2]
        got = layer.subsampled(x)
    assert got.shape == expected.shape
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)


def test_subsampled_refuses_a_strided_or_same_padded_conv():
    with pytest.raises(ValueError, match="stride-1"):
        Conv(4, 3, 3, stride=2, same_padding=True).subsampled(torch.zeros(1, 4, 8, 8))


def _pyramid(h: int, w: int, g: torch.Generator) -> list[torch.Tensor]:
    flow = 3 * torch.randn(1, 2, h, w, generator=g)
    return [flow, flow[..., ::2, ::2] * 0.5, flow[..., ::4, ::4] * 0.25]


@pytest.mark.parametrize("rescale", [False, True], ids=["release", "rescaled"])
def test_last_only_gives_the_same_r3_without_r1_and_r2(rescale):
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
        refine.last_only = True
        last = refine(frame, prev, flows)
    assert last[0] is None and last[1] is None
    assert all(r is not None for r in full)
    assert full[2].abs().max() > 0
    torch.testing.assert_close(last[2], full[2], rtol=0, atol=1e-5)


def test_last_only_is_ignored_where_down_averages():
    refine = FlowRefineNet(0.25, downsample="average").eval()
    refine.last_only = True  # R1's every 2nd pixel is not what down() reads: all three
    g = torch.Generator().manual_seed(2)
    frame, prev = torch.randn(1, 3, 16, 24, generator=g), torch.randn(1, 3, 16, 24, generator=g)
    with torch.no_grad():
        out = refine(frame, prev, _pyramid(16, 24, g))
    assert [tuple(r.shape[-2:]) for r in out] == [(16, 24), (8, 12), (4, 6)]
