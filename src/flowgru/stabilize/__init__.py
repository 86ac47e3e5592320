"""Training-free, causal temporal stabilisation of any per-frame depth sequence.

``filter.DepthStabilizer`` is the per-frame filter (flow-warped history blended with the new
frame by a photometric and depth-agreement confidence); ``run.stabilize`` streams a folder or
array of predictions and the frames they came from through it into ``flowgru predict``'s
output formats.
"""

from flowgru.stabilize.filter import DepthStabilizer, StabilizerParams
from flowgru.stabilize.run import list_predictions, stabilize

__all__ = ["DepthStabilizer", "StabilizerParams", "list_predictions", "stabilize"]
