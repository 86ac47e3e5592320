"""The allowed values of options that several modules and commands share, in one place.

Plain tuples, no heavy imports, so that command-line parsers can use them at start-up.
"""

from __future__ import annotations

PRECISIONS = ("fp32", "bf16")  # what a run uses
# what a user may ask for when streaming (auto: bf16 on AMX CPUs; int8: an AMX-INT8 encoder,
# CPU inference only, flowgru.fast.int8)
PRECISION_CHOICES = ("auto", *PRECISIONS, "int8")
BACKENDS = ("eager", "jit", "compile")  # how the network runs when streaming
FLOW_METHODS = ("dis", "farneback")  # flow computed from the frames
DIS_PRESETS = ("ultrafast", "fast", "medium")
# x264 presets of the side-by-side video, fastest first (engine.sinks: what each costs)
X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow")
# the preview video is a side output: ultrafast costs ~1/3 of the CPU of medium (per frame,
# ffmpeg 9.5 against 30 ms with decoding at 640x272 in the end-to-end bench), files ~30 % larger
DEFAULT_X264_PRESET = "ultrafast"
TDT_FLOWS = ("farneback", "dis", "gt")  # flow for TDT (or a folder of .flo files)
PROTOCOLS = ("paper", "official")  # evaluation: eqs. 14-15 as printed, or the authors' scripts
# fractional Eigen crops, none, and the video benchmarks' pixel crops (evaluate.accuracy)
CROPS = ("garg", "eigen", "none", "scannet", "kitti-vda", "nyu")
# named video-depth benchmarks of flowgru evaluate --benchmark (flowgru.evaluate.benchmarks)
BENCHMARKS = ("scannet-tae", "scannet", "sintel", "bonn", "kitti-eigen", "nyu")
