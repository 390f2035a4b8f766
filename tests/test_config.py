"""The rules configuration: defaults from the rules file, checked overrides."""

from __future__ import annotations

import pytest

from sim_ctrl.sim.config import RulesConfig


def test_defaults_are_the_rules_decisions() -> None:
    """Decisions at the top of the rules file: 900 s + 300 s overtime, 30 s broken,
    processing CS 15–25 / RS 40–60 / DS 20–40 s, 10 % lost prepares, down 30–60 s."""
    config = RulesConfig()
    assert (config.production_time, config.overtime) == (900.0, 300.0)
    assert config.broken_duration == 30.0
    assert config.wait_idle_duration == 5.0
    assert config.cs_processing_time == (15.0, 25.0)
    assert config.rs_processing_time == (40.0, 60.0)
    assert config.ds_processing_time == (20.0, 40.0)
    assert config.prepare_loss_probability == 0.1
    assert config.down_duration == (30, 60)
    assert config.max_loaded_bases == 3
    assert (config.cs1_cap_color, config.cs2_cap_color) == ("CAP_GREY", "CAP_BLACK")


def test_from_dict_round_trips_and_keeps_ranges_as_tuples() -> None:
    config = RulesConfig.from_dict({"rs_processing_time": [50, 50], "robot_speed": 1.0})
    assert config.rs_processing_time == (50, 50)
    assert RulesConfig.from_dict(config.to_dict()) == config


def test_deterministic_switches_off_every_chance() -> None:
    config = RulesConfig(robot_speed=0.8).deterministic()
    assert config.prepare_loss_probability == 0.0
    assert config.grab_failure_probability == 0.0
    assert config.drop_probability == 0.0
    assert config.robot_speed == 0.8


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"no_such": 1}, "unknown rules option(s): no_such"),
        ({"robot_speed": "fast"}, "robot_speed: expected a number"),
        ({"robot_speed": 0}, "robot_speed: must be more than 0"),
        ({"rs_processing_time": [60, 40]}, "expected 0 <= low <= high"),
        ({"rs_processing_time": 5}, "expected [low, high]"),
        ({"prepare_loss_probability": 1.5}, "probability in [0, 1]"),
        ({"max_robots": True}, "expected a whole number"),
        ({"cs1_cap_color": 3}, "expected a string"),
        ({"cs1_cap_color": "CAP_RED"}, "expected one of CAP_BLACK, CAP_GREY"),
        ({"down_duration": [30.5, 60]}, "whole numbers"),
        ({"max_rounds_per_instant": 0}, "must be at least 1"),
        ({"max_robots": 4}, "must be at most 3"),
    ],
)
def test_bad_overrides_say_what_to_fix(overrides: dict, message: str) -> None:
    with pytest.raises(ValueError) as caught:
        RulesConfig.from_dict(overrides)
    assert message in str(caught.value)
