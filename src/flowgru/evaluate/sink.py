"""Scoring a model while it streams: a sink that scores each frame as ``flowgru evaluate``
scores its file, with the same functions (``scoring.score_frame``, ``scoring.pair_tdt``,
``scoring.aggregate``) and the same ``EvalSettings`` (the paper protocol's by default).

Training validation streams a model through ``flowgru.engine.stream`` into this sink, so its
numbers are those of ``flowgru predict`` followed by ``flowgru evaluate`` on the same frames
(up to the 1/256 m steps of the depth PNGs; a test checks it).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from flowgru.evaluate.scoring import aggregate, pair_tdt, score_frame
from flowgru.evaluate.settings import EvalSettings, as_settings


class ScoreSink:
    """Per-frame accuracy and TDT records of one sequence (``flowgru.engine.stream`` sink).

    Args:
        sequence: the ``flowgru.data.groundtruth.Sequence`` being streamed; frame ``i`` of the
            job is ``sequence.frames[i]``.
        flow_for: ``flow_for(frame, prev_rgb, rgb)``, the backward flow TDT warps with.
        settings: the ``EvalSettings`` to score with, or its fields as keywords (``cap``,
            ``min_depth``, ``crop``, ``median_scaling``, ...), as ``flowgru evaluate``.
    """

    def __init__(
        self,
        sequence,
        flow_for: Callable[[int, np.ndarray, np.ndarray], np.ndarray],
        settings: EvalSettings | None = None,
        **options,
    ) -> None:
        self.sequence, self.flow_for = sequence, flow_for
        self.settings = as_settings(settings, options)
        self.records: list[dict] = []
        self._prev: tuple[int, np.ndarray, float | None, np.ndarray] | None = None

    def begin(self, job) -> None:
        self._prev = None

    def write(self, result) -> None:
        seq, s = self.sequence, self.settings
        frame = seq.frames[result.index]
        gt = seq.ground_truth(frame) if seq.has_ground_truth(frame) else None
        metrics, ratio = score_frame(result.depth, gt, s, name=f"{seq.key}:{frame}")
        record: dict = {"sequence": seq.key, "frame": frame, **(metrics or {})}
        if self._prev is not None and seq.previous(frame) == self._prev[0]:
            _, prev_depth, prev_ratio, prev_rgb = self._prev
            flow = self.flow_for(frame, prev_rgb, result.rgb)
            metrics, _, _ = pair_tdt(
                result.depth, ratio, prev_depth, prev_ratio, result.rgb, prev_rgb, flow, s
            )
            record.update(metrics)
        self.records.append(record)
        self._prev = (frame, result.depth, ratio, result.rgb)

    def end(self, job, completed: bool) -> None:
        self._prev = None

    def summary(self) -> dict:
        """The frame means under the metric JSON keys (``scoring.aggregate``)."""
        return aggregate(self.records)
