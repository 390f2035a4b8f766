"""Points: the scoring table of docs/rules.md §6, delivery resolution, the scoreboard.

The simulator's `Game` calls `resolve_delivery` when a delivery station
finishes (PROCESSED) with the workpiece it held, `additional_base_entry` when a
base is fed into a ring station, and `obstruction_entry` when a team feeds an
opponent's machine; it records every returned (points, reason) pair on its
`Scoreboard`. The values are rules (docs/rules.md §6, rules §7.1), not tunables, so
they are constants here and not fields of `RulesConfig`.

Deviations from refbox 1.1.0, per "Decisions for our simulator" in
`docs/rules.md`: every ring scores its CC step (no
de-duplication, overriding §7.5), a delivered intermediate product scores 0,
obstruction is -20, and there are no pending reports and no gate-0 wildcard.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

from sim_ctrl.protocol.vocabulary import BaseColor, CapColor, Complexity, RingColor, Team
from sim_ctrl.sim.orders import ORDER_BASE_COLORS, Order

log = logging.getLogger(__name__)

# --- the scoring table of docs/rules.md / rules §7.1 ---
ADDITIONAL_BASE_POINTS = 2
"""Feeding an additional base into a ring station, paid at once (rules §7.2)."""
CC_STEP_POINTS: dict[int, int] = {0: 5, 1: 10, 2: 20}
"""Per mounted ring, by the additional bases its colour needs (cost class)."""
PRECAP_POINTS: dict[Complexity, int] = {Complexity.C1: 10, Complexity.C2: 30, Complexity.C3: 80}
"""Mounting the last ring of a C1/C2/C3 product."""
CAP_POINTS = 10
DELIVERY_POINTS = 20
"""Delivery inside the order's window."""
LATE_DELIVERY_POINTS = 5
"""Delivery MAX_LATENESS seconds or more after the window."""
WRONG_DELIVERY_POINTS = 1
"""Wrong gate, or more than the requested quantity (rules §7.6)."""
MAX_LATENESS = 10
"""Seconds after the window end during which the delayed formula applies."""
LATENESS_STEP_POINTS = 1.5
"""Points lost per full second late: the competition's ⌊15 − ⌊T_d − T_e⌋·1.5 + 5⌋."""
OBSTRUCTION_POINTS = -20
"""Feeding a workpiece into a machine of the opposing team."""
FALSE_DELIVERY_POINTS = 0
"""Delivering an intermediate product (docs/rules.md §6, "False delivery")."""

PRODUCTION_PHASE = "PRODUCTION"

LATE_GRACE_SUFFIX = " (late delivery grace time)"
TOO_LATE_SUFFIX = " (too late delivery)"
WRONG_GATE_SUFFIX = " (wrong delivery gate)"
TOO_SOON_SUFFIX = " (too soon, before time window)"
TOO_MANY_SUFFIX = " (too many)"
INTERMEDIATE_REASON = "False delivery: intermediate product"


@dataclass(frozen=True)
class PointEntry:
    """One line of the point log (rules §7.12, report §10.2 `points`)."""

    game_time: float
    team: Team
    points: int
    reason: str
    phase: str = PRODUCTION_PHASE

    def to_report(self) -> dict[str, Any]:
        return {
            "game-time": self.game_time,
            "team": self.team.value,
            "points": self.points,
            "reason": self.reason,
            "phase": self.phase,
        }


@dataclass(frozen=True)
class Product:
    """What a workpiece is made of when it is delivered; `cap_color` None = not capped."""

    base_color: BaseColor
    ring_colors: tuple[RingColor, ...]
    cap_color: CapColor | None


class DeliveryKind(StrEnum):
    """The outcome of one delivery (rules §7.10 rules 1–6, plus our additions)."""

    IN_WINDOW = "in-window"
    LATE = "late"
    WRONG_GATE = "wrong-gate"
    TOO_SOON = "too-soon"
    TOO_MANY = "too-many"
    INVALID = "invalid"
    """No order of any state asks for this product (rule 6)."""
    INTERMEDIATE = "intermediate"
    """Not a final product: uncapped, or a base no order uses (seed "False delivery")."""
    UNMATCHED = "unmatched"
    """Matches only inactive orders, or the gate is wrong while an inactive order has it.
    The refbox would keep the report pending (rule 7); we drop it, per the decisions."""


@dataclass
class DeliveryOutcome:
    kind: DeliveryKind
    order_id: int | None
    """The order the delivery was attributed to; None for intermediate/invalid/unmatched."""
    entries: list[tuple[int, str]] = field(default_factory=list)
    """(points, reason) pairs to record for the delivering team, in award order."""

    @property
    def points(self) -> int:
        return sum(points for points, _ in self.entries)

    @property
    def counted(self) -> bool:
        """Whether the order's delivered count went up (its OrderInfo changed)."""
        return self.kind in (DeliveryKind.IN_WINDOW, DeliveryKind.LATE, DeliveryKind.TOO_MANY)


def delivery_part(t: float, end: float) -> tuple[int, str]:
    """The delivery points and reason suffix for a delivery at `t` to a window ending at `end`.

    Seed Table 1 and rules §7.4: 20 up to the end; for Δ = t − end with
    0 < Δ < 10 s, ⌊15 − ⌊Δ⌋·1.5 + 5⌋ (20, 18, 17, 15, 14, 12, 11, 9, 8, 6);
    5 from Δ = 10 s on. Only meaningful for t >= the window start.

    Args:
        t: delivery game time, seconds.
        end: the order's window end, seconds.

    Returns:
        (points, suffix), the suffix being "" in the window, " (late delivery
        grace time)" or " (too late delivery)".
    """
    delta = t - end
    if delta <= 0:
        return DELIVERY_POINTS, ""
    if delta < MAX_LATENESS:
        return math.floor(DELIVERY_POINTS - math.floor(delta) * LATENESS_STEP_POINTS), (
            LATE_GRACE_SUFFIX
        )
    return LATE_DELIVERY_POINTS, TOO_LATE_SUFFIX


def _preference(team: Team) -> Callable[[Order], tuple[int, int, int]]:
    # §7.10 rule 1: largest remaining quantity, then earliest window end, then
    # the higher id (what CLIPS picked in an exact tie). Used for every rule so
    # that the choice is always deterministic.
    def key(o: Order) -> tuple[int, int, int]:
        return (o.remaining(team), -o.end, o.id)

    return key


def _full_award(
    order: Order,
    product: Product,
    t: float,
    ring_requirements: Mapping[RingColor, int],
) -> list[tuple[int, str]]:
    entries: list[tuple[int, str]] = []
    for color in product.ring_colors:
        cc = ring_requirements[color]
        entries.append((CC_STEP_POINTS[cc], f"Mounted CC{cc} ring of CC{cc} for order {order.id}"))
    if product.ring_colors:
        entries.append(
            (
                PRECAP_POINTS[order.complexity],
                f"Mounted last ring for complexity {order.complexity.value} order {order.id}",
            )
        )
    entries.append((CAP_POINTS, f"Mounted cap for order {order.id}"))
    points, suffix = delivery_part(t, order.end)
    entries.append((points, f"Delivered item for order {order.id}{suffix}"))
    return entries


def resolve_delivery(
    orders: Sequence[Order],
    team: Team,
    product: Product,
    gate: int,
    t: float,
    ring_requirements: Mapping[RingColor, int],
) -> DeliveryOutcome:
    """Match a finished delivery to one order and score it (rules §7.4, §7.6, §7.10).

    This function updates the chosen order itself: on "in-window", "late" and
    "too-many" it increments the team's delivered count
    (`Order.record_delivery`). The caller only records the returned entries
    for `team` at time `t` (and re-sends OrderInfo when `outcome.counted`).

    The checks, first match wins:

    - uncapped product, or a base no order uses -> "intermediate", 0 points;
    - M = orders asking exactly for (base, rings in order, cap); M empty ->
      "invalid", no entries (rule 6);
    - among the active orders of M with delivery_gate == gate: remaining > 0
      and start <= t <= end -> "in-window" (rule 1); remaining > 0 and t > end
      -> "late" (rule 2); t < start -> "too-soon", 0 points (rule 4);
      remaining <= 0 -> "too-many", 1 point (rule 5). Among several candidates
      the largest remaining wins, then the earliest end, then the higher id;
    - some active order of M has another gate and no order of M (active or
      not) has this gate -> "wrong-gate", 1 point (rule 3);
    - otherwise "unmatched", no entries: the refbox would keep the report
      pending (rule 7); per the decisions there are no pending reports.

    "in-window" and "late" get the full award: each ring its CC step (no
    de-duplication, per the decisions), the pre-cap points if there are rings,
    the cap points and the delivery part (`delivery_part`).

    Args:
        orders: the game's orders (all of them, active or not).
        team: the delivering team.
        product: the delivered workpiece.
        gate: the gate the delivery station was prepared with.
        t: the game time the delivery station finished.
        ring_requirements: additional bases per ring colour (its CC).

    Returns:
        The outcome with its (points, reason) entries.
    """
    if product.cap_color is None or product.base_color not in ORDER_BASE_COLORS:
        log.debug("delivery by %s at %.1f: intermediate %s", team, t, product)
        return DeliveryOutcome(
            DeliveryKind.INTERMEDIATE, None, [(FALSE_DELIVERY_POINTS, INTERMEDIATE_REASON)]
        )

    matching = [
        o
        for o in orders
        if o.base_color == product.base_color
        and o.ring_colors == tuple(product.ring_colors)
        and o.cap_color == product.cap_color
    ]
    if not matching:
        log.debug("delivery by %s at %.1f: invalid %s", team, t, product)
        return DeliveryOutcome(DeliveryKind.INVALID, None, [])

    active = [o for o in matching if o.is_active(t)]
    at_gate = [o for o in active if o.delivery_gate == gate]
    prefer = _preference(team)

    in_window = [o for o in at_gate if o.remaining(team) > 0 and o.start <= t <= o.end]
    late = [o for o in at_gate if o.remaining(team) > 0 and t > o.end]
    too_soon = [o for o in at_gate if t < o.start]
    too_many = [o for o in at_gate if o.remaining(team) <= 0]

    outcome: DeliveryOutcome
    if in_window or late:
        kind = DeliveryKind.IN_WINDOW if in_window else DeliveryKind.LATE
        order = max(in_window or late, key=prefer)
        entries = _full_award(order, product, t, ring_requirements)
        order.record_delivery(team)
        outcome = DeliveryOutcome(kind, order.id, entries)
    elif too_soon:
        order = max(too_soon, key=prefer)
        reason = f"Delivered item for order {order.id}{TOO_SOON_SUFFIX}"
        outcome = DeliveryOutcome(DeliveryKind.TOO_SOON, order.id, [(0, reason)])
    elif too_many:
        order = max(too_many, key=prefer)
        order.record_delivery(team)
        reason = f"Delivered item for order {order.id}{TOO_MANY_SUFFIX}"
        outcome = DeliveryOutcome(
            DeliveryKind.TOO_MANY, order.id, [(WRONG_DELIVERY_POINTS, reason)]
        )
    elif active and not any(o.delivery_gate == gate for o in matching):
        order = max(active, key=prefer)
        reason = f"Delivered item for order {order.id}{WRONG_GATE_SUFFIX}"
        outcome = DeliveryOutcome(
            DeliveryKind.WRONG_GATE, order.id, [(WRONG_DELIVERY_POINTS, reason)]
        )
    else:
        outcome = DeliveryOutcome(DeliveryKind.UNMATCHED, None, [])
    log.debug(
        "delivery by %s at %.1f gate %d: %s order %s, %d points",
        team,
        t,
        gate,
        outcome.kind,
        outcome.order_id,
        outcome.points,
    )
    return outcome


def additional_base_entry(machine: str) -> tuple[int, str]:
    """The +2 for a base fed into ring station `machine` (e.g. "C-RS1"), rules §7.2."""
    return ADDITIONAL_BASE_POINTS, f"Added additional base to {machine}"


def obstruction_entry(machine: str) -> tuple[int, str]:
    """The −20 for the team that fed a workpiece into opponent machine `machine` (rules §6)."""
    return OBSTRUCTION_POINTS, f"Obstruction: workpiece fed into opponent machine {machine}"


OBSTRUCTION_OVER_CAP_REASON = "Obstruction: more tries at opponent machines (over the event cap)"
"""The one entry that sums a team's obstruction penalties once its requests' events
are no longer stored (`Game.team_event_cap`): the score stays exact, the log bounded."""


def off_limits_entry(machine: str, skill: str) -> tuple[int, str]:
    """The −20 for a team whose robot tried `skill` (take, put or feed) at the
    opponent's machine `machine`: refused, and scored as an obstruction."""
    action = "take from" if skill == "get_product_from" else "put into"
    return OBSTRUCTION_POINTS, f"Obstruction: tried to {action} opponent machine {machine}"


_REASON_KINDS: tuple[tuple[re.Pattern[str], str], ...] = (
    (re.compile(r"^(Mounted CC\d ring) of CC\d for order \d+$"), r"\1"),
    (re.compile(r"^(Mounted last ring for complexity C\d) order \d+$"), r"\1"),
    (re.compile(r"^(Mounted cap) for order \d+$"), r"\1"),
    (re.compile(r"^(Delivered item) for order \d+(.*)$"), r"\1\2"),
    (re.compile(r"^(Added additional base) to .*$"), r"\1"),
    (re.compile(r"^(Obstruction):.*$"), r"\1"),
    (re.compile(r"^(False delivery):.*$"), r"\1"),
)


def reason_kind(reason: str) -> str:
    """A point reason without its order id or machine, for summaries.

    "Mounted CC1 ring of CC1 for order 5" -> "Mounted CC1 ring";
    "Delivered item for order 3 (too many)" -> "Delivered item (too many)";
    "Added additional base to C-RS2" -> "Added additional base". A reason of
    no known shape is returned unchanged.
    """
    for pattern, template in _REASON_KINDS:
        match = pattern.match(reason)
        if match:
            return match.expand(template)
    return reason


_NO_SUMS: dict[str, int] = {}
"""The sums of a team without entries (never changed)."""


class Scoreboard:
    """The point log of one game, in insertion (= game time) order."""

    def __init__(self) -> None:
        self.entries: list[PointEntry] = []
        # Running sums per team and phase over entries[:_summed]: the game state
        # carries the score about twice a game second, so no rescan per message.
        self._summed = 0
        self._phase_sums: dict[Team, dict[str, int]] = {}
        self._folds: dict[tuple[Team, str], int] = {}
        """Index in `entries` of each (team, reason) that `fold` sums into."""

    def add(
        self, t: float, team: Team, points: int, reason: str, phase: str = PRODUCTION_PHASE
    ) -> PointEntry:
        """Record one point entry and return it."""
        entry = PointEntry(round(t, 3), team, points, reason, phase)
        self.entries.append(entry)
        log.debug("%.1f %s %+d %s", t, team, points, reason)
        return entry

    def fold(self, t: float, team: Team, points: int, reason: str) -> PointEntry:
        """Add `points` to the team's one entry for `reason` (created at `t`, the
        first time): repeated penalties in one line instead of one line each."""
        index = self._folds.get((team, reason))
        if index is None:
            self._folds[team, reason] = len(self.entries)
            return self.add(t, team, points, reason)
        old = self.entries[index]
        entry = self.entries[index] = replace(old, points=old.points + points)
        if index < self._summed:
            sums = self._phase_sums.setdefault(team, {})
            sums[old.phase] = sums.get(old.phase, 0) + points
        return entry

    def add_all(self, t: float, team: Team, entries: Iterable[tuple[int, str]]) -> list[PointEntry]:
        """Record (points, reason) pairs such as `DeliveryOutcome.entries`."""
        return [self.add(t, team, points, reason) for points, reason in entries]

    def total(self, team: Team) -> int:
        """Unclipped sum of all the team's entries (report `total-points`, rules §10.2)."""
        return sum(e.points for e in self.entries if e.team == team)

    def phase_totals(self, team: Team) -> dict[str, int]:
        """Unclipped sum per phase (report `phase-points-<team>`, rules §10.2)."""
        return dict(self._sums(team))

    def game_state_points(self, team: Team) -> int:
        """The score agents see and the game compares: each phase clipped at 0 (rules §1.6)."""
        points = 0
        for total in self._sums(team).values():
            if total > 0:
                points += total
        return points

    def _sums(self, team: Team) -> dict[str, int]:
        """The running sums per phase of `team` (not a copy), caught up with `entries`."""
        entries = self.entries
        if len(entries) != self._summed:
            if len(entries) < self._summed:  # entries were removed: start over
                self._summed, self._phase_sums = 0, {}
            for e in entries[self._summed :]:
                sums = self._phase_sums.setdefault(e.team, {})
                sums[e.phase] = sums.get(e.phase, 0) + e.points
            self._summed = len(entries)
        return self._phase_sums.get(team, _NO_SUMS)

    def by_reason(self, team: Team) -> dict[str, int]:
        """The team's points summed per reason kind (`reason_kind`), in first-seen order."""
        out: dict[str, int] = {}
        for e in self.entries:
            if e.team == team:
                kind = reason_kind(e.reason)
                out[kind] = out.get(kind, 0) + e.points
        return out

    def to_report(self) -> list[dict[str, Any]]:
        """All entries as report `points` records (rules §10.2)."""
        return [e.to_report() for e in self.entries]
