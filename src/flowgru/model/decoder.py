"""Decoder (Sec. III-A-4, Table I "Decoder").

Dconv1a: up-conv 1/4 → 1/2; Dconv1b over [Dconv1a, Econv1b(I^t), Econv1b(O^t)] (the skips);
Dconv2a: up-conv 1/2 → 1; Dconv2b; a linear output conv without bias that regresses depth in
metres. Kernels are 3×3 (output 1×1) in the release and 5×5 everywhere in Table I.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from flowgru.model.config import ModelConfig
from flowgru.model.layers import Conv, UpConv


class Decoder(nn.Module):
    def __init__(self, hidden_channels: int, skip_channels: int, config: ModelConfig) -> None:
        super().__init__()
        c = config.channels
        k = 3 if config.official else 5
        same = config.official
        self.up1 = UpConv(hidden_channels, c(32), k, same_padding=same)  # Dconv1a
        self.conv1 = Conv(c(32) + skip_channels, c(32), k)  # Dconv1b
        self.up2 = UpConv(c(32), c(16), k, same_padding=same)  # Dconv2a
        self.conv2 = Conv(c(16), c(16), k)  # Dconv2b
        out_k = 1 if config.official else 5  # release: 1×1; Table I: 5×5
        self.output = nn.Conv2d(  # linear; a bias only with config.output_bias
            c(16), 1, out_k, padding=out_k // 2, bias=config.output_bias is not None
        )

    def forward(
        self, hidden: torch.Tensor, skips: torch.Tensor, size: tuple[int, int]
    ) -> torch.Tensor:
        """``hidden`` h^t at 1/4, ``skips`` the Econv1b features at 1/2; depth at ``size``."""
        x = self.up1(hidden, tuple(skips.shape[-2:]))
        x = self.conv1(torch.cat([x, skips], dim=1))
        x = self.conv2(self.up2(x, size))
        return self.output(x)
