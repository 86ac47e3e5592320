"""Model presets and architecture settings: resolution, overrides, validation, round trips."""

from __future__ import annotations

import pytest

from flowgru.errors import ConfigError
from flowgru.model import FlowGRU, ModelConfig
from flowgru.model.config import PRESETS, SETTINGS


@pytest.mark.parametrize("variant", ["official", "paper"])
def test_presets_fill_every_setting(variant):
    config = ModelConfig(variant=variant)
    assert config.settings() == {k: PRESETS[variant][k] for k in SETTINGS}
    assert ModelConfig.from_dict(config.to_dict()) == config


def test_a_given_setting_overrides_the_preset_and_is_kept():
    config = ModelConfig(variant="official", decoder_kernel=5, standardise_range=1)
    assert config.decoder_kernel == 5 and config.standardise_range == 1.0
    assert config.padding == "tf_same"  # the rest from the preset
    assert ModelConfig.from_dict(config.to_dict()) == config


def test_replace_with_another_variant_refills_the_settings_not_given():
    official = ModelConfig(variant="official", width=0.25)
    paper = official.replace(variant="paper")
    assert paper.width == 0.25 and paper.settings() == ModelConfig(variant="paper").settings()
    mixed = official.replace(variant="paper", padding="tf_same")
    assert mixed.padding == "tf_same" and mixed.decoder_kernel == 5
    assert official.replace(recurrence="release_test").decoder_kernel == 3


@pytest.mark.parametrize(
    "bad",
    [
        {"padding": "reflect"},
        {"decoder_kernel": 4},
        {"confidence_reduce": "max"},
        {"downsample": "nearest"},
        {"standardise_range": 2.0},
        {"recurrence": "release"},
        {"smoothness": "laplacian"},
        {"refine_difference": "yes"},
    ],
)
def test_bad_settings_are_config_errors_naming_the_key(bad):
    (key,) = bad
    with pytest.raises(ConfigError, match=f"model.{key}"):
        ModelConfig(**bad)


def test_settings_change_the_network_as_documented():
    assert FlowGRU(ModelConfig(width=0.25, decoder_kernel=5)).decoder.conv1.conv.kernel_size == (
        5,
        5,
    )
    net = FlowGRU(ModelConfig(width=0.25, refine_difference=False))
    assert net.refine.feat1.conv.in_channels == 8
    overrides = FlowGRU(ModelConfig(width=0.25), variant="paper")
    assert overrides.config == ModelConfig(width=0.25, variant="paper")
