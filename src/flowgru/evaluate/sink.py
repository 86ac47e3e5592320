"""Scoring a model while it streams: a sink that scores each frame as ``flowgru evaluate``
scores its file, with the same functions (``score_frame``, ``pair_tdt``, ``aggregate``) and
the paper protocol's defaults.

Training validation streams a model through ``flowgru.engine.stream`` into this sink, so its
numbers are those of ``flowgru predict`` followed by ``flowgru evaluate`` on the same frames
(up to the 1/256 m steps of the depth PNGs; a test checks it).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from flowgru.evaluate.runner import aggregate, pair_tdt, score_frame


class ScoreSink:
    """Per-frame accuracy and TDT records of one sequence (``flowgru.engine.stream`` sink).

    Args:
        sequence: the ``flowgru.data.groundtruth.Sequence`` being streamed; frame ``i`` of the
            job is ``sequence.frames[i]``.
        flow_for: ``flow_for(frame, prev_rgb, rgb)``, the backward flow TDT warps with.
        cap, min_depth, crop, median_scaling: as ``flowgru evaluate``.
    """

    def __init__(
        self,
        sequence,
        flow_for: Callable[[int, np.ndarray, np.ndarray], np.ndarray],
        *,
        cap: float = 80.0,
        min_depth: float = 1e-3,
        crop: str = "garg",
        median_scaling: bool = True,
    ) -> None:
        self.sequence, self.flow_for = sequence, flow_for
        self.options = dict(cap=cap, min_depth=min_depth, crop=crop, median_scaling=median_scaling)
        self.records: list[dict] = []
        self._prev: tuple[int, np.ndarray, float | None, np.ndarray] | None = None

    def begin(self, job) -> None:
        self._prev = None

    def write(self, result) -> None:
        seq, o = self.sequence, self.options
        frame = seq.frames[result.index]
        gt = seq.ground_truth(frame) if seq.has_ground_truth(frame) else None
        metrics, ratio = score_frame(result.depth, gt, name=f"{seq.key}:{frame}", **o)
        record: dict = {"sequence": seq.key, "frame": frame, **(metrics or {})}
        if self._prev is not None and seq.previous(frame) == self._prev[0]:
            _, prev_depth, prev_ratio, prev_rgb = self._prev
            flow = self.flow_for(frame, prev_rgb, result.rgb)
            metrics, _, _ = pair_tdt(
                result.depth,
                ratio,
                prev_depth,
                prev_ratio,
                result.rgb,
                prev_rgb,
                flow,
                min_depth=o["min_depth"],
                cap=o["cap"],
            )
            record.update(metrics)
        self.records.append(record)
        self._prev = (frame, result.depth, ratio, result.rgb)

    def end(self, job, completed: bool) -> None:
        self._prev = None

    def summary(self) -> dict:
        """The frame means under the metric JSON keys (``runner.aggregate``)."""
        return aggregate(self.records)
