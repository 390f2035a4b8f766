"""The `greedy` agent in whole games: what it builds and how it copes.

Games are played in full (a game takes a fraction of a second), against the
idle agent, against itself, under harsh chance settings, with fewer robots
and against robots of the other team parked on its machine sides; the
agents that misbehave are defined here. Rules sections refer to
`docs/rules.md`.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import pytest

from sim_ctrl.agents import make_agent
from sim_ctrl.agents.greedy import GreedyAgent
from sim_ctrl.agents.greedy_world import order_points
from sim_ctrl.protocol.tasks import Skill, Task, TaskAgent
from sim_ctrl.protocol.world import Order
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.machines import CapStation, RingStation
from sim_ctrl.sim.report import validate_report

SEEDS = range(1, 9)
HARSH = RulesConfig(
    prepare_loss_probability=0.5, grab_failure_probability=0.2, drop_probability=0.1
)
SCORED = ("in-window", "late")


def play(
    seed: int,
    cyan: Any,
    magenta: Any,
    config: RulesConfig | None = None,
    robots: int = 3,
) -> dict[str, Any]:
    game = Game(
        seed,
        TeamSetup("cyan-team", cyan, robots=robots),
        TeamSetup("magenta-team", magenta) if magenta is not None else None,
        config,
    )
    report = game.play()
    validate_report(report)
    return report


@cache
def against_idle(seed: int) -> dict[str, Any]:
    return play(seed, make_agent("greedy"), make_agent("idle"))


@cache
def against_itself(seed: int) -> dict[str, Any]:
    return play(seed, make_agent("greedy"), make_agent("greedy"))


def scored(report: dict[str, Any], team: str = "CYAN") -> list[str]:
    """Complexities of the team's scored deliveries (in window or late)."""
    complexity = {order["id"]: order["complexity"] for order in report["orders"]}
    return [
        complexity[d["order"]]
        for d in report["deliveries"]
        if d["team"] == team and d["outcome"] in SCORED
    ]


def broken_reasons(report: dict[str, Any], prefix: str = "C-") -> list[str]:
    return [
        event.get("reason", "")
        for event in report["events"]
        if event["type"] == "machine_state"
        and event["state"] == "BROKEN"
        and event["machine"].startswith(prefix)
    ]


def assert_ok(report: dict[str, Any], *teams: str) -> None:
    for team in teams:
        agent = report["agents"][team]
        assert agent["status"] == "OK", agent
        assert agent["errors"] == 0, agent  # every request it sent was well formed


# ---- what it builds -----------------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS)
def test_greedy_scores_against_idle(seed: int) -> None:
    report = against_idle(seed)
    assert_ok(report, "CYAN")
    assert report["total-points"][0] > 0
    assert report["total-points"][1] == 0
    assert "C0" in scored(report)


def test_greedy_delivers_c1_to_c3_products_in_most_games() -> None:
    with_complex = [seed for seed in SEEDS if set(scored(against_idle(seed))) - {"C0"}]
    assert len(with_complex) >= 6, with_complex


def test_greedy_feeds_additional_bases_and_never_a_fourth() -> None:
    """+2 per base fed (rules §7.2); a 4th loaded base would break the RS (§3.7 item 7)."""
    for seed in SEEDS:
        report = against_idle(seed)
        bases = [p for p in report["points"] if p["reason"].startswith("Added additional base")]
        assert bases, seed
        assert not [r for r in broken_reasons(report) if "too many" in r], seed


def test_greedy_breaks_no_machine_without_chance_failures() -> None:
    for seed in (3, 4):
        report = play(seed, make_agent("greedy"), None, RulesConfig().deterministic())
        assert_ok(report, "CYAN")
        assert broken_reasons(report) == []
        assert set(scored(report)) - {"C0"}


# ---- its books match the simulator ----------------------------------------------------
class CheckedGreedy(GreedyAgent):
    """Greedy, checking its slide and cap bookkeeping against the simulated machines.

    The referee does not publish slide loads or buffered caps (rules §9.4), so
    the agent counts them; this test peeks at the simulator to hold it to
    that: never fewer bases counted than loaded (a 4th would break the RS),
    never more claimed as free than loaded (a ring would break it), and a
    cap counted exactly when one is buffered.
    """

    def __init__(self) -> None:
        super().__init__()
        self.game: Game | None = None
        self.problems: list[str] = []

    def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        out = super().step(now, messages)
        assert self.game is not None
        for name, machine in self.game.machines.items():
            if not name.startswith("C-") or machine.state == "BROKEN":
                continue
            if isinstance(machine, RingStation):
                if self.books.slide[name] < machine.loaded:
                    self.problems.append(f"{now}: {name} counted {self.books.slide[name]}")
                if self.books.available(name) > machine.loaded:
                    self.problems.append(f"{now}: {name} free {self.books.available(name)}")
            settled = machine.state not in ("PROCESSING", "DOWN")
            if isinstance(machine, CapStation) and settled:
                buffered = machine.buffered_cap is not None
                if self.books.cap[name] != buffered:
                    self.problems.append(f"{now}: {name} cap {self.books.cap[name]}")
        return out


@pytest.mark.parametrize("seed", [2, 5])
def test_greedy_books_match_the_machines(seed: int) -> None:
    agent = CheckedGreedy()
    game = Game(seed, TeamSetup("cyan-team", agent), TeamSetup("magenta-team", make_agent("idle")))
    agent.game = game
    report = game.play()
    assert_ok(report, "CYAN")
    assert agent.problems == []


def test_order_points_follow_table_1() -> None:
    """Seed Table 1 / rules §7.4: C0 30 in window, late 15; C3 with CC0+CC1+CC2 145."""
    cc = {"RING_BLUE": 0, "RING_GREEN": 1, "RING_ORANGE": 2, "RING_YELLOW": 0}

    def order(complexity: str, rings: tuple[str, ...]) -> Order:
        return Order(1, complexity, "BASE_RED", rings, "CAP_GREY", 1, 0, 0, 600, 700, 1)

    c0 = order("C0", ())
    assert order_points(c0, 650, cc) == 30
    assert order_points(c0, 703.5, cc) == 10 + 15  # 3 s late: 20 - 1.5 * 3 -> 15
    assert order_points(c0, 720, cc) == 10 + 5
    c3 = order("C3", ("RING_BLUE", "RING_GREEN", "RING_ORANGE"))
    assert order_points(c3, 700, cc) == 145
    assert order_points(order("C1", ("RING_GREEN",)), 650, cc) == 10 + 10 + 10 + 20


# ---- two greedy teams on one field ------------------------------------------------------
@pytest.mark.parametrize("seed", range(1, 11))
def test_greedy_against_itself_completes(seed: int) -> None:
    """Both teams share the field: sides hold one robot of either team at a time."""
    report = against_itself(seed)
    assert_ok(report, "CYAN", "MAGENTA")
    assert report["game-time-end"] in (900.0, 1200.0)
    assert min(report["total-points"]) > 0
    assert not [r for r in broken_reasons(report, "") if "too many" in r]


# ---- adversity ----------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_greedy_survives_lost_prepares_missed_grabs_and_drops(seed: int) -> None:
    report = play(seed, make_agent("greedy"), make_agent("idle"), HARSH)
    assert_ok(report, "CYAN")
    assert report["total-points"][0] > 0
    assert not [r for r in broken_reasons(report) if "too many" in r]


@pytest.mark.parametrize("robots", [1, 2])
def test_greedy_with_fewer_robots(robots: int) -> None:
    report = play(4, make_agent("greedy"), make_agent("idle"), robots=robots)
    assert_ok(report, "CYAN")
    assert scored(report)


class Blocker(TaskAgent):
    """Drives each robot onto one of the other team's machine sides and stays there."""

    name = "blocker"

    def __init__(self, sides: list[str]):
        super().__init__()
        self.sides = sides
        self.sent: set[str] = set()

    def next_task(self, robot: str) -> Task | None:
        number = int(robot.rsplit("R", 1)[1])
        if robot in self.sent or number > len(self.sides):
            return None
        self.sent.add(robot)
        return self._block(robot, self.sides[number - 1], 3.0 * number)

    def _block(self, robot: str, side: str, wait: float) -> Task:
        yield Skill(robot, f'drive_into_field{{team="MAGENTA", wait={wait}}}')
        yield Skill(robot, f'ppgoto{{place="{side}"}}')


def test_greedy_works_around_robots_of_the_other_team() -> None:
    """A side held by the other team makes a skill fail after 15 s: choose again."""
    report = play(2, make_agent("greedy"), Blocker(["C-RS1-I", "C-CS2-O"]))
    assert_ok(report, "CYAN")
    failures = [
        e
        for e in report["events"]
        if e["type"] == "skill" and e["status"] == "FAILED" and "occupied by M-" in e["message"]
    ]
    assert failures  # it did run into them
    assert len(scored(report)) >= 2
