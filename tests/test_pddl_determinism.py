"""The pddl agent plays the same game in every process, whatever PYTHONHASHSEED.

pyperplan's own FF heuristic iterates sets of fact strings, so its ties (and
the plans) follow the interpreter's string hash seed; the agent plans with
`sim_ctrl.agents.pddl.heuristic.OrderedFF`, whose tie-breaking is sorted. Each
check plays a pddl game (magenta, against greedy) in fresh interpreters with different hash seeds
and compares a digest of every problem, plan and the report. The same check
with pyperplan's heuristic shows that it can fail. The whole game over TCP
with `rcll-agent` processes is in tests/test_refbox_processes.py.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

GAME = r"""
import hashlib, json, sys
from sim_ctrl.agents import make_agent
from sim_ctrl.agents.pddl.agent import PddlAgent
from sim_ctrl.agents.pddl.planner import Planner
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.variants import rules

digest = hashlib.sha256()
planner = Planner(heuristic_name=sys.argv[1])
plan = planner.plan
def recorded(problem):
    steps = plan(problem)
    digest.update(problem.encode() + b"\0" + " ".join(map(str, steps)).encode() + b"\0")
    return steps
planner.plan = recorded
game = Game(
    int(sys.argv[2]),
    TeamSetup("G", make_agent("greedy"), agent_name="greedy"),
    TeamSetup("P", PddlAgent(planner=planner), agent_name="pddl"),
    rules("default"),
)
report = game.play()
for key in ("start-time", "end-time"):
    report.pop(key, None)
for record in report["agents"].values():
    record.pop("planner", None)  # wall times
digest.update(json.dumps(report, sort_keys=True).encode())
print(planner.stats.plans, digest.hexdigest())
"""
SEED = 0
"""A game seed whose plans differ between hash seeds 0 and 2 with pyperplan's FF."""
TIMEOUT = 120.0


def digests(heuristic: str, hash_seeds: tuple[str, ...]) -> list[str]:
    """The game's digest in one fresh interpreter per hash seed (run side by side)."""
    processes = [
        subprocess.Popen(
            [sys.executable, "-c", GAME, heuristic, str(SEED)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONHASHSEED": hash_seed},
        )
        for hash_seed in hash_seeds
    ]
    results = []
    for process in processes:
        out, err = process.communicate(timeout=TIMEOUT)
        assert process.returncode == 0, err
        plans, digest = out.split()
        assert int(plans) > 5, out  # the game planned
        results.append(digest)
    return results


def test_the_agents_plans_and_game_do_not_follow_the_hash_seed() -> None:
    first, *others = digests("hff", ("0", "2", "3"))
    assert others == [first] * len(others)


@pytest.mark.parametrize("heuristic", ["hff-pyperplan"])
def test_the_check_fails_with_pyperplans_own_heuristic(heuristic: str) -> None:
    first, second = digests(heuristic, ("0", "2"))
    assert first != second
