"""Game parameterization: order schedule, ring stations, down times (rules §3.9, §4, §6)."""

from __future__ import annotations

import json
import random
from collections import Counter

import pytest

from sim_ctrl.protocol.vocabulary import BaseColor, CapColor, Complexity, RingColor, Team
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.orders import DownPeriod, GameParameters, Order, parameterize

SEEDS = range(200)

# Rules §6.2: id -> (complexity, quantity, start range, duration range, lead range).
TABLE = {
    1: (Complexity.C0, 1, (0, 0), (900, 900), (900, 900)),
    2: (Complexity.C0, 1, (200, 400), (60, 180), (120, 240)),
    3: (Complexity.C0, 2, (300, 700), (60, 180), (120, 240)),
    4: (Complexity.C0, 1, (700, 900), (60, 180), (120, 240)),
    5: (Complexity.C1, 1, (500, 700), (90, 150), (300, 500)),
    6: (Complexity.C2, 1, (600, 720), (120, 180), (480, 780)),
    7: (Complexity.C3, 1, (600, 720), (120, 180), (900, 900)),
    8: (Complexity.C0, 1, (900, 900), (300, 300), (0, 0)),
}


def _params(seed: int) -> GameParameters:
    return parameterize(random.Random(seed), RulesConfig())


@pytest.fixture(scope="module")
def games() -> list[GameParameters]:
    return [_params(seed) for seed in SEEDS]


def test_eight_orders_with_table_complexities_and_quantities(games: list[GameParameters]) -> None:
    """Rules §6.2: ids 1–8 sorted, complexities and quantities of the fixed table."""
    for params in games:
        assert [o.id for o in params.orders] == list(range(1, 9))
        for o in params.orders:
            complexity, quantity, *_ = TABLE[o.id]
            assert o.complexity is complexity
            assert o.quantity_requested == quantity
            assert o.quantity_delivered == [0, 0]


def test_windows_inside_production_except_overtime_order(games: list[GameParameters]) -> None:
    """Rules §6.2, §6.3 a–b: windows lie in [0, 900]; order 8 is [900, 1200] with overtime."""
    for params in games:
        for o in params.orders:
            start, end = o.delivery_period
            assert start <= end
            if o.id == 8:
                assert (start, end) == (900, 1200)
                assert o.activate_at == 900
                assert o.allow_overtime
            else:
                assert start >= 0 and end <= 900
                assert not o.allow_overtime
                _, _, _, (dmin, dmax), _ = TABLE[o.id]
                assert dmin <= end - start <= dmax
        first = params.orders[0]
        assert first.delivery_period == (0, 900) and first.activate_at == 0


def test_order_windows_start_in_range_unless_shifted(games: list[GameParameters]) -> None:
    """Rules §6.3 a–b: start within the start range; only order 4 is shifted to end at 900."""
    for params in games:
        for o in params.orders:
            _, _, (smin, smax), _, _ = TABLE[o.id]
            if o.id == 4 and o.end == 900:
                # shifted (or landing exactly on 900): the duration is kept
                assert 900 - 180 <= o.start <= min(smax, 900 - 60)
            else:
                assert smin <= o.start <= smax


def test_order_4_shift_rule() -> None:
    """Rules §6.3 b: order 4's window becomes [900 − d, 900] when start + d > 900."""
    shifted = 0
    for seed in SEEDS:
        rng = random.Random(seed)
        params = parameterize(rng, RulesConfig())
        o4 = params.orders[3]
        if o4.end == 900:
            shifted += 1
            assert 60 <= o4.end - o4.start <= 180
        else:
            assert o4.end < 900
            assert o4.start >= 700
    assert shifted > 50  # "usually shifted"


def test_activation_is_start_minus_lead(games: list[GameParameters]) -> None:
    """Rules §6.3 c: activate_at = max(start − lead, 0) with lead in the table's range."""
    for params in games:
        for o in params.orders:
            _, _, _, _, (lmin, lmax) = TABLE[o.id]
            if o.activate_at == 0:
                assert o.start <= lmax  # clipped at 0
            else:
                assert lmin <= o.start - o.activate_at <= lmax
            assert o.activate_at <= o.start


def test_order_7_and_1_active_from_start(games: list[GameParameters]) -> None:
    """Rules §6.2: the C3 order 7 has lead time 900, so it is active from 0, as is order 1."""
    for params in games:
        assert params.orders[6].activate_at == 0
        assert params.orders[0].activate_at == 0
        assert params.orders[6].is_active(0.0)
        assert not params.orders[7].is_active(899.9)
        assert params.orders[7].is_active(900.0)


def test_gates_bases_caps_rings(games: list[GameParameters]) -> None:
    """Rules §6.3 d–f, docs/rules.md: gate 1..3, base never CLEAR, distinct rings of count k."""
    bases: Counter[BaseColor] = Counter()
    for params in games:
        for o in params.orders:
            assert 1 <= o.delivery_gate <= 3
            assert o.base_color in (BaseColor.RED, BaseColor.SILVER, BaseColor.BLACK)
            assert o.cap_color in (CapColor.BLACK, CapColor.GREY)
            assert len(o.ring_colors) == o.complexity.rings
            assert len(set(o.ring_colors)) == len(o.ring_colors)
            assert all(isinstance(c, RingColor) for c in o.ring_colors)
            bases[o.base_color] += 1
    assert BaseColor.CLEAR not in bases
    assert len(bases) == 3  # all three order bases occur, including for order 1 (§6.3 e)


def test_ring_station_invariants(games: list[GameParameters]) -> None:
    """Rules §4.2–§4.3: one CC2, one CC1, two CC0; CC1/CC2 first on an RS; CC0 second."""
    cc2_on_rs1 = 0
    for params in games:
        rs1, rs2 = params.rs_colors["RS1"], params.rs_colors["RS2"]
        assert set(rs1) | set(rs2) == set(RingColor)
        assert len(set(rs1) | set(rs2)) == 4
        req = params.ring_requirements
        assert set(req) == set(RingColor)
        assert sorted(req.values()) == [0, 0, 1, 2]
        assert {req[rs1[0]], req[rs2[0]]} == {1, 2}
        assert req[rs1[1]] == 0 and req[rs2[1]] == 0
        assert all(params.cc_of(c) == req[c] for c in RingColor)
        cc2_on_rs1 += req[rs1[0]] == 2
    assert 60 < cc2_on_rs1 < 140  # 50/50 (§4.3)


def test_ring_info_lists_all_colours_in_enum_order() -> None:
    """Rules §9.3 RingInfo: all four colours with their raw_material."""
    params = _params(7)
    info = params.ring_info()
    assert [r["ring_color"] for r in info] == [c.value for c in RingColor]
    assert [r["raw_material"] for r in info] == [params.ring_requirements[c] for c in RingColor]
    json.dumps(info)


def test_down_periods(games: list[GameParameters]) -> None:
    """Rules §3.9 with the decisions (docs/rules.md): one RS and one CS, 30–60 s, in [1, 900]."""
    for params in games:
        periods = params.down_periods
        assert len(periods) == 2
        rs, cs = periods
        assert rs.machine in ("RS1", "RS2")
        assert cs.machine in ("CS1", "CS2")
        for p in periods:
            assert 30 <= p.duration <= 60
            assert p.start >= 1 and p.end <= 900
            assert p.covers(p.start) and not p.covers(p.end)


def test_down_duration_from_config() -> None:
    """Rules §3.9: the duration range comes from RulesConfig.down_duration."""
    config = RulesConfig(down_duration=(45, 45))
    params = parameterize(random.Random(3), config)
    assert all(p.duration == 45 for p in params.down_periods)


def test_same_seed_same_parameters() -> None:
    """Rules decisions: one seeded generator per game; the same seed gives the same game."""
    for seed in (0, 1, 12345):
        assert _params(seed) == _params(seed)
    assert _params(1) != _params(2)


def test_observed_ranges(games: list[GameParameters]) -> None:
    """Rules §6.3 observed ranges over 60 seeds, loosely (we draw from another generator)."""
    o2 = [p.orders[1] for p in games]
    o4 = [p.orders[3] for p in games]
    o7 = [p.orders[6] for p in games]
    assert all(0 <= o.activate_at <= 280 for o in o2)
    assert all(200 <= o.start <= 400 for o in o2)
    assert all(460 <= o.activate_at <= 720 for o in o4)
    assert all(700 <= o.start <= 840 and 760 <= o.end <= 900 for o in o4)
    assert all(600 <= o.start <= 720 for o in o7)
    o5 = [p.orders[4] for p in games]
    assert all(0 <= o.activate_at <= 400 for o in o5)
    o6 = [p.orders[5] for p in games]
    assert all(0 <= o.activate_at <= 240 for o in o6)


def test_order_remaining_and_messages() -> None:
    """Rules §6.5, §9.3 Order and §10.2 orders: per-team counts and the message shapes."""
    order = Order(
        id=5,
        complexity=Complexity.C1,
        quantity_requested=1,
        base_color=BaseColor.RED,
        ring_colors=(RingColor.BLUE,),
        cap_color=CapColor.GREY,
        delivery_period=(500, 620),
        delivery_gate=2,
        activate_at=150,
        allow_overtime=False,
    )
    order.record_delivery(Team.MAGENTA)
    order.record_delivery(Team.MAGENTA)
    assert order.remaining(Team.CYAN) == 1
    assert order.remaining(Team.MAGENTA) == -1
    assert not order.is_active(149.9) and order.is_active(150)
    assert order.to_info() == {
        "id": 5,
        "complexity": "C1",
        "base_color": "BASE_RED",
        "ring_colors": ["RING_BLUE"],
        "cap_color": "CAP_GREY",
        "quantity_requested": 1,
        "quantity_delivered_cyan": 0,
        "quantity_delivered_magenta": 2,
        "delivery_period_begin": 500,
        "delivery_period_end": 620,
        "delivery_gate": 2,
    }
    assert order.to_report() == {
        "id": 5,
        "complexity": "C1",
        "quantity-requested": 1,
        "base-color": "BASE_RED",
        "ring-colors": ["RING_BLUE"],
        "cap-color": "CAP_GREY",
        "quantity-delivered": [0, 2],
        "delivery-period": [500, 620],
        "delivery-gate": 2,
        "activate-at": 150,
    }
    json.dumps([order.to_info(), order.to_report()])


def test_active_orders_and_lookup() -> None:
    """Rules §6.4, §9.3 OrderInfo: only active orders, sorted by id."""
    params = _params(11)
    active = params.active_orders(0.0)
    assert [o.id for o in active] == sorted(o.id for o in params.orders if o.activate_at == 0)
    assert {1, 7} <= {o.id for o in active}
    assert params.order(3).id == 3
    with pytest.raises(KeyError):
        params.order(9)


def test_down_period_is_frozen() -> None:
    """Rules §3.9: a down period is a fixed plan."""
    period = DownPeriod("RS1", 100, 140)
    with pytest.raises(AttributeError):
        period.start = 5  # type: ignore[misc]
