"""Two-stream dilated encoder (Sec. III-A-1, Table I "Encoder").

Each stream is 16 3×3 convs + ReLU: Econv1a and Econv2a have stride 2 (features at 1/4),
Econv3a..Econv7a are dilated with rates 2, 4, 8, 16, 16, each followed by a plain conv
("b" layers) against gridding artefacts, Econv8a is plain and Econv8b maps 256 → 64.
The spatial stream sees the standardised frame I^t, the temporal stream the raw backward flow
O^t. Their outputs are fused as x^t = [k · f_rgb, (1 − k) · f_flow] with one learned k.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from flowgru.model.layers import Conv, channels

# (name, base in, base out, stride, dilation) for every layer after Econv1a (Table I;
# flowgru.fast.int8 picks the layers it quantises from it).
LAYERS = [
    ("conv1b", 32, 32, 1, 1),
    ("conv2a", 32, 64, 2, 1),
    ("conv2b", 64, 64, 1, 1),
    ("conv3a", 64, 64, 1, 2),
    ("conv3b", 64, 64, 1, 1),
    ("conv4a", 64, 64, 1, 4),
    ("conv4b", 64, 64, 1, 1),
    ("conv5a", 64, 128, 1, 8),
    ("conv5b", 128, 128, 1, 1),
    ("conv6a", 128, 128, 1, 16),
    ("conv6b", 128, 128, 1, 1),
    ("conv7a", 128, 256, 1, 16),
    ("conv7b", 256, 256, 1, 1),
    ("conv8a", 256, 256, 1, 1),
    ("conv8b", 256, 64, 1, 1),
]


class EncoderStream(nn.Module):
    """One stream of the encoder. Returns (Econv8b at 1/4, Econv1b at 1/2 for the skip).

    Args:
        in_channels: 3 (standardised RGB) or 2 (flow).
        width: channel multiplier of Table I's counts.
        same_padding: TF 'SAME' padding for the stride-2 convs (the release).
    """

    def __init__(self, in_channels: int, width: float = 1.0, *, same_padding: bool = True) -> None:
        super().__init__()
        c = lambda base: channels(base, width)  # noqa: E731
        same = same_padding
        self.conv1a = Conv(in_channels, c(32), 3, stride=2, same_padding=same)
        for name, cin, cout, stride, dilation in LAYERS:
            self.add_module(
                name, Conv(c(cin), c(cout), 3, stride=stride, dilation=dilation, same_padding=same)
            )
        self.out_channels = c(64)
        self.skip_channels = c(32)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        skip = self.conv1b(self.conv1a(x))
        x = skip
        for name, *_ in LAYERS[1:]:
            x = getattr(self, name)(x)
        return x, skip


class TwoStreamEncoder(nn.Module):
    """Spatial (RGB) and temporal (flow) streams fused with the learned scalar k."""

    def __init__(self, width: float = 1.0, *, same_padding: bool = True) -> None:
        super().__init__()
        self.rgb = EncoderStream(3, width, same_padding=same_padding)
        self.flow = EncoderStream(2, width, same_padding=same_padding)
        self.k = nn.Parameter(torch.tensor(0.5))
        self.out_channels = 2 * self.rgb.out_channels
        self.skip_channels = 2 * self.rgb.skip_channels

    def forward(
        self, frame: torch.Tensor, flow: torch.Tensor
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """``frame`` standardised N×3×H×W, ``flow`` N×2×H×W in pixels.

        Returns x^t (N×2C×H/4×W/4) and the two Econv1b skips (each N×C'×H/2×W/2; the decoder
        concatenates them with its own features in one copy).
        """
        f_rgb, skip_rgb = self.rgb(frame)
        f_flow, skip_flow = self.flow(flow)
        x = torch.cat([self.k * f_rgb, (1 - self.k) * f_flow], dim=1)  # [k·f_rgb, (1 − k)·f_flow]
        return x, (skip_rgb, skip_flow)
