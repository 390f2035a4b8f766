"""Reference agents under other rules: the rule-variant matrix with a floor.

Each reference agent plays idle in process on a few seeds with the default
rules and with every variant of `sim_ctrl.sim.variants.RULE_VARIANTS`
(processing durations 0 and doubled, robot speed halved, no lost prepares
and 30 % lost, a 300 s production phase). No variant's mean may fall below
half the agent's default-rules mean (scaled by the share of scoring time a
shorter game has): an agent that assumes the default timings fails here, as
greedy did with durations 0 (12-42 points instead of 340-380). The whole
matrix takes a few seconds; `benchmarks/bench_agents.py` measures it on more
seeds.
"""

from __future__ import annotations

import statistics
from functools import cache

import pytest

from sim_ctrl.agents import make_agent
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.report import validate_report
from sim_ctrl.sim.variants import RULE_VARIANTS, rules, time_share

SEEDS = (0, 1, 2, 3, 4, 5)
AGENTS = ("greedy", "pddl", "clips")
FLOOR = 0.5
"""A variant's mean must reach this share of the default-rules mean (times `time_share`)."""


@cache
def score(agent: str, variant: str, seed: int) -> int:
    game = Game(
        seed,
        TeamSetup(agent, make_agent(agent), agent_name=agent),
        TeamSetup("idle", make_agent("idle"), agent_name="idle"),
        rules(variant),
    )
    report = game.play()
    validate_report(report)
    assert report["agents"]["CYAN"]["status"] == "OK", report["agents"]
    points: int = report["total-points"][0]
    return points


def mean_score(agent: str, variant: str) -> float:
    return statistics.mean(score(agent, variant, seed) for seed in SEEDS)


@pytest.mark.parametrize("variant", [v for v in RULE_VARIANTS if v != "default"])
@pytest.mark.parametrize("agent", AGENTS)
def test_no_variant_below_half_the_default_mean(agent: str, variant: str) -> None:
    default = mean_score(agent, "default")
    floor = FLOOR * default * time_share(variant)
    scores = [score(agent, variant, seed) for seed in SEEDS]
    assert statistics.mean(scores) >= floor, (
        f"{agent} under {variant}: {scores} (mean {statistics.mean(scores):.1f}) "
        f"below the floor {floor:.1f} (default mean {default:.1f})"
    )


@pytest.mark.parametrize("agent", AGENTS)
def test_the_default_rules_score(agent: str) -> None:
    """The floors mean something only if the default score is a real one."""
    assert mean_score(agent, "default") >= 200


def test_variants_are_valid_rules_and_time_share() -> None:
    for name in RULE_VARIANTS:
        rules(name)  # raises on a bad override
    assert time_share("default") == 1.0
    assert 0.0 < time_share("production-300") < 300 / 900
    with pytest.raises(KeyError, match="known: default"):
        rules("no-such-variant")
