"""``TrainConfig`` is validated and carries the published presets; ``DataSpec`` is frozen and validated."""

from __future__ import annotations

import dataclasses

import pytest

from pns_plugin.core.errors import ConfigError, PnSError
from pns_plugin.data.errors import DataError, InvalidChoiceError
from pns_plugin.data.spec import DataSpec
from pns_plugin.engine.config import TrainConfig


def test_presets_are_the_published_schedules():
    g = TrainConfig.gatraj()
    assert (g.lr, g.eta_min, g.clip, g.epochs, g.batch_size, g.scheduler) == (5e-4, 1e-5, 1.0, 1000, 32, "cosine")
    lf = TrainConfig.laformer()
    assert (lf.lr, lf.clip, lf.epochs, lf.scheduler, lf.milestones, lf.gamma) == (1e-3, None, 50, "multistep",
                                                                                 (16, 32, 48), 0.3)
    assert TrainConfig.preset("laformer", epochs=5, seed=3) == TrainConfig.laformer(epochs=5, seed=3)
    with pytest.raises(ValueError, match="no TrainConfig preset for backbone 'hivt'"):
        TrainConfig.preset("hivt")


@pytest.mark.parametrize("field, value", [
    ("epochs", 0), ("lr", 0.0), ("lr", -1.0), ("eta_min", -1e-3), ("scheduler", "linear"),
    ("milestones", (32, 16)), ("gamma", 0.0), ("gamma", 1.5), ("weight_decay", -1.0), ("clip", 0.0),
    ("max_steps_per_epoch", 0), ("eval_every", -1), ("checkpoint_every_steps", -2), ("threads", 0),
    ("batch_size", 0),
])
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"TrainConfig\.{field} must be"):
        TrainConfig(**{field: value})


def test_round_trip_and_unknown_fields():
    cfg = TrainConfig.laformer(epochs=7, compile=True)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(TypeError, match=r"unknown TrainConfig field\(s\) \['epoch'\]"):
        TrainConfig.from_dict({"epoch": 3})


def test_dataspec_is_frozen_and_validated():
    spec = DataSpec("world", None, batch_size=4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.batch_size = 8  # type: ignore[misc]
    assert dataclasses.replace(spec, batch_size=8).batch_size == 8
    with pytest.raises(InvalidChoiceError, match="targets"):
        DataSpec("world", None, targets="some")
    with pytest.raises(InvalidChoiceError, match="map"):
        DataSpec("world", None, map="satellite")
    with pytest.raises(DataError, match=r"unknown DataSpec field\(s\) \['subsets'\]"):
        DataSpec.from_dict({"dataset": "world", "subsets": "x"})
    assert isinstance(DataError("x"), PnSError) and isinstance(ConfigError("x"), ValueError)
