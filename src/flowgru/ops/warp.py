"""Backward bilinear warping and flow resizing.

``backward_warp(x, flow)(p) = x(p + flow(p))`` (the paper's W(h; R), Sec. III-A-3): ``flow``
lives on the target frame t and points into the source frame t-1, in pixels of that frame
(channel 0 = horizontal displacement u, channel 1 = vertical v). Sampling is bilinear and the
sample coordinates are clamped to the image border, as in the authors' release.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def _base_grid(height: int, width: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    ys = torch.arange(height, device=like.device, dtype=like.dtype)
    xs = torch.arange(width, device=like.device, dtype=like.dtype)
    return torch.meshgrid(ys, xs, indexing="ij")


def backward_warp(source: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """Sample ``source`` (N×C×H×W) at ``p + flow(p)`` with bilinear interpolation.

    ``flow`` is N×2×H×W in pixels. Coordinates outside the image are clamped to the border
    pixel (so a sample never reads zeros from outside). Gradients flow to both inputs.
    """
    if source.dim() != 4 or flow.dim() != 4 or flow.shape[1] != 2:
        raise ValueError(
            f"backward_warp expects source N×C×H×W and flow N×2×H×W, got {tuple(source.shape)} "
            f"and {tuple(flow.shape)}"
        )
    if source.shape[0] != flow.shape[0] or source.shape[-2:] != flow.shape[-2:]:
        raise ValueError(
            f"backward_warp: source {tuple(source.shape)} and flow {tuple(flow.shape)} differ "
            "in batch or spatial size"
        )
    return _sample(source, _grid(flow.to(source.dtype)))


def backward_warp_in_bands(source: torch.Tensor, flow: torch.Tensor, bands: int) -> torch.Tensor:
    """:func:`backward_warp` of a single frame (N = 1) with its rows in ``bands`` bands, each
    sampled as one batch entry (the CPU ``grid_sample`` shares its work between threads by
    batch entry only). The same values, returned as a 1×C×bands×(H/bands)×W view (the rows
    of band b are rows b·H/bands onwards); ``bands`` must divide H."""
    n, c, h, w = source.shape
    if n != 1 or h % bands or flow.shape != (1, 2, h, w):
        raise ValueError(
            f"backward_warp_in_bands: a 1×C×H×W source with H divisible by {bands} and a "
            f"1×2×H×W flow, got {tuple(source.shape)} and {tuple(flow.shape)}"
        )
    grid = _grid(flow.to(source.dtype)).view(bands, h // bands, w, 2)
    out = _sample(source.expand(bands, c, h, w), grid)  # bands×C×(H/bands)×W
    return out.permute(1, 0, 2, 3).unsqueeze(0)


def _grid(flow: torch.Tensor) -> torch.Tensor:
    """grid_sample's N×H×W×2 grid for sampling at p + flow(p), clamped to the border."""
    h, w = flow.shape[-2:]
    gy, gx = _base_grid(h, w, flow)
    x = (gx + flow[:, 0]).clamp(0, w - 1)
    y = (gy + flow[:, 1]).clamp(0, h - 1)
    # normalise to [-1, 1] with align_corners=True: -1 is pixel 0, +1 is pixel W-1.
    return torch.stack((2 * x / max(w - 1, 1) - 1, 2 * y / max(h - 1, 1) - 1), dim=-1)


def _sample(source: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    return F.grid_sample(source, grid, mode="bilinear", padding_mode="border", align_corners=True)


def resize_image(image: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Bilinear resize (half-pixel centres) of an N×C×H×W tensor."""
    if image.shape[-2:] == (height, width):
        return image
    return F.interpolate(image, size=(height, width), mode="bilinear", align_corners=False)


def resize_flow(flow: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Resize an N×2×H×W flow field and rescale its vectors to pixels of the new size."""
    h, w = flow.shape[-2:]
    if (h, w) == (height, width):
        return flow
    out = resize_image(flow, height, width)
    scale = torch.tensor([width / w, height / h], dtype=flow.dtype, device=flow.device)
    return out * scale.view(1, 2, 1, 1)
