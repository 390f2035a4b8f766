"""The game parameters drawn once per game: RS colours, ring requirements, orders, down times.

The simulator's `Game` calls `parameterize` once, before production starts, with
its single seeded `random.Random` and its `RulesConfig`; the result is the same
for both teams (rules §6.1, §11.3). `Order` is also the live record of what each
team has delivered: `scoring.resolve_delivery` increments its counts, and the
game sends `Order.to_info()` to the agents and writes `Order.to_report()` into
the game report.

Every random draw happens in a fixed, documented order (see `parameterize`), so
the same seed gives the same parameters (rules: "Decisions for our simulator").
"""

from __future__ import annotations

import logging
import random
from dataclasses import dataclass, field
from typing import Any

from sim_ctrl.protocol.vocabulary import BaseColor, CapColor, Complexity, RingColor, Team
from sim_ctrl.sim.config import RulesConfig

log = logging.getLogger(__name__)

IntRange = tuple[int, int]

ORDER_BASE_COLORS: tuple[BaseColor, ...] = (BaseColor.RED, BaseColor.SILVER, BaseColor.BLACK)
"""Base colours an order can ask for, in draw order (rules §6.3 e); never BASE_CLEAR."""

ORDER_CAP_COLORS: tuple[CapColor, ...] = (CapColor.BLACK, CapColor.GREY)
"""Cap colours an order can ask for, in draw order (rules §6.3 e)."""

DOWN_TYPES: tuple[str, ...] = ("RS", "CS")
"""Machine types that get one planned down period each, in draw order (rules §3.9)."""


@dataclass
class Order:
    """One order of the schedule, with the quantities delivered so far per team.

    Times are production game seconds. `quantity_delivered` is `[cyan, magenta]`
    and is mutated by `scoring.resolve_delivery`; it may exceed
    `quantity_requested` ("too many" deliveries still count, rules §7.6).
    """

    id: int
    complexity: Complexity
    quantity_requested: int
    base_color: BaseColor
    ring_colors: tuple[RingColor, ...]
    """Bottom to top; distinct colours (docs/rules.md)."""
    cap_color: CapColor
    delivery_period: tuple[int, int]
    """(start, end) of the delivery window, inclusive (rules §7.4)."""
    delivery_gate: int
    """Delivery station gate, 1..3 (rules §6.3 d)."""
    activate_at: int
    """Game second from which the order is announced and can be scored (rules §6.4)."""
    allow_overtime: bool = False
    quantity_delivered: list[int] = field(default_factory=lambda: [0, 0])

    @property
    def start(self) -> int:
        return self.delivery_period[0]

    @property
    def end(self) -> int:
        return self.delivery_period[1]

    def is_active(self, t: float) -> bool:
        """Whether the order has been announced at game time `t` (rules §6.4).

        Active orders stay active until the game ends, even after their window.
        """
        return t >= self.activate_at

    def delivered(self, team: Team) -> int:
        return self.quantity_delivered[team.slot]

    def remaining(self, team: Team) -> int:
        """Requested minus delivered by `team`; negative after "too many" deliveries (§7.10)."""
        return self.quantity_requested - self.quantity_delivered[team.slot]

    def record_delivery(self, team: Team) -> None:
        """Count one more delivered item for `team` (rules §7.10 rules 1, 2 and 5)."""
        self.quantity_delivered[team.slot] += 1

    def to_info(self) -> dict[str, Any]:
        """The order as agents receive it: the refbox's Order message (rules §9.3)."""
        return {
            "id": self.id,
            "complexity": self.complexity.value,
            "base_color": self.base_color.value,
            "ring_colors": [c.value for c in self.ring_colors],
            "cap_color": self.cap_color.value,
            "quantity_requested": self.quantity_requested,
            "quantity_delivered_cyan": self.quantity_delivered[0],
            "quantity_delivered_magenta": self.quantity_delivered[1],
            "delivery_period_begin": self.delivery_period[0],
            "delivery_period_end": self.delivery_period[1],
            "delivery_gate": self.delivery_gate,
        }

    def to_report(self) -> dict[str, Any]:
        """The order as the game report stores it (rules §10.2 `orders`)."""
        return {
            "id": self.id,
            "complexity": self.complexity.value,
            "quantity-requested": self.quantity_requested,
            "base-color": self.base_color.value,
            "ring-colors": [c.value for c in self.ring_colors],
            "cap-color": self.cap_color.value,
            "quantity-delivered": list(self.quantity_delivered),
            "delivery-period": list(self.delivery_period),
            "delivery-gate": self.delivery_gate,
            "activate-at": self.activate_at,
        }


@dataclass(frozen=True)
class DownPeriod:
    """A planned maintenance of one machine name, for both teams (rules §3.9, §11.3).

    `machine` is the suffix ("RS1", "RS2", "CS1" or "CS2"); C-<machine> and
    M-<machine> are both down. The machine is down for start <= t < end (the
    half-open interval recommended in §3.9).
    """

    machine: str
    start: int
    end: int

    @property
    def duration(self) -> int:
        return self.end - self.start

    def covers(self, t: float) -> bool:
        """Whether the machine is down at game time `t`."""
        return self.start <= t < self.end


@dataclass(frozen=True)
class OrderSpec:
    """One row of the fixed order table (rules §6.2); ranges are inclusive integers."""

    id: int
    complexity: Complexity
    quantity: int
    start_range: IntRange
    duration_range: IntRange
    lead_range: IntRange
    allow_overtime: bool = False


STANDARD_PRODUCTION_TIME = 900
"""The production time the §6.2 table is written for, game seconds."""


def order_schedule(config: RulesConfig) -> tuple[OrderSpec, ...]:
    """The eight order rows of rules §6.2, with the phase lengths taken from `config`.

    Args:
        config: supplies `production_time` (900 s) and `overtime` (300 s), which
            define the standing order 1, the latest start of order 4, the
            lead time of order 7 (active from 0) and the overtime order 8.

    Returns:
        The rows in id order.
    """
    p = int(config.production_time)
    ot = int(config.overtime)
    # The table is written for 900 s; a shorter or longer production phase (a
    # quick test game, say) scales every time in it by p / 900.
    factor = p / STANDARD_PRODUCTION_TIME

    def span(low: int, high: int) -> tuple[int, int]:
        return (round(low * factor), round(high * factor))

    c0_duration, c0_lead = span(60, 180), span(120, 240)
    return (
        OrderSpec(1, Complexity.C0, 1, (0, 0), (p, p), (p, p)),
        OrderSpec(2, Complexity.C0, 1, span(200, 400), c0_duration, c0_lead),
        OrderSpec(3, Complexity.C0, 2, span(300, 700), c0_duration, c0_lead),
        OrderSpec(4, Complexity.C0, 1, (round(700 * factor), p), c0_duration, c0_lead),
        OrderSpec(5, Complexity.C1, 1, span(500, 700), span(90, 150), span(300, 500)),
        OrderSpec(6, Complexity.C2, 1, span(600, 720), span(120, 180), span(480, 780)),
        OrderSpec(7, Complexity.C3, 1, span(600, 720), span(120, 180), (p, p)),
        OrderSpec(8, Complexity.C0, 1, (p, p), (ot, ot), (0, 0), allow_overtime=True),
    )


@dataclass
class GameParameters:
    """Everything `parameterize` draws for one game; identical for both teams."""

    rs_colors: dict[str, tuple[RingColor, RingColor]]
    """{"RS1": (L1, L2), "RS2": (L3, L4)}; first colour = slide 1 (rules §4.2)."""
    ring_requirements: dict[RingColor, int]
    """Additional bases each ring colour needs: one colour 2, one 1, two 0 (§4.3)."""
    orders: list[Order]
    """Sorted by id."""
    down_periods: list[DownPeriod]
    """One RS and one CS, in that order (§3.9)."""

    def cc_of(self, color: RingColor) -> int:
        """The cost class of a ring colour: the additional bases it needs (0, 1 or 2)."""
        return self.ring_requirements[color]

    def ring_info(self) -> list[dict[str, Any]]:
        """The RingInfo message content: all four colours in `RingColor` order (§9.3)."""
        return [
            {"ring_color": color.value, "raw_material": self.ring_requirements[color]}
            for color in RingColor
        ]

    def active_orders(self, t: float) -> list[Order]:
        """Orders announced at game time `t`, sorted by id (what OrderInfo lists, §9.3)."""
        return [o for o in self.orders if o.is_active(t)]

    def order(self, order_id: int) -> Order:
        """The order with this id.

        Raises:
            KeyError: if there is no such order.
        """
        for o in self.orders:
            if o.id == order_id:
                return o
        raise KeyError(f"no order with id {order_id}")


def parameterize(rng: random.Random, config: RulesConfig) -> GameParameters:
    """Draw one game's parameters (rules §3.9, §4.2, §4.3, §6.2, §6.3).

    The draws happen in this fixed order, all from `rng`:

    1. Ring colours: L = list(RingColor), `rng.shuffle(L)`; RS1 gets (L1, L2)
       and RS2 gets (L3, L4).
    2. Requirements: `rng.shuffle([1, 3])` gives (i, j); Li needs 2 additional
       bases, Lj needs 1, L2 and L4 need 0.
    3. Orders 1..8 in id order (table `order_schedule`), each with these draws
       in turn: start = randint(start range); end = start + randint(duration
       range) (if end > production_time and the order does not allow overtime,
       the window is shifted to end at production_time, keeping its duration,
       §6.3 b); activate_at = max(start - randint(lead range), 0), using the
       shifted start; gate = randint(1, 3); base = choice(ORDER_BASE_COLORS);
       cap = choice(ORDER_CAP_COLORS); rings = rng.sample(list(RingColor), k)
       for complexity Ck, i.e. the first k colours of a fresh random
       permutation (C0 draws nothing here). Degenerate ranges such as (0, 0)
       are still drawn with randint, so every order consumes the same draws.
    4. Down periods, for "RS" then "CS": machine = f"{type}{randint(1, 2)}";
       d = randint(*config.down_duration); start = randint(1, production_time - d);
       end = start + d.

    Args:
        rng: the game's seeded generator; this function advances it.
        config: the rules; uses `production_time`, `overtime` and `down_duration`.

    Returns:
        The parameters, identical for both teams.
    """
    production_time = int(config.production_time)

    # (1) ring colours per RS (§4.2)
    colors = list(RingColor)
    rng.shuffle(colors)
    rs_colors = {"RS1": (colors[0], colors[1]), "RS2": (colors[2], colors[3])}

    # (2) additional-base requirements (§4.3): the first colour of each RS gets 1 or 2
    firsts = [1, 3]
    rng.shuffle(firsts)
    i, j = firsts
    by_color = {colors[i - 1]: 2, colors[j - 1]: 1, colors[1]: 0, colors[3]: 0}
    ring_requirements = {color: by_color[color] for color in RingColor}

    # (3) orders (§6.2, §6.3)
    orders = [_draw_order(rng, spec, production_time) for spec in order_schedule(config)]

    # (4) planned down times (§3.9, durations per the decisions)
    down_periods: list[DownPeriod] = []
    for machine_type in DOWN_TYPES:
        machine = f"{machine_type}{rng.randint(1, 2)}"
        duration = rng.randint(*config.down_duration)
        duration = min(duration, max(production_time // 3, 1))  # short test games
        start = rng.randint(1, max(production_time - duration, 1))
        down_periods.append(DownPeriod(machine, start, start + duration))

    params = GameParameters(rs_colors, ring_requirements, orders, down_periods)
    log.debug(
        "parameterized: rs=%s requirements=%s down=%s",
        rs_colors,
        ring_requirements,
        down_periods,
    )
    return params


def _draw_order(rng: random.Random, spec: OrderSpec, production_time: int) -> Order:
    start = rng.randint(*spec.start_range)
    end = start + rng.randint(*spec.duration_range)
    if end > production_time and not spec.allow_overtime:
        # §6.3 b: keep the duration, move the window to end with production.
        start -= end - production_time
        end = production_time
    activate_at = max(start - rng.randint(*spec.lead_range), 0)
    gate = rng.randint(1, 3)
    base = rng.choice(ORDER_BASE_COLORS)
    cap = rng.choice(ORDER_CAP_COLORS)
    rings = tuple(rng.sample(list(RingColor), spec.complexity.rings))
    return Order(
        id=spec.id,
        complexity=spec.complexity,
        quantity_requested=spec.quantity,
        base_color=base,
        ring_colors=rings,
        cap_color=cap,
        delivery_period=(start, end),
        delivery_gate=gate,
        activate_at=activate_at,
        allow_overtime=spec.allow_overtime,
    )
