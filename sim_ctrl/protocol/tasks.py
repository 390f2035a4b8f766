"""The agent SDK's task runtime: one task coroutine per robot.

`TaskAgent` keeps a typed `World` from the referee's notifications and runs,
for every robot, a generator that yields
`Action`s — run a skill, prepare a machine and verify it (resending lost
prepares, docs/protocol.md), wait for a condition, take a lock — and resumes it
with the outcome; a failed action is thrown into the generator as
`ActionFailed`. Subclasses decide what each idle robot does next
(`next_task`). The same agent runs in process (the simulator calls `step`)
and over the wire (`sim_ctrl.protocol.client.run_agent`).
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.agent import Agent, Message
from sim_ctrl.protocol.world import World

log = logging.getLogger(__name__)


class ActionFailed(Exception):
    """An action did not succeed; thrown into the task that yielded it."""


# ---- actions ---------------------------------------------------------------
@dataclass
class Action:
    started: float = field(default=0.0, init=False)


@dataclass
class Skill(Action):
    """Run a skill string; resumes with "" on FINAL, fails on FAILED."""

    robot: str
    text: str
    request_id: int | None = field(default=None, init=False)
    skill_id: int | None = field(default=None, init=False)


@dataclass
class Prepare(Action):
    """Prepare a machine and verify it left IDLE; resend while it stays IDLE."""

    machine: str
    params: dict[str, Any]
    accepted: frozenset[str] = frozenset({"PREPARED"})
    timeout: float = 40.0
    resend_after: float = 2.0
    max_sends: int = 8
    sent_at: float | None = field(default=None, init=False)
    sends: int = field(default=0, init=False)


@dataclass
class WaitUntil(Action):
    """Wait for `predicate(world)`; fails after `timeout` game seconds."""

    predicate: Callable[[World], bool]
    timeout: float | None = None
    what: str = "condition"
    wakes: float | None = None
    """For `TaskAgent.sleep_until`: the game time from which the predicate may
    turn true without news (math.inf: only news, a machine's state say, can
    make it true); None: unknown, so the agent is called every round."""
    machines: tuple[str, ...] | None = None
    """For `TaskAgent.news_machines`: the only machines whose state the
    predicate reads (besides the clock and what the agent's own tasks change);
    None: it may read anything of the world."""


@dataclass
class Acquire(Action):
    """Take a named lock shared by the team's robots (mutual exclusion)."""

    resource: str
    timeout: float | None = None


Task = Generator[Action, Any, None]


@dataclass
class _Running:
    task: Task
    action: Action | None = None


class TaskAgent(Agent):
    """Runs one task coroutine per robot; subclasses pick the tasks.

    Subclasses override `next_task` (and maybe `task_failed`); the runtime's
    own helpers are named `_task_*` so that a subclass does not shadow them.
    Locks taken with `Acquire` are released when a task fails; a task that
    ends normally keeps them until it calls `release` (use try/finally).
    """

    NOT_NEWS: frozenset[str] = frozenset()
    """What does not wake the agent while it sleeps (`Agent.not_news`). None by
    default: a `WaitUntil` predicate may read anything of the world. A subclass
    whose predicates (with `wakes`) read neither the answers in
    `World.responses`, nor skills that are RUNNING, nor `World.robots` may
    name them all (`sim_ctrl.protocol.sleep.NOT_NEWS_KINDS`): the runtime itself
    acts on none of them (a skill's answer and start only lead on to its end)."""

    NEWS_BY_ACTIONS = False
    """Whether the agent acts on machine_info and order_info only through its
    robots' actions: a `Prepare` (its machine), a `WaitUntil` that names its
    `machines` — and a robot choosing its next task, which may read anything.
    A subclass that says so sleeps, while every robot runs a skill, waits for a
    lock, a prepare or named machines, through order_info and the changes of
    other machines (`news_machines`, `not_news`), so it must not mind learning
    of them late (`Agent.news_machines`): what it keeps of machine states it
    keeps in `fold`, which sees each state in turn."""

    def __init__(self) -> None:
        self.world: World | None = None
        self.locks: dict[str, str] = {}
        self.prepared: dict[str, dict[str, Any]] = {}
        """The instruction of each machine we saw take our prepare, while it is PREPARED."""
        self._tasks: dict[str, _Running] = {}
        self._quiet = self.NOT_NEWS | {msg.ORDER_INFO}
        """not_news while only the named machines are news (NEWS_BY_ACTIONS)."""
        self._outbox: list[Message] = []
        self._ids = itertools.count(1)

    # ---- hooks ---------------------------------------------------------
    def next_task(self, robot: str) -> Task | None:
        """What an idle robot should do now (None: stay idle this step)."""
        return None

    def task_failed(self, robot: str, error: BaseException) -> None:
        """Called after a robot's task ended with an uncaught failure."""
        log.debug("%s: task failed: %s", robot, error)

    def fold(self, now: float, messages: list[Message]) -> None:
        """Fold news into the world and the agent's own books: `step` calls it
        for each part of its messages up to and including a machine_info, in
        order (several after the agent slept through machine_infos), so that no
        machine state is missed. The runtime forgets the prepares of machines no
        longer PREPARED (or DOWN); a subclass adds what it books."""
        world = self.world
        assert world is not None
        world.update(now, messages)
        for machine in list(self.prepared):
            if world.machine_state(machine) not in ("PREPARED", "DOWN"):
                del self.prepared[machine]

    def idle_until(self, robot: str) -> float:
        """For `sleep_until`: until when `next_task(robot)` gives None without news
        (asked for a robot without a task after a step; 0.0, the default: it may
        give a task at any round; math.inf: only news can change that)."""
        return 0.0

    # ---- helpers for tasks -----------------------------------------------
    def request(self, method: str, params: dict[str, Any]) -> int:
        request_id = next(self._ids)
        self._outbox.append(msg.request(method, params, request_id))
        return request_id

    def release(self, robot: str, resource: str | None = None) -> None:
        """Release one lock of `robot`, or all of them."""
        for name, holder in list(self.locks.items()):
            if holder == robot and resource in (None, name):
                del self.locks[name]

    # ---- Agent interface -------------------------------------------------
    def setup(self, hello: Message) -> None:
        self.world = World(hello)
        self.robot_names: list[str] = list(hello["robots"])

    def step(self, now: float, messages: list[Message]) -> list[Message]:
        world = self.world
        assert world is not None, "setup() was not called"
        start = 0  # each machine_info of rounds slept through in turn (news_machines)
        for i, message in enumerate(messages):
            if message.get("method") == msg.MACHINE_INFO and i + 1 < len(messages):
                self.fold(now, messages[start : i + 1])
                start = i + 1
        self.fold(now, messages[start:] if start else messages)
        if world.running:
            for robot in self.robot_names:
                self._task_advance(robot)
        world.responses.clear()  # every response was seen by the polls above
        out, self._outbox = self._outbox, []
        return out

    def not_news(self) -> frozenset[str]:
        if self.NEWS_BY_ACTIONS and self._task_machines() is not None:
            return self._quiet
        return self.NOT_NEWS

    def news_machines(self) -> frozenset[str] | None:
        """The machines the robots' actions wait on, if every robot runs a skill
        or waits for a lock, a prepare or named machines (`NEWS_BY_ACTIONS`);
        None (any machine is news) otherwise."""
        return self._task_machines() if self.NEWS_BY_ACTIONS else None

    def _task_machines(self) -> frozenset[str] | None:
        machines: set[str] = set()
        for robot in self.robot_names:
            running = self._tasks.get(robot)
            action = running.action if running is not None else None
            if isinstance(action, (Skill, Acquire)):
                continue
            if isinstance(action, Prepare):
                machines.add(action.machine)
            elif isinstance(action, WaitUntil) and action.machines is not None:
                machines.update(action.machines)
            else:
                return None
        return frozenset(machines)

    def sleep_until(self) -> float:
        """Until when no robot's task can move on without news: every robot runs
        a skill (its end, or an error answer to its request, is news), waits
        for a lock another robot holds, waits with `WaitUntil.wakes` set (until
        then, or its timeout), or waits for a sent prepare to be taken (until
        it is due to be sent again, or its timeout; the machine's state is
        news), or has no task and `idle_until` says until when it needs none.
        0.0 as soon as one robot could act on the clock alone (a wait of
        unknown kind, a condition already true, a robot that may take a task)."""
        world = self.world
        if world is None or not world.running:
            return 0.0
        until = math.inf
        for robot in self.robot_names:
            running = self._tasks.get(robot)
            action = running.action if running is not None else None
            if isinstance(action, Skill):
                status = world.skills.get(action.robot)
                if (
                    action.skill_id is not None
                    and status is not None
                    and status.id == action.skill_id
                    and status.status != "RUNNING"
                ):
                    return 0.0  # ended: the next step moves on
            elif isinstance(action, WaitUntil):
                if action.wakes is None or action.predicate(world):
                    return 0.0
                until = min(until, action.wakes)
                if action.timeout is not None:
                    until = min(until, action.started + action.timeout)
            elif isinstance(action, Acquire):
                if self.locks.get(action.resource) in (None, robot):
                    return 0.0
                if action.timeout is not None:
                    until = min(until, action.started + action.timeout)
            elif isinstance(action, Prepare):
                # `_task_poll_prepare` acts without news (a machine state) only on
                # the clock: the timeout, and a resend (or giving up) resend_after
                # a send. Unsent, it waits for the machine to be IDLE: news.
                until = min(until, action.started + action.timeout)
                if action.sent_at is not None:
                    until = min(until, action.sent_at + action.resend_after)
            elif running is None:
                idle = self.idle_until(robot)
                if idle <= world.time:
                    return 0.0
                until = min(until, idle)
            else:
                return 0.0
        return until

    def _task_advance(self, robot: str) -> None:
        for _ in range(50):  # actions that complete at once are chained
            running = self._tasks.get(robot)
            if running is None:
                task = self.next_task(robot)
                if task is None:
                    return
                running = self._tasks[robot] = _Running(task)
                value: Any = None
                outcome: tuple[bool, Any] = (True, None)
            else:
                if running.action is None:
                    return
                outcome = self._task_poll(robot, running.action)
                if outcome[0] is None:
                    return
            ok, value = outcome
            try:
                action = running.task.send(value) if ok else running.task.throw(ActionFailed(value))
            except StopIteration:
                del self._tasks[robot]
                continue
            except ActionFailed as error:
                del self._tasks[robot]
                self.release(robot)
                self.task_failed(robot, error)
                continue
            assert self.world is not None
            action.started = self.world.time
            running.action = action
            self._task_start(robot, action)

    def _task_start(self, robot: str, action: Action) -> None:
        if isinstance(action, Skill):
            action.request_id = self.request(
                msg.EXEC_SKILL, {"robot": action.robot, "skill": action.text}
            )
        elif isinstance(action, Prepare):
            action.sends = 0
            action.sent_at = None

    def _task_poll(self, robot: str, action: Action) -> tuple[Any, Any]:
        """(True, value) done, (False, reason) failed, (None, None) not yet."""
        world = self.world
        assert world is not None
        elapsed = world.time - action.started
        if isinstance(action, Skill):
            if action.skill_id is None:
                response = world.responses.pop(action.request_id, None)
                if response is None:
                    return None, None
                if "error" in response:
                    return False, response["error"]["message"]
                action.skill_id = response["result"]["id"]
            status = world.skills.get(action.robot)
            if status is None or status.id != action.skill_id or status.status == "RUNNING":
                return None, None
            if status.status == "FINAL":
                return True, ""
            return False, f"{action.text}: {status.message}"
        if isinstance(action, Prepare):
            return self._task_poll_prepare(action)
        if isinstance(action, WaitUntil):
            if action.predicate(world):
                return True, None
            if action.timeout is not None and elapsed > action.timeout:
                return False, f"timed out waiting for {action.what}"
            return None, None
        if isinstance(action, Acquire):
            holder = self.locks.get(action.resource)
            if holder in (None, robot):
                self.locks[action.resource] = robot
                return True, None
            if action.timeout is not None and elapsed > action.timeout:
                return False, f"{action.resource} stayed locked by {holder}"
            return None, None
        return False, f"unknown action {action!r}"

    def _task_poll_prepare(self, action: Prepare) -> tuple[Any, Any]:
        world = self.world
        assert world is not None
        state = world.machine_state(action.machine)
        if state == "PREPARED" and self.prepared.get(action.machine) == action.params:
            return True, state  # still prepared from an earlier, unused prepare
        if action.sent_at is not None:
            if state in action.accepted:
                if state == "PREPARED":
                    self.prepared[action.machine] = dict(action.params)
                return True, state
            if state == "BROKEN":
                return False, f"{action.machine} broke after the prepare"
        if world.time - action.started > action.timeout:
            return False, f"prepare of {action.machine} not taken (state {state})"
        if state != "IDLE":
            return None, None  # e.g. WAIT-IDLE: wait before (re)sending
        due = action.sent_at is None or world.time - action.sent_at >= action.resend_after
        if due:
            if action.sends >= action.max_sends:
                return False, f"prepare of {action.machine} lost {action.sends} times"
            self.request(msg.PREPARE_MACHINE, {"machine": action.machine, **action.params})
            action.sends += 1
            action.sent_at = world.time
        return None, None
