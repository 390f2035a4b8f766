"""Golden tests of the machine state machines (rules §3–§5, §7.2, docs/rules.md).

Each test builds a real `Game` without agents, starts production and drives
the machines directly, as the referee and the robots would: `prepare` (after
the referee's ownership and loss checks), `feed_input`, `feed_slide`,
`take_output` and `take_from_shelf`. Durations are fixed, so every state
change is asserted at its exact game time from the `machine_state` events.
Planned down periods are cleared before `start()` (except in the test of the
real schedule); DOWN is driven with `go_down`/`come_up` at chosen times.
"""

from __future__ import annotations

from typing import Any

import pytest

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.vocabulary import (
    BaseColor,
    CapColor,
    MachineSide,
    MachineState,
    RingColor,
    ShelfSpot,
    Team,
)
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.machines import CapStation, Machine, RingStation
from sim_ctrl.sim.workpieces import Workpiece

S = MachineState
OUTPUT, INPUT = MachineSide.OUTPUT, MachineSide.INPUT
SEED = 1
BS_TIME, RS_TIME, CS_TIME, DS_TIME = 4.0, 50.0, 20.0, 30.0
TRANSFER = 1.0  # RulesConfig.output_transfer_time
WAIT_IDLE = 5.0  # rules §3.3 step 7
BROKEN_TIME = 30.0  # rules §3.6
CONFIG = RulesConfig(
    bs_dispense_time=(BS_TIME, BS_TIME),
    rs_processing_time=(RS_TIME, RS_TIME),
    cs_processing_time=(CS_TIME, CS_TIME),
    ds_processing_time=(DS_TIME, DS_TIME),
).deterministic()

RETRIEVE = {"operation": "RETRIEVE_CAP"}
MOUNT = {"operation": "MOUNT_CAP"}
BS_RED_OUT = {"side": "OUTPUT", "color": "BASE_RED"}


# ---- harness --------------------------------------------------------------
@pytest.fixture
def game() -> Game:
    """A started two-team game without agents and without planned down periods."""
    g = Game(SEED, TeamSetup("cyan", None), TeamSetup("magenta", None), CONFIG)
    g.parameters.down_periods.clear()
    g.start()
    return g


def trace(game: Game, name: str) -> list[tuple[float, str]]:
    """Every state `name` entered, as (game time, state)."""
    return [
        (e["t"], e["state"])
        for e in game.events
        if e["type"] == "machine_state" and e["machine"] == name
    ]


def reasons(game: Game, name: str) -> list[str]:
    return [
        e.get("reason", "")
        for e in game.events
        if e["type"] == "machine_state" and e["machine"] == name
    ]


def lost(game: Game) -> list[tuple[float, int]]:
    """Workpieces reported lost, as (game time, workpiece id)."""
    return [(e["t"], e["workpiece"]) for e in game.events if e["type"] == "workpiece_lost"]


def points(game: Game, team: Team = Team.CYAN) -> list[tuple[float, int, str]]:
    return [(e.game_time, e.points, e.reason) for e in game.scoreboard.entries if e.team is team]


def base(game: Game, color: BaseColor = BaseColor.RED) -> Workpiece:
    return game.workpieces.make(color, "test")


def at(game: Game, t: float, action: Any, *args: Any) -> None:
    game.engine.schedule_at(t, action, *args)


def run(game: Game, t: float) -> None:
    game.engine.run_until(t)


def ring_station(game: Game, needs: int, team: Team = Team.CYAN) -> tuple[RingStation, RingColor]:
    """The team's RS carrying the colour that needs `needs` additional bases, and that colour."""
    for suffix in ("RS1", "RS2"):
        rs = game.machines[f"{team.prefix}-{suffix}"]
        assert isinstance(rs, RingStation)
        for color in rs.colors:
            if rs.requirements[color] == needs:
                return rs, color
    raise AssertionError(f"no ring colour needs {needs} bases")


def cap_station(game: Game, name: str = "C-CS1") -> CapStation:
    cs = game.machines[name]
    assert isinstance(cs, CapStation)
    return cs


def load(rs: RingStation, game: Game, n: int) -> None:
    for _ in range(n):
        rs.feed_slide(base(game))


def buffer_cap(game: Game, cs: CapStation) -> Workpiece:
    """Run a whole RETRIEVE_CAP from now; return the cap-less carrier (machine IDLE)."""
    t0 = game.now
    carrier = cs.take_from_shelf(ShelfSpot.LEFT)
    assert carrier is not None
    assert cs.prepare(RETRIEVE) == "accepted"
    cs.feed_input(carrier)
    run(game, t0 + CS_TIME + TRANSFER)
    taken = cs.take_output(OUTPUT)
    run(game, t0 + CS_TIME + TRANSFER + WAIT_IDLE)
    assert cs.state is S.IDLE and cs.buffered_cap is not None
    return taken


def ready_at_output(game: Game, machine: Machine) -> float:
    """Bring `machine` (BS, RS with a CC0 colour or CS RETRIEVE_CAP) to READY-AT-OUTPUT.

    Returns the game time it got there; the machine is prepared at `game.now`.
    """
    t0 = game.now
    if machine.name.endswith("BS"):
        machine.prepare(BS_RED_OUT)
        duration = BS_TIME
    elif isinstance(machine, RingStation):
        cc0 = next(c for c in machine.colors if machine.requirements[c] == 0)
        machine.prepare({"ring_color": str(cc0)})
        machine.feed_input(base(game))
        duration = RS_TIME
    else:
        assert isinstance(machine, CapStation)
        carrier = machine.take_from_shelf(ShelfSpot.RIGHT)
        assert carrier is not None
        machine.prepare(RETRIEVE)
        machine.feed_input(carrier)
        duration = CS_TIME
    run(game, t0 + duration + TRANSFER)
    assert machine.state is S.READY_AT_OUTPUT
    return t0 + duration + TRANSFER


# ---- §3.7 item 1: a prepare without the type's instruction ------------------
@pytest.mark.parametrize(
    ("name", "params"),
    [
        ("C-BS", {}),
        ("C-BS", {"gate": 1}),
        ("C-BS", {"side": "OUTPUT"}),
        ("C-DS", {}),
        ("C-DS", {"operation": "MOUNT_CAP"}),
        ("C-RS1", {}),
        ("C-RS1", {"side": "INPUT", "color": "BASE_RED"}),
        ("C-CS1", {}),
        ("C-CS2", {"ring_color": "RING_BLUE"}),
    ],
)
def test_prepare_without_instruction_breaks(game: Game, name: str, params: dict[str, Any]) -> None:
    """Rules §3.7 item 1, §3.2.5: no instruction for the machine's type → BROKEN."""
    run(game, 10.0)
    machine = game.machines[name]
    outcome = machine.prepare(params)
    assert outcome.startswith("broken: ")
    assert "without data" in machine.broken_reason
    assert trace(game, name) == [(10.0, S.BROKEN)]


# ---- §3.7 item 2: RS colour it does not carry -------------------------------
def test_rs_prepare_with_foreign_colour_breaks(game: Game) -> None:
    """Rules §3.7 item 2, §3.2.5: an RS prepared for a colour of the other RS breaks."""
    rs1, rs2 = game.machines["C-RS1"], game.machines["C-RS2"]
    assert isinstance(rs1, RingStation) and isinstance(rs2, RingStation)
    foreign = rs2.colors[0]
    assert foreign not in rs1.colors
    assert rs1.prepare({"ring_color": str(foreign)}).startswith("broken: ")
    assert rs1.state is S.BROKEN
    assert "invalid ring color" in rs1.broken_reason
    # both of its own colours are accepted (by C-RS2 and by its namesake M-RS2)
    for name, color in zip(("C-RS2", "M-RS2"), rs2.colors, strict=True):
        rs = game.machines[name]
        assert isinstance(rs, RingStation)
        assert rs.prepare({"ring_color": str(color)}) == "accepted"
        assert rs.state is S.PREPARED and rs.ring_color is color


# ---- §3.7 item 3: CS operation against the buffered cap ---------------------
def test_cs_mount_without_cap_breaks(game: Game) -> None:
    """Rules §3.7 item 3, §3.2.5: MOUNT_CAP with no cap buffered → BROKEN."""
    cs = cap_station(game)
    assert cs.buffered_cap is None
    assert cs.prepare(MOUNT).startswith("broken: ")
    assert cs.state is S.BROKEN
    assert "cannot mount without cap" in cs.broken_reason


def test_cs_retrieve_while_holding_breaks(game: Game) -> None:
    """Rules §3.7 item 3, §3.2.5: RETRIEVE_CAP while a cap is buffered → BROKEN."""
    cs = cap_station(game)
    buffer_cap(game, cs)
    t = game.now
    assert cs.prepare(RETRIEVE).startswith("broken: ")
    assert cs.state is S.BROKEN
    assert "already holding" in cs.broken_reason
    assert trace(game, cs.name)[-1] == (t, S.BROKEN)


# ---- §3.7 item 4: a workpiece at the input of an unprepared machine -----------
@pytest.mark.parametrize("name", ["C-BS", "C-DS", "C-RS1", "C-RS2", "C-CS1", "C-CS2"])
def test_input_while_idle_breaks(game: Game, name: str) -> None:
    """Rules §3.7 item 4: a workpiece at the input of an IDLE machine breaks it.

    For the DS this is the refbox behaviour, not the rulebook's (§12): a DS fed
    without a prepare breaks and registers no delivery.
    """
    run(game, 7.0)
    machine = game.machines[name]
    piece = base(game)
    machine.feed_input(piece)
    assert trace(game, name) == [(7.0, S.BROKEN)]
    assert "IDLE" in machine.broken_reason
    assert lost(game) == [(7.0, piece.id)]
    assert piece.where == "lost"
    assert game.deliveries == []


@pytest.mark.parametrize("name", ["C-BS", "C-RS1", "C-CS1"])
def test_input_while_processed_breaks(game: Game, name: str) -> None:
    """Rules §3.7 item 4: input while PROCESSED (the output transfer) → BROKEN; both lost."""
    machine = game.machines[name]
    t0 = 10.0
    run(game, t0)
    if name == "C-BS":
        machine.prepare(BS_RED_OUT)
        processed = t0 + BS_TIME
    elif isinstance(machine, RingStation):
        cc0 = next(c for c in machine.colors if machine.requirements[c] == 0)
        machine.prepare({"ring_color": str(cc0)})
        machine.feed_input(base(game))
        processed = t0 + RS_TIME
    else:
        assert isinstance(machine, CapStation)
        machine.prepare(RETRIEVE)
        carrier = machine.take_from_shelf(ShelfSpot.LEFT)
        assert carrier is not None
        machine.feed_input(carrier)
        processed = t0 + CS_TIME
    run(game, processed + TRANSFER / 2)
    assert machine.state is S.PROCESSED
    inside = machine.inside
    assert inside is not None
    piece = base(game)
    machine.feed_input(piece)
    assert trace(game, name)[-2:] == [(processed, S.PROCESSED), (processed + 0.5, S.BROKEN)]
    assert "PROCESSED" in machine.broken_reason
    assert sorted(lost(game)) == sorted([(processed + 0.5, inside.id), (processed + 0.5, piece.id)])
    run(game, processed + 0.5 + BROKEN_TIME)
    assert machine.state is S.IDLE
    assert machine.piece_at(OUTPUT) is None  # the transfer never completed


@pytest.mark.parametrize("name", ["C-BS", "C-RS1", "C-CS1"])
def test_input_while_ready_at_output_breaks(game: Game, name: str) -> None:
    """Rules §3.7 item 4: input while READY-AT-OUTPUT → BROKEN; product and piece lost."""
    machine = game.machines[name]
    ready = ready_at_output(game, machine)
    product = machine.piece_at(OUTPUT)
    assert product is not None
    run(game, ready + 2.0)
    piece = base(game)
    machine.feed_input(piece)
    assert trace(game, name)[-2:] == [(ready, S.READY_AT_OUTPUT), (ready + 2.0, S.BROKEN)]
    assert "READY-AT-OUTPUT" in machine.broken_reason
    assert sorted(lost(game)) == sorted([(ready + 2.0, product.id), (ready + 2.0, piece.id)])
    assert machine.piece_at(OUTPUT) is None


@pytest.mark.parametrize("name", ["C-BS", "C-RS1", "C-CS1"])
def test_input_while_wait_idle_breaks(game: Game, name: str) -> None:
    """Rules §3.7 item 4: input while WAIT-IDLE → BROKEN; the taken product survives."""
    machine = game.machines[name]
    ready = ready_at_output(game, machine)
    product = machine.take_output(OUTPUT)
    run(game, ready + 3.0)
    assert machine.state is S.WAIT_IDLE
    piece = base(game)
    machine.feed_input(piece)
    assert trace(game, name)[-3:] == [
        (ready, S.READY_AT_OUTPUT),
        (ready, S.WAIT_IDLE),
        (ready + 3.0, S.BROKEN),
    ]
    assert "WAIT-IDLE" in machine.broken_reason
    assert lost(game) == [(ready + 3.0, piece.id)]
    assert product.where != "lost"
    run(game, ready + 3.0 + BROKEN_TIME)
    assert machine.state is S.IDLE  # the WAIT-IDLE timer did not survive the break


@pytest.mark.parametrize("name", ["C-BS", "C-RS1", "C-CS1"])
def test_input_while_processing_is_lost_without_breaking(game: Game, name: str) -> None:
    """Rules §3.7 item 4 exempts PROCESSING: the referee removes the piece, nothing breaks."""
    machine = game.machines[name]
    run(game, 10.0)
    if name == "C-BS":
        machine.prepare(BS_RED_OUT)
        done = 10.0 + BS_TIME
    elif isinstance(machine, RingStation):
        cc0 = next(c for c in machine.colors if machine.requirements[c] == 0)
        machine.prepare({"ring_color": str(cc0)})
        machine.feed_input(base(game))
        done = 10.0 + RS_TIME
    else:
        assert isinstance(machine, CapStation)
        machine.prepare(RETRIEVE)
        carrier = machine.take_from_shelf(ShelfSpot.LEFT)
        assert carrier is not None
        machine.feed_input(carrier)
        done = 10.0 + CS_TIME
    run(game, 12.0)
    piece = base(game)
    machine.feed_input(piece)
    assert machine.state is S.PROCESSING
    assert lost(game) == [(12.0, piece.id)]
    run(game, done + TRANSFER)
    assert machine.state is S.READY_AT_OUTPUT


# ---- §3.7 item 5: RS with too few loaded bases ------------------------------
@pytest.mark.parametrize("needs", [1, 2])
def test_rs_input_with_too_few_bases_breaks(game: Game, needs: int) -> None:
    """Rules §3.7 item 5, §3.3 step 3: the requirement is checked when the piece enters."""
    rs, color = ring_station(game, needs)
    load(rs, game, needs - 1)
    assert rs.prepare({"ring_color": str(color)}) == "accepted"  # not checked at prepare
    run(game, 5.0)
    piece = base(game)
    rs.feed_input(piece)
    assert trace(game, rs.name) == [(0.0, S.PREPARED), (5.0, S.BROKEN)]
    assert rs.broken_reason == f"insufficient bases ({needs - 1} < {needs})"
    assert lost(game) == [(5.0, piece.id)]
    run(game, 5.0 + BROKEN_TIME)
    assert rs.state is S.IDLE and rs.loaded == 0  # the loaded base was voided


# ---- §3.7 item 6: CS MOUNT_CAP processing without a cap (safety duplicate) ----
def test_cs_mount_processing_without_cap_breaks(game: Game) -> None:
    """Rules §3.7 item 6: the redundant check when a MOUNT_CAP piece enters.

    Not reachable through prepares and inputs (a buffered cap is only lost by
    breaking, which also clears the preparation), so the cap is removed by hand.
    """
    cs = cap_station(game)
    buffer_cap(game, cs)
    t = game.now
    assert cs.prepare(MOUNT) == "accepted"
    cs.buffered_cap = None
    piece = base(game)
    cs.feed_input(piece)
    assert trace(game, cs.name)[-2:] == [(t, S.PREPARED), (t, S.BROKEN)]
    assert cs.broken_reason == "cannot mount without cap"
    assert lost(game)[-1] == (t, piece.id)


# ---- §3.7 item 7, §4.5, §7.2: additional bases ------------------------------
def test_fourth_loaded_base_breaks_and_earns_nothing(game: Game) -> None:
    """Rules §3.7 item 7, §7.2: +2 for each of the first three, the 4th breaks and pays 0."""
    rs, _ = ring_station(game, 2)
    for t in (1.0, 2.0, 3.0, 4.0):
        run(game, t)
        rs.feed_slide(base(game))
    reason = f"Added additional base to {rs.name}"
    assert points(game) == [(1.0, 2, reason), (2.0, 2, reason), (3.0, 2, reason)]
    assert trace(game, rs.name) == [(4.0, S.BROKEN)]
    assert rs.broken_reason == "too many additional bases loaded (4)"
    run(game, 4.0 + BROKEN_TIME)
    assert rs.state is S.IDLE
    assert rs.loaded == 0 and rs.bases_used == rs.bases_added == 4


def test_bases_fed_while_broken_do_not_break_again(game: Game) -> None:
    """Rules §3.7 item 7 (not in BROKEN), §7.2 (points in any state while loaded <= 3)."""
    rs, _ = ring_station(game, 2)
    rs.prepare({})  # BROKEN at 0
    run(game, 10.0)
    load(rs, game, 5)
    assert rs.state is S.BROKEN and rs.loaded == 5
    assert [p for _, p, _ in points(game)] == [2, 2, 2]
    run(game, BROKEN_TIME - 0.001)
    assert rs.state is S.BROKEN
    run(game, BROKEN_TIME)  # recovery still 30 s after the break, not restarted
    assert trace(game, rs.name) == [(0.0, S.BROKEN), (BROKEN_TIME, S.IDLE)]
    assert rs.loaded == 0
    rs.feed_slide(base(game))
    assert rs.loaded == 1 and points(game)[-1] == (BROKEN_TIME, 2, points(game)[0][2])


def test_bases_fed_while_down_break_when_coming_up(game: Game) -> None:
    """Rules §3.7 item 7, §3.9: no break while DOWN; more than 3 loaded breaks on coming up."""
    rs, _ = ring_station(game, 2)
    at(game, 10.0, rs.go_down)
    at(game, 50.0, rs.come_up)
    run(game, 20.0)
    load(rs, game, 4)
    assert rs.state is S.DOWN and rs.loaded == 4
    assert [p for _, p, _ in points(game)] == [2, 2, 2]
    run(game, 50.0)
    assert trace(game, rs.name) == [(10.0, S.DOWN), (50.0, S.IDLE), (50.0, S.BROKEN)]
    run(game, 50.0 + BROKEN_TIME)
    assert rs.state is S.IDLE and rs.loaded == 0


def test_three_bases_loaded_while_down_do_not_break(game: Game) -> None:
    """Rules §4.5: the slide holds 3; exactly 3 loaded is fine after DOWN."""
    rs, _ = ring_station(game, 2)
    at(game, 10.0, rs.go_down)
    at(game, 50.0, rs.come_up)
    run(game, 20.0)
    load(rs, game, 3)
    run(game, 50.0)
    assert trace(game, rs.name) == [(10.0, S.DOWN), (50.0, S.IDLE)]
    assert rs.loaded == 3


@pytest.mark.parametrize("state", [S.IDLE, S.PREPARED, S.PROCESSING, S.BROKEN, S.DOWN])
def test_additional_base_points_in_any_state(game: Game, state: MachineState) -> None:
    """Rules §7.2, §4.5: +2 to the RS owner per base while loaded <= 3, in any state."""
    rs, color = ring_station(game, 0, Team.MAGENTA)
    if state is S.PREPARED:
        rs.prepare({"ring_color": str(color)})
    elif state is S.PROCESSING:
        rs.prepare({"ring_color": str(color)})
        rs.feed_input(base(game))
    elif state is S.BROKEN:
        rs.prepare({})
    elif state is S.DOWN:
        rs.go_down()
    run(game, 3.0)
    assert rs.state is state
    load(rs, game, 4)
    reason = f"Added additional base to {rs.name}"
    assert points(game, Team.MAGENTA) == [(3.0, 2, reason)] * 3
    assert points(game, Team.CYAN) == []
    assert rs.bases_added == 4


def test_additional_base_after_a_mount_counts_loaded_only(game: Game) -> None:
    """Rules §4.4, §7.2: used bases leave the slide, so later bases pay again up to 3 loaded."""
    rs, color = ring_station(game, 2)
    load(rs, game, 3)
    rs.prepare({"ring_color": str(color)})
    rs.feed_input(base(game))
    run(game, RS_TIME + TRANSFER)
    assert rs.loaded == 1
    load(rs, game, 3)  # loaded 2, 3, then the 4th breaks
    assert [p for _, p, _ in points(game)] == [2] * 5
    assert rs.state is S.BROKEN


# ---- §3.8: BROKEN behaviour ---------------------------------------------------
def test_broken_lasts_exactly_30_s(game: Game) -> None:
    """Rules §3.8, §3.6: BROKEN for 30 s (measured from the break), then IDLE."""
    run(game, 12.5)
    bs = game.machines["C-BS"]
    bs.prepare({})
    run(game, 12.5 + BROKEN_TIME - 0.001)
    assert bs.state is S.BROKEN
    run(game, 12.5 + BROKEN_TIME)
    assert trace(game, "C-BS") == [(12.5, S.BROKEN), (42.5, S.IDLE)]
    assert reasons(game, "C-BS")[-1] == "recovered"
    assert bs.broken_reason == ""


def test_broken_voids_loaded_bases(game: Game) -> None:
    """Rules §3.8: on recovery bases_used := bases_added; no points are taken back (§7.2)."""
    rs, _ = ring_station(game, 2)
    load(rs, game, 2)
    rs.feed_input(base(game))  # IDLE → BROKEN
    assert rs.loaded == 2  # voided on recovery, not on entry
    run(game, BROKEN_TIME)
    assert rs.state is S.IDLE
    assert rs.bases_used == rs.bases_added == 2 and rs.loaded == 0
    assert sum(p for _, p, _ in points(game)) == 4


def test_broken_loses_buffered_cap(game: Game) -> None:
    """Rules §3.8, §5.1: the buffered cap is lost on recovery; MOUNT_CAP then breaks."""
    cs = cap_station(game)
    buffer_cap(game, cs)
    t = game.now
    cs.feed_input(base(game))  # IDLE → BROKEN
    run(game, t + BROKEN_TIME)
    assert cs.state is S.IDLE and cs.buffered_cap is None
    assert cs.prepare(MOUNT).startswith("broken: ")
    run(game, t + 2 * BROKEN_TIME)
    assert cs.prepare(RETRIEVE) == "accepted"  # and a new cap may be retrieved


def test_broken_loses_the_workpiece_inside(game: Game) -> None:
    """Rules §3.8 ([RB]: the referee removes it): the piece being processed is lost."""
    rs, color = ring_station(game, 0)
    rs.prepare({"ring_color": str(color)})
    piece = base(game)
    rs.feed_input(piece)
    run(game, 10.0)
    load(rs, game, 4)  # the 4th base breaks it during PROCESSING
    assert rs.state is S.BROKEN
    assert lost(game) == [(10.0, piece.id)]
    assert piece.where == "lost" and piece.rings == []
    assert rs.inside is None
    run(game, 100.0)  # the paused processing never finishes
    assert trace(game, rs.name) == [
        (0.0, S.PREPARED),
        (0.0, S.PROCESSING),
        (10.0, S.BROKEN),
        (40.0, S.IDLE),
    ]


def test_broken_ignores_prepares_and_inputs(game: Game) -> None:
    """Rules §3.8: prepares and inputs are ignored while BROKEN; the 30 s are not restarted."""
    cs = cap_station(game)
    cs.prepare({})
    run(game, 10.0)
    assert cs.prepare(RETRIEVE).startswith("ignored: ")
    assert cs.prepare({}).startswith("ignored: ")
    assert cs.operation is None
    piece = base(game)
    cs.feed_input(piece)
    assert lost(game) == [(10.0, piece.id)]
    run(game, BROKEN_TIME)
    assert trace(game, cs.name) == [(0.0, S.BROKEN), (BROKEN_TIME, S.IDLE)]


# ---- §3.2.4: prepare on a busy machine ------------------------------------------
def test_prepare_on_non_idle_machine_is_ignored(game: Game) -> None:
    """Rules §3.2.4 (and the decisions): a prepare on a non-IDLE machine changes nothing."""
    rs, color = ring_station(game, 0)
    other = next(c for c in rs.colors if c is not color)
    foreign = next(c for c in RingColor if c not in rs.colors)
    rs.prepare({"ring_color": str(color)})
    for params in ({"ring_color": str(other)}, {"ring_color": str(foreign)}, {}):
        assert rs.prepare(params) == f"ignored: {rs.name} is PREPARED"
    assert rs.state is S.PREPARED and rs.ring_color is color
    rs.feed_input(base(game))
    assert rs.prepare({}).startswith("ignored: ")
    run(game, RS_TIME + TRANSFER / 2)
    assert rs.state is S.PROCESSED and rs.prepare({}).startswith("ignored: ")
    run(game, RS_TIME + TRANSFER)
    assert rs.prepare({}).startswith("ignored: ")
    rs.take_output(OUTPUT)
    assert rs.prepare({}).startswith("ignored: ")
    assert [s for _, s in trace(game, rs.name)] == [
        S.PREPARED,
        S.PROCESSING,
        S.PROCESSED,
        S.READY_AT_OUTPUT,
        S.WAIT_IDLE,
    ]
    bs = game.machines["C-BS"]
    bs.prepare(BS_RED_OUT)
    assert bs.prepare({"side": "INPUT", "color": "BASE_BLACK"}).startswith("ignored: ")
    run(game, game.now + BS_TIME + TRANSFER)
    out = bs.piece_at(OUTPUT)
    assert out is not None and out.base_color is BaseColor.RED


# ---- §3.3: happy paths -------------------------------------------------------------
def test_bs_dispenses_on_the_output_side(game: Game) -> None:
    """Rules §3.3 BS variant, steps 5–7: PROCESSING at once, PROCESSED, READY, WAIT-IDLE, IDLE."""
    bs = game.machines["C-BS"]
    run(game, 10.0)
    assert bs.prepare({"side": "OUTPUT", "color": "BASE_SILVER"}) == "accepted"
    assert bs.state is S.PROCESSING
    assert bs.piece_at(OUTPUT) is None
    run(game, 10.0 + BS_TIME + TRANSFER)
    piece = bs.piece_at(OUTPUT)
    assert piece is not None and bs.piece_at(INPUT) is None
    assert piece.base_color is BaseColor.SILVER and piece.rings == [] and piece.cap is None
    assert piece.where == "C-BS:output"
    run(game, 100.0)  # no limit on the time at the output (§3.3 step 5)
    assert bs.state is S.READY_AT_OUTPUT
    assert bs.take_output(OUTPUT) is piece
    run(game, 100.0 + WAIT_IDLE - 0.001)
    assert bs.state is S.WAIT_IDLE
    run(game, 100.0 + WAIT_IDLE)
    assert trace(game, "C-BS") == [
        (10.0, S.PROCESSING),
        (14.0, S.PROCESSED),
        (15.0, S.READY_AT_OUTPUT),
        (100.0, S.WAIT_IDLE),
        (105.0, S.IDLE),
    ]
    with pytest.raises(ValueError, match="no workpiece"):
        bs.take_output(OUTPUT)


def test_bs_dispenses_on_the_input_side(game: Game) -> None:
    """Rules §3.2.1, §3.3 BS variant: the base appears on the prepared side (INPUT)."""
    bs = game.machines["M-BS"]
    bs.prepare({"side": "INPUT", "color": "BASE_BLACK"})
    run(game, BS_TIME + TRANSFER)
    piece = bs.piece_at(INPUT)
    assert piece is not None and bs.piece_at(OUTPUT) is None
    assert piece.base_color is BaseColor.BLACK and piece.where == "M-BS:input"
    with pytest.raises(ValueError):
        bs.take_output(OUTPUT)
    assert bs.take_output(INPUT) is piece
    run(game, BS_TIME + TRANSFER + WAIT_IDLE)
    assert trace(game, "M-BS")[-2:] == [(5.0, S.WAIT_IDLE), (10.0, S.IDLE)]


@pytest.mark.parametrize("needs", [0, 1, 2])
def test_rs_mounts_the_ring_and_uses_bases(game: Game, needs: int) -> None:
    """Rules §3.3 steps 1–7, §4.4: the ring is mounted, its bases used, surplus stays."""
    rs, color = ring_station(game, needs)
    load(rs, game, 3)
    run(game, 20.0)
    assert rs.prepare({"ring_color": str(color)}) == "accepted"
    run(game, 500.0)  # no prepare timeout (§3.3 step 1)
    assert rs.state is S.PREPARED
    piece = base(game, BaseColor.BLACK)
    rs.feed_input(piece)
    run(game, 500.0 + RS_TIME - 0.001)
    assert rs.state is S.PROCESSING and piece.rings == [] and rs.loaded == 3
    run(game, 500.0 + RS_TIME + TRANSFER)
    assert piece.rings == [color]
    assert rs.bases_used == needs and rs.loaded == 3 - needs
    assert rs.piece_at(OUTPUT) is piece and piece.where == f"{rs.name}:output"
    rs.take_output(OUTPUT)
    run(game, 600.0)
    assert trace(game, rs.name) == [
        (20.0, S.PREPARED),
        (500.0, S.PROCESSING),
        (550.0, S.PROCESSED),
        (551.0, S.READY_AT_OUTPUT),
        (551.0, S.WAIT_IDLE),
        (556.0, S.IDLE),
    ]
    assert rs.ring_color is None


def test_rs_stacks_rings_in_order(game: Game) -> None:
    """Rules §6.3 f: rings are mounted bottom to top in the order of the mounts."""
    rs1, rs2 = game.machines["C-RS1"], game.machines["C-RS2"]
    assert isinstance(rs1, RingStation) and isinstance(rs2, RingStation)
    cc0_1 = next(c for c in rs1.colors if rs1.requirements[c] == 0)
    cc0_2 = next(c for c in rs2.colors if rs2.requirements[c] == 0)
    piece = base(game)
    rs1.prepare({"ring_color": str(cc0_1)})
    rs1.feed_input(piece)
    run(game, RS_TIME + TRANSFER)
    rs2.prepare({"ring_color": str(cc0_2)})
    rs2.feed_input(rs1.take_output(OUTPUT))
    run(game, 2 * (RS_TIME + TRANSFER))
    assert piece.rings == [cc0_1, cc0_2]


def test_cs_retrieve_buffers_the_cap(game: Game) -> None:
    """Rules §5.2, §3.3 step 4: the cap is buffered, a cap-less carrier leaves on the output."""
    cs = cap_station(game)
    carrier = cs.take_from_shelf(ShelfSpot.MIDDLE)
    assert carrier is not None and carrier.cap is CapColor.GREY
    run(game, 3.0)
    assert cs.prepare(RETRIEVE) == "accepted"
    run(game, 8.0)
    cs.feed_input(carrier)
    run(game, 8.0 + CS_TIME - 0.001)
    assert cs.buffered_cap is None
    run(game, 8.0 + CS_TIME + TRANSFER)
    assert cs.buffered_cap is CapColor.GREY
    assert cs.piece_at(OUTPUT) is carrier
    assert carrier.cap is None and carrier.base_color is BaseColor.CLEAR
    cs.take_output(OUTPUT)
    run(game, 100.0)
    assert trace(game, cs.name) == [
        (3.0, S.PREPARED),
        (8.0, S.PROCESSING),
        (28.0, S.PROCESSED),
        (29.0, S.READY_AT_OUTPUT),
        (29.0, S.WAIT_IDLE),
        (34.0, S.IDLE),
    ]
    assert cs.buffered_cap is CapColor.GREY and cs.operation is None  # kept through IDLE


@pytest.mark.parametrize(("name", "cap"), [("C-CS1", CapColor.GREY), ("M-CS2", CapColor.BLACK)])
def test_cs_mount_mounts_the_buffered_cap(game: Game, name: str, cap: CapColor) -> None:
    """Rules §5.3, §3.3 step 4: MOUNT_CAP puts the buffered cap on the product."""
    cs = cap_station(game, name)
    buffer_cap(game, cs)
    t = game.now
    assert cs.prepare(MOUNT) == "accepted"
    piece = base(game, BaseColor.SILVER)
    cs.feed_input(piece)
    run(game, t + CS_TIME + TRANSFER)
    assert cs.piece_at(OUTPUT) is piece
    assert piece.cap is cap and cs.buffered_cap is None
    assert trace(game, name)[-4:] == [
        (t, S.PREPARED),
        (t, S.PROCESSING),
        (t + CS_TIME, S.PROCESSED),
        (t + CS_TIME + TRANSFER, S.READY_AT_OUTPUT),
    ]
    cs.take_output(OUTPUT)
    run(game, t + CS_TIME + TRANSFER + WAIT_IDLE)
    assert cs.state is S.IDLE
    assert cs.prepare(MOUNT).startswith("broken: ")  # the cap was used up


def test_ds_delivers_and_goes_idle(game: Game) -> None:
    """Rules §3.3 step 4 (DS: PROCESSED → IDLE), decisions: the delivery is registered."""
    ds = game.machines["C-DS"]
    run(game, 40.0)
    assert ds.prepare({"gate": 2}) == "accepted"
    assert ds.state is S.PREPARED
    piece = base(game, BaseColor.BLACK)
    piece.cap = CapColor.BLACK
    run(game, 45.0)
    ds.feed_input(piece)
    run(game, 45.0 + DS_TIME - 0.001)
    assert game.deliveries == []
    run(game, 45.0 + DS_TIME)
    assert trace(game, "C-DS") == [
        (40.0, S.PREPARED),
        (45.0, S.PROCESSING),
        (75.0, S.PROCESSED),
        (75.0, S.IDLE),
    ]
    assert len(game.deliveries) == 1
    delivery = game.deliveries[0]
    assert delivery["game-time"] == 75.0
    assert delivery["team"] == "CYAN" and delivery["gate"] == 2
    assert delivery["workpiece"] == piece.id
    assert delivery["base-color"] == "BASE_BLACK" and delivery["cap-color"] == "CAP_BLACK"
    assert delivery["ring-colors"] == []
    assert piece.where == "C-DS:gate-2"
    assert ds.piece_at(OUTPUT) is None and ds.prepared_instruction() == {}


def test_ds_gate_is_not_range_checked(game: Game) -> None:
    """Rules §3.2.5, §2.10: the DS stores the gate as given."""
    ds = game.machines["M-DS"]
    assert ds.prepare({"gate": 0}) == "accepted"
    assert ds.prepared_instruction() == {"gate": 0}


# ---- §5, docs/rules.md: shelves --------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "cap"),
    [
        ("C-CS1", CapColor.GREY),
        ("M-CS1", CapColor.GREY),
        ("C-CS2", CapColor.BLACK),
        ("M-CS2", CapColor.BLACK),
    ],
)
def test_shelf_holds_three_carriers_of_its_cap_colour(game: Game, name: str, cap: CapColor) -> None:
    """Rules §5.4 ([SIM] convention), docs/rules.md: CS1 grey, CS2 black, three slots."""
    cs = cap_station(game, name)
    assert cs.cap_color is cap
    assert list(cs.shelf) == [ShelfSpot.LEFT, ShelfSpot.MIDDLE, ShelfSpot.RIGHT]
    for spot, carrier in cs.shelf.items():
        assert carrier is not None
        assert carrier.cap is cap and carrier.base_color is BaseColor.CLEAR
        assert carrier.rings == [] and carrier.where == f"{name}:shelf:{spot}"


def test_shelf_is_refilled_when_all_three_are_taken(game: Game) -> None:
    """docs/rules.md, rules §5.4: an empty spot stays empty until the whole shelf is taken."""
    cs = cap_station(game)
    left = cs.take_from_shelf(ShelfSpot.LEFT)
    assert left is not None
    assert cs.shelf[ShelfSpot.LEFT] is None
    assert cs.take_from_shelf(ShelfSpot.LEFT) is None
    middle = cs.take_from_shelf(ShelfSpot.MIDDLE)
    assert middle is not None and cs.shelf[ShelfSpot.RIGHT] is not None
    right = cs.take_from_shelf(ShelfSpot.RIGHT)
    assert right is not None
    taken = {left.id, middle.id, right.id}
    assert len(taken) == 3
    refill = list(cs.shelf.values())
    assert all(c is not None for c in refill)
    assert {c.id for c in refill if c is not None}.isdisjoint(taken)
    assert all(c is not None and c.cap is CapColor.GREY for c in refill)


# ---- §3.9: DOWN ------------------------------------------------------------------
def test_down_pauses_processing(game: Game) -> None:
    """Rules §3.9: processing pauses while DOWN and resumes with the remaining time."""
    rs, color = ring_station(game, 0)
    rs.prepare({"ring_color": str(color)})
    rs.feed_input(base(game))
    at(game, 10.0, rs.go_down)
    at(game, 40.0, rs.come_up)
    run(game, 200.0)
    assert trace(game, rs.name) == [
        (0.0, S.PREPARED),
        (0.0, S.PROCESSING),
        (10.0, S.DOWN),
        (40.0, S.PROCESSING),
        (80.0, S.PROCESSED),
        (81.0, S.READY_AT_OUTPUT),
    ]


def test_down_pauses_the_output_transfer_and_wait_idle(game: Game) -> None:
    """Rules §3.9: PROCESSED resumes its transfer; WAIT-IDLE goes IDLE on coming up."""
    cs = cap_station(game)
    carrier = cs.take_from_shelf(ShelfSpot.LEFT)
    assert carrier is not None
    cs.prepare(RETRIEVE)
    cs.feed_input(carrier)
    at(game, CS_TIME + 0.25, cs.go_down)
    at(game, 60.0, cs.come_up)
    run(game, 60.0)
    assert cs.state is S.PROCESSED
    run(game, 60.75)
    assert cs.state is S.READY_AT_OUTPUT
    cs.take_output(OUTPUT)
    at(game, 62.0, cs.go_down)
    at(game, 100.0, cs.come_up)
    run(game, 200.0)
    assert trace(game, cs.name)[2:] == [
        (20.0, S.PROCESSED),
        (20.25, S.DOWN),
        (60.0, S.PROCESSED),
        (60.75, S.READY_AT_OUTPUT),
        (60.75, S.WAIT_IDLE),
        (62.0, S.DOWN),
        (100.0, S.WAIT_IDLE),
        (100.0, S.IDLE),
    ]


def test_prepared_stays_prepared_and_input_waits_for_coming_up(game: Game) -> None:
    """Rules §3.9: a piece fed to a PREPARED machine while DOWN is processed when it comes up."""
    cs = cap_station(game)
    carrier = cs.take_from_shelf(ShelfSpot.LEFT)
    assert carrier is not None
    cs.prepare(RETRIEVE)
    at(game, 5.0, cs.go_down)
    at(game, 40.0, cs.come_up)
    run(game, 10.0)
    cs.feed_input(carrier)
    assert cs.state is S.DOWN and not cs.input_free()
    assert cs.prepare(MOUNT).startswith("ignored: ")  # DOWN is not IDLE (§3.2.4)
    run(game, 100.0)
    assert trace(game, cs.name) == [
        (0.0, S.PREPARED),
        (5.0, S.DOWN),
        (40.0, S.PREPARED),
        (40.0, S.PROCESSING),
        (60.0, S.PROCESSED),
        (61.0, S.READY_AT_OUTPUT),
    ]
    assert cs.input_free() and cs.buffered_cap is CapColor.GREY


def test_input_to_idle_machine_while_down_breaks_on_coming_up(game: Game) -> None:
    """Rules §3.9: a piece at the input of an IDLE machine while DOWN breaks it when it comes up."""
    rs, _ = ring_station(game, 1)
    at(game, 5.0, rs.go_down)
    at(game, 40.0, rs.come_up)
    run(game, 10.0)
    piece = base(game)
    rs.feed_input(piece)
    assert rs.state is S.DOWN and lost(game) == []
    run(game, 100.0)
    assert trace(game, rs.name) == [
        (5.0, S.DOWN),
        (40.0, S.IDLE),
        (40.0, S.BROKEN),
        (70.0, S.IDLE),
    ]
    assert lost(game) == [(40.0, piece.id)]


def test_broken_restarts_its_30_s_when_coming_up(game: Game) -> None:
    """Rules §3.9 [TESTED]: BROKEN restarts its 30 s from the moment of coming up."""
    cs = cap_station(game, "C-CS2")
    cs.prepare({})
    at(game, 10.0, cs.go_down)
    at(game, 50.0, cs.come_up)
    run(game, 200.0)
    assert trace(game, cs.name) == [
        (0.0, S.BROKEN),
        (10.0, S.DOWN),
        (50.0, S.BROKEN),
        (80.0, S.IDLE),
    ]


def test_input_while_down_and_broken_is_removed(game: Game) -> None:
    """Rules §3.8 (inputs ignored while BROKEN), §3.9: the piece is lost, the input is free.

    Regression: the piece stayed at the input forever, so `input_free()` was
    False after recovery and no robot could feed the machine again.
    """
    cs = cap_station(game)
    cs.prepare({})
    at(game, 10.0, cs.go_down)
    at(game, 40.0, cs.come_up)
    run(game, 15.0)
    piece = base(game)
    cs.feed_input(piece)
    run(game, 100.0)
    assert trace(game, cs.name)[-2:] == [(40.0, S.BROKEN), (70.0, S.IDLE)]
    assert lost(game) == [(40.0, piece.id)]
    assert cs.input_free() and cs.input_piece is None


def test_take_output_while_down_applies_on_coming_up(game: Game) -> None:
    """Rules §3.1.2, §3.9: a RETRIEVED during DOWN is deferred; WAIT-IDLE when it comes up."""
    rs, _ = ring_station(game, 0)
    ready = ready_at_output(game, rs)
    assert ready == RS_TIME + TRANSFER
    at(game, 55.0, rs.go_down)
    at(game, 70.0, rs.come_up)
    run(game, 60.0)
    piece = rs.take_output(OUTPUT)
    assert rs.state is S.DOWN and rs.piece_at(OUTPUT) is None
    assert piece.rings != []
    run(game, 100.0)
    assert trace(game, rs.name)[-5:] == [
        (51.0, S.READY_AT_OUTPUT),
        (55.0, S.DOWN),
        (70.0, S.READY_AT_OUTPUT),
        (70.0, S.WAIT_IDLE),
        (75.0, S.IDLE),
    ]


def test_rs_down_while_processed_uses_bases_once(game: Game) -> None:
    """Rules §3.9 lists a refbox bug (bases counted twice after DOWN in PROCESSED).

    The simulator does not reproduce it: the bases are used once.
    """
    rs, color = ring_station(game, 2)
    load(rs, game, 3)
    rs.prepare({"ring_color": str(color)})
    rs.feed_input(base(game))
    at(game, RS_TIME + 0.5, rs.go_down)
    at(game, 90.0, rs.come_up)
    run(game, 200.0)
    assert rs.state is S.READY_AT_OUTPUT
    assert rs.bases_used == 2 and rs.loaded == 1


def test_go_down_and_come_up_are_idempotent(game: Game) -> None:
    """Rules §3.9: a machine goes down once per period; coming up when not DOWN does nothing."""
    cs = cap_station(game)
    cs.come_up()
    cs.go_down()
    cs.go_down()
    cs.come_up()
    cs.come_up()
    assert trace(game, cs.name) == [(0.0, S.DOWN), (0.0, S.IDLE)]


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 7])
def test_real_down_schedule(seed: int) -> None:
    """Rules §3.9 and the decisions: one RS and one CS per team, 30–60 s, same for both teams."""
    game = Game(seed, TeamSetup("cyan", None), TeamSetup("magenta", None), CONFIG)
    periods = game.parameters.down_periods
    assert [p.machine[:2] for p in periods] == ["RS", "CS"]
    assert {p.machine for p in periods} <= {"RS1", "RS2", "CS1", "CS2"}
    for period in periods:
        assert 30 <= period.end - period.start <= 60
        assert period.start >= 1 and period.end <= 900
    game.start()
    run(game, 900.0)
    downs = [
        (e["t"], e["machine"], e["state"])
        for e in game.events
        if e["type"] == "machine_state"
        and e.get("reason") in ("planned maintenance", "maintenance over")
    ]
    expected = sorted(
        [(float(p.start), f"{t.prefix}-{p.machine}", S.DOWN) for p in periods for t in Team]
        + [(float(p.end), f"{t.prefix}-{p.machine}", S.IDLE) for p in periods for t in Team]
    )
    assert sorted(downs) == expected
    assert all(m.state is S.IDLE for m in game.machines.values())


# ---- §3.2.3: ownership -----------------------------------------------------------
def test_prepare_of_opponent_machine_is_rejected_without_penalty(game: Game) -> None:
    """Rules §3.2.3: a team preparing the other team's machine gets an error, no penalty."""
    request = {
        "method": "prepare_machine",
        "params": {"machine": "M-BS", "side": "OUTPUT", "color": "BASE_RED"},
        "id": 1,
    }
    response = game.referee.handle(Team.CYAN, request)
    assert response is not None
    assert response["id"] == 1 and response["error"]["code"] == msg.FORBIDDEN == -32001
    assert game.machines["M-BS"].state is S.IDLE
    assert trace(game, "M-BS") == []
    assert game.scoreboard.entries == []
    # the owner may prepare it
    response = game.referee.handle(Team.MAGENTA, {**request, "id": 2})
    assert response == {"id": 2, "result": {"sent": True}}
    assert game.machines["M-BS"].state is S.PROCESSING
