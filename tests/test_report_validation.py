"""`validate_report` checks the event log with a fast loop: same verdicts, same messages.

The event log is most of a report; validating it through jsonschema was most
of the controller's per-game cost. The loop must be at least as strict as the
schema, and whatever it refuses goes through jsonschema for the message.
"""

from __future__ import annotations

from typing import Any

import jsonschema
import pytest

from sim_ctrl.agents import make_agent
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.report import _events_check, report_schema, validate_report


@pytest.fixture(scope="module")
def report() -> dict[str, Any]:
    rules = RulesConfig.from_dict({"production_time": 120.0})
    played = Game(5, TeamSetup("A", make_agent("greedy")), None, rules).play()
    played["start-time"] = played["end-time"] = "2026-01-01T00:00:00+00:00"
    return played


def test_the_fast_event_check_is_in_use(report: dict[str, Any]) -> None:
    assert _events_check() is not None
    validate_report(report)


@pytest.mark.parametrize(
    "bad",
    [
        {"t": -1, "type": "skill"},
        {"t": True, "type": "skill"},
        {"t": "1", "type": "skill"},
        {"t": 1, "type": "nope"},
        {"type": "skill"},
        {"t": 1},
        [1],
        "event",
    ],
)
def test_a_bad_event_is_refused_as_jsonschema_refuses_it(report: dict[str, Any], bad: Any) -> None:
    broken = {**report, "events": [*report["events"], bad]}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, report_schema())
    with pytest.raises(ValueError, match=r"invalid game report at events/\d+"):
        validate_report(broken)


def test_events_that_are_not_a_list_are_refused(report: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match="invalid game report at events"):
        validate_report({**report, "events": {"t": 1}})
