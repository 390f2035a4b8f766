"""Dispatch of the `pddl` agent: run a plan's steps as skills, prepares and waits.

- skill operators go through the action mapping (`mapping.py`,
  ``action_mapping.yaml``) to a skill string: `Skill`;
- prepare operators become prepare requests that the runtime resends until
  the machine takes them: `Prepare`;
- machine processes (bs-dispense, cs-retrieve-cap, …) are not sent: the
  dispatcher waits for their outcome in the machine state: `WaitUntil`;
- ``approach`` is bookkeeping and is skipped.

Before a step that needs a machine, another robot's cap or slide bases, or
the delivery window, the robot waits for it (`Requirement`), parked away from
machine sides; after each step the agent's knowledge base is updated.

`Dispatcher` is a mixin of `PddlAgent` (in `agent`), whose task coroutine
calls `_dispatch` for each step; `agent` re-exports the public names.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from sim_ctrl.agents.pddl.goals import MAX_SLIDE, Job
from sim_ctrl.agents.pddl.mapping import ActionMapping, MappingError
from sim_ctrl.agents.pddl.planner import Step
from sim_ctrl.agents.pddl.problem import BufferCapGoal, DeliverGoal, Knowledge, Piece, shelf_cap
from sim_ctrl.protocol.tasks import (
    Acquire,
    ActionFailed,
    Prepare,
    Skill,
    Task,
    TaskAgent,
    WaitUntil,
)
from sim_ctrl.protocol.world import World

__all__ = [
    "BS_DISPENSING",
    "FREE",
    "GUARD_TIMEOUT",
    "LOCK_ROUNDS",
    "LOCK_TIMEOUT",
    "PARK_IF_WAITING",
    "PREPARE_TIMEOUT",
    "PROCESS_TIMEOUT",
    "Dispatcher",
    "Requirement",
]

log = logging.getLogger(__name__)

# ---- dispatching --------------------------------------------------------------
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

FREE = frozenset({"IDLE", "WAIT-IDLE"})
"""States in which a machine is about to take a prepare."""
BS_DISPENSING = frozenset({"PROCESSING", "PROCESSED", "READY-AT-OUTPUT"})
"""States in which a BS has taken its prepare (it never shows PREPARED)."""


@dataclass(frozen=True)
class Requirement:
    """What a step needs first: a machine lock, a condition on the world, a time."""

    lock: str | None
    condition: Callable[[World], bool] | None
    what: str
    not_before: float = -math.inf
    machines: tuple[str, ...] | None = None
    """The machines whose state the condition reads (`WaitUntil.machines`)."""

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
            yield WaitUntil(
                _after(self.not_before),
                what="the delivery window",
                wakes=self.not_before,
                machines=(),
            )
        what = f"{self.lock or 'the machine'} to have {self.what}"
        for _ in range(LOCK_ROUNDS):
            if self.condition is not None:
                # Machine states and the books: news (or this step's work).
                yield WaitUntil(
                    self.condition,
                    timeout=GUARD_TIMEOUT,
                    what=what,
                    wakes=math.inf,
                    machines=self.machines,
                )
            if self.lock is not None and agent.locks.get(self.lock) != robot:
                yield Acquire(self.lock, timeout=LOCK_TIMEOUT)
            if self.condition is None or self.condition(world):
                return
            if self.lock is not None:
                agent.release(robot, self.lock)
        raise ActionFailed(f"gave up waiting for {what}")


def _after(time: float) -> Callable[[World], bool]:
    return lambda world: world.time >= time


class Dispatcher(TaskAgent):
    """Running plan steps and booking their effects; a mixin of `PddlAgent`.

    The attributes are set by `PddlAgent.__init__` and `PddlAgent.setup`.
    """

    mapping: ActionMapping
    knowledge: Knowledge
    stale: dict[str, float]
    owner: dict[str, str]
    deliveries: list[tuple[int, float]]
    exclusive: set[str]
    parking: dict[str, str]
    ds_min: float
    prepared_by: dict[str, set[str]]
    parking_robots: set[str]

    # ---- dispatching --------------------------------------------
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

        own = (machine,)  # the conditions read its state and our books

        if op == "prepare-cs-retrieve":
            return Requirement(
                machine, lambda w: free(w) and not caps.get(machine), "no cap", machines=own
            )
        if op == "prepare-cs-mount":
            return Requirement(
                machine, lambda w: free(w) and bool(caps.get(machine)), "a cap", machines=own
            )
        if op == "prepare-rs":
            need = world.ring_requirements.get(args["col"].upper(), 0)
            return Requirement(
                machine,
                lambda w: free(w) and knowledge.slide.get(machine, 0) >= need,
                f"{need} slide bases",
                machines=own,
            )
        window = -math.inf  # a product goes to the DS when it would finish in its window
        info = world.machines.get(machine)
        if isinstance(job.goal, DeliverGoal) and info is not None and info.type == "DS":
            window = job.goal.order.delivery_period_begin - self.ds_min
        if op == "prepare-ds":
            return Requirement(machine, free, "to be free", not_before=window, machines=own)
        if op.startswith("prepare-"):
            return Requirement(machine, free, "to be free", machines=own)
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
                machines=own,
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
            wakes=math.inf,  # a machine state: news
            machines=(machine,),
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
