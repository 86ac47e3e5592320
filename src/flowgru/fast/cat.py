"""Concatenating channels-last maps along channels, word by word.

``torch.cat(maps, dim=1)`` of channels-last maps copies each pixel's run of channels with a
``memcpy`` of its own: for the refine network's 2-channel bf16 maps at full resolution, that is
four bytes per call (1.19 ms for two 960×320 maps here). :func:`cat_channels` copies runs of
one 4- or 8-byte word as such words, in strided element-wise copies (0.19 ms for those two).
Longer runs stay with ``torch.cat``, which is as fast or faster for them (a 32-channel bf16
run: 0.48 against 0.52 ms; the refine input's 8- and 12-byte float32 runs: 2.08 against 2.31).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

_WORDS = {8: torch.int64, 4: torch.int32}


def _compiling() -> bool:
    check = getattr(getattr(torch, "compiler", None), "is_compiling", None)  # torch >= 2.3
    return bool(check and check())


def _word(maps: Sequence[torch.Tensor]) -> int | None:
    """The bytes of each map's channels where they are one 4- or 8-byte word, the same for
    every map, innermost (channels-last, or a strided view of one) and word-aligned, and no
    gradient is needed and no graph is being compiled; else None."""
    first = maps[0]
    word = first.shape[1] * first.element_size() if first.dim() == 4 else 0
    if word not in _WORDS or (torch.is_grad_enabled() and any(m.requires_grad for m in maps)):
        return None
    if _compiling():  # a graph being traced: torch.cat (its storage offsets break the graph)
        return None
    for m in maps:
        if m.dim() != 4 or m.dtype != first.dtype or m.device != first.device:
            return None
        if m.shape != first.shape or m.stride(1) != 1:
            return None
        offsets = [m.storage_offset(), *(s for i, s in enumerate(m.stride()) if i != 1)]
        if any(o * m.element_size() % word for o in offsets):
            return None
    return word


def cat_channels(maps: Sequence[torch.Tensor]) -> torch.Tensor:
    """``torch.cat(maps, dim=1)`` of N×C×H×W maps: the same values, as word-wise copies into
    a channels-last map where each map's channels are one 4- or 8-byte word (see
    :func:`_word`), else ``torch.cat``."""
    word = _word(maps)
    if word is None:
        return torch.cat(list(maps), dim=1)
    first, words = maps[0], _WORDS[word]
    n, c, h, w = first.shape
    out = torch.empty(
        (n, c * len(maps), h, w),
        dtype=first.dtype,
        device=first.device,
        memory_format=torch.channels_last,
    )
    dest = out.permute(0, 2, 3, 1).view(words)  # N×H×W×(one word per map)
    for i, m in enumerate(maps):
        dest[..., i].copy_(m.permute(0, 2, 3, 1).view(words)[..., 0])
    return out
