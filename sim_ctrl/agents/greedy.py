"""The `greedy` reference agent: incremental task choice, no long plans.

In the spirit of the Carologistics CLIPS agent: whenever a robot is idle it takes
the most valuable step that is feasible now, and the team's robots exclude
each other from machines and products by reservations in the shared books
(`greedy_world.Books`). A product in progress (`Job`) is not tied to a robot:
its piece moves from machine to machine (BS, the ring stations in ring order,
the cap station, the DS; docs/rules.md §3) and any free robot carries it on when
it waits at an output and its next machine is ready. A robot holding a
product's piece carries it on as soon as it can; an idle robot chooses, in
this order:

0. flush a machine left prepared (a put that dropped its piece) when a
   product waits for it: a DS or RS cannot be unprepared, a spare base is fed;
1. carry a finished piece on to its next machine (ring, cap, delivery);
2. take a piece off a machine another product waits for (so that outputs
   waiting on each other never block for good);
3. clear pieces nobody owns from outputs, flush machines left prepared;
4. supply what a product waits for next: a cap buffered from a shelf carrier,
   an additional base onto a slide;
5. start the most valuable product whose time has come: a product is planned
   back from its window start with estimated durations, so the C3 (active
   from 0) starts early, C2, C1 and C0 as their windows approach; at most one
   product per robot is in progress;
6. stock: buffer caps, fill slides (+2 per base, never a 4th: the slide count
   is kept here since the referee does not publish it);
7. wait at the output of a piece being processed, or off the sides.

Two products wanting one machine: the one that would lose fewer points by
waiting goes first (a product that can wait and still make its window
yields), then the earlier deadline, then the more valuable product. Cap-less
carrier bases from RETRIEVE_CAP go onto a slide with room (else discarded), a
ring station is prepared only with the piece in hand at its input, deliveries
wait until they register inside the window, and a product that can no longer
be delivered before the end (late deliveries still pay) is abandoned.
Failures lead to a new choice: a failed skill ends the task and the robot
chooses anew with what it holds; a broken machine loses its pieces, cap and
slide in the books; a down machine is not chosen; a side the other team
blocks makes its machine avoided for a while. The tasks live in
`greedy_tasks.py`, the bookkeeping in `greedy_world.py`.
"""

from __future__ import annotations

import logging
from typing import Any

from sim_ctrl.agents.greedy_tasks import FREE_STATES, GreedyTasks
from sim_ctrl.agents.greedy_world import (
    DELIVERY_POINTS,
    LATE_POINTS,
    Job,
    Step,
    order_points,
)
from sim_ctrl.protocol.tasks import Task

log = logging.getLogger(__name__)

START_MARGIN = {"C0": 30.0, "C1": 60.0, "C2": 80.0, "C3": 100.0}
"""Seconds a product is started earlier than its estimate says, by complexity."""
END_MARGIN = 60.0
"""Seconds before the end from which waiting risks a product: estimates are rough."""
FLUSH_AFTER = 5.0
"""A machine left prepared this long with nobody to use it is flushed with a spare base."""


class GreedyAgent(GreedyTasks):
    """Chooses a task for each idle robot; builds C0 to C3 (see the module docstring)."""

    name = "greedy"

    def setup(self, hello: dict[str, Any]) -> None:
        super().setup(hello)
        self.watching: dict[str, int] = {}
        """Robot -> job whose piece it waits for at the output."""

    def _cc(self) -> dict[str, int]:
        assert self.world is not None
        return self.world.ring_requirements

    def _value(self, job: Job) -> int:
        register = self.now + self.books.remaining_time(job) + self.books.timing.ds
        register = max(register, float(job.order.delivery_period_begin))
        return order_points(job.order, register, self._cc())

    def _delivering(self, order_id: int) -> int:
        self.books.reserved(order_id, self.now)  # expires old entries
        return sum(1 for o, _ in self.books.delivering if o == order_id)

    def _wanted(self, job: Job) -> bool:
        """Whether the job's product still pays when finished (late points still do)."""
        assert self.world is not None
        order = self.world.orders.get(job.order.id, job.order)
        if order.remaining(self.world.color) - self._delivering(order.id) <= 0:
            return False
        lean = self.books.remaining_time(job, lean=True)
        return self.now + lean + self.books.timing.ds_min <= self.deadline()

    # ---- readiness ------------------------------------------------------------------
    def _deliver_from(self, job: Job) -> float:
        """When the piece may leave for the DS: it must not register before the window."""
        timing = self.books.timing
        return job.order.delivery_period_begin - timing.ds_min - timing.handle - 10.0

    def _machine_takes(self, job: Job, step: Step) -> bool:
        """Whether the next machine can take the job's piece (state and reservation)."""
        m = step.machine
        if self.books.busy.get(m) not in (None, job.key) or self._avoided(m):
            return False
        state = self.state(m)
        if state in ("BROKEN", "DOWN", ""):
            return False
        if self._outranked(job, step):
            return False
        if job.at == m:
            return True  # its own piece at the output: free once taken
        if state == "PREPARED":
            return self.prepared.get(m) == step.params
        if step.kind == "deliver" and state in ("PROCESSING", "PROCESSED"):
            return True  # a delivery in progress ends within the DS time
        return state in FREE_STATES

    def _outranked(self, job: Job, step: Step) -> bool:
        """Whether another product should have the machine of `step` first.

        Products claim the machine of their next step while their piece is held,
        waits at an output or is due out of its machine within the time this job
        would keep the machine; see `_goes_first` for who yields.
        """
        books = self.books
        horizon = self.now + books.use_time(step)
        for other in books.jobs:
            if other is job:
                continue
            theirs = other.next_step
            if theirs is None or theirs.machine != step.machine:
                continue
            due = other.holder is not None or other.ready or other.worker is not None
            if not due and other.at is not None and books.ready_at(other) <= horizon:
                due = True
            if due and self._goes_first(other, job):
                return True
        return False

    def _slack(self, job: Job) -> float:
        """Seconds the job can be delayed and still deliver within its window."""
        books = self.books
        finish = self.now + books.remaining_time(job) + books.supply_wait(job) + books.timing.ds
        return job.order.delivery_period_end - finish

    def _delay_loss(self, job: Job, delay: float) -> float:
        """Points lost if the job waits `delay` seconds longer (rules §7.4)."""
        loss = 0.0
        if 0.0 <= self._slack(job) < delay:
            loss += DELIVERY_POINTS - LATE_POINTS  # in window becomes late
        books = self.books
        expected = books.remaining_time(job) + books.supply_wait(job) + books.timing.ds
        if self.now + expected + delay + END_MARGIN > self.deadline():
            loss += self._value(job)  # it would miss the end of the game
        return loss

    def _goes_first(self, a: Job, b: Job) -> bool:
        """Whether `a` should use a machine both want before `b`.

        The order that loses fewer points wins; then the earlier deadline
        (least slack), then the more valuable product.
        """
        step_a, step_b = a.next_step, b.next_step
        if step_a is None or step_b is None:
            return step_a is not None
        loss_if_a = self._delay_loss(b, self.books.use_time(step_a))
        loss_if_b = self._delay_loss(a, self.books.use_time(step_b))
        if loss_if_a != loss_if_b:
            return loss_if_a < loss_if_b
        slack_a, slack_b = self._slack(a), self._slack(b)
        if abs(slack_a - slack_b) > 1.0:
            return slack_a < slack_b
        return (self._value(a), -a.id) > (self._value(b), -b.id)

    def _ready(self, job: Job) -> bool:
        """Whether the job's piece can be carried to its next machine now."""
        step = job.next_step
        if step is None or not self._machine_takes(job, step):
            return False
        books = self.books
        if step.kind == "ring":
            return books.available(step.machine) + books.incoming[step.machine] >= step.bases
        if step.kind == "cap":
            return books.cap[step.machine]
        return self.now >= self._deliver_from(job)

    # ---- choosing -------------------------------------------------------------------
    def next_task(self, robot: str) -> Task | None:
        world = self.world
        assert world is not None
        info = world.robots.get(robot)
        if info is None:
            return None
        if not info.in_field:
            return None if robot in self.entering else self._enter(robot)
        self.watching.pop(robot, None)
        books = self.books
        job = books.held_by(robot)
        if job is not None and not info.holding:
            books.drop_job(job, f"{robot} lost the piece")
            job = None
        if job is not None:
            if not self._wanted(job):
                books.drop_job(job, "it can no longer pay")
                return self._dispose(robot)
            if self._ready(job):
                return self._carry(robot, job)
            step = job.next_step
            spot = books.paths.aside(f"{step.machine}-I") if step else None
            return self._idle(robot, spot)
        if info.holding:
            return self._dispose(robot)
        return self._choose(robot, info.location)

    def _choose(self, robot: str, here: str) -> Task:
        books = self.books
        for job in list(books.jobs):
            idle = job.holder is None and job.worker is None and (job.at is None or job.ready)
            if idle and not self._wanted(job):
                books.drop_job(job, "it can no longer pay")  # a piece left behind is cleared
        loose = [j for j in books.jobs if j.holder is None and j.worker is None]
        watched = {job_id for r, job_id in self.watching.items() if r != robot}
        stale = self._stale_prepared()
        if stale is not None and self._bs_free() and self._waited_for(stale):
            return self._flush(robot, stale)  # 0. a product waits for a stale machine

        # 1. carry a piece on
        best: tuple[tuple[float, float], Job] | None = None
        for job in loose:
            if job.ready and job.at is not None and job.id not in watched and self._ready(job):
                if self._avoided(job.at):
                    continue
                key = (float(self._value(job)), -books.travel(here, f"{job.at}-O"))
                if best is None or key > best[0]:
                    best = (key, job)
        if best is not None:
            return self._collect(robot, best[1], carry=True)
        # 2. free a machine another product waits for
        candidates = self._start_candidates()
        for job in loose:
            if (
                job.ready
                and job.at is not None
                and self._needed_elsewhere(job, candidates)
                and self._spare_robot(robot)
                and not self._avoided(job.at)
            ):
                return self._collect(robot, job, carry=False)
        # 3. unblock machines
        blocked = self._unowned_output()
        if blocked is not None:
            return self._clear(robot, blocked)
        if stale is not None and self._bs_free():
            return self._flush(robot, stale)
        # 4. what products wait for
        task = self._supply(robot, [*books.jobs, *candidates], urgent=True)
        if task is not None:
            return task
        # 5. a new product
        ready = [job for job in candidates if self._ready(job)]
        if ready and self._bs_free():
            job = max(ready, key=lambda j: (self._value(j), -j.order.delivery_period_end))
            return self._start_job(robot, job)
        # 6. stock
        task = self._supply(robot, [*books.jobs, *candidates], urgent=False)
        if task is not None:
            return task
        # 7. wait where a piece will come out
        for job in loose:
            if job.at is not None and not job.ready and job.id not in watched:
                spot = f"{job.at}-O"
                if job.at != books.ds and spot not in self._spots_taken(robot):
                    self.watching[robot] = job.id
                    return self._idle(robot, spot)
        return self._idle(robot)

    def _spots_taken(self, robot: str) -> set[str]:
        assert self.world is not None
        return {r.location for name, r in self.world.robots.items() if name != robot}

    def _spare_robot(self, robot: str) -> bool:
        """Whether another robot stays free to supply if this one holds a piece."""
        assert self.world is not None
        holders = {job.holder for job in self.books.jobs if job.holder}
        return any(
            name != robot and name not in holders and info.in_field
            for name, info in self.world.robots.items()
        )

    def _needed_elsewhere(self, job: Job, candidates: list[Job]) -> bool:
        """Whether the machine holding the job's piece is what another product waits for.

        `candidates` are products that could start now (their first machine counts).
        """
        m = job.at
        if any(c.steps[0].machine == m for c in candidates):
            return True
        for other in self.books.jobs:
            if other is job:
                continue
            step = other.next_step
            if step is not None and step.machine == m and (other.holder or other.ready):
                return True
            if m in self.books.cap:
                upcoming = other.steps[other.done : other.done + 2]
                if any(s.kind == "cap" and s.machine == m for s in upcoming):
                    return True
        return False

    def _unowned_output(self) -> str | None:
        assert self.world is not None
        books = self.books
        for name in self.world.machines:
            if self.state(name) != "READY-AT-OUTPUT" or name in books.busy or name in self.locks:
                continue
            if self._avoided(name) or any(job.at == name for job in books.jobs):
                continue
            return name
        return None

    def _waited_for(self, machine: str) -> bool:
        """Whether a product whose piece is held or ready has `machine` next."""
        return any(
            (step := job.next_step) is not None
            and step.machine == machine
            and (job.holder is not None or job.ready)
            for job in self.books.jobs
        )

    def _stale_prepared(self) -> str | None:
        """A DS or RS left PREPARED that no product of ours can use."""
        books = self.books
        for name in [books.ds, *books.ring_stations]:
            if self.state(name) != "PREPARED" or name in books.busy or name in self.locks:
                continue
            if self.now - books.state_since.get(name, self.now) < FLUSH_AFTER:
                continue
            params = self.prepared.get(name)
            wanted = any(
                (step := job.next_step) is not None
                and step.machine == name
                and step.params == params
                and (job.holder is not None or job.ready)
                for job in books.jobs
            )
            if not wanted:
                return name
        return None

    def _start_candidates(self) -> list[Job]:
        """Products of orders whose planned start has come, one per order, best first."""
        world = self.world
        assert world is not None
        books = self.books
        if len(books.jobs) >= len(self.robot_names):
            return []
        out: list[Job] = []
        for order in sorted(world.orders.values(), key=lambda o: o.id):
            if order.remaining(world.color) - books.reserved(order.id, self.now) <= 0:
                continue
            job = books.new_job(order, world)
            if job is None:
                continue
            estimate = books.remaining_time(job)
            start_at = (
                order.delivery_period_begin
                - books.timing.ds_min
                - estimate
                - START_MARGIN.get(order.complexity, 30.0)
            )
            if self.now < start_at:
                continue
            lean = books.remaining_time(job, lean=True)
            if self.now + lean + books.timing.ds > self.deadline():
                continue
            out.append(job)
        return out

    def _supply(self, robot: str, jobs: list[Job], urgent: bool) -> Task | None:
        """A cap or an additional base some product needs (urgent: needs next)."""
        books = self.books
        caps: list[str] = []
        bases: list[str] = []
        for job in jobs:
            steps = job.steps[job.done : job.done + 1] if urgent else job.steps[job.done :]
            for step in steps:
                if step.kind == "cap" and step.machine not in caps:
                    caps.append(step.machine)
                if step.kind == "ring" and step.machine not in bases:
                    have = books.available(step.machine) + books.incoming[step.machine]
                    if have < step.bases:
                        bases.append(step.machine)
        if not urgent:
            caps.extend(cs for cs in self._caps_for_orders() if cs not in caps)
            bases.extend(rs for rs in books.ring_stations if rs not in bases)
        for cs in caps:
            if self._can_buffer(cs):
                return self._buffer_cap(robot, cs)
        for rs in bases:
            if books.room(rs) > 0 and self._slide_usable(rs) and self._bs_free():
                return self._feed_base(robot, rs)
        return None

    def _caps_for_orders(self) -> list[str]:
        assert self.world is not None
        out = []
        for order in self.world.orders.values():
            cs = self.books.cs_for_cap.get(order.cap_color)
            if cs is not None and order.remaining(self.world.color) > 0 and cs not in out:
                out.append(cs)
        return out

    def _can_buffer(self, cs: str) -> bool:
        books = self.books
        if books.cap[cs] or books.retrieving[cs] or cs in books.busy or self._avoided(cs):
            return False
        state = self.state(cs)
        if state == "PREPARED":
            return self.prepared.get(cs) == {"operation": "RETRIEVE_CAP"}
        return state in FREE_STATES

    def _slide_usable(self, rs: str) -> bool:
        return self.state(rs) not in ("BROKEN", "") and not self._avoided(rs)

    def _slide_for_spare(self, here: str) -> str | None:
        """The ring station a spare base should go to, if any has room."""
        books = self.books
        options = []
        for rs in books.ring_stations:
            if books.room(rs) <= 0 or not self._slide_usable(rs):
                continue
            demand = sum(
                step.bases
                for job in books.jobs
                for step in job.steps[job.done :]
                if step.kind == "ring" and step.machine == rs
            )
            options.append((-(demand - books.available(rs)), books.travel(here, f"{rs}-I"), rs))
        return min(options)[2] if options else None
