"""cat_channels: torch.cat along channels, word by word for one-word channel runs."""

import pytest
import torch

from flowgru.fast.cat import _word, cat_channels

CL = torch.channels_last


def _map(channels, h=6, w=10, dtype=torch.bfloat16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(2, channels, h, w, generator=g).to(dtype).contiguous(memory_format=CL)


@pytest.mark.parametrize(
    "maps",
    [
        lambda: [_map(2), _map(2, seed=1)],  # bf16 pairs: 4-byte words
        lambda: [_map(2, dtype=torch.float32), _map(2, dtype=torch.float32, seed=1)],  # 8 bytes
        lambda: [_map(2), _map(2, 12, 20, seed=1)[..., ::2, ::2]],  # a subsampled view
        lambda: [_map(4), _map(4, seed=1), _map(4, seed=2)],  # three 8-byte runs
    ],
    ids=["bf16", "float32", "strided-view", "three"],
)
def test_word_copies_give_torch_cats_values_in_channels_last(maps):
    maps = maps()
    assert _word(maps) in (4, 8)  # the word-wise path is taken
    got = cat_channels(maps)
    assert got.is_contiguous(memory_format=CL)
    assert torch.equal(got, torch.cat(maps, dim=1))


@pytest.mark.parametrize(
    "maps",
    [
        lambda: [_map(32), _map(2)],  # a long run: torch.cat is as fast
        lambda: [_map(2), _map(2).contiguous()],  # channels not innermost
        lambda: [_map(1), _map(1)],  # 2-byte runs
        lambda: [_map(2), _map(2, dtype=torch.float32)],  # mixed dtypes: torch.cat promotes
        lambda: [_map(4)[:, 1:3], _map(2)],  # a channel slice not on a word boundary
        lambda: [_map(2).requires_grad_(), _map(2)],  # autograd
    ],
    ids=["long-run", "nchw", "two-byte", "mixed-dtype", "misaligned", "grad"],
)
def test_other_maps_go_to_torch_cat(maps):
    maps = maps()
    assert _word(maps) is None
    assert torch.equal(cat_channels(maps), torch.cat(maps, dim=1))


def test_the_gradient_flows_through_the_fallback():
    a, b = _map(2, dtype=torch.float32).requires_grad_(), _map(2, dtype=torch.float32, seed=1)
    cat_channels([a, b])[:, :2].sum().backward()
    assert torch.equal(a.grad, torch.ones_like(a))


def test_a_compiled_graph_takes_torch_cat():
    """Under torch.compile the word path (storage offsets, dtype views) would break the graph:
    the traced function takes torch.cat and still gives its values."""
    compiler = getattr(torch, "compiler", None)
    if getattr(compiler, "is_compiling", None) is None:
        pytest.skip("torch.compiler.is_compiling needs torch 2.3")
    maps = [_map(2), _map(2, seed=1)]
    traced = torch.compile(cat_channels, backend="eager", fullgraph=True)
    assert torch.equal(traced(maps), torch.cat(maps, dim=1))
