"""The `clips` agent in whole in-process games: what its robots do when no
order can be started, and a blocked base station that once stopped a team;

Its robots sleep (`Agent.sleep_until`) while nothing can change their mind
without news: the same games, event for event, as when called every round.
Its CLIPS environments give back all their memory (CLIPS checks when one is
destroyed and prints "[ENVRNMNT8] ..." on stderr when not).

The agent's rules are in sim_ctrl/agents/clips/rules/*.clp; its games over
TCP with one process per robot are in tests/test_teams.py, its scores under
other rules in tests/test_variants.py.
"""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import pytest
from scripted import Awake

from sim_ctrl.agents import make_agent
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.variants import rules


def play(seed: int, variant: str = "default") -> dict[str, Any]:
    report: dict[str, Any] = Game(
        seed,
        TeamSetup("clips", make_agent("clips"), agent_name="clips"),
        TeamSetup("idle", make_agent("idle"), agent_name="idle"),
        rules(variant),
    ).play()
    return report


def test_robots_with_no_order_to_start_stock_caps_and_slides() -> None:
    report = play(0, "production-300")
    retrieved = {
        e["machine"]
        for e in report["events"]
        if e["type"] == "prepare"
        and e.get("operation") == "RETRIEVE_CAP"
        and e["t"] < 70.0
        and e["machine"].startswith("C-")
    }
    # One robot takes the only order active from the start; the others stock.
    assert retrieved == {"C-CS1", "C-CS2"}
    slide_points = [
        p
        for p in report["points"]
        if p["team"] == "CYAN" and p["reason"].startswith("Added additional base")
    ]
    assert len(slide_points) >= 4, slide_points
    assert not any(
        p["game-time"] < 110.0 for p in report["points"] if p["reason"].startswith("Delivered")
    )
    assert report["total-points"][0] > 20


def test_a_base_nobody_took_does_not_block_the_base_station() -> None:
    # Seed 14: a feed interrupted with a base in the gripper was followed by a
    # get-base whose grab failed, leaving the new base at the BS output; every
    # later prepare of the BS was refused and the team scored 40 all game.
    report = play(14)
    refused = [
        e
        for e in report["events"]
        if e["type"] == "prepare" and e["machine"] == "C-BS" and e["outcome"] != "accepted"
    ]
    deliveries = [d for d in report["deliveries"] if d["team"] == "CYAN"]
    assert len(deliveries) >= 3, (deliveries, refused[:3])
    assert report["total-points"][0] > 150


@pytest.mark.parametrize(
    ("seed", "magenta", "variant"),
    [(3, "clips", "default"), (1, "greedy", "durations-0"), (5, "clips", "durations-0")],
)
def test_sleeping_clips_robots_play_the_same_game(seed: int, magenta: str, variant: str) -> None:
    # Seed 5 with durations 0 is a tie: the overtime moves the end of the game.
    def game(wrap: bool) -> dict[str, Any]:
        agents = [make_agent("clips"), make_agent(magenta)]
        if wrap:
            agents = [Awake(agent) for agent in agents]
        report: dict[str, Any] = Game(
            seed,
            TeamSetup("A", agents[0], agent_name="A"),
            TeamSetup("B", agents[1], agent_name="B"),
            rules(variant),
        ).play()
        return report

    asleep, awake = game(False), game(True)
    assert asleep["events"] == awake["events"]
    assert asleep["points"] == awake["points"]
    assert asleep["total-points"] == awake["total-points"]
    calls = asleep["agents"]["CYAN"]["calls"]
    assert calls < 0.6 * awake["agents"]["CYAN"]["calls"], (calls, awake["agents"]["CYAN"])


CLIPS_GAME = """
import gc
from sim_ctrl.agents import make_agent
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.variants import rules
agents = [make_agent("clips"), make_agent("clips")]
Game(4, TeamSetup("A", agents[0]), TeamSetup("B", agents[1]), rules("production-300")).play()
del agents
gc.collect()  # every environment destroyed here, while CLIPS can still say what it lost
print("played")
"""


def test_clips_environments_give_back_all_their_memory() -> None:
    # Order facts are retracted whenever an order changes and the `me` and `game`
    # facts modified: a multifield in a retracted fact, or clipspy's one fact
    # modifier moving between templates, left memory CLIPS counts at the end.
    done = subprocess.run(
        [sys.executable, "-c", CLIPS_GAME], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "played"
    assert "ENVRNMNT" not in done.stderr, done.stderr
