"""The streaming engine: frames → flow → one per-frame processor → sinks.

:mod:`~flowgru.engine.stream` runs a job's frames through a processor (the model's
:class:`~flowgru.engine.streamer.DepthStreamer`, or the stabiliser), owning shot cuts, timing,
the optional overlap of stages and the sinks (:mod:`~flowgru.engine.sinks`); jobs, resume and
cuts are its inputs and book-keeping.
"""
