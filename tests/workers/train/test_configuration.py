"""Policy and training configs: defaults, validation messages, JSON round trip."""

from __future__ import annotations

import subprocess
import sys

import pytest

from workers.train.configuration import ConfigError, PolicyConfig, TrainConfig


def test_defaults_are_valid_and_round_trip_through_json() -> None:
    policy, train = PolicyConfig(), TrainConfig()
    assert (policy.head, policy.horizon, policy.n_action_steps) == ("chunk", 16, 8)
    assert PolicyConfig.from_dict(policy.to_dict()) == policy
    assert TrainConfig.from_dict(train.to_dict()) == train


@pytest.mark.parametrize(
    ("cls", "values", "field", "quoted"),
    [
        (PolicyConfig, {"head": "diffusion"}, "head", "'diffusion'"),
        (PolicyConfig, {"horizon": 0}, "horizon", "0"),
        (PolicyConfig, {"n_action_steps": 20}, "n_action_steps", "20"),
        (PolicyConfig, {"dropout": 1.5}, "dropout", "1.5"),
        (PolicyConfig, {"flow_steps": 2.5}, "flow_steps", "2.5"),
        (TrainConfig, {"lr": 0}, "lr", "0"),
        (TrainConfig, {"steps": -3}, "steps", "-3"),
        (TrainConfig, {"device": "tpu"}, "device", "'tpu'"),
        (TrainConfig, {"intervention_weight": 101}, "intervention_weight", "101"),
        (TrainConfig, {"autonomous_weight": -0.5}, "autonomous_weight", "-0.5"),
        (TrainConfig, {"objective": "ppo"}, "objective", "'ppo'"),
        (TrainConfig, {"val_fraction": 0.95}, "val_fraction", "0.95"),
        (TrainConfig, {"batch_size": True}, "batch_size", "True"),
        (TrainConfig, {"objective": "filter"}, "filter_min_return", "None"),
    ],
)
def test_a_bad_value_names_the_field_and_quotes_the_value(
    cls: type[PolicyConfig] | type[TrainConfig], values: dict[str, object], field: str, quoted: str
) -> None:
    with pytest.raises(ConfigError) as caught:
        cls.from_dict(values)
    assert caught.value.field == field
    assert quoted in str(caught.value)


def test_unknown_keys_are_refused_listing_the_valid_ones() -> None:
    with pytest.raises(ConfigError, match="unknown TrainConfig field") as caught:
        TrainConfig.from_dict({"stepz": 10})
    assert caught.value.field == "stepz"
    assert "'steps'" in str(caught.value)


def test_filter_takes_a_threshold_or_a_quantile() -> None:
    assert TrainConfig(objective="filter", filter_quantile=0.5).filter_quantile == 0.5
    with pytest.raises(ConfigError, match="exactly one"):
        TrainConfig(objective="filter", filter_quantile=0.5, filter_min_return=3.0)


def test_configuration_imports_no_torch() -> None:
    code = "import sys, workers.train.configuration; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
