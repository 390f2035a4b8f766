"""The `pddl` reference agent: plan with PDDL, dispatch as ROSPlan does.

Goal selection. Each idle robot gets a goal, chosen the way a human would:
deliver the order worth most points per second that can still make its
window, or get one ready (buffer a cap at a CS, load a base onto an RS
slide), or clear a machine a failed plan left PREPARED.

Planning. The goal, the world state and the agent's own bookkeeping (the
knowledge base of ROSPlan) become a PDDL problem over ``domain.pddl``
(`problem.py`) for that robot; it is planned in process (`planner.py`: pyperplan's
greedy best-first search with FF, computed by the agent's own faster grounder
and search, which find pyperplan's plan).

Dispatch. The robot's task coroutine runs the plan step by step:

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

Layout: this module holds the agent itself (setup, the knowledge base
update, planning and replanning); goal selection is in `goals.py`
(`GoalSelection`), dispatch in `dispatch.py` (`Dispatcher`), both mixins of
`PddlAgent`. Their public names are re-exported here. `make_agent("pddl")`
(in `sim_ctrl.agents`) creates the agent.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from sim_ctrl.agents.pddl.dispatch import (
    BS_DISPENSING,
    FREE,
    GUARD_TIMEOUT,
    LOCK_ROUNDS,
    LOCK_TIMEOUT,
    PARK_IF_WAITING,
    PREPARE_TIMEOUT,
    PROCESS_TIMEOUT,
    Dispatcher,
    Requirement,
    _after,
)
from sim_ctrl.agents.pddl.goals import (
    C0_SECONDS,
    HOLD_LIMIT,
    MAX_RING_JOBS,
    MAX_SLIDE,
    MAX_SLIDE_RUNS,
    PRE_CAP_POINTS,
    RING_SECONDS,
    STALE_GRACE,
    STEP_POINTS,
    GoalSelection,
    Job,
    Pending,
    order_estimates,
    order_seconds,
    order_value,
)
from sim_ctrl.agents.pddl.mapping import ActionMapping
from sim_ctrl.agents.pddl.planner import Planner, PlanningError, tidy
from sim_ctrl.agents.pddl.problem import FillSlideGoal, Knowledge, build_problem
from sim_ctrl.protocol.sleep import ROUTINE_KINDS
from sim_ctrl.protocol.tasks import ActionFailed, Task, WaitUntil

__all__ = [
    "BS_DISPENSING",
    "C0_SECONDS",
    "EXCLUSIVE_PROPERTIES",
    "FREE",
    "GOAL_COOLDOWN",
    "GUARD_TIMEOUT",
    "HOLD_LIMIT",
    "LOCK_ROUNDS",
    "LOCK_TIMEOUT",
    "MAX_REPLANS",
    "MAX_RING_JOBS",
    "MAX_SLIDE",
    "MAX_SLIDE_RUNS",
    "PARK_IF_WAITING",
    "PREPARE_TIMEOUT",
    "PRE_CAP_POINTS",
    "PROCESS_TIMEOUT",
    "REPLAN_DELAY",
    "RING_SECONDS",
    "STALE_GRACE",
    "STEP_POINTS",
    "Job",
    "PddlAgent",
    "Pending",
    "Requirement",
    "order_seconds",
    "order_value",
]

log = logging.getLogger(__name__)

# ---- replanning ---------------------------------------------------------------
MAX_REPLANS = 4
"""Failed actions a goal survives (each one replans) before it is given up."""
REPLAN_DELAY = 5.0
"""Game seconds before replanning a failed goal that had no plan at once."""
GOAL_COOLDOWN = 20.0
"""Game seconds a goal without a plan (or given up) is not chosen again."""
SLOW_RINGS = 1.3
"""A ring taking this many times `RING_SECONDS` (slow machines) allows one ring
product at a time."""
EXCLUSIVE_PROPERTIES = frozenset({"mps", "entry"})
"""Navgraph node properties of places that hold one robot at a time."""


class PddlAgent(GoalSelection, Dispatcher):
    """Plans each robot's goal with pyperplan and dispatches it.

    Args:
        mapping: PDDL operator to skill string; None for the packaged one.
        planner: The planner; None for pyperplan with the packaged domain.
    """

    name = "pddl"
    NOT_NEWS = ROUTINE_KINDS
    """Its waits read machine states, its own books and the clock; robots are read
    when a goal is chosen or planned, after news (TaskAgent.NOT_NEWS)."""
    NEWS_BY_ACTIONS = True
    """Its waits name their machines; machine states are folded into its books
    (`_sync`) and orders read only when a goal is chosen or planned, or between
    a plan's steps, after news (TaskAgent.NEWS_BY_ACTIONS)."""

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
        if order_estimates(config)[1] > SLOW_RINGS * RING_SECONDS:
            # Slow ring stations: two long ring products would hold both cap
            # stations' caps for most of the game and starve the C0 orders.
            self.max_ring_jobs = 1

    # ---- knowledge base updating ------------------------------
    def _sync(self) -> Pending:
        """Fold the machine states into our own counts (a BROKEN machine loses all).

        Returns what the robots' plans will still do (`pending`), which this
        does not change.
        """
        world = self.world
        assert world is not None
        pending = self.pending()
        busy = pending.machines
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
        return pending

    # ---- choosing goals -----------------------------------------------------
    def next_task(self, robot: str) -> Task | None:
        world = self.world
        assert world is not None
        info = world.robots.get(robot)
        if info is None or robot in self.parking_robots:
            return None
        goal = self.choose_goal(robot, self._sync())
        if goal is None:
            if info.in_field and info.location in self.exclusive:
                return self._park(robot)
            return None
        job = self.jobs[robot] = Job(robot, goal, orders_seen=frozenset(world.orders))
        return self._run(job)

    def idle_until(self, robot: str) -> float:
        """Until when `next_task` gives `robot` no goal without news: the goal
        choice reads the clock only where a cooldown or a stale machine's grace
        ends, an order comes into reach (`HOLD_LIMIT`) or out of it (the end of
        the game; overtime at the end of production) — and in the ranking of
        ring products, which moves with the clock: while a ring product that
        would give a goal waits behind a better one, the robot is asked every
        round (sleep_until)."""
        world = self.world
        assert world is not None
        if not world.machines or robot in self.parking_robots or robot not in world.robots:
            return 0.0
        if self.choose_goal(robot) is not None:
            return 0.0
        pending = self.pending()
        for order in self._ranked_orders():
            if order.ring_colors and self._order_or_prerequisite(order, pending) is not None:
                return 0.0
        end = self._game_end()
        times = [*self.cooldown.values(), *(since + STALE_GRACE for since in self.stale.values())]
        if not world.overtime:
            times.append(self.production_end)
        for order in world.orders.values():
            seconds = order_seconds(order, world.config)
            times += [order.delivery_period_begin - seconds - HOLD_LIMIT, end - seconds]
        return min((t for t in times if t > world.time), default=math.inf)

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

    def _run(self, job: Job) -> Task:
        """The robot's task: plan, dispatch, replan on failure."""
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
                        yield WaitUntil(
                            _after(world.time + REPLAN_DELAY),
                            what="settling",
                            wakes=world.time + REPLAN_DELAY,
                        )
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
