"""The models bundled inside the package load, match their configs and predict sane depth."""

import json

import numpy as np
import pytest
import torch

from flowgru.weights import bundled_models, load_model, read_metadata

EXPECTED = {"flowgru": "flowgru", "per_frame": "none"}


def test_both_models_are_bundled():
    assert set(EXPECTED) <= set(bundled_models())


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_bundled_model_loads_matches_config_and_predicts_positive_depth(name):
    path = bundled_models()[name]
    metadata = read_metadata(path)
    config = json.loads(metadata["flowgru_config"])
    model = load_model(name)
    assert model.config.to_dict() == config
    assert model.config.memory == EXPECTED[name]
    assert path.stat().st_size < 8e6  # a few MB each
    width, height = json.loads(metadata["size"])
    g = torch.Generator().manual_seed(0)
    frames = torch.rand(1, 3, 3, height, width, generator=g)
    flows = torch.zeros(1, 3, 2, height, width)
    with torch.inference_mode():
        depth, _, _ = model.forward_sequence(frames, flows)
    depth = depth.numpy()
    assert np.isfinite(depth).all()
    assert np.median(depth) > 1.0  # street scenes: metres, not a collapsed output
    assert (depth > 0).mean() > 0.99
