"""Flow refine network (Sec. III-A-2, Fig. 3, Table I "Flow refine network").

A chain of features at 1, 1/2 and 1/4 resolution (F1a → F2a → F3a, stride 2). At each scale
a linear head predicts a residual from the features (and the upper scale's refined flow), and
one more linear conv over [residual, input flow at that scale] gives R_i. Heads have no
activation. Flow vectors of down-sized input flows are divided by 2 and 4.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from flowgru.model.layers import Conv, channels
from flowgru.ops.pyramid import halve


class FlowRefineNet(nn.Module):
    """The refine network of Table I.

    Args:
        width: channel multiplier (32 feature channels at width 1).
        same_padding: TF 'SAME' padding for the stride-2 convs (the release).
        with_difference: the release's 11-channel input [O, I^t, I^{t-1}, I^t − I^{t-1}];
            ``False`` is Table I's 8 channels.
        rescale_refined: multiply down(R1), down(R2) by 1/2 before the next scale's head (the
            paper's convention for flow vectors); the release feeds them unrescaled.
        downsample: how down(·) halves a map (``flowgru.ops.pyramid.halve``).
    """

    def __init__(
        self,
        width: float = 1.0,
        *,
        same_padding: bool = True,
        with_difference: bool = True,
        rescale_refined: bool = False,
        downsample: str = "subsample",
    ) -> None:
        super().__init__()
        c = channels(32, width)
        same = same_padding
        self.with_difference = with_difference
        self.rescale_refined = rescale_refined
        self.downsample_mode = downsample
        in_channels = 2 + 3 + 3 + (3 if self.with_difference else 0)
        self.feat1 = Conv(in_channels, c, 3)  # Fconv1a
        self.feat2 = Conv(c, c, 3, stride=2, same_padding=same)  # Fconv2a
        self.feat3 = Conv(c, c, 3, stride=2, same_padding=same)  # Fconv3a
        self.residual1 = Conv(c, 2, 3, relu=False)  # Fconv1b
        self.residual2 = Conv(c + 2, 2, 3, relu=False)  # Fconv2b
        self.residual3 = Conv(c + 2, 2, 3, relu=False)  # Fconv3b
        self.out1 = Conv(4, 2, 3, relu=False)  # R1
        self.out2 = Conv(4, 2, 3, relu=False)  # R2
        self.out3 = Conv(4, 2, 3, relu=False)  # R3

    @torch.no_grad()
    def start_as_identity(self) -> None:
        """Zero residual heads and R_i = O_i: the network starts by passing its input through."""
        for head in (self.residual1, self.residual2, self.residual3):
            head.conv.weight.zero_()
            head.conv.bias.zero_()
        for out in (self.out1, self.out2, self.out3):
            out.conv.weight.zero_()
            out.conv.bias.zero_()
            for c in range(2):  # input channels [residual (2), flow (2)]: pick the flow
                out.conv.weight[c, 2 + c, 1, 1] = 1.0
                out.conv.weight[c, c, 1, 1] = 1.0  # and add the residual

    def forward(
        self,
        frame: torch.Tensor,
        prev_frame: torch.Tensor,
        flows: list[torch.Tensor],
    ) -> list[torch.Tensor]:
        """Refine the input flow pyramid ``flows = [O, D(O)/2, D(D(O))/4]``.

        ``frame``/``prev_frame`` are the standardised frames at full resolution. Returns
        [R1, R2, R3].
        """
        inputs = [flows[0], frame, prev_frame]
        if self.with_difference:
            inputs.append(frame - prev_frame)
        f1 = self.feat1(torch.cat(inputs, dim=1))  # Fconv1a
        f2 = self.feat2(f1)  # Fconv2a
        f3 = self.feat3(f2)  # Fconv3a
        scale = 0.5 if self.rescale_refined else 1.0

        def down(r: torch.Tensor) -> torch.Tensor:  # down(R_i) for the next scale's head
            d = halve(r, self.downsample_mode)
            return d * scale if scale != 1.0 else d  # (× 1 changes nothing)

        r1 = self.out1(torch.cat([self.residual1(f1), flows[0]], dim=1))
        res2 = self.residual2(torch.cat([f2, down(r1)], dim=1))
        r2 = self.out2(torch.cat([res2, flows[1]], dim=1))
        res3 = self.residual3(torch.cat([f3, down(r2)], dim=1))
        r3 = self.out3(torch.cat([res3, flows[2]], dim=1))
        return [r1, r2, r3]
