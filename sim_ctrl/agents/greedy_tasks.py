"""The tasks of the `greedy` agent: one coroutine per thing a robot does.

`GreedyTasks` is the base of `greedy.GreedyAgent`. It keeps the team's books
(`greedy_world.Books`) in step with the referee's news and provides the task
coroutines the agent's choice hands to an idle robot: start a product (base
from the BS to its first machine), collect a piece from an output, carry a
piece to its next machine (prepare there, then put), buffer a cap from a
shelf carrier, feed an additional base onto a slide, clear an output, flush a
machine left prepared, get rid of a spare piece, wait. Every task reserves
what it uses in the books and releases it in a `finally`, so a failed skill
or prepare (thrown in as `ActionFailed`) leaves the books consistent and the
robot simply chooses again. Which task, and when a piece may move on, is the
subclass's business (`_ready`, `_slide_for_spare`).
"""

from __future__ import annotations

import logging
import math
import re
from typing import Any

from sim_ctrl.agents.greedy_world import SHELF_SPOTS, Books, Job, Step
from sim_ctrl.protocol.sleep import ROUTINE_KINDS
from sim_ctrl.protocol.tasks import (
    Acquire,
    ActionFailed,
    Prepare,
    Skill,
    Task,
    TaskAgent,
    WaitUntil,
)

log = logging.getLogger(__name__)

BS_DISPENSING = frozenset({"PROCESSING", "PROCESSED", "READY-AT-OUTPUT"})
SUPPLY_BASE = "BASE_RED"
"""Colour of the bases fetched as additional bases: any colour serves (docs/rules.md §4)."""
IDLE_RECHECK = 5.0
"""An idle robot chooses again after this many game seconds without news."""
AVOID_FOR = 20.0
"""Seconds a machine whose side the other team blocked is not chosen (doubles per repeat)."""
STRIKES_FORGOTTEN = 120.0
"""A blocked side this long ago no longer makes the next block count double."""
OCCUPIED = re.compile(r"(\S+)-[IO] is occupied by (\S+)")
WAIT_FOR_MACHINE = 90.0
"""Longest wait near a machine for its bases, cap or delivery window before choosing again."""
GRAB_ATTEMPTS = 3
"""Grabs of a dispensed base before giving up (a grab misses by chance, the base stays)."""
ENTRY_SPACING = 6.0
"""Seconds between the robots' drives into the field (the entry holds one robot)."""
FREE_STATES = frozenset({"IDLE", "WAIT-IDLE"})
"""Machine states in which a prepare will be taken now or within the 5 s of WAIT-IDLE."""
KEPT_STATES = frozenset({"PREPARED", "DOWN"})
"""States in which the time a machine's state was seen matters (news_machines)."""


class GreedyTasks(TaskAgent):
    """Books, small queries and the task coroutines of the greedy agent."""

    NOT_NEWS = ROUTINE_KINDS
    """Its waits' predicates read machine states, the books and the clock only;
    robot poses are read when a robot chooses, after news (TaskAgent.NOT_NEWS)."""
    NEWS_BY_ACTIONS = True
    """Its waits name their machines; an idle robot's wait reads the books (any
    machine). The books take each machine_info in turn (`fold`), so
    changes learnt late count the same, except for when they were seen
    (`Books.state_since`): see `news_machines`."""

    def setup(self, hello: dict[str, Any]) -> None:
        super().setup(hello)
        self.books = Books.from_hello(hello)
        self.prefix = self.books.prefix
        config = hello.get("config", {})
        self.production_time = float(config.get("production_time", 900.0))
        self.overtime_length = float(config.get("overtime", 300.0))
        self.timed = (self.books.ds, *self.books.ring_stations)
        """The machines whose time in a state the choice reads (`news_machines`)."""
        self.entering: set[str] = set()
        self.avoid: dict[str, float] = {}
        self.strikes: dict[str, tuple[float, int]] = {}
        self.exclusive = {
            node["name"]
            for node in hello["navgraph"]["nodes"]
            if {"mps", "entry"} & set(node.get("properties", {}))
        }

    def fold(self, now: float, messages: list[dict[str, Any]]) -> None:
        """Fold machine state changes into the books before any task resumes (each
        machine_info of the rounds slept through in turn: TaskAgent.fold)."""
        super().fold(now, messages)
        world = self.world
        assert world is not None
        if world.running:
            self.books.observe(world)

    def news_machines(self) -> frozenset[str] | None:
        """The machines the robots wait on (TaskAgent.news_machines), and a DS or
        RS that is PREPARED or DOWN: how long it stays PREPARED is counted from
        when its state was seen (`_stale_prepared`); it becomes PREPARED
        otherwise only with our prepare, which waits on it."""
        machines = super().news_machines()
        if machines is None:
            return None
        assert self.world is not None
        state = self.world.machine_state
        kept = [m for m in self.timed if state(m) in KEPT_STATES]
        return machines.union(kept) if kept else machines

    # ---- hooks for the choice ------------------------------------------------------
    def _ready(self, job: Job) -> bool:
        """Whether the job's piece can be carried to its next machine now."""
        raise NotImplementedError

    def _slide_for_spare(self, here: str) -> str | None:
        """The ring station a spare base should go to, if any."""
        raise NotImplementedError

    def _stale_prepared(self) -> str | None:
        """A machine left prepared that no product of ours can use, if any."""
        raise NotImplementedError

    # ---- small queries ------------------------------------------------------------
    @property
    def now(self) -> float:
        assert self.world is not None
        return self.world.time

    def state(self, machine: str) -> str:
        assert self.world is not None
        return self.world.machine_state(machine)

    def deadline(self) -> float:
        """Last game second a delivery can register."""
        assert self.world is not None
        extra = self.overtime_length if self.world.overtime else 0.0
        return self.production_time + extra

    def _avoided(self, machine: str) -> bool:
        return self.avoid.get(machine, -1.0) > self.now

    def _bs_free(self) -> bool:
        bs = self.books.bs
        return bs not in self.locks and bs not in self.books.busy and self.state(bs) in FREE_STATES

    def _can_put(self, job: Job, step: Step) -> bool:
        """Whether the piece may go in at once (supplies there, window open)."""
        if self.state(step.machine) == "BROKEN":
            return False
        if step.kind == "ring":
            return self.books.available(step.machine) >= step.bases
        if step.kind == "cap":
            return self.books.cap[step.machine]
        timing = self.books.timing
        return self.now >= job.order.delivery_period_begin - timing.ds_min

    def _put_from(self, job: Job, step: Step) -> float:
        """When `_can_put` may turn true on the clock alone (`WaitUntil.wakes`): the
        delivery window; supplies and states change only with news (math.inf)."""
        if step.kind != "deliver":
            return math.inf
        return job.order.delivery_period_begin - self.books.timing.ds_min

    # ---- tasks ------------------------------------------------------------------------
    def _goto(self, robot: str, place: str) -> Skill:
        return Skill(robot, f'ppgoto{{place="{place}"}}')

    def _enter(self, robot: str) -> Task:
        self.entering.add(robot)
        number = int(robot.rsplit("R", 1)[1])
        try:
            yield Skill(
                robot,
                f'drive_into_field{{team="{self.world.color if self.world else ""}", '
                f"wait={ENTRY_SPACING * (number - 1):.1f}}}",
            )
        finally:
            self.entering.discard(robot)

    def _idle(self, robot: str, spot: str | None = None) -> Task:
        """Wait for news (a state change, a finished task) or a few seconds."""
        assert self.world is not None
        books = self.books
        version = books.version
        here = self.world.robots[robot].location
        if spot is None and here in self.exclusive:
            spot = books.paths.aside(here)
        if spot is not None and spot != here:
            yield self._goto(robot, spot)
        until = self.now + IDLE_RECHECK
        yield WaitUntil(
            lambda w: books.version != version or w.time >= until, what="news", wakes=until
        )

    def _fetch_base(self, robot: str, color: str) -> Task:
        """Take a base of `color` from the BS output (the caller holds the BS lock)."""
        bs = self.books.bs
        yield self._goto(robot, f"{bs}-O")
        yield Prepare(bs, {"side": "OUTPUT", "color": color}, accepted=BS_DISPENSING)
        yield WaitUntil(
            lambda w: w.machine_state(bs) == "READY-AT-OUTPUT",
            timeout=30.0,
            what=f"{bs}",
            wakes=math.inf,  # a machine state: news
            machines=(bs,),
        )
        for attempt in range(GRAB_ATTEMPTS):
            try:
                yield Skill(robot, f'get_product_from{{place="{bs}", side="output"}}')
                return
            except ActionFailed as failure:
                if "missed" not in str(failure) or attempt == GRAB_ATTEMPTS - 1:
                    raise

    def _start_job(self, robot: str, job: Job) -> Task:
        """Take the job's base from the BS and carry it to its first machine."""
        books = self.books
        books.add_job(job, self.now)
        job.worker = robot
        first = job.steps[0].machine
        books.busy.setdefault(first, job.key)
        try:
            yield Acquire(books.bs, timeout=0.0)
            yield from self._fetch_base(robot, job.order.base_color)
            job.started = True
            books.piece_taken(job, robot)
        finally:
            self.release(robot, books.bs)
            job.worker = None
            if not job.started:
                books.drop_job(job, "no base")
        if self._ready(job):
            yield from self._carry(robot, job)
        elif books.busy.get(first) == job.key:
            del books.busy[first]

    def _collect(self, robot: str, job: Job, carry: bool) -> Task:
        """Take the job's piece from the output it waits at; carry it on if it can go."""
        books = self.books
        machine = job.at
        assert machine is not None
        step = job.next_step
        claimed = None
        if carry and step is not None and step.machine != machine:
            claimed = step.machine
            books.busy.setdefault(claimed, job.key)
        job.worker = robot
        try:
            yield Skill(robot, f'get_product_from{{place="{machine}", side="output"}}')
            books.piece_taken(job, robot)
        except ActionFailed as failure:
            if "no workpiece" in str(failure):
                books.drop_job(job, f"its piece left {machine}")
            raise
        finally:
            job.worker = None
            if claimed is not None and books.busy.get(claimed) == job.key:
                del books.busy[claimed]
        if carry and self._ready(job):
            yield from self._carry(robot, job)

    def _carry(self, robot: str, job: Job) -> Task:
        """Bring the held piece to its next machine, prepare it there and put it in."""
        books = self.books
        step = job.next_step
        assert step is not None
        machine = step.machine
        books.busy[machine] = job.key
        job.worker = robot
        put = False
        try:
            if not self._can_put(job, step):
                yield self._goto(robot, books.paths.aside(f"{machine}-I"))
                yield WaitUntil(
                    lambda w: self._can_put(job, step),
                    timeout=WAIT_FOR_MACHINE,
                    what=machine,
                    wakes=self._put_from(job, step),
                    machines=(machine,),  # its state, and its slide or cap in the books
                )
            yield self._goto(robot, f"{machine}-I")
            yield Prepare(machine, dict(step.params), timeout=60.0)
            if not self._can_put(job, step):
                raise ActionFailed(f"{machine} cannot take the piece now")
            yield Skill(robot, f'bring_product_to{{place="{machine}", side="input"}}')
            books.piece_put(job, machine, step, self.now)
            put = True
        finally:
            job.worker = None
            if not put and books.busy.get(machine) == job.key and job.at != machine:
                del books.busy[machine]

    def _buffer_cap(self, robot: str, cs: str) -> Task:
        """Buffer a cap at `cs` from a shelf carrier; the cap-less base goes to a slide."""
        books = self.books
        books.busy[cs] = "cap"
        try:
            spot = SHELF_SPOTS[books.shelf_taken[cs] % len(SHELF_SPOTS)]
            try:
                yield Skill(robot, f'get_product_from{{place="{cs}", shelf="{spot}"}}')
            except ActionFailed as failure:
                if "empty" in str(failure):
                    books.shelf_taken[cs] += 1
                raise
            books.shelf_taken[cs] += 1
            yield Prepare(cs, {"operation": "RETRIEVE_CAP"}, timeout=60.0)
            yield Skill(robot, f'bring_product_to{{place="{cs}", side="input"}}')
            books.cap_carrier_put(cs)
            yield self._goto(robot, f"{cs}-O")
            yield WaitUntil(
                lambda w: w.machine_state(cs) in ("READY-AT-OUTPUT", "BROKEN"),
                timeout=150.0,
                what=f"{cs} to retrieve the cap",
                wakes=math.inf,  # a machine state: news
                machines=(cs,),
            )
            if self.state(cs) == "BROKEN":
                raise ActionFailed(f"{cs} broke while retrieving the cap")
            yield Skill(robot, f'get_product_from{{place="{cs}", side="output"}}')
        finally:
            if books.busy.get(cs) == "cap":
                del books.busy[cs]
        yield from self._dispose(robot)

    def _feed_base(self, robot: str, rs: str) -> Task:
        """Fetch a base from the BS and put it onto the slide of `rs`."""
        books = self.books
        books.incoming[rs] += 1
        try:
            yield Acquire(books.bs, timeout=0.0)
            yield from self._fetch_base(robot, SUPPLY_BASE)
            self.release(robot, books.bs)
            yield from self._slide_put(robot, rs)
        finally:
            books.incoming[rs] -= 1
            self.release(robot, books.bs)

    def _slide_put(self, robot: str, rs: str) -> Task:
        """Put the held piece onto the slide (counted in `incoming` by the caller)."""
        books = self.books
        yield self._goto(robot, f"{rs}-I")
        if self.state(rs) == "BROKEN" or books.slide[rs] >= books.max_loaded:
            raise ActionFailed(f"the slide of {rs} cannot take a base now")
        yield Skill(robot, f'bring_product_to{{place="{rs}", side="input", slide=true}}')
        books.slide[rs] += 1
        books.version += 1

    def _dispose(self, robot: str) -> Task:
        """Use a piece no product needs: flush a machine left prepared, else onto a
        slide with room (+2), else drop it."""
        assert self.world is not None
        books = self.books
        stale = self._stale_prepared()
        if stale is not None:
            yield from self._flush_with_held(robot, stale)
            return
        rs = self._slide_for_spare(self.world.robots[robot].location)
        if rs is None:
            yield Skill(robot, 'ax12gripper{command="OPEN"}')
            return
        books.incoming[rs] += 1
        try:
            yield from self._slide_put(robot, rs)
        finally:
            books.incoming[rs] -= 1

    def _clear(self, robot: str, machine: str) -> Task:
        """Take a piece nobody owns off an output so that the machine can work again."""
        books = self.books
        books.busy[machine] = "clear"
        try:
            yield Skill(robot, f'get_product_from{{place="{machine}", side="output"}}')
        finally:
            if books.busy.get(machine) == "clear":
                del books.busy[machine]
        yield from self._dispose(robot)

    def _flush(self, robot: str, machine: str) -> Task:
        """Fetch a spare base and feed it into a machine left prepared."""
        books = self.books
        books.busy[machine] = "flush"
        try:
            yield Acquire(books.bs, timeout=0.0)
            yield from self._fetch_base(robot, SUPPLY_BASE)
        finally:
            self.release(robot, books.bs)
            if books.busy.get(machine) == "flush":
                del books.busy[machine]
        yield from self._flush_with_held(robot, machine)

    def _flush_with_held(self, robot: str, machine: str) -> Task:
        """Feed the held spare piece into a machine left prepared with an instruction
        no product of ours can use: a DS cannot be unprepared (docs/rules.md), a ring
        station mounts its ring on the spare and is free again."""
        books = self.books
        books.busy[machine] = "flush"
        try:
            yield self._goto(robot, f"{machine}-I")
            if self.state(machine) != "PREPARED":
                raise ActionFailed(f"{machine} is no longer prepared")
            params = self.prepared.get(machine) or {}
            yield Skill(robot, f'bring_product_to{{place="{machine}", side="input"}}')
            color = params.get("ring_color")
            if color is not None:
                # The spare gets the ring and uses its bases (unknown colour: 0, so
                # that the slide is never thought emptier than it is).
                assert self.world is not None
                books.using[machine] += int(self.world.ring_requirements.get(color, 0))
        finally:
            if books.busy.get(machine) == "flush":
                del books.busy[machine]

    # ---- hooks ------------------------------------------------------------------------
    def task_failed(self, robot: str, error: BaseException) -> None:
        """Choose again; a side the other team blocks keeps its machine avoided a while."""
        log.debug("%s: task failed at %.1f: %s", robot, self.now, error)
        self.books.version += 1
        blocked = OCCUPIED.search(str(error))
        if blocked is None or blocked.group(2).startswith(f"{self.prefix}-"):
            return  # one of ours: it moves on by itself
        machine = blocked.group(1)
        last, strikes = self.strikes.get(machine, (0.0, 0))
        strikes = 1 if self.now - last > STRIKES_FORGOTTEN else strikes + 1
        self.strikes[machine] = (self.now, strikes)
        self.avoid[machine] = self.now + AVOID_FOR * 2 ** min(strikes - 1, 3)
