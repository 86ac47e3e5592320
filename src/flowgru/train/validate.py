"""Validation during training: Eigen metrics and TDT of the model on a few sequences.

The model runs frame by frame with its state carried (as at test time) over the first
``val.frames`` frames of up to ``val.sequences`` sequences of ``val.root`` (restricted to
``val.split`` when set), optionally resized to ``val.size`` (area, flow rescaled; the
prediction resized back). Each frame is scored with ``flowgru.evaluate`` (median-scaled
accuracy against its ground truth, TDT against the previous scaled prediction with the same
flow the model saw) and the frame means are returned under the metric JSON keys.
"""

from __future__ import annotations

import numpy as np
import torch

from flowgru.train.config import Config
from flowgru.train.data import flow_provider


@torch.no_grad()
def validate(model, cfg: Config, device: torch.device, precision: str = "fp32") -> dict:
    from flowgru.data.clips import resize_for_model, resize_prediction
    from flowgru.data.groundtruth import list_sequences
    from flowgru.evaluate.runner import aggregate, score_frame
    from flowgru.evaluate.temporal import frame_tdt

    v = cfg.val
    sequences = list_sequences(v.root)
    if v.split is not None:
        from flowgru.data.splits import read_split

        split = read_split(v.split)
        sequences = [s for s in sequences if s.kind != "kitti" or split.contains(s.key)]
    sequences = sequences[: v.sequences]
    provider = flow_provider(v.root, v.flow or cfg.data.flow, None)
    was_training = model.training
    model.eval()
    records = []
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")
    for seq in sequences:
        state, prev_t, prev_depth, prev_rgb = None, None, None, None
        for frame in seq.frames[: v.frames]:
            rgb = seq.read_image(frame)
            flow = provider.flow(seq, frame) if prev_t is not None else None
            x = torch.from_numpy(rgb).permute(2, 0, 1)[None].float().div(255).to(device)
            f = None if flow is None else torch.from_numpy(flow).permute(2, 0, 1)[None].to(device)
            if v.size is not None:
                x, f = resize_for_model(x, f, v.size[0], v.size[1])
            with autocast:
                depth, state, _ = model.step(x, prev_t, f, state)
            depth = depth.float()
            if v.size is not None:
                depth = resize_prediction(depth, seq.height, seq.width)
            pred = depth[0, 0].clamp_min(1e-3).cpu().numpy()
            metrics, scaled = score_frame(pred, seq.ground_truth(frame), cap=v.cap, crop=v.crop)
            record = dict(metrics or {})
            if prev_depth is not None and flow is not None:
                record.update(frame_tdt(scaled, prev_depth, rgb, prev_rgb, flow))
            records.append(record)
            prev_t, prev_depth, prev_rgb = x, scaled, rgb
    model.train(was_training)
    out = aggregate(records)
    return {k: v for k, v in out.items() if v is not None and np.isfinite(float(v))}
