"""Scoring: the table of docs/rules.md §6, and delivery resolution (rules §7)."""

from __future__ import annotations

import json

import pytest

from sim_ctrl.protocol.vocabulary import BaseColor, CapColor, Complexity, RingColor, Team
from sim_ctrl.sim.orders import Order
from sim_ctrl.sim.scoring import (
    DeliveryKind,
    DeliveryOutcome,
    PointEntry,
    Product,
    Scoreboard,
    additional_base_entry,
    delivery_part,
    obstruction_entry,
    reason_kind,
    resolve_delivery,
)

CYAN, MAGENTA = Team.CYAN, Team.MAGENTA
BLUE, GREEN, ORANGE, YELLOW = RingColor.BLUE, RingColor.GREEN, RingColor.ORANGE, RingColor.YELLOW
# One CC2, one CC1, two CC0 colours, as every game has (rules §4.3).
REQ = {BLUE: 2, GREEN: 1, ORANGE: 0, YELLOW: 0}
COMPLEXITY = {0: Complexity.C0, 1: Complexity.C1, 2: Complexity.C2, 3: Complexity.C3}


def make_order(
    order_id: int,
    rings: tuple[RingColor, ...] = (),
    window: tuple[int, int] = (100, 300),
    gate: int = 1,
    activate_at: int = 0,
    quantity: int = 1,
    base: BaseColor = BaseColor.RED,
    cap: CapColor = CapColor.BLACK,
) -> Order:
    return Order(
        id=order_id,
        complexity=COMPLEXITY[len(rings)],
        quantity_requested=quantity,
        base_color=base,
        ring_colors=rings,
        cap_color=cap,
        delivery_period=window,
        delivery_gate=gate,
        activate_at=activate_at,
        allow_overtime=False,
    )


def product(
    rings: tuple[RingColor, ...] = (),
    base: BaseColor = BaseColor.RED,
    cap: CapColor | None = CapColor.BLACK,
) -> Product:
    return Product(base, rings, cap)


def deliver(
    orders: list[Order],
    p: Product,
    t: float,
    gate: int = 1,
    team: Team = CYAN,
) -> DeliveryOutcome:
    return resolve_delivery(orders, team, p, gate, t, REQ)


# --- single Table 1 lines ---


def test_additional_base_and_obstruction_entries() -> None:
    """Seed Table 1 "Additional base" +2 (rules §7.2, §7.12) and "Obstruction" −20."""
    assert additional_base_entry("C-RS1") == (2, "Added additional base to C-RS1")
    assert obstruction_entry("M-CS2") == (
        -20,
        "Obstruction: workpiece fed into opponent machine M-CS2",
    )


@pytest.mark.parametrize(("ring", "cc", "points"), [(ORANGE, 0, 5), (GREEN, 1, 10), (BLUE, 2, 20)])
def test_cc_step_points(ring: RingColor, cc: int, points: int) -> None:
    """Seed Table 1 "Finish CC0/CC1/CC2 step" 5/10/20 (rules §7.1, §7.4, §7.12)."""
    order = make_order(5, (ring,))
    outcome = deliver([order], product((ring,)), 200)
    assert outcome.kind == DeliveryKind.IN_WINDOW
    assert outcome.entries[0] == (points, f"Mounted CC{cc} ring of CC{cc} for order 5")


@pytest.mark.parametrize(
    ("rings", "points"),
    [((ORANGE,), 10), ((ORANGE, YELLOW), 30), ((ORANGE, GREEN, BLUE), 80)],
)
def test_precap_points(rings: tuple[RingColor, ...], points: int) -> None:
    """Seed Table 1 "Finish C1/C2/C3 pre-cap" 10/30/80 (rules §7.1, §7.12)."""
    order = make_order(6, rings)
    outcome = deliver([order], product(rings), 200)
    ck = f"C{len(rings)}"
    assert (points, f"Mounted last ring for complexity {ck} order 6") in outcome.entries


def test_c0_in_window_is_cap_plus_delivery() -> None:
    """Seed Table 1 "Mount cap" 10 and "Delivery" 20: a C0 in window is 30 (rules §7.4)."""
    order = make_order(2)
    outcome = deliver([order], product(), 150)
    assert outcome == DeliveryOutcome(
        DeliveryKind.IN_WINDOW,
        2,
        [(10, "Mounted cap for order 2"), (20, "Delivered item for order 2")],
    )
    assert outcome.points == 30
    assert order.quantity_delivered == [1, 0]
    assert outcome.counted


def test_window_bounds_are_inclusive() -> None:
    """Rules §7.10 rule 1: start <= t <= end is in the window."""
    for t in (100, 300):
        order = make_order(2)
        assert deliver([order], product(), t).kind == DeliveryKind.IN_WINDOW


@pytest.mark.parametrize(
    ("delta", "points", "suffix"),
    [
        (0, 20, ""),
        (0.5, 20, " (late delivery grace time)"),
        (1, 18, " (late delivery grace time)"),
        (5, 12, " (late delivery grace time)"),
        (9, 6, " (late delivery grace time)"),
        (9.99, 6, " (late delivery grace time)"),
        (10, 5, " (too late delivery)"),
        (10.0, 5, " (too late delivery)"),
        (250, 5, " (too late delivery)"),
    ],
)
def test_delayed_delivery_formula(delta: float, points: int, suffix: str) -> None:
    """Seed Table 1 "Delayed Delivery" ⌊15 − ⌊Δ⌋·1.5 + 5⌋ and "Late Delivery" 5 (rules §7.4)."""
    assert delivery_part(300 + delta, 300) == (points, suffix)


def test_delayed_sequence_per_second() -> None:
    """Rules §7.4: by floor(Δ) = 0..9 the delivery part is 20, 18, 17, 15, 14, 12, 11, 9, 8, 6."""
    got = [delivery_part(300 + d + 0.25, 300)[0] for d in range(10)]
    assert got == [20, 18, 17, 15, 14, 12, 11, 9, 8, 6]
    assert delivery_part(299.0, 300) == (20, "")


def test_c3_with_each_cc_in_window_is_145() -> None:
    """Rules §7.4 example: C3 with CC0 + CC1 + CC2 rings = 5+10+20+80+10+20 = 145."""
    rings = (ORANGE, GREEN, BLUE)
    order = make_order(7, rings)
    outcome = deliver([order], product(rings), 200)
    assert outcome.entries == [
        (5, "Mounted CC0 ring of CC0 for order 7"),
        (10, "Mounted CC1 ring of CC1 for order 7"),
        (20, "Mounted CC2 ring of CC2 for order 7"),
        (80, "Mounted last ring for complexity C3 order 7"),
        (10, "Mounted cap for order 7"),
        (20, "Delivered item for order 7"),
    ]
    assert outcome.points == 145


def test_c2_with_two_cc0_rings_scores_both() -> None:
    """Rules decisions (override §7.5): every ring scores, C2 with two CC0 = 5+5+30+10+20 = 70."""
    rings = (YELLOW, ORANGE)
    order = make_order(6, rings)
    outcome = deliver([order], product(rings), 200)
    assert outcome.points == 70
    assert [p for p, _ in outcome.entries] == [5, 5, 30, 10, 20]


def test_late_c1_keeps_step_points() -> None:
    """Rules §7.4 (commit f79bff75): a late delivery still gets all step points in full."""
    order = make_order(5, (GREEN,), window=(500, 620))
    outcome = deliver([order], product((GREEN,)), 623.4)
    assert outcome.kind == DeliveryKind.LATE
    assert outcome.entries == [
        (10, "Mounted CC1 ring of CC1 for order 5"),
        (10, "Mounted last ring for complexity C1 order 5"),
        (10, "Mounted cap for order 5"),
        (15, "Delivered item for order 5 (late delivery grace time)"),
    ]
    assert order.quantity_delivered == [1, 0]

    order = make_order(5, (GREEN,), window=(500, 620))
    outcome = deliver([order], product((GREEN,)), 700)
    assert outcome.kind == DeliveryKind.LATE
    assert outcome.entries[-1] == (5, "Delivered item for order 5 (too late delivery)")
    assert outcome.points == 35


def test_wrong_gate_scores_one_and_keeps_count() -> None:
    """Seed Table 1 "Wrong delivery" +1; rules §7.6, §7.10 rule 3: count unchanged."""
    order = make_order(3, gate=2)
    outcome = deliver([order], product(), 150, gate=1)
    assert outcome.kind == DeliveryKind.WRONG_GATE
    assert outcome.order_id == 3
    assert outcome.entries == [(1, "Delivered item for order 3 (wrong delivery gate)")]
    assert order.quantity_delivered == [0, 0]
    assert not outcome.counted


def test_wrong_gate_needs_no_order_in_m_with_that_gate() -> None:
    """Rules §7.10 rule 3: not wrong gate if an inactive matching order has the gate."""
    active = make_order(2, gate=1)
    inactive = make_order(4, gate=3, window=(800, 900), activate_at=600)
    outcome = deliver([active, inactive], product(), 150, gate=3)
    assert outcome == DeliveryOutcome(DeliveryKind.UNMATCHED, None, [])
    assert active.quantity_delivered == [0, 0] and inactive.quantity_delivered == [0, 0]
    # with a gate no matching order has, it is a wrong-gate delivery
    outcome = deliver([active, inactive], product(), 150, gate=2)
    assert outcome.kind == DeliveryKind.WRONG_GATE and outcome.order_id == 2


def test_too_many_scores_one_and_increments() -> None:
    """Seed Table 1 "Wrong delivery" +1; rules §7.6, §7.10 rule 5: count incremented."""
    order = make_order(2)
    deliver([order], product(), 150)
    outcome = deliver([order], product(), 160)
    assert outcome.kind == DeliveryKind.TOO_MANY
    assert outcome.entries == [(1, "Delivered item for order 2 (too many)")]
    assert order.quantity_delivered == [2, 0]
    assert order.remaining(CYAN) == -1
    assert outcome.counted
    # a third one too
    assert deliver([order], product(), 900).kind == DeliveryKind.TOO_MANY
    assert order.quantity_delivered == [3, 0]


def test_too_soon_scores_zero_entry() -> None:
    """Rules §7.6, §7.10 rule 4: an active order before its window gives a 0-point entry."""
    order = make_order(5, (ORANGE,), window=(500, 620), activate_at=200)
    outcome = deliver([order], product((ORANGE,)), 300)
    assert outcome.kind == DeliveryKind.TOO_SOON
    assert outcome.entries == [(0, "Delivered item for order 5 (too soon, before time window)")]
    assert outcome.points == 0
    assert order.quantity_delivered == [0, 0]


def test_intermediate_product_scores_zero() -> None:
    """Seed Table 1 "False delivery" 0; rules decisions: an intermediate product scores 0."""
    order = make_order(5, (ORANGE,))
    for p in (
        product((ORANGE,), cap=None),
        product(cap=None),
        product(base=BaseColor.CLEAR),
    ):
        outcome = deliver([order], p, 200)
        assert outcome == DeliveryOutcome(
            DeliveryKind.INTERMEDIATE, None, [(0, "False delivery: intermediate product")]
        )
    assert order.quantity_delivered == [0, 0]


def test_invalid_when_no_order_matches() -> None:
    """Rules §7.6, §7.10 rule 6: no order of any state with this product: nothing."""
    order = make_order(6, (ORANGE, GREEN))
    for p in (
        product((GREEN, ORANGE)),  # ring order matters (docs/rules.md)
        product((ORANGE, GREEN), cap=CapColor.GREY),
        product((ORANGE, GREEN), base=BaseColor.SILVER),
        product((ORANGE,)),
    ):
        outcome = deliver([order], p, 200)
        assert outcome == DeliveryOutcome(DeliveryKind.INVALID, None, [])
        assert outcome.points == 0


def test_unmatched_when_only_inactive_orders_match() -> None:
    """Rules §7.10 rule 7 and decisions: no pending reports, an inactive match is dropped."""
    order = make_order(8, window=(900, 1200), activate_at=900)
    outcome = deliver([order], product(), 850)
    assert outcome.kind == DeliveryKind.UNMATCHED
    assert outcome.entries == [] and outcome.order_id is None
    assert order.quantity_delivered == [0, 0]
    assert deliver([order], product(), 900).kind == DeliveryKind.IN_WINDOW


def test_counts_are_per_team() -> None:
    """Rules §6.5: quantities are tracked per team; both teams can fulfil every order."""
    order = make_order(2)
    assert deliver([order], product(), 150, team=MAGENTA).kind == DeliveryKind.IN_WINDOW
    assert order.quantity_delivered == [0, 1]
    assert deliver([order], product(), 160, team=CYAN).kind == DeliveryKind.IN_WINDOW
    assert order.quantity_delivered == [1, 1]


# --- precedence between rules (§7.10: 1 > 2 > 4 > 5) ---


def test_in_window_beats_late_too_soon_and_too_many() -> None:
    """Rules §7.10: in-window wins over late, too-soon and too-many when all apply."""
    late = make_order(2, window=(100, 200))
    soon = make_order(3, window=(500, 600))
    full = make_order(4, window=(250, 400))
    full.record_delivery(CYAN)
    window = make_order(1, window=(0, 900))
    orders = [late, soon, full, window]
    outcome = deliver(orders, product(), 300)
    assert outcome.kind == DeliveryKind.IN_WINDOW and outcome.order_id == 1
    assert window.quantity_delivered == [1, 0]
    assert late.quantity_delivered == [0, 0] and soon.quantity_delivered == [0, 0]


def test_late_beats_too_soon_and_too_many() -> None:
    """Rules §7.10: late wins over too-soon and too-many."""
    late = make_order(2, window=(100, 200))
    soon = make_order(3, window=(500, 600))
    full = make_order(4, window=(250, 400))
    full.record_delivery(CYAN)
    outcome = deliver([late, soon, full], product(), 300)
    assert outcome.kind == DeliveryKind.LATE and outcome.order_id == 2
    assert outcome.entries[-1] == (5, "Delivered item for order 2 (too late delivery)")


def test_too_soon_beats_too_many() -> None:
    """Rules §7.10: too-soon wins over too-many; neither changes another order."""
    soon = make_order(3, window=(500, 600))
    full = make_order(4, window=(250, 400))
    full.record_delivery(CYAN)
    outcome = deliver([soon, full], product(), 300)
    assert outcome.kind == DeliveryKind.TOO_SOON and outcome.order_id == 3
    assert full.quantity_delivered == [1, 0]


def test_gate_filters_before_precedence() -> None:
    """Rules §7.10: only gate-matching active orders take part in rules 1, 2, 4 and 5."""
    window_other_gate = make_order(1, window=(0, 900), gate=2)
    full = make_order(4, window=(250, 400), gate=1)
    full.record_delivery(CYAN)
    outcome = deliver([window_other_gate, full], product(), 300, gate=1)
    assert outcome.kind == DeliveryKind.TOO_MANY and outcome.order_id == 4


# --- tie-breaking (§7.10 rule 1) ---


def test_tie_break_largest_remaining_first() -> None:
    """Rules §7.10 rule 1: among in-window orders the largest remaining quantity wins."""
    single = make_order(2, window=(100, 300), quantity=1)
    double = make_order(3, window=(100, 400), quantity=2)
    assert deliver([single, double], product(), 200).order_id == 3
    # now both have 1 remaining: the earliest end wins
    assert deliver([single, double], product(), 200).order_id == 2
    assert deliver([single, double], product(), 200).order_id == 3
    assert double.quantity_delivered == [2, 0] and single.quantity_delivered == [1, 0]


def test_tie_break_earliest_end_then_higher_id() -> None:
    """Rules §7.10 rule 1: ties by earliest window end, then the higher id (CLIPS fact order)."""
    early = make_order(5, window=(100, 250))
    later = make_order(2, window=(100, 300))
    assert deliver([later, early], product(), 200).order_id == 5
    a = make_order(2, window=(100, 300))
    b = make_order(4, window=(100, 300))
    assert deliver([a, b], product(), 200).order_id == 4


def test_tie_break_applies_to_late() -> None:
    """Rules §7.10 rule 2 (no refbox preference): we use the rule 1 tie-breaking."""
    a = make_order(2, window=(100, 200))
    b = make_order(3, window=(100, 250))
    outcome = deliver([a, b], product(), 400)
    assert outcome.kind == DeliveryKind.LATE and outcome.order_id == 2


# --- scoreboard ---


def test_scoreboard_totals_clipping_and_report() -> None:
    """Rules §1.6 (each phase clipped at 0), §10.2 (total-points unclipped, points records)."""
    board = Scoreboard()
    board.add(10.0, CYAN, *additional_base_entry("C-RS1"))
    board.add(20.0, MAGENTA, *obstruction_entry("C-RS2"))
    order = make_order(2)
    outcome = deliver([order], product(), 150)
    entries = board.add_all(150.0, CYAN, outcome.entries)
    assert [e.points for e in entries] == [10, 20]
    assert board.total(CYAN) == 32
    assert board.game_state_points(CYAN) == 32
    assert board.total(MAGENTA) == -20
    assert board.game_state_points(MAGENTA) == 0
    board.add(30.0, MAGENTA, *additional_base_entry("M-RS1"))
    assert board.total(MAGENTA) == -18 and board.game_state_points(MAGENTA) == 0
    assert [e.game_time for e in board.entries] == [10.0, 20.0, 150.0, 150.0, 30.0]
    report = board.to_report()
    assert report[1] == {
        "game-time": 20.0,
        "team": "MAGENTA",
        "points": -20,
        "reason": "Obstruction: workpiece fed into opponent machine C-RS2",
        "phase": "PRODUCTION",
    }
    json.dumps(report)


def test_point_entry_to_report() -> None:
    """Rules §10.2 points record keys, plus the phase (§7.12: phase PRODUCTION)."""
    entry = PointEntry(12.5, CYAN, 2, "Added additional base to C-RS1")
    assert entry.to_report() == {
        "game-time": 12.5,
        "team": "CYAN",
        "points": 2,
        "reason": "Added additional base to C-RS1",
        "phase": "PRODUCTION",
    }


def test_by_reason_groups_kinds() -> None:
    """Rules §7.12 reason strings, grouped without the order id or machine."""
    board = Scoreboard()
    rings = (ORANGE, GREEN, BLUE)
    c3 = make_order(7, rings)
    board.add_all(200.0, CYAN, deliver([c3], product(rings), 200).entries)
    c2 = make_order(6, (YELLOW, ORANGE), window=(100, 190))
    board.add_all(195.0, CYAN, deliver([c2], product((YELLOW, ORANGE)), 195).entries)
    board.add(5.0, CYAN, *additional_base_entry("C-RS1"))
    board.add(6.0, CYAN, *additional_base_entry("C-RS2"))
    board.add(7.0, CYAN, *obstruction_entry("M-CS1"))
    board.add(8.0, MAGENTA, *additional_base_entry("M-RS1"))
    assert board.by_reason(CYAN) == {
        "Mounted CC0 ring": 15,
        "Mounted CC1 ring": 10,
        "Mounted CC2 ring": 20,
        "Mounted last ring for complexity C3": 80,
        "Mounted cap": 20,
        "Delivered item": 20,
        "Mounted last ring for complexity C2": 30,
        "Delivered item (late delivery grace time)": 12,
        "Added additional base": 4,
        "Obstruction": -20,
    }
    assert board.by_reason(MAGENTA) == {"Added additional base": 2}
    assert sum(board.by_reason(CYAN).values()) == board.total(CYAN)


def test_reason_kind() -> None:
    """Rules §7.12: every reason shape maps to its kind; unknown ones stay unchanged."""
    assert reason_kind("Delivered item for order 3 (too many)") == "Delivered item (too many)"
    assert reason_kind("Delivered item for order 12") == "Delivered item"
    assert reason_kind("False delivery: intermediate product") == "False delivery"
    assert reason_kind("something else") == "something else"
