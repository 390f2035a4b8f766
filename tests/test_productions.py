"""Whole productions played by a scripted robot, scored to the point.

Each test plays a real game: one cyan robot runs a script that builds the
product of an order step by step (docs/rules.md §4) and delivers it, and the
test asserts every point entry cyan got, with its reason and value, against
the scoring table of docs/rules.md and rules §7.4, with the decisions at the top of
`docs/rules.md`: every ring scores its own CC step (no
de-duplication), ring/pre-cap/cap points are paid with the delivery, an
additional base is +2 when it is fed, obstruction is −20 for the feeding team
and an intermediate product scores 0.

The games use `RulesConfig().deterministic()` (no lost prepares, no missed
grabs or drops) and fixed seeds; the parameters of a seed (orders, ring
colours per RS, ring requirements) are read from a game built but not
started, and the comments quote them. Seed 3: RS1 carries ORANGE (CC1) and
BLUE (CC0), RS2 GREEN (CC2) and YELLOW (CC0). Seed 1: RS1 carries GREEN (CC1)
and BLUE (CC0), RS2 YELLOW (CC2) and ORANGE (CC0).
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from scripted import Script, ScriptedAgent

from sim_ctrl.agents.idle import IdleAgent
from sim_ctrl.protocol.tasks import Skill, Task
from sim_ctrl.protocol.vocabulary import RingColor
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.orders import GameParameters
from sim_ctrl.sim.report import validate_report

CONFIG = RulesConfig().deterministic()
ROBOT = "C-R1"

# Points and reasons spelled out (docs/rules.md §6, rules §7.1, §7.12).
Entries = list[tuple[int, str]]


def base(rs: str) -> tuple[int, str]:
    return (2, f"Added additional base to {rs}")


def ring(cc: int, order: int) -> tuple[int, str]:
    return ({0: 5, 1: 10, 2: 20}[cc], f"Mounted CC{cc} ring of CC{cc} for order {order}")


def precap(complexity: str, order: int) -> tuple[int, str]:
    points = {"C1": 10, "C2": 30, "C3": 80}[complexity]
    return (points, f"Mounted last ring for complexity {complexity} order {order}")


def cap(order: int) -> tuple[int, str]:
    return (10, f"Mounted cap for order {order}")


def delivered(order: int, points: int = 20, suffix: str = "") -> tuple[int, str]:
    return (points, f"Delivered item for order {order}{suffix}")


# ---- helpers ----------------------------------------------------------------
def parameters(seed: int) -> GameParameters:
    """The game parameters: they depend only on the seed."""
    return Game(seed, TeamSetup("probe"), None, CONFIG).parameters


def cap_station(cap_color: str, config: RulesConfig = CONFIG) -> str:
    return "C-CS1" if cap_color == config.cs1_cap_color else "C-CS2"


def production(
    seed: int,
    order_id: int,
    *,
    gate: int | None = None,
    not_before: float | None = None,
) -> Script:
    """A script that builds order `order_id` of `seed` and delivers it.

    By default it delivers at the order's gate as soon as the window opens.
    """
    params = parameters(seed)
    order = params.order(order_id)
    rs_of = {color: f"C-{rs}" for rs, colors in params.rs_colors.items() for color in colors}
    rings = [
        (rs_of[color], str(color), params.ring_requirements[color]) for color in order.ring_colors
    ]
    cs = cap_station(str(order.cap_color))

    def script(agent: ScriptedAgent) -> Task:
        yield from agent.enter(ROBOT)
        yield from agent.build(ROBOT, str(order.base_color), rings, cs)
        yield from agent.deliver(
            ROBOT,
            order.delivery_gate if gate is None else gate,
            not_before=order.start if not_before is None else not_before,
        )

    return script


def play(
    seed: int,
    script: Script,
    config: RulesConfig = CONFIG,
    magenta: TeamSetup | None = None,
) -> tuple[Game, ScriptedAgent, dict]:
    agent = ScriptedAgent({1: script})
    game = Game(seed, TeamSetup("scripted", agent, robots=1), magenta, config)
    report = game.play()
    validate_report(report)
    return game, agent, report


def points_of(report: dict, team: str = "CYAN") -> Entries:
    return [(e["points"], e["reason"]) for e in report["points"] if e["team"] == team]


def only_delivery(report: dict) -> dict:
    assert len(report["deliveries"]) == 1, report["deliveries"]
    return report["deliveries"][0]


def delivered_counts(report: dict, order_id: int) -> list[int]:
    (order,) = (o for o in report["orders"] if o["id"] == order_id)
    return order["quantity-delivered"]


def test_seed_parameters_as_the_cases_assume() -> None:
    """The premises of the expected point lists below (rules §4.2, §4.3, §6.3)."""
    orange, blue, green, yellow = (
        RingColor.ORANGE,
        RingColor.BLUE,
        RingColor.GREEN,
        RingColor.YELLOW,
    )
    three = parameters(3)
    assert three.rs_colors == {"RS1": (orange, blue), "RS2": (green, yellow)}
    assert three.ring_requirements == {blue: 0, green: 2, orange: 1, yellow: 0}
    assert [three.order(i).ring_colors for i in (5, 6, 7)] == [
        (orange,),
        (orange, yellow),
        (orange, yellow, blue),
    ]
    one = parameters(1)
    assert one.rs_colors == {"RS1": (green, blue), "RS2": (yellow, orange)}
    assert one.ring_requirements == {blue: 0, green: 1, orange: 0, yellow: 2}
    assert [one.order(i).ring_colors for i in (6, 7)] == [(green, yellow), (yellow, blue, green)]


# ---- full productions in the window -------------------------------------------
PRODUCTIONS = [
    pytest.param(3, 1, [cap(1), delivered(1)], id="C0-order1-seed3"),
    pytest.param(
        3,
        5,
        # 2 (base) + 10 (CC1) + 10 (C1 pre-cap) + 10 (cap) + 20 (delivery) = 52
        [base("C-RS1"), ring(1, 5), precap("C1", 5), cap(5), delivered(5)],
        id="C1-order5-seed3-CC1",
    ),
    pytest.param(
        3,
        6,
        [base("C-RS1"), ring(1, 6), ring(0, 6), precap("C2", 6), cap(6), delivered(6)],
        id="C2-order6-seed3-CC1-CC0",
    ),
    pytest.param(
        1,
        6,
        [
            base("C-RS1"),
            base("C-RS2"),
            base("C-RS2"),
            ring(1, 6),
            ring(2, 6),
            precap("C2", 6),
            cap(6),
            delivered(6),
        ],
        id="C2-order6-seed1-CC1-CC2",
    ),
    pytest.param(
        3,
        7,
        # Two CC0 rings: each scores its 5 (no de-duplication, decisions; not §7.5).
        [base("C-RS1"), ring(1, 7), ring(0, 7), ring(0, 7), precap("C3", 7), cap(7), delivered(7)],
        id="C3-order7-seed3-CC1-CC0-CC0",
    ),
    pytest.param(
        1,
        7,
        [
            base("C-RS2"),
            base("C-RS2"),
            base("C-RS1"),
            ring(2, 7),
            ring(0, 7),
            ring(1, 7),
            precap("C3", 7),
            cap(7),
            delivered(7),
        ],
        id="C3-order7-seed1-CC2-CC0-CC1",
    ),
]


@pytest.mark.parametrize(("seed", "order_id", "expected"), PRODUCTIONS)
def test_production_in_window_scores_every_step(
    seed: int, order_id: int, expected: Entries
) -> None:
    game, agent, report = play(seed, production(seed, order_id))
    order = game.parameters.order(order_id)

    assert agent.failures == []
    assert points_of(report) == expected
    assert report["total-points"] == [sum(p for p, _ in expected), 0]
    delivery = only_delivery(report)
    assert delivery["outcome"] == "in-window"
    assert delivery["order"] == order_id
    assert order.start <= delivery["game-time"] <= order.end
    assert delivery["ring-colors"] == [str(c) for c in order.ring_colors]
    assert delivery["cap-color"] == str(order.cap_color)
    assert delivered_counts(report, order_id) == [1, 0]
    # Step points are paid with the delivery (docs/rules.md), bases when fed (§7.2).
    at_delivery = [e for e in report["points"] if not e["reason"].startswith("Added")]
    assert {round(e["game-time"], 3) for e in at_delivery} == {delivery["game-time"]}


# ---- late deliveries (docs/rules.md §6, rules §7.4) ----------------------------------
# Fixed durations put the delivery at an exact game time: the DS finishes
# align + put + DS processing = 4 + 5 + 30 s after the robot starts at the DS.
TIMED = dataclasses.replace(
    CONFIG, align_time=(4.0, 4.0), put_time=(5.0, 5.0), ds_processing_time=(30.0, 30.0)
)
TIMED_DELAY = 39.0


def delayed_points(lateness: float) -> int:
    """Seed Table 1: ⌊15 − ⌊T_d − T_e⌋·1.5 + 5⌋ up to 10 s late, then 5."""
    if lateness <= 0:
        return 20
    if lateness < 10:
        return math.floor(15 - math.floor(lateness) * 1.5 + 5)
    return 5


@pytest.mark.parametrize(
    ("lateness", "points", "outcome", "suffix"),
    [
        (0, 20, "in-window", ""),
        (1, 18, "late", " (late delivery grace time)"),
        (3, 15, "late", " (late delivery grace time)"),
        (9, 6, "late", " (late delivery grace time)"),
        (10, 5, "late", " (too late delivery)"),
        (25, 5, "late", " (too late delivery)"),
    ],
)
def test_late_delivery_keeps_step_points(
    lateness: int, points: int, outcome: str, suffix: str
) -> None:
    """Seed 3 order 5 (C1, window 593–689): delivered `lateness` s after the end."""
    assert delayed_points(lateness) == points
    end = parameters(3).order(5).end
    script = production(3, 5, not_before=end + lateness - TIMED_DELAY)
    _, agent, report = play(3, script, config=TIMED)

    assert agent.failures == []
    delivery = only_delivery(report)
    assert delivery["game-time"] == end + lateness
    assert delivery["outcome"] == outcome
    assert points_of(report) == [
        base("C-RS1"),
        ring(1, 5),
        precap("C1", 5),
        cap(5),
        delivered(5, points, suffix),
    ]
    assert delivered_counts(report, 5) == [1, 0]


# ---- other delivery outcomes (rules §7.6, §7.10) -------------------------------
def test_wrong_gate_scores_one_point() -> None:
    """Seed 3 order 1 (RED, CAP_BLACK, gate 3) is the only order of its kind:
    at gate 1 it is a wrong delivery, 1 point and no step points."""
    _, agent, report = play(3, production(3, 1, gate=1))
    assert agent.failures == []
    delivery = only_delivery(report)
    assert (delivery["outcome"], delivery["gate"], delivery["order"]) == ("wrong-gate", 1, 1)
    assert points_of(report) == [delivered(1, 1, " (wrong delivery gate)")]
    assert delivered_counts(report, 1) == [0, 0]


def test_more_than_requested_is_too_many() -> None:
    """Seed 3 order 1 asks for one; a second one scores 1 and still counts (§7.6)."""
    order = parameters(3).order(1)
    cs = cap_station(str(order.cap_color))

    def script(agent: ScriptedAgent) -> Task:
        yield from agent.enter(ROBOT)
        for spot in ("LEFT", "MIDDLE"):
            yield from agent.build(ROBOT, str(order.base_color), [], cs, spot)
            yield from agent.deliver(ROBOT, order.delivery_gate)

    _, agent, report = play(3, script)
    assert agent.failures == []
    assert [d["outcome"] for d in report["deliveries"]] == ["in-window", "too-many"]
    assert points_of(report) == [cap(1), delivered(1), delivered(1, 1, " (too many)")]
    assert delivered_counts(report, 1) == [2, 0]


def test_too_soon_is_a_zero_point_entry() -> None:
    """Seed 3 order 2 (RED, CAP_GREY, gate 2) is active from 269 s, window 394–529."""
    _, agent, report = play(3, production(3, 2, not_before=280))
    assert agent.failures == []
    delivery = only_delivery(report)
    assert delivery["outcome"] == "too-soon"
    assert 269 <= delivery["game-time"] < 394
    assert points_of(report) == [delivered(2, 0, " (too soon, before time window)")]
    assert delivered_counts(report, 2) == [0, 0]


def test_intermediate_product_scores_zero() -> None:
    """A bare base into the DS is a false delivery (docs/rules.md §6): one 0 entry."""

    def script(agent: ScriptedAgent) -> Task:
        yield from agent.enter(ROBOT)
        yield from agent.fetch_base(ROBOT, "BASE_RED")
        yield from agent.deliver(ROBOT, 3)

    _, agent, report = play(3, script)
    assert agent.failures == []
    delivery = only_delivery(report)
    assert (delivery["outcome"], delivery["order"], delivery["cap-color"]) == (
        "intermediate",
        None,
        None,
    )
    assert points_of(report) == [(0, "False delivery: intermediate product")]
    assert all(o["quantity-delivered"] == [0, 0] for o in report["orders"])


def test_product_no_order_asks_for_scores_nothing() -> None:
    """Seed 3 has no SILVER base with a grey cap: rules §7.10 rule 6, no entry."""
    params = parameters(3)
    assert not any(
        str(o.base_color) == "BASE_SILVER" and str(o.cap_color) == "CAP_GREY" for o in params.orders
    )

    def script(agent: ScriptedAgent) -> Task:
        yield from agent.enter(ROBOT)
        yield from agent.build(ROBOT, "BASE_SILVER", [], cap_station("CAP_GREY"))
        yield from agent.deliver(ROBOT, 1)

    _, agent, report = play(3, script)
    assert agent.failures == []
    assert only_delivery(report)["outcome"] == "invalid"
    assert points_of(report) == []


# ---- obstruction (docs/rules.md §6; decision 2026-12-14: refused, −20 for the team that tried)
def test_a_feed_into_the_opponents_slide_is_refused_and_costs_the_obstruction() -> None:
    """A cyan base for M-RS1's slide: refused at once, −20 for cyan, no +2 for magenta."""

    def script(agent: ScriptedAgent) -> Task:
        yield from agent.enter(ROBOT)
        yield from agent.fetch_base(ROBOT)
        yield from agent.to_slide(ROBOT, "M-RS1")

    _, agent, report = play(3, script, magenta=TeamSetup("idle", IdleAgent(), robots=1))
    assert agent.failures == [
        'C-R1: bring_product_to{place="M-RS1", side="input", slide=true}: M-RS1 belongs to '
        "the other team: its machines are off limits (obstruction penalty)"
    ]
    assert points_of(report) == [(-20, "Obstruction: tried to put into opponent machine M-RS1")]
    assert points_of(report, "MAGENTA") == []
    assert not [e for e in report["events"] if e["type"] == "workpiece_fed"]


def test_a_put_onto_the_opponents_input_is_refused_and_breaks_nothing() -> None:
    """A cyan base for M-CS1's input: refused, −20 for cyan; M-CS1 stays IDLE.

    Each phase total is clipped at 0 for the game score (§1.6), so −20 : 0 is a tie
    and the game goes to overtime (§1.5).
    """

    def script(agent: ScriptedAgent) -> Task:
        yield from agent.enter(ROBOT)
        yield from agent.fetch_base(ROBOT)
        yield Skill(ROBOT, 'bring_product_to{place="M-CS1", side="input"}')

    _, agent, report = play(3, script, magenta=TeamSetup("idle", IdleAgent(), robots=1))
    assert len(agent.failures) == 1 and "off limits" in agent.failures[0]
    assert points_of(report) == [(-20, "Obstruction: tried to put into opponent machine M-CS1")]
    assert points_of(report, "MAGENTA") == []
    assert report["total-points"] == [-20, 0]
    assert report["game-points"] == [0, 0]
    assert report["overtime"] is True
    assert not [
        e
        for e in report["events"]
        if e["type"] == "machine_state" and e["machine"] == "M-CS1" and e["state"] == "BROKEN"
    ]
    (refusal,) = [e for e in report["events"] if e["type"] == "off_limits"]
    assert (refusal["robot"], refusal["place"]) == ("C-R1", "M-CS1")
