"""Validation during training: Eigen metrics and TDT of the model on a few sequences.

The model streams frame by frame with its state carried, through the same engine as
``flowgru predict`` (``flowgru.engine.stream``: test-time resize to ``val.size`` [h, w] with
INTER_AREA and rescaled flow, the prediction resized back, depth ≥ 1e-3 m), over the first
``val.frames`` frames of up to ``val.sequences`` sequences of ``val.root`` (those of
``val.split`` when set), with the flow ``val.flow`` (default: the training data's) for the
model and for TDT. Each frame is scored as ``flowgru evaluate`` scores it
(``flowgru.evaluate.sink.ScoreSink``); the frame means are returned under the metric keys.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from flowgru.train.config import Config
from flowgru.train.data import flow_provider


def validate(model, cfg: Config, device: torch.device, precision: str = "fp32") -> dict:
    from flowgru.data.groundtruth import list_sequences
    from flowgru.engine.stream import StreamJob, stream
    from flowgru.engine.streamer import DepthStreamer
    from flowgru.evaluate.runner import aggregate
    from flowgru.evaluate.sink import ScoreSink

    v = cfg.val
    sequences = list_sequences(v.root)
    if v.split is not None:
        from flowgru.data.splits import read_split

        split = read_split(v.split)
        sequences = [s for s in sequences if s.kind != "kitti" or split.contains(s.key)]
    provider = flow_provider(v.root, v.flow or cfg.data.flow, None)
    size = None if v.size is None else (int(v.size[1]), int(v.size[0]))
    was_training = model.training
    streamer = DepthStreamer(  # TF32 and cuDNN as the run set them (train.tf32/deterministic)
        model,
        flow=None,
        size=size,
        precision=precision,
        device=device,
        channels_last=False,
        tf32="keep",
    )
    records: list[dict] = []
    try:
        for seq in sequences[: v.sequences]:
            frames = seq.frames[: v.frames]

            def items(seq=seq, frames=frames):
                for i, frame in enumerate(frames):
                    yield seq.read_image(frame), (provider.flow(seq, frame) if i else None)

            sink = ScoreSink(
                seq, lambda f, _a, _b, seq=seq: provider.flow(seq, f), cap=v.cap, crop=v.crop
            )
            job = StreamJob(seq.key, items, lambda i: Path(f"{i}.png"), count=len(frames))
            stream(streamer, job, [sink], overlap=False)
            records += sink.records
    finally:
        model.train(was_training)
    out = aggregate(records)
    return {k: v for k, v in out.items() if v is not None and np.isfinite(float(v))}
