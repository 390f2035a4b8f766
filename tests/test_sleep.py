"""Agents that sleep through game_state ticks (`Agent.sleep_until`) play the same game.

An agent says after each step until when a round that brings only the
periodic game_state need not call it; the simulator (in process) and the
refbox (over TCP, `sync {"sleep_until": ...}`) then skip those rounds. The
reference agents answer from their tasks' state, so their games must be the
same, event for event, as when they are called every round.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from refbox_helpers import CYAN, MAGENTA, SHORT_GAME, WAIT, LineClient, running_refbox
from scripted import Awake

from sim_ctrl.agents import make_agent
from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.agent import Agent
from sim_ctrl.protocol.client import sync_params
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup


def play(seed: int, cyan: Agent, magenta: Agent) -> dict[str, Any]:
    return Game(
        seed,
        TeamSetup("A", cyan, agent_name="A"),
        TeamSetup("B", magenta, agent_name="B"),
        RulesConfig.from_dict({"production_time": 300.0}),
    ).play()


GAMES = [(1, "greedy", "greedy"), (2, "pddl", "idle"), (3, "greedy", "pddl")]


@pytest.mark.parametrize(("seed", "cyan", "magenta"), GAMES)
def test_sleeping_agents_play_the_same_game(seed: int, cyan: str, magenta: str) -> None:
    asleep = play(seed, make_agent(cyan), make_agent(magenta))
    awake = play(seed, Awake(make_agent(cyan)), Awake(make_agent(magenta)))
    assert asleep["events"] == awake["events"]
    assert asleep["points"] == awake["points"]
    assert asleep["total-points"] == awake["total-points"]
    calls = [asleep["agents"][team]["calls"] for team in ("CYAN", "MAGENTA")]
    reference = [awake["agents"][team]["calls"] for team in ("CYAN", "MAGENTA")]
    assert all(c < r for c, r in zip(calls, reference, strict=True)), (calls, reference)


class Sleeper(Agent):
    """Sleeps until a fixed game time, recording when it is called."""

    def __init__(self, until: float):
        self.until = until
        self.calls: list[tuple[float, set[str]]] = []

    def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        self.calls.append((now, {m.get("method", "") for m in messages}))
        return []

    def sleep_until(self) -> float:
        return self.until


def test_a_sleeping_agent_gets_no_tick_before_its_time_and_then_the_current_state() -> None:
    sleeper = Sleeper(50.0)
    report = Game(4, TeamSetup("A", sleeper, agent_name="A"), None).play()
    before = [(t, kinds) for t, kinds in sleeper.calls if 0.0 < t < 50.0]
    assert before and all(kinds != {"game_state"} for _, kinds in before)  # news only
    ticks = [t for t, kinds in sleeper.calls if t >= 50.0 and "game_state" in kinds]
    assert ticks[0] == 50.0 and ticks[1] == 51.0  # awake again: every tick
    assert report["agents"]["CYAN"]["status"] == "OK"


def test_the_sdk_says_how_long_an_agent_sleeps() -> None:
    assert sync_params(Sleeper(0.0)) == {}
    assert sync_params(Sleeper(12.5)) == {"sleep_until": 12.5}
    assert sync_params(Sleeper(math.inf)) == {"sleep_until": "news"}


# ---- over TCP --------------------------------------------------------------------------
def batches(client: LineClient) -> list[set[str]]:
    """The methods of the messages before each step the client got."""
    out: list[set[str]] = []
    current: set[str] = set()
    for message in list(client.messages):
        method = message.get("method", "")
        if method == "step":
            out.append(current)
            current = set()
        else:
            current.add(method or "response")
    return out


def test_a_client_asleep_until_news_gets_no_tick_only_step_and_is_not_waited_for() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        sleeper = box.client(CYAN)
        sleeper.sync = lambda until=None: sleeper.send(  # type: ignore[method-assign]
            msg.request(msg.SYNC, {"sleep_until": "news"})
        )
        sleeper.start_autosync()
        awake = box.client(MAGENTA, autosync=True)
        report = box.join(WAIT)
    slept, woke = batches(sleeper), batches(awake)
    assert len(woke) > SHORT_GAME["production_time"]  # a step every game second at least
    # Only news wakes it: never a game_state alone, but for the end of the game.
    assert all(methods != {"game_state"} for methods in slept[1:-1])
    assert len(slept) < len(woke) / 2
    assert report["agents"]["CYAN"]["skipped_steps"] == 0


def test_sleep_until_must_be_a_game_time_or_news() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        cyan.next_step()
        answer = cyan.call("sync", {"sleep_until": "later"})
        assert answer["error"]["code"] == msg.INVALID_PARAMS
        assert "sleep_until" in answer["error"]["message"]
        cyan.start_autosync()
        box.join(WAIT)
