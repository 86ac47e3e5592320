"""flowgru: temporally consistent monocular video depth with flow-guided memory units.

Implements FlowGRU (Eom, Park, Ham, "Temporally Consistent Depth Prediction with Flow-Guided
Memory Units", IEEE T-ITS): a two-stream dilated encoder, a flow refine network, a
flow-guided ConvGRU memory and a decoder, with the paper's losses, evaluation (Eigen metrics
and TDT) and constant-memory streaming inference.
"""

__version__ = "0.1.0"

from flowgru.model.config import ModelConfig  # noqa: E402
from flowgru.model.network import FlowGRU  # noqa: E402

__all__ = ["FlowGRU", "ModelConfig", "__version__"]
