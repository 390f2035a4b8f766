"""The `pddl` reference agent: plan with PDDL, dispatch as ROSPlan does (seed §9).

Goal selection. Each idle robot gets a goal, chosen the way a human would:
deliver the order worth most points per second that can still make its
window, or get one ready (buffer a cap at a CS, load a base onto an RS
slide), or clear a machine a failed plan left PREPARED.

Planning. The goal, the world state and the agent's own bookkeeping (the
knowledge base of seed §9.2) become a PDDL problem over ``domain.pddl``
(`problem.py`) for that robot; pyperplan plans it in process (`planner.py`).

Dispatch (seed §9.3). The robot's task coroutine runs the plan step by step:

- skill operators go through the action mapping (`mapping.py`,
  ``action_mapping.yaml``) to a skill string: `Skill`;
- prepare operators become prepare requests that the runtime resends until
  the machine takes them: `Prepare`;
- machine processes (bs-dispense, cs-retrieve-cap, …) are not sent: the
  dispatcher waits for their outcome in the machine state: `WaitUntil`;
- ``approach`` is bookkeeping and is skipped.

Coordination. Robots work on their own goals at the same time. A machine lock
(`Acquire`) keeps two robots from using one station at once; a problem counts
what the other robots' remaining plans will still do (a cap being buffered,
bases coming to a slide, a machine they will free) as done, and the
dispatcher waits for it, parked away from machine sides, before a step relies
on it. Delivery waits for the order's window.

Replanning. A failed action replans the goal from the new state (a product in
the gripper or at a machine output is kept); a goal without a plan is set
aside for a while; a slide run with nothing at stake makes way when a new
order is announced. New orders are otherwise considered whenever a robot
chooses its next goal.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from sim_ctrl.agents.pddl.mapping import ActionMapping, MappingError
from sim_ctrl.agents.pddl.planner import Planner, PlanningError, Step, tidy
from sim_ctrl.agents.pddl.problem import (
    BufferCapGoal,
    ClearGoal,
    DeliverGoal,
    FillSlideGoal,
    Goal,
    Knowledge,
    Piece,
    Problem,
    build_problem,
    cap_station_for,
    ring_bases_needed,
    ring_station_for,
    shelf_cap,
)
from sim_ctrl.protocol.tasks import (
    Acquire,
    ActionFailed,
    Prepare,
    Skill,
    Task,
    TaskAgent,
    WaitUntil,
)
from sim_ctrl.protocol.world import Order, World

log = logging.getLogger(__name__)

# ---- estimates used to choose orders (game seconds) --------------------------
C0_SECONDS = 110.0
"""From taking a C0 to its delivery when its cap is buffered: base, cap, DS."""
RING_SECONDS = 80.0
"""Added per ring: drive, put, 40–60 s at the RS, fetch."""
HOLD_LIMIT = 120.0
"""Start an order at most this long before its window would let us deliver it:
a finished product waits in a robot's gripper, and that robot does nothing."""
STEP_POINTS = {0: 5, 1: 10, 2: 20}
"""Ring step points by additional bases of the colour (seed Table 1)."""
PRE_CAP_POINTS = {1: 10, 2: 30, 3: 80}
"""Pre-cap points by the number of rings (seed Table 1)."""

# ---- dispatching --------------------------------------------------------------
MAX_REPLANS = 4
"""Failed actions a goal survives (each one replans) before it is given up."""
MAX_SLIDE_RUNS = 1
"""Robots fetching bases for slides at once."""
STALE_GRACE = 10.0
"""Game seconds a machine left PREPARED may wait for a plan to use it before it is cleared."""
REPLAN_DELAY = 5.0
"""Game seconds before replanning a failed goal that had no plan at once."""
GOAL_COOLDOWN = 20.0
"""Game seconds a goal without a plan (or given up) is not chosen again."""
LOCK_TIMEOUT = 150.0
"""Longest wait for a machine another robot uses (a C3 ring can take 60 s)."""
PREPARE_TIMEOUT = 100.0
"""Longest wait for a prepare to be taken: covers a DOWN (30–60 s) or BROKEN (30 s)."""
PROCESS_TIMEOUT = {"BS": 30.0, "CS": 120.0, "RS": 150.0, "DS": 90.0}
"""Longest wait for a machine to finish, by type: processing plus a DOWN period."""
LOCK_ROUNDS = 3
"""Times a robot takes a lock only to find what it waited for gone again, before it replans."""
GUARD_TIMEOUT = 150.0
"""Longest wait for another robot's cap or slide base that this plan counts on."""
PARK_IF_WAITING = 10.0
"""A robot that would wait longer than this for a delivery window parks first."""
MAX_RING_JOBS = 2
"""Products with rings in work at once (and one robot fewer than the team has):
each holds a robot for minutes and a cap from the start, so one robot stays free
for caps, bases and C0 orders."""
MAX_SLIDE = 3
"""Most additional bases an RS may hold; a fourth breaks it (seed §2.2)."""

FREE = frozenset({"IDLE", "WAIT-IDLE"})
"""States in which a machine is about to take a prepare."""
BS_DISPENSING = frozenset({"PROCESSING", "PROCESSED", "READY-AT-OUTPUT"})
"""States in which a BS has taken its prepare (it never shows PREPARED)."""
EXCLUSIVE_PROPERTIES = frozenset({"mps", "entry"})
"""Navgraph node properties of places that hold one robot at a time."""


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


@dataclass(frozen=True)
class Requirement:
    """What a step needs first: a machine lock, a condition on the world, a time."""

    lock: str | None
    condition: Callable[[World], bool] | None
    what: str
    not_before: float = -math.inf

    def met(self, agent: TaskAgent, robot: str) -> bool:
        world = agent.world
        assert world is not None
        if self.lock is not None and agent.locks.get(self.lock, robot) != robot:
            return False
        if self.condition is not None and not self.condition(world):
            return False
        return world.time >= self.not_before

    def await_(self, agent: TaskAgent, robot: str) -> Task:
        """Wait for the time and the condition, then take the lock.

        The condition is awaited without the lock, which another robot may need
        to make it true (a cap being buffered); if it no longer holds once the
        lock is ours, the lock goes back and the wait starts over.
        """
        world = agent.world
        assert world is not None
        if self.not_before > -math.inf:
            yield WaitUntil(_after(self.not_before), what="the delivery window")
        what = f"{self.lock or 'the machine'} to have {self.what}"
        for _ in range(LOCK_ROUNDS):
            if self.condition is not None:
                yield WaitUntil(self.condition, timeout=GUARD_TIMEOUT, what=what)
            if self.lock is not None and agent.locks.get(self.lock) != robot:
                yield Acquire(self.lock, timeout=LOCK_TIMEOUT)
            if self.condition is None or self.condition(world):
                return
            if self.lock is not None:
                agent.release(robot, self.lock)
        raise ActionFailed(f"gave up waiting for {what}")


def _after(time: float) -> Callable[[World], bool]:
    return lambda world: world.time >= time


def order_value(world: World, order: Order, on_time: bool) -> int:
    """Points a delivery of `order` earns (seed Table 1; additional bases aside)."""
    rings = sum(STEP_POINTS.get(world.ring_requirements.get(c, 0), 5) for c in order.ring_colors)
    pre_cap = PRE_CAP_POINTS.get(len(order.ring_colors), 0)
    return rings + pre_cap + 10 + (20 if on_time else 5)


def order_seconds(order: Order) -> float:
    return C0_SECONDS + RING_SECONDS * len(order.ring_colors)


class PddlAgent(TaskAgent):
    """Plans each robot's goal with pyperplan and dispatches it (seed §9).

    Args:
        mapping: PDDL operator to skill string; None for the packaged one.
        planner: The planner; None for pyperplan with the packaged domain.
    """

    name = "pddl"

    def __init__(self, mapping: ActionMapping | None = None, planner: Planner | None = None):
        super().__init__()
        self.mapping = mapping if mapping is not None else ActionMapping.packaged()
        self.planner = planner if planner is not None else Planner()
        self.knowledge = Knowledge()
        self.jobs: dict[str, Job] = {}
        self.cooldown: dict[str, float] = {}
        self.stale: dict[str, float] = {}
        """Machines left PREPARED by a plan that failed, and since when: the next plan
        that fits uses them, or after `STALE_GRACE` a robot clears them."""
        self.owner: dict[str, str] = {}
        """Machine name to the robot whose workpiece is inside it or at its output."""
        self.replans = 0
        self.errors: list[str] = []
        """Goals that ended in an unexpected exception (a bug): logged with the traceback."""
        self.deliveries: list[tuple[int, float]] = []

    # ---- setup ------------------------------------------------------------
    def setup(self, hello: dict[str, Any]) -> None:
        super().setup(hello)
        self.prefix = str(hello["color"])[0]
        nodes = {node["name"]: node for node in hello["navgraph"]["nodes"]}
        self.exclusive = {
            name
            for name, node in nodes.items()
            if EXCLUSIVE_PROPERTIES & set(node.get("properties", {}))
        }
        entry = nodes.get(f"{self.prefix}-ins-in")
        ex, ey = (entry["x"], entry["y"]) if entry else (0.0, 3.0)
        waypoints = sorted(
            (name for name, node in nodes.items() if not node.get("properties")),
            key=lambda name: (math.dist((nodes[name]["x"], nodes[name]["y"]), (ex, ey)), name),
        )
        self.parking = {
            robot: waypoints[i % len(waypoints)] if waypoints else f"{self.prefix}-ins-in"
            for i, robot in enumerate(hello["robots"])
        }
        ds_time = hello.get("config", {}).get("ds_processing_time", [20.0, 40.0])
        self.ds_min = float(ds_time[0])
        config = hello.get("config", {})
        self.production_end = float(config.get("production_time", 900.0))
        self.overtime = float(config.get("overtime", 300.0))
        self.seen_states: dict[str, str] = {}
        self.prepared_by: dict[str, set[str]] = {}
        self.parking_robots: set[str] = set()
        self.max_ring_jobs = max(1, min(MAX_RING_JOBS, len(self.robot_names) - 1))

    # ---- knowledge base updating (seed §9.2) ------------------------------
    def _sync(self) -> None:
        """Fold the machine states into our own counts (a BROKEN machine loses all)."""
        world = self.world
        assert world is not None
        busy = self.pending().machines
        for name, machine in world.machines.items():
            before = self.seen_states.get(name)
            if machine.state == "BROKEN" or before == "BROKEN" != machine.state:
                # A broken machine loses its cap, slide bases and pieces (rules §3.8).
                self.knowledge.cap_buffered[name] = None
                self.knowledge.slide[name] = 0
                if name not in busy:
                    self.knowledge.pieces.pop(name, None)
            self.seen_states[name] = machine.state
            if machine.state not in ("PREPARED", "DOWN"):
                self.stale.pop(name, None)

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
    def next_task(self, robot: str) -> Task | None:
        world = self.world
        assert world is not None
        info = world.robots.get(robot)
        if info is None or robot in self.parking_robots:
            return None
        self._sync()
        goal = self.choose_goal(robot)
        if goal is None:
            if info.in_field and info.location in self.exclusive:
                return self._park(robot)
            return None
        job = self.jobs[robot] = Job(robot, goal, orders_seen=frozenset(world.orders))
        return self._run(job)

    def _cooling(self, key: str) -> bool:
        assert self.world is not None
        return self.cooldown.get(key, -math.inf) > self.world.time

    def choose_goal(self, robot: str) -> Goal | None:
        """The most useful goal for `robot` now, or None (seed §9: goal selection)."""
        world = self.world
        assert world is not None
        if not world.machines:
            return None  # no machine info yet: nothing to plan with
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
        for order in world.orders.values():
            if order.remaining(world.color) - working[order.id] <= 0:
                continue
            if self._cooling(f"order-{order.id}"):
                continue
            if order.ring_colors and ring_jobs >= self.max_ring_jobs:
                continue
            done = world.time + order_seconds(order)
            start, end = order.delivery_period_begin, order.delivery_period_end
            if max(done, start) > self._game_end() or start - done > HOLD_LIMIT:
                continue
            value = order_value(world, order, on_time=done <= end)
            rate = value / max(max(done, start) - world.time, 1.0)
            ranked.append((-rate, end, order.id, order))
        ranked.sort(key=lambda entry: entry[:3])
        return [entry[3] for entry in ranked]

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
        for order in world.orders.values():
            if order.remaining(world.color) > 0:
                for rs, n in ring_bases_needed(world, order).items():
                    need[rs] += n
        stations = [f"{self.prefix}-RS1", f"{self.prefix}-RS2"]
        return sorted(stations, key=lambda rs: -(need[rs] - self.slide_expected(rs, pending)))

    # ---- planning ---------------------------------------------------------
    def _plan(self, job: Job) -> None:
        """(Re)plan `job` from the current state; PlanningError if there is no plan."""
        world = self.world
        assert world is not None
        self._sync()
        if not self._holding(job.robot):
            self.knowledge.pieces.pop(job.robot, None)  # dropped, or never had one
        job.steps, job.next, job.problem = [], 0, None
        knowledge, busy = self.expected_knowledge(job.robot)
        job.problem = build_problem(
            world, knowledge, [job.robot], job.goal, prepared=self.prepared, assume_idle=busy
        )
        log.debug("problem for %s:\n%s", job.robot, job.problem.text)
        job.steps = tidy(self.planner.plan(job.problem.text))
        prepares = {
            self._name(job, s.args["m"]) for s in job.steps if s.operator.startswith("prepare-")
        }
        for step in job.steps:
            machine = self._name(job, step.args.get("m", ""))
            if step.operator == "wp-put" and machine in self.stale and machine not in prepares:
                # This plan feeds a machine left prepared: it is ours now.
                self.stale.pop(machine, None)
                self.prepared_by.setdefault(job.robot, set()).add(machine)
        log.info(
            "%.0f %s %s: %s, %d steps (%.3f s)",
            world.time,
            world.color,
            job.robot,
            job.goal.describe(),
            len(job.steps),
            self.planner.stats.times[-1],
        )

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
        finish = world.time + C0_SECONDS + RING_SECONDS * rings
        return max(finish, order.delivery_period_begin) <= self._game_end()

    def _run(self, job: Job) -> Task:
        """The robot's task: plan, dispatch, replan on failure (seed §9.3)."""
        world = self.world
        assert world is not None
        try:
            while True:
                try:
                    self._plan(job)
                except PlanningError as error:
                    log.info("%s: no plan to %s: %s", job.robot, job.goal.describe(), error)
                    if 0 < job.failures <= MAX_REPLANS:
                        # Right after a failure a machine may still be settling; the
                        # robot may hold a product worth keeping: try again shortly.
                        job.failures += 1
                        yield WaitUntil(_after(world.time + REPLAN_DELAY), what="settling")
                        continue
                    self.cooldown[self._goal_key(job.goal)] = world.time + GOAL_COOLDOWN
                    return
                try:
                    while job.next < len(job.steps):
                        if self._new_order_preempts(job):
                            log.info("%s: new order, %s set aside", job.robot, job.goal.describe())
                            return
                        yield from self._dispatch(job, job.steps[job.next])
                        job.next += 1
                    return
                except ActionFailed as failure:
                    self._abandon_prepared(job)
                    self.release(job.robot)
                    job.failures += 1
                    self.replans += 1
                    log.info("%s: %s failed: %s", job.robot, job.goal.describe(), failure)
                    if job.failures > MAX_REPLANS or not self._still_wanted(job):
                        self.cooldown[self._goal_key(job.goal)] = world.time + GOAL_COOLDOWN
                        return
        except Exception:
            # A bug in planning or dispatching ends this goal, not the whole team.
            log.exception("%s: %s crashed", job.robot, job.goal.describe())
            self.errors.append(f"{job.robot}: {job.goal.describe()}")
            self.cooldown[self._goal_key(job.goal)] = world.time + GOAL_COOLDOWN
        finally:
            self._abandon_prepared(job)
            self.jobs.pop(job.robot, None)
            self.release(job.robot)
            for machine, robot in list(self.owner.items()):
                if robot == job.robot:
                    del self.owner[machine]  # whoever needs the machine clears it

    def _new_order_preempts(self, job: Job) -> bool:
        """Whether a slide run should make way for an order announced since it began.

        Only while nothing is at stake: the robot holds nothing and no machine
        waits for it, so the goal choice can simply start over.
        """
        world = self.world
        assert world is not None
        if not isinstance(job.goal, FillSlideGoal) or not set(world.orders) - job.orders_seen:
            return False
        if self._holding(job.robot) or self.prepared_by.get(job.robot):
            return False
        return job.robot not in self.owner.values()

    def _abandon_prepared(self, job: Job) -> None:
        """Machines this job prepared and did not feed become everyone's to use."""
        for machine in self.prepared_by.pop(job.robot, set()):
            if machine in self.prepared:
                assert self.world is not None
                self.stale.setdefault(machine, self.world.time)

    # ---- dispatching (seed §9.3) --------------------------------------------
    def _name(self, job: Job, obj: str) -> str:
        assert job.problem is not None
        return job.problem.names.get(obj, obj.upper())

    def _dispatch(self, job: Job, step: Step) -> Task:
        op = step.operator
        assert self.world is not None
        log.debug("%.1f %s: %s", self.world.time, job.robot, step)
        if op == "approach":
            return
        if op == "move":
            yield from self._before_move(job, step)
        if op in self.mapping:
            yield from self._skill(job, step)
        elif op.startswith("prepare-"):
            yield from self._prepare(job, step)
        else:
            yield from self._process(job, step)

    def _requirement(self, job: Job, step: Step) -> Requirement | None:
        """What must hold before `step` runs: a lock, a condition, a time."""
        world = self.world
        assert world is not None
        op, args = step.operator, step.args
        if "m" not in args:
            return None
        machine = self._name(job, args["m"])
        knowledge = self.knowledge
        caps = knowledge.cap_buffered

        def free(w: World) -> bool:
            return w.machine_state(machine) in FREE

        if op == "prepare-cs-retrieve":
            return Requirement(machine, lambda w: free(w) and not caps.get(machine), "no cap")
        if op == "prepare-cs-mount":
            return Requirement(machine, lambda w: free(w) and bool(caps.get(machine)), "a cap")
        if op == "prepare-rs":
            need = world.ring_requirements.get(args["col"].upper(), 0)
            return Requirement(
                machine,
                lambda w: free(w) and knowledge.slide.get(machine, 0) >= need,
                f"{need} slide bases",
            )
        window = -math.inf  # a product goes to the DS when it would finish in its window
        info = world.machines.get(machine)
        if isinstance(job.goal, DeliverGoal) and info is not None and info.type == "DS":
            window = job.goal.order.delivery_period_begin - self.ds_min
        if op == "prepare-ds":
            return Requirement(machine, free, "to be free", not_before=window)
        if op.startswith("prepare-"):
            return Requirement(machine, free, "to be free")
        if op in ("wp-get-shelf", "wp-put"):
            return Requirement(machine, None, "", not_before=window)
        if op == "wp-put-slide-cc":
            return Requirement(
                None,
                lambda w: (
                    knowledge.slide.get(machine, 0) < MAX_SLIDE
                    and w.machine_state(machine) not in ("BROKEN", "")
                ),
                "room on the slide",
            )
        return None

    def _before_move(self, job: Job, step: Step) -> Task:
        """Wait for what the robot needs at its destination before it drives there.

        A robot that waits at a machine side blocks it for every other robot,
        so locks, other robots' caps and bases, and the delivery window are
        awaited first, at a parking spot if the wait is not over at once.
        """
        world = self.world
        assert world is not None
        robot = self._name(job, step.args["r"])
        needs: list[Requirement] = []
        for later in job.steps[job.next + 1 :]:
            if later.operator == "move" and later.args.get("r") == step.args["r"]:
                break
            requirement = self._requirement(job, later)
            if requirement is not None:
                needs.append(requirement)
        if all(need.met(self, robot) for need in needs):
            return
        info = world.robots.get(robot)
        not_before = max((need.not_before for need in needs), default=-math.inf)
        if info is not None and (
            info.location in self.exclusive or not_before - world.time > PARK_IF_WAITING
        ):
            yield Skill(robot, self._park_skill(robot))
        for need in needs:
            yield from need.await_(self, robot)

    def _await(self, requirement: Requirement, robot: str) -> Task:
        """Wait for `requirement`, away from any machine side the robot would block."""
        if requirement.met(self, robot):
            yield from requirement.await_(self, robot)  # takes the lock
            return
        assert self.world is not None
        info = self.world.robots.get(robot)
        if info is not None and info.location in self.exclusive:
            yield Skill(robot, self._park_skill(robot))
        yield from requirement.await_(self, robot)

    def _skill(self, job: Job, step: Step) -> Task:
        world = self.world
        assert world is not None
        op, args = step.operator, step.args
        robot = self._name(job, args["r"])
        try:
            text = self.mapping.translate(op, args)
        except MappingError as error:
            raise ActionFailed(str(error)) from error
        machine = self._name(job, args["m"]) if "m" in args else None
        if op == "enter-field":
            yield Acquire("field-entry", timeout=LOCK_TIMEOUT)
        elif self.locks.get("field-entry") == robot:
            self.release(robot, "field-entry")  # it drives away from the entry now
        requirement = self._requirement(job, step)
        if requirement is not None:
            yield from self._await(requirement, robot)
        if op == "wp-put" and machine is not None and not self._takes_input(machine):
            # The plan counted on a prepare that another robot has used since.
            raise ActionFailed(f"{machine} is {world.machine_state(machine)}, not PREPARED")
        try:
            yield Skill(robot, text)
        except ActionFailed as failure:
            if op == "wp-get-shelf" and machine is not None and "empty" in str(failure):
                self.knowledge.take_shelf_spot(machine, args["spot"].upper())
            if not self._holding(robot):
                self.knowledge.pieces.pop(robot, None)
            raise
        pieces = self.knowledge.pieces
        if op == "wp-get-shelf" and machine is not None:
            self.knowledge.take_shelf_spot(machine, args["spot"].upper())
            pieces[robot] = Piece("BASE_CLEAR", (), shelf_cap(world, machine))
        elif op == "wp-get" and machine is not None:
            pieces[robot] = pieces.pop(machine, Piece(None))
            self.owner.pop(machine, None)
            self.release(robot, machine)  # the machine's cycle is over
        elif op == "wp-put" and machine is not None:
            pieces[machine] = pieces.pop(robot, Piece(None))
            self.owner[machine] = robot
            self.prepared_by.get(robot, set()).discard(machine)
        elif op == "wp-put-slide-cc" and machine is not None:
            pieces.pop(robot, None)
            self.knowledge.slide[machine] = self.knowledge.slide.get(machine, 0) + 1
        elif op == "wp-discard":
            pieces.pop(robot, None)

    def _takes_input(self, machine: str) -> bool:
        """PREPARED, or DOWN from PREPARED (it handles the piece when it comes up)."""
        assert self.world is not None
        state = self.world.machine_state(machine)
        return state == "PREPARED" or (state == "DOWN" and machine in self.prepared)

    def _holding(self, robot: str) -> bool:
        assert self.world is not None
        info = self.world.robots.get(robot)
        return info is not None and info.holding

    def _park_skill(self, robot: str) -> str:
        return self.mapping.translate(
            "move",
            {"r": "r-0", "from": "start", "to": self.parking[robot].lower()},
        )

    def _park(self, robot: str) -> Task:
        self.parking_robots.add(robot)
        try:
            yield Skill(robot, self._park_skill(robot))
        finally:
            self.parking_robots.discard(robot)

    def _prepare(self, job: Job, step: Step) -> Task:
        world = self.world
        assert world is not None
        op, args = step.operator, step.args
        machine = self._name(job, args["m"])
        accepted = frozenset({"PREPARED"})
        if op == "prepare-bs":
            params: dict[str, Any] = {"side": args["side"].upper(), "color": args["bc"].upper()}
            accepted = BS_DISPENSING
        elif op in ("prepare-cs-retrieve", "prepare-cs-mount"):
            retrieve = op == "prepare-cs-retrieve"
            params = {"operation": "RETRIEVE_CAP" if retrieve else "MOUNT_CAP"}
        elif op == "prepare-rs":
            params = {"ring_color": args["col"].upper()}
        elif op == "prepare-ds":
            params = {"gate": int(args["gate"].rsplit("-", 1)[1])}
        else:
            raise ActionFailed(f"unknown prepare operator {op}")
        requirement = self._requirement(job, step)
        if requirement is not None:
            yield from self._await(requirement, job.robot)
        yield Prepare(machine, params, accepted=accepted, timeout=PREPARE_TIMEOUT)
        self.prepared_by.setdefault(job.robot, set()).add(machine)
        self.stale.pop(machine, None)

    def _process(self, job: Job, step: Step) -> Task:
        """Wait for the machine to do what the plan says it does, then book it."""
        world = self.world
        assert world is not None
        op, args = step.operator, step.args
        machine = self._name(job, args["m"])
        kind = world.machines[machine].type if machine in world.machines else "CS"
        ds_done = op in ("fulfill-order", "ds-consume")
        done = ("IDLE", "BROKEN") if ds_done else ("READY-AT-OUTPUT", "BROKEN")
        yield WaitUntil(
            lambda w: w.machine_state(machine) in done,
            timeout=PROCESS_TIMEOUT.get(kind, 120.0),
            what=f"{machine} to finish {op}",
        )
        pieces = self.knowledge.pieces
        if world.machine_state(machine) == "BROKEN":
            pieces.pop(machine, None)
            raise ActionFailed(f"{machine} broke during {op}")
        piece = pieces.get(machine, Piece(None))
        if op == "bs-dispense":
            pieces[machine] = Piece(args["bc"].upper())
            self.owner[machine] = job.robot
        elif op == "cs-retrieve-cap":
            self.knowledge.cap_buffered[machine] = args["cap"].upper()
            pieces[machine] = piece.with_cap(None)
            if isinstance(job.goal, BufferCapGoal):
                job.goal = replace(job.goal, retrieved=True)  # a replan only clears up
        elif op == "cs-mount-cap":
            self.knowledge.cap_buffered[machine] = None
            pieces[machine] = piece.with_cap(args["cap"].upper())
        elif op in ("rs-mount-ring", "rs-spoil"):
            color = args["col"].upper()
            slide = self.knowledge.slide.get(machine, 0) - world.ring_requirements.get(color, 0)
            self.knowledge.slide[machine] = max(0, slide)
            pieces[machine] = piece.with_ring(color)
        elif op in ("fulfill-order", "ds-consume"):
            pieces.pop(machine, None)
            self.owner.pop(machine, None)
            self.release(job.robot, machine)
            if op == "fulfill-order":
                self.deliveries.append((int(args["o"].lstrip("o")), world.time))
