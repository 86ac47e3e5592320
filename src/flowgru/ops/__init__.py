"""Differentiable image operations shared by the model, the losses and the evaluation."""

from flowgru.ops.warp import backward_warp, resize_flow, resize_image

__all__ = ["backward_warp", "resize_flow", "resize_image"]
