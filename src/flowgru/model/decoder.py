"""Decoder (Sec. III-A-4, Table I "Decoder").

Dconv1a: up-conv 1/4 → 1/2; Dconv1b over [Dconv1a, Econv1b(I^t), Econv1b(O^t)] (the skips);
Dconv2a: up-conv 1/2 → 1; Dconv2b; a linear output conv without bias that regresses depth in
metres. Kernels are 3×3 (output 1×1) in the release and 5×5 everywhere in Table I.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn as nn

from flowgru.model.layers import Conv, UpConv, channels


class Decoder(nn.Module):
    """The decoder of Table I.

    Args:
        hidden_channels: channels of h^t; ``skip_channels``: of the concatenated Econv1b skips.
        width: channel multiplier (32 and 16 channels at width 1).
        kernel: kernel of the up-convs and convs (3 in the release, 5 in Table I).
        output_kernel: kernel of the linear output conv (1 in the release, 5 in Table I).
        same_padding: up-convs as adjoints of TF 'SAME' stride-2 convs (the release).
        output_bias: give the output conv a bias (``ModelConfig.output_bias``).
    """

    def __init__(
        self,
        hidden_channels: int,
        skip_channels: int,
        width: float = 1.0,
        kernel: int = 3,
        output_kernel: int = 1,
        *,
        same_padding: bool = True,
        output_bias: bool = False,
    ) -> None:
        super().__init__()
        c = lambda base: channels(base, width)  # noqa: E731
        k = kernel
        same = same_padding
        self.up1 = UpConv(hidden_channels, c(32), k, same_padding=same)  # Dconv1a
        self.conv1 = Conv(c(32) + skip_channels, c(32), k)  # Dconv1b
        self.up2 = UpConv(c(32), c(16), k, same_padding=same)  # Dconv2a
        self.conv2 = Conv(c(16), c(16), k)  # Dconv2b
        self.output = nn.Conv2d(  # linear; a bias only with config.output_bias
            c(16), 1, output_kernel, padding=output_kernel // 2, bias=output_bias
        )

    def forward(
        self, hidden: torch.Tensor, skips: Sequence[torch.Tensor], size: tuple[int, int]
    ) -> torch.Tensor:
        """``hidden`` h^t at 1/4, ``skips`` the Econv1b features at 1/2 (RGB, flow); depth at
        ``size``."""
        x = self.up1(hidden, tuple(skips[0].shape[-2:]))
        x = self.conv1(torch.cat([x, *skips], dim=1))
        x = self.conv2(self.up2(x, size))
        return self.output(x)
