"""Goal selection of the `pddl` agent: which goal an idle robot works on next.

Chosen the way a human would: deliver the order worth most points per second
that can still make its window, or get one ready (buffer a cap at a CS, load
a base onto an RS slide), or clear a machine a failed plan left PREPARED. The
other robots' remaining plans count as done (`Pending`), so two robots do
not fetch the same cap; `expected_knowledge` is the knowledge a robot's
problem starts from.

Also here: the robot's `Job` (its goal and plan), the order estimates
(`order_value`, `order_seconds`) and the cooldown keys of goals.

`GoalSelection` is a mixin of `PddlAgent` (in `agent`), which calls
`choose_goal` from `next_task` and `expected_knowledge` when it plans;
`agent` re-exports the public names.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from sim_ctrl.agents.pddl.planner import Step
from sim_ctrl.agents.pddl.problem import (
    BufferCapGoal,
    ClearGoal,
    DeliverGoal,
    FillSlideGoal,
    Goal,
    Knowledge,
    Piece,
    Problem,
    cap_station_for,
    ring_bases_needed,
    ring_station_for,
    shelf_cap,
)
from sim_ctrl.protocol.tasks import TaskAgent
from sim_ctrl.protocol.world import Order, World

__all__ = [
    "C0_SECONDS",
    "HOLD_LIMIT",
    "MAX_RING_JOBS",
    "MAX_SLIDE",
    "MAX_SLIDE_RUNS",
    "PRE_CAP_POINTS",
    "RING_SECONDS",
    "STALE_GRACE",
    "STEP_POINTS",
    "GoalSelection",
    "Job",
    "Pending",
    "order_estimates",
    "order_seconds",
    "order_value",
]

# ---- estimates used to choose orders (game seconds) --------------------------
C0_SECONDS = 110.0
"""From taking a C0 to its delivery when its cap is buffered: base, cap, DS."""
RING_SECONDS = 80.0
"""Added per ring: drive, put, 40–60 s at the RS, fetch."""
DELIVER_SECONDS = 25.0
"""From holding a finished product to the DS having it: drive, prepare, put
(the DS's processing comes on top)."""
HOLD_LIMIT = 120.0
"""Start an order at most this long before its window would let us deliver it:
a finished product waits in a robot's gripper, and that robot does nothing."""
STEP_POINTS = {0: 5, 1: 10, 2: 20}
"""Ring step points by additional bases of the colour (docs/rules.md §6)."""
PRE_CAP_POINTS = {1: 10, 2: 30, 3: 80}
"""Pre-cap points by the number of rings (docs/rules.md §6)."""

# ---- goal limits ------------------------------------------------------------
MAX_SLIDE_RUNS = 1
"""Robots fetching bases for slides at once."""
STALE_GRACE = 10.0
"""Game seconds a machine left PREPARED may wait for a plan to use it before it is cleared."""
MAX_RING_JOBS = 2
"""Products with rings in work at once (and one robot fewer than the team has):
each holds a robot for minutes and a cap from the start, so one robot stays free
for caps, bases and C0 orders."""
MAX_SLIDE = 3
"""Most additional bases an RS may hold; a fourth breaks it (docs/rules.md)."""


@dataclass
class Job:
    """A robot working on one goal: its current plan and where it is in it."""

    robot: str
    goal: Goal
    problem: Problem | None = None
    steps: list[Step] = field(default_factory=list)
    next: int = 0
    failures: int = 0
    orders_seen: frozenset[int] = frozenset()
    """The orders announced when the goal was chosen."""

    @property
    def remaining(self) -> list[Step]:
        return self.steps[self.next :]

    @property
    def order_id(self) -> int | None:
        return self.goal.order.id if isinstance(self.goal, DeliverGoal) else None


@dataclass
class Pending:
    """What the remaining plans of some jobs will still do."""

    fills: Counter[str] = field(default_factory=Counter)
    consumes: Counter[str] = field(default_factory=Counter)
    retrieves: Counter[str] = field(default_factory=Counter)
    mounts: Counter[str] = field(default_factory=Counter)
    shelf: dict[str, set[str]] = field(default_factory=dict)
    machines: set[str] = field(default_factory=set)


def order_value(world: World, order: Order, on_time: bool) -> int:
    """Points a delivery of `order` earns (docs/rules.md §6; additional bases aside)."""
    rings = sum(STEP_POINTS.get(world.ring_requirements.get(c, 0), 5) for c in order.ring_colors)
    pre_cap = PRE_CAP_POINTS.get(len(order.ring_colors), 0)
    return rings + pre_cap + 10 + (20 if on_time else 5)


DEFAULT_PROCESSING = {"bs": 4.0, "cs": 20.0, "ds": 30.0, "rs": 50.0, "transfer": 1.0}
"""Mean machine durations of the default rules, in the estimates above (game s)."""
DEFAULT_SPEED = 0.6
"""Robot speed of the default rules, in the estimates above (m per game s)."""


def _mean(config: dict[str, Any], key: str, default: float) -> float:
    value = config.get(key)
    if isinstance(value, list | tuple) and len(value) == 2:
        return (float(value[0]) + float(value[1])) / 2
    return default


def order_estimates(config: dict[str, Any] | None) -> tuple[float, float]:
    """(C0 seconds, seconds per ring) under the rules in `config` (hello's config).

    `C0_SECONDS` and `RING_SECONDS` hold for the default rules; the machine
    durations in them are replaced by the configured means and the rest
    (driving, handling, waiting) scales with the robot speed, so that the
    agent neither starts orders it cannot finish when machines are slow nor
    gives up on orders it could finish when they are fast.
    """
    config = config or {}
    d = DEFAULT_PROCESSING
    speed = float(config.get("robot_speed", DEFAULT_SPEED)) or DEFAULT_SPEED
    travel = DEFAULT_SPEED / speed
    transfer = float(config.get("output_transfer_time", d["transfer"]))
    bs = _mean(config, "bs_dispense_time", d["bs"])
    cs = _mean(config, "cs_processing_time", d["cs"])
    ds = _mean(config, "ds_processing_time", d["ds"])
    rs = _mean(config, "rs_processing_time", d["rs"])
    c0_fixed = d["bs"] + d["cs"] + d["ds"] + 2 * d["transfer"]
    c0 = (C0_SECONDS - c0_fixed) * travel + bs + cs + ds + 2 * transfer
    ring = (RING_SECONDS - d["rs"] - d["transfer"]) * travel + rs + transfer
    return c0, ring


def order_seconds(order: Order, config: dict[str, Any] | None = None) -> float:
    """Estimated seconds from taking `order` to its delivery (see `order_estimates`)."""
    c0, ring = order_estimates(config)
    return c0 + ring * len(order.ring_colors)


class GoalSelection(TaskAgent):
    """Choosing goals and what the other robots' plans will still do; a mixin of `PddlAgent`.

    The attributes are set by `PddlAgent.__init__` and `PddlAgent.setup`.
    """

    knowledge: Knowledge
    jobs: dict[str, Job]
    cooldown: dict[str, float]
    stale: dict[str, float]
    owner: dict[str, str]
    prefix: str
    production_end: float
    overtime: float
    max_ring_jobs: int
    _estimates: tuple[dict[str, Any], tuple[float, float]] | None = None

    # ---- what the other robots' plans will do -------------------
    def pending(self, exclude: str | None = None) -> Pending:
        """What the other robots' remaining plans will do (all robots if None)."""
        world = self.world
        assert world is not None
        pending = Pending()
        for robot, job in self.jobs.items():
            if robot == exclude or job.problem is None:
                continue
            names = job.problem.names
            for step in job.remaining:
                machine = names.get(step.args.get("m", ""))
                if machine is None:
                    continue
                pending.machines.add(machine)
                if step.operator == "wp-put-slide-cc":
                    pending.fills[machine] += 1
                elif step.operator in ("rs-mount-ring", "rs-spoil"):
                    color = step.args["col"].upper()
                    pending.consumes[machine] += world.ring_requirements.get(color, 0)
                elif step.operator == "cs-retrieve-cap":
                    pending.retrieves[machine] += 1
                elif step.operator == "cs-mount-cap":
                    pending.mounts[machine] += 1
                elif step.operator == "wp-get-shelf":
                    pending.shelf.setdefault(machine, set()).add(step.args["spot"].upper())
        return pending

    def caps_expected(self, cs: str, pending: Pending) -> int:
        """Caps `cs` will have once the plans in `pending` are done."""
        buffered = 1 if self.knowledge.cap_buffered.get(cs) else 0
        return buffered + pending.retrieves[cs] - pending.mounts[cs]

    def slide_expected(self, rs: str, pending: Pending) -> int:
        return self.knowledge.slide.get(rs, 0) + pending.fills[rs] - pending.consumes[rs]

    def slide_has_room(self, rs: str, pending: Pending) -> bool:
        assert self.world is not None
        if self.world.machine_state(rs) in ("BROKEN", ""):
            return False
        return self.knowledge.slide.get(rs, 0) + pending.fills[rs] < MAX_SLIDE

    def expected_knowledge(self, robot: str) -> tuple[Knowledge, set[str]]:
        """The knowledge a problem for `robot` starts from, and the machines to assume IDLE."""
        pending = self.pending(exclude=robot)
        known = self.knowledge
        caps: dict[str, str | None] = {}
        for cs in (f"{self.prefix}-CS1", f"{self.prefix}-CS2"):
            assert self.world is not None
            caps[cs] = shelf_cap(self.world, cs) if self.caps_expected(cs, pending) > 0 else None
        slide = {
            rs: max(0, self.slide_expected(rs, pending))
            for rs in (f"{self.prefix}-RS1", f"{self.prefix}-RS2")
        }
        shelf = {cs: set(spots) for cs, spots in known.shelf_taken.items()}
        for cs, spots in pending.shelf.items():
            shelf.setdefault(cs, set()).update(spots)
        # Another robot's machines are shown as it will leave them (IDLE), except
        # one holding a piece of this robot's: that one it has to fetch itself.
        busy = {m for m in pending.machines if self.owner.get(m) != robot} - set(self.stale)
        pieces = {
            name: piece
            for name, piece in known.pieces.items()
            if name == robot
            or (
                name not in busy
                and name not in self.robot_names
                and self.owner.get(name, robot) == robot
            )
        }
        return Knowledge(caps, slide, shelf, pieces), busy

    # ---- choosing goals -----------------------------------------------------
    def _cooling(self, key: str) -> bool:
        assert self.world is not None
        return self.cooldown.get(key, -math.inf) > self.world.time

    def choose_goal(self, robot: str, pending: Pending | None = None) -> Goal | None:
        """The most useful goal for `robot` now, or None (goal selection).

        `pending`: `self.pending()` if the caller has it already.
        """
        world = self.world
        assert world is not None
        if not world.machines:
            return None  # no machine info yet: nothing to plan with
        if pending is None:
            pending = self.pending()
        for machine, since in sorted(self.stale.items()):
            waited = world.time - since >= STALE_GRACE
            if waited and machine not in pending.machines and not self._cooling(machine):
                return ClearGoal(machine)
        rings_blocked = False
        for order in self._ranked_orders():
            if order.ring_colors and rings_blocked:
                continue  # a better product with rings waits for these caps and bases
            goal = self._order_or_prerequisite(order, pending)
            if goal is not None:
                return goal
            rings_blocked = rings_blocked or bool(order.ring_colors)
        for cs in (f"{self.prefix}-CS1", f"{self.prefix}-CS2"):
            goal = self._buffer_goal(cs, pending)
            if goal is not None:
                return goal
        for rs in self._slides_by_need(pending):
            goal = self._fill_goal(rs, pending)
            if goal is not None:
                return goal
        return None

    def _ranked_orders(self) -> list[Order]:
        world = self.world
        assert world is not None
        working = Counter(job.order_id for job in self.jobs.values())
        ring_jobs = sum(
            1
            for job in self.jobs.values()
            if isinstance(job.goal, DeliverGoal) and job.goal.order.ring_colors
        )
        ranked: list[tuple[float, int, int, Order]] = []
        c0, ring = self._order_estimates()  # what order_seconds adds up, once
        color = world.color
        for order in world.orders.values():
            if order.remaining(color) - working[order.id] <= 0:
                continue
            if self._cooling(f"order-{order.id}"):
                continue
            if order.ring_colors and ring_jobs >= self.max_ring_jobs:
                continue
            done = world.time + (c0 + ring * len(order.ring_colors))
            start, end = order.delivery_period_begin, order.delivery_period_end
            if max(done, start) > self._game_end() or start - done > HOLD_LIMIT:
                continue
            value = order_value(world, order, on_time=done <= end)
            rate = value / max(max(done, start) - world.time, 1.0)
            ranked.append((-rate, end, order.id, order))
        ranked.sort(key=lambda entry: entry[:3])
        return [entry[3] for entry in ranked]

    def _order_estimates(self) -> tuple[float, float]:
        """`order_estimates` of the game's rules (computed once: the rules do not change)."""
        assert self.world is not None
        config = self.world.config
        known = self._estimates
        if known is None or known[0] is not config:
            known = self._estimates = (config, order_estimates(config))
        return known[1]

    def _game_end(self) -> float:
        assert self.world is not None
        return self.production_end + (self.overtime if self.world.overtime else 0.0)

    def _order_or_prerequisite(self, order: Order, pending: Pending) -> Goal | None:
        """Deliver `order` if its cap and ring bases will be there, else get them."""
        world = self.world
        assert world is not None
        cs = cap_station_for(world, order.cap_color)
        if self.caps_expected(cs, pending) < 1:
            return self._buffer_goal(cs, pending)
        for color in order.ring_colors:
            if ring_station_for(world, color) is None:
                return None  # no machine info yet
        for rs, need in ring_bases_needed(world, order).items():
            if self.slide_expected(rs, pending) < need:
                return self._fill_goal(rs, pending)
        return DeliverGoal(order)

    def _buffer_goal(self, cs: str, pending: Pending) -> Goal | None:
        assert self.world is not None
        if self.knowledge.cap_buffered.get(cs) or pending.retrieves[cs] or pending.mounts[cs]:
            return None  # it has a cap, or another robot is about to change that
        if self._cooling(cs):
            return None
        if self.world.machine_state(cs) in ("", "BROKEN"):
            return None
        slides = [rs for rs in self._slides_by_need(pending) if self.slide_has_room(rs, pending)]
        return BufferCapGoal(cs, slides[0] if slides else None)

    def _fill_goal(self, rs: str, pending: Pending) -> Goal | None:
        if not self.slide_has_room(rs, pending) or self._cooling(rs):
            return None
        runs = sum(isinstance(job.goal, FillSlideGoal) for job in self.jobs.values())
        if runs >= MAX_SLIDE_RUNS:
            return None  # they would only queue at the BS
        return FillSlideGoal(rs)

    def _slides_by_need(self, pending: Pending) -> list[str]:
        """The RSs, the one whose active orders lack the most bases first."""
        world = self.world
        assert world is not None
        need: Counter[str] = Counter()
        color = world.color
        for order in world.orders.values():
            if order.remaining(color) > 0:
                for rs, n in ring_bases_needed(world, order).items():
                    need[rs] += n
        stations = [f"{self.prefix}-RS1", f"{self.prefix}-RS2"]
        return sorted(stations, key=lambda rs: -(need[rs] - self.slide_expected(rs, pending)))

    def _goal_key(self, goal: Goal) -> str:
        if isinstance(goal, DeliverGoal):
            return f"order-{goal.order.id}"
        if isinstance(goal, BufferCapGoal):
            return goal.cs
        if isinstance(goal, ClearGoal):
            return goal.machine
        return goal.rs

    def _still_wanted(self, job: Job) -> bool:
        """Whether a goal is worth replanning after a failure (False: choose again)."""
        world = self.world
        assert world is not None
        if not isinstance(job.goal, DeliverGoal):
            return True
        order = world.orders.get(job.goal.order.id)
        if order is None or order.remaining(world.color) <= 0:
            return False
        # What is left to do, from the furthest piece of ours for this order.
        done = [
            piece.progress(order)
            for name, piece in self.knowledge.pieces.items()
            if name == job.robot or self.owner.get(name) == job.robot
        ]
        rings = len(order.ring_colors) - max((d for d in done if d is not None), default=0)
        c0, ring = order_estimates(world.config)
        finish = world.time + c0 + ring * rings
        if any(self._finished(piece, order) for piece in self._pieces_of(job)):
            # Only the delivery is left (a blocked DS side, say): not a whole product.
            travel = DEFAULT_SPEED / (float(world.config.get("robot_speed", 0)) or DEFAULT_SPEED)
            ds = _mean(world.config, "ds_processing_time", DEFAULT_PROCESSING["ds"])
            finish = world.time + DELIVER_SECONDS * travel + ds
        return max(finish, order.delivery_period_begin) <= self._game_end()

    def _pieces_of(self, job: Job) -> list[Piece]:
        return [
            piece
            for name, piece in self.knowledge.pieces.items()
            if name == job.robot or self.owner.get(name) == job.robot
        ]

    @staticmethod
    def _finished(piece: Piece, order: Order) -> bool:
        return piece.progress(order) == len(order.ring_colors) and piece.cap == order.cap_color
