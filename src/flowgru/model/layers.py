"""Convolution building blocks with the release's padding conventions.

The authors' TensorFlow release pads stride-2 convolutions the 'SAME' way: output size
ceil(in / 2), with the odd padding row/column at the bottom/right. Its transposed convs are the
adjoints of such convs. ``same_padding=False`` gives the usual symmetric PyTorch padding.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from flowgru.model.config import channels  # noqa: F401  (the modules import it from here)


def tf_same_pad(size: int, kernel: int, stride: int, dilation: int) -> tuple[int, int]:
    """(before, after) padding of TF 'SAME' along one axis: output ceil(size / stride)."""
    effective = (kernel - 1) * dilation + 1
    out = -(-size // stride)
    total = max((out - 1) * stride + effective - size, 0)
    return total // 2, total - total // 2


def tf_same_padding(
    height: int, width: int, kernel: int, stride: int, dilation: int
) -> tuple[int, int, int, int]:
    """``F.pad`` amounts (left, right, top, bottom) of TF 'SAME' for a height×width input."""
    top, bottom = tf_same_pad(height, kernel, stride, dilation)
    left, right = tf_same_pad(width, kernel, stride, dilation)
    return left, right, top, bottom


class Conv(nn.Module):
    """k×k convolution (optionally dilated / strided) followed by an optional ReLU."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel: int = 3,
        stride: int = 1,
        dilation: int = 1,
        relu: bool = True,
        bias: bool = True,
        same_padding: bool = False,
    ) -> None:
        super().__init__()
        self.same_padding = same_padding and stride > 1
        padding = 0 if self.same_padding else dilation * (kernel - 1) // 2
        self.conv = nn.Conv2d(
            in_channels, out_channels, kernel, stride, padding, dilation=dilation, bias=bias
        )
        self.relu = relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.same_padding:
            k, s, d = self.conv.kernel_size[0], self.conv.stride[0], self.conv.dilation[0]
            x = F.pad(x, tf_same_padding(*x.shape[-2:], k, s, d))
        x = self.conv(x)
        if not self.relu:
            return x
        # in place when no graph is recorded (inference): one pass less over the activation
        return F.relu(x, inplace=not torch.is_grad_enabled())


class UpConv(nn.Module):
    """Stride-2 transposed convolution (+ ReLU) to an explicitly given output size.

    With ``same_padding`` it is the adjoint of a TF 'SAME' stride-2 conv: no padding, then the
    trailing row/column cropped, so output pixel 2i is aligned with input pixel i. Otherwise
    symmetric padding ``(k - 1) // 2`` with the output padding that reaches the size.
    """

    def __init__(
        self, in_channels: int, out_channels: int, kernel: int = 3, same_padding: bool = False
    ) -> None:
        super().__init__()
        self.same_padding = same_padding
        self.padding = 0 if same_padding else (kernel - 1) // 2
        self.conv = nn.ConvTranspose2d(in_channels, out_channels, kernel, 2, self.padding)
        self.relu = True

    def output_padding(self, in_size: tuple[int, int], size: tuple[int, int]) -> tuple[int, int]:
        """The transposed conv's output padding that reaches ``size`` from ``in_size``."""
        k = self.conv.kernel_size[0]
        natural = [(n - 1) * 2 - 2 * self.padding + k for n in in_size]
        extra = (max(size[0] - natural[0], 0), max(size[1] - natural[1], 0))
        if extra[0] > 1 or extra[1] > 1:
            raise ValueError(f"UpConv cannot reach size {size} from {tuple(in_size)}")
        return extra

    def forward(self, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
        x = F.conv_transpose2d(
            x,
            self.conv.weight,
            self.conv.bias,
            stride=2,
            padding=self.padding,
            output_padding=self.output_padding(x.shape[-2:], size),
        )
        return F.relu(x[..., : size[0], : size[1]])
