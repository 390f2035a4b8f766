"""What the `greedy` agent keeps track of beyond the referee's notifications.

The referee tells a team the state of its machines, the orders and the ring
requirements, but not what sits on a ring station's slide, whether a cap
station holds a cap, or where each product in progress is (rules §4.4, §5.1,
§9.4: `loaded_with` goes to stream clients only). `Books` keeps that from the
agent's own actions and from machine state changes: the products in progress
(`Job`), the bases on each slide, the buffered caps, shelf use, which machine
is reserved for what, and travel-time estimates on the navgraph. The agent
(`greedy.py`) and its tasks (`greedy_tasks.py`) read and update it; nothing
here sends requests. Agents depend on `sim_ctrl.protocol` only, so the point
values of the scoring table of docs/rules.md are restated here rather than imported from the
simulator.
"""

from __future__ import annotations

import heapq
import logging
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from sim_ctrl.protocol.world import Order, World

log = logging.getLogger(__name__)

SHELF_SPOTS = ("LEFT", "MIDDLE", "RIGHT")
# An RS in these states has not yet counted off the bases of the ring it was fed
# for: the referee does that when processing ends (rules §3.3 step 4, §4.4).
NOT_FINISHED = frozenset({"PREPARED", "PROCESSING", "DOWN"})

# Seed Table 1 (rules §7.1, §7.4): what a delivered product pays.
CC_POINTS = {0: 5, 1: 10, 2: 20}
PRECAP_POINTS = {"C1": 10, "C2": 30, "C3": 80}
CAP_POINTS = 10
DELIVERY_POINTS = 20
LATE_POINTS = 5
MAX_LATENESS = 10

STEP_OVERHEAD = 12.0
"""Seconds a step waits for a free robot or machine, on top of travel and handling
(a rough allowance: steps take 45-65 s besides processing on the benchmark seeds)."""
BASE_FETCH_TRAVEL = 12.0
"""Seconds for a robot to reach the BS output when a product starts (a typical leg)."""


@dataclass(frozen=True, eq=False)
class Step:
    """One machine visit of a product after the base: a ring, the cap, the delivery."""

    kind: str  # "ring", "cap" or "deliver"
    machine: str
    params: dict[str, Any]
    bases: int = 0  # additional bases a ring needs on the slide


@dataclass(eq=False)
class Job:
    """A product being built for an order (docs/rules.md §4): where its piece is."""

    id: int
    order: Order
    steps: list[Step]
    done: int = 0  # steps whose machine has taken the piece
    at: str | None = None  # machine holding the piece (inside or at its output)
    holder: str | None = None  # robot holding the piece
    ready: bool = False  # the piece waits at the output of `at`
    worker: str | None = None  # robot running a task for this job
    started: bool = False  # the base has been taken from the BS
    put_at: float = 0.0  # when the piece went into `at`

    @property
    def key(self) -> str:
        return f"job{self.id}"

    @property
    def next_step(self) -> Step | None:
        return self.steps[self.done] if self.done < len(self.steps) else None

    @property
    def complexity(self) -> str:
        return self.order.complexity


@dataclass
class Timing:
    """Mean durations from the rules configuration the referee sent (hello)."""

    seconds_per_metre: float
    handle: float
    bs: float
    rs: float
    cs: float
    ds: float
    ds_min: float
    ds_max: float
    transfer: float
    wait_idle: float

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> Timing:
        def mean(key: str, default: tuple[float, float]) -> float:
            low, high = config.get(key, default)
            return (float(low) + float(high)) / 2

        speed = float(config.get("robot_speed", 0.6)) or 0.6
        ds_low, ds_high = config.get("ds_processing_time", (20.0, 40.0))
        return cls(
            seconds_per_metre=mean("travel_noise", (0.9, 1.3)) / speed,
            handle=mean("align_time", (3.0, 6.0)) + mean("grab_time", (4.0, 7.0)),
            bs=mean("bs_dispense_time", (3.0, 5.0)),
            rs=mean("rs_processing_time", (40.0, 60.0)),
            cs=mean("cs_processing_time", (15.0, 25.0)),
            ds=mean("ds_processing_time", (20.0, 40.0)),
            ds_min=float(ds_low),
            ds_max=float(ds_high),
            transfer=float(config.get("output_transfer_time", 1.0)),
            wait_idle=float(config.get("wait_idle_duration", 5.0)),
        )

    def processing(self, kind: str) -> float:
        return {"ring": self.rs, "cap": self.cs, "deliver": self.ds}[kind]


class Paths:
    """Shortest navgraph distances (metres); paths never pass through a machine side."""

    def __init__(self, navgraph: dict[str, Any]):
        self.nodes = {node["name"]: node for node in navgraph["nodes"]}
        self.adj: dict[str, list[tuple[str, float]]] = {name: [] for name in self.nodes}
        for a, b, cost in navgraph["edges"]:
            self.adj[a].append((b, float(cost)))
            self.adj[b].append((a, float(cost)))
        self.terminal = {
            name
            for name, node in self.nodes.items()
            if {"mps", "start"} & set(node.get("properties", {}))
        }
        self._from: dict[str, dict[str, float]] = {}
        self._aside: dict[str, str] = {}

    def _dijkstra(self, source: str) -> dict[str, float]:
        dist = {source: 0.0}
        queue = [(0.0, source)]
        while queue:
            d, node = heapq.heappop(queue)
            if d > dist.get(node, float("inf")):
                continue
            if node != source and node in self.terminal:
                continue  # a side or start spot ends a path, it is never passed
            for other, cost in self.adj[node]:
                nd = d + cost
                if nd < dist.get(other, float("inf")):
                    dist[other] = nd
                    heapq.heappush(queue, (nd, other))
        return dist

    def distance(self, a: str, b: str) -> float:
        if a == b:
            return 0.0
        if a not in self.nodes or b not in self.nodes:
            return 8.0  # unknown node (e.g. a start spot before entering): a typical leg
        table = self._from.get(b)
        if table is None:
            table = self._from[b] = self._dijkstra(b)
        return table.get(a, 20.0)

    def aside(self, node: str) -> str:
        """The nearest travel waypoint: where to wait without holding a side."""
        spot = self._aside.get(node)
        if spot is None:
            table = self._from.get(node)
            if table is None:
                table = self._from[node] = self._dijkstra(node)
            best = [
                (d, name)
                for name, d in table.items()
                if name not in self.terminal and not self.nodes[name].get("properties")
            ]
            spot = self._aside[node] = min(best)[1] if best else node
        return spot


@dataclass
class Books:
    """The team's own bookkeeping of machines, products in progress and supplies."""

    prefix: str
    cs_for_cap: dict[str, str]
    max_loaded: int
    timing: Timing
    paths: Paths
    slide: Counter[str] = field(default_factory=Counter)
    """Bases on each slide as the referee counts them (added minus used, §4.4)."""
    using: Counter[str] = field(default_factory=Counter)
    """Bases a ring being mounted will use; counted off when the mount ends."""
    incoming: Counter[str] = field(default_factory=Counter)
    """Bases robots are bringing to each slide."""
    cap: dict[str, bool] = field(default_factory=dict)
    retrieving: dict[str, bool] = field(default_factory=dict)
    shelf_taken: Counter[str] = field(default_factory=Counter)
    busy: dict[str, str] = field(default_factory=dict)
    """Machine -> what it is reserved for (a job key, "cap", "clear", "flush")."""
    jobs: list[Job] = field(default_factory=list)
    delivering: list[tuple[int, float]] = field(default_factory=list)
    """(order id, time the product went into the DS): counted until registered."""
    states: dict[str, str] = field(default_factory=dict)
    state_since: dict[str, float] = field(default_factory=dict)
    version: int = 0
    """Bumped on every change an idle robot might want to react to."""
    _next_id: int = 1
    _estimates: dict[tuple[Any, ...], float] = field(default_factory=dict)
    _chains: dict[tuple[Any, ...], tuple[Step, ...] | None] = field(default_factory=dict)
    """`_chain` by (ring colours, cap colour, gate) of an order, for `_chains_layout`
    (the steps are shared by the jobs made of them: nothing changes a Step)."""
    _chains_layout: tuple[Any, ...] = ()
    _chains_for: tuple[Any, Any] = (None, None)
    """The World.machines and ring_requirements `_chains_layout` was read from."""

    @classmethod
    def from_hello(cls, hello: dict[str, Any]) -> Books:
        prefix = hello["color"][0]
        config = hello.get("config", {})
        cs_for_cap = {
            config.get("cs1_cap_color", "CAP_GREY"): f"{prefix}-CS1",
            config.get("cs2_cap_color", "CAP_BLACK"): f"{prefix}-CS2",
        }
        books = cls(
            prefix=prefix,
            cs_for_cap=cs_for_cap,
            max_loaded=int(config.get("max_loaded_bases", 3)),
            timing=Timing.from_config(config),
            paths=Paths(hello["navgraph"]),
        )
        books.cap = dict.fromkeys(cs_for_cap.values(), False)
        books.retrieving = dict.fromkeys(cs_for_cap.values(), False)
        return books

    # ---- names ----------------------------------------------------------------
    @property
    def bs(self) -> str:
        return f"{self.prefix}-BS"

    @property
    def ds(self) -> str:
        return f"{self.prefix}-DS"

    @property
    def ring_stations(self) -> list[str]:
        return [f"{self.prefix}-RS1", f"{self.prefix}-RS2"]

    # ---- slides -----------------------------------------------------------------
    def available(self, rs: str) -> int:
        """Bases on the slide that no ring in progress has claimed."""
        return self.slide[rs] - self.using[rs]

    def room(self, rs: str) -> int:
        """Bases that may still go onto the slide: never a 4th (rules §3.7 item 7)."""
        return self.max_loaded - self.slide[rs] - self.incoming[rs]

    # ---- jobs -------------------------------------------------------------------
    def new_job(self, order: Order, world: World) -> Job | None:
        """The production chain for `order` (docs/rules.md §4), or None if unknown parts."""
        if world.machines is not self._chains_for[0] or (
            world.ring_requirements is not self._chains_for[1]
        ):
            # Each order's chain depends on the ring stations' colours and the ring
            # requirements only: made again when an info replaced either.
            layout = (
                tuple(
                    machine.ring_colors if machine is not None else None
                    for machine in map(world.machines.get, self.ring_stations)
                ),
                tuple(world.ring_requirements.items()),
            )
            if layout != self._chains_layout:
                self._chains.clear()
                self._chains_layout = layout
            self._chains_for = (world.machines, world.ring_requirements)
        key = (order.ring_colors, order.cap_color, order.delivery_gate)
        if key in self._chains:
            steps = self._chains[key]
        else:
            steps = self._chains[key] = self._chain(order, world)
        return None if steps is None else Job(self._next_id, order, list(steps))

    def _chain(self, order: Order, world: World) -> tuple[Step, ...] | None:
        """The steps of `order`'s product after the base, or None if unknown parts."""
        steps: list[Step] = []
        for color in order.ring_colors:
            rs = next(
                (
                    name
                    for name in self.ring_stations
                    if name in world.machines and color in world.machines[name].ring_colors
                ),
                None,
            )
            if rs is None or color not in world.ring_requirements:
                return None
            bases = int(world.ring_requirements[color])
            steps.append(Step("ring", rs, {"ring_color": color}, bases))
        cs = self.cs_for_cap.get(order.cap_color)
        if cs is None:
            return None
        steps.append(Step("cap", cs, {"operation": "MOUNT_CAP"}))
        steps.append(Step("deliver", self.ds, {"gate": order.delivery_gate}))
        return tuple(steps)

    def add_job(self, job: Job, now: float) -> None:
        log.debug("%.0f job %d: order %d (%s) started", now, job.id, job.order.id, job.complexity)
        self._next_id = max(self._next_id, job.id + 1)
        self.jobs.append(job)
        self.version += 1

    def drop_job(self, job: Job, why: str) -> None:
        if job in self.jobs:
            log.debug("job %d (order %d) dropped: %s", job.id, job.order.id, why)
            self.jobs.remove(job)
        for machine, holder in list(self.busy.items()):
            if holder == job.key:
                del self.busy[machine]
        self.version += 1

    def held_by(self, robot: str) -> Job | None:
        return next((job for job in self.jobs if job.holder == robot), None)

    def reserved(self, order_id: int, now: float) -> int:
        """Products of ours on the way for an order: in progress or being delivered."""
        limit = self.timing.ds_max + 2
        delivering = self.delivering
        if any(now - t > limit for _, t in delivering):
            delivering = self.delivering = [(o, t) for o, t in delivering if now - t <= limit]
        count = 0
        for job in self.jobs:
            if job.order.id == order_id:
                count += 1
        for o, _ in delivering:
            if o == order_id:
                count += 1
        return count

    def piece_put(self, job: Job, machine: str, step: Step, now: float) -> None:
        """The job's piece went into `machine` for `step`."""
        log.debug("%.0f job %d: into %s (%s)", now, job.id, machine, step.kind)
        job.holder = None
        job.at = machine
        job.ready = False
        job.done += 1
        job.put_at = now
        if step.kind == "ring":
            self.using[machine] += step.bases
        elif step.kind == "cap":
            self.cap[machine] = False
        else:
            self.jobs.remove(job)
            self.delivering.append((job.order.id, now))
            if self.busy.get(machine) == job.key:
                del self.busy[machine]
        self.version += 1
        self._settle(machine)

    def cap_carrier_put(self, cs: str) -> None:
        """A shelf's cap carrier went into `cs` to have its cap retrieved."""
        self.retrieving[cs] = True
        self.version += 1
        self._settle(cs)

    def piece_taken(self, job: Job, robot: str) -> None:
        machine = job.at
        job.holder = robot
        job.at = None
        job.ready = False
        if machine is not None and self.busy.get(machine) == job.key:
            del self.busy[machine]
        self.version += 1

    # ---- observing the referee ----------------------------------------------------
    def observe(self, world: World) -> None:
        """Fold machine state changes into the books (BROKEN losses, finished work)."""
        for name, machine in world.machines.items():
            state, previous = machine.state, self.states.get(name)
            if state == previous:
                continue
            self.states[name] = state
            self.state_since[name] = world.time
            self.version += 1
            if state == "BROKEN":
                self._broken(name)
            elif previous == "BROKEN":
                self._recovered(name)
            self._settle(name)

    def _settle(self, machine: str) -> None:
        """Apply what a machine that is done with its work means for the books.

        Called on every state change and right after a piece or a cap carrier
        went in: with processing and transfer times of 0 the machine is done
        (READY-AT-OUTPUT) in the same instant as the put, before the task that
        put it learns of its success, so no later state change would tell.
        """
        state = self.states.get(machine)
        if state is None or state in NOT_FINISHED or state == "BROKEN":
            return
        if self.using[machine]:
            self.slide[machine] = max(self.slide[machine] - self.using[machine], 0)
            self.using[machine] = 0
        if self.retrieving.get(machine):
            self.retrieving[machine] = False
            self.cap[machine] = True
        if state == "READY-AT-OUTPUT":
            for job in self.jobs:
                if job.at == machine:
                    job.ready = True

    def _broken(self, machine: str) -> None:
        """A broken machine loses every piece in it, its cap and its slide (rules §3.8)."""
        self.slide[machine] = 0
        self.using[machine] = 0
        if machine in self.cap:
            self.cap[machine] = False
            self.retrieving[machine] = False
        for job in list(self.jobs):
            if job.at == machine:
                self.drop_job(job, f"{machine} broke")

    def _recovered(self, machine: str) -> None:
        # Bases fed while broken are voided when it recovers (rules §3.8).
        self.slide[machine] = 0
        self.using[machine] = 0

    # ---- estimates ----------------------------------------------------------------
    def travel(self, a: str, b: str) -> float:
        return self.paths.distance(a, b) * self.timing.seconds_per_metre

    def ready_at(self, job: Job) -> float:
        """When the piece in `job.at` is expected at the output (now-ish if it is)."""
        if job.ready or job.at is None or not job.done:
            return job.put_at
        kind = job.steps[job.done - 1].kind
        return job.put_at + self.timing.processing(kind) + self.timing.transfer

    @property
    def cap_buffer_time(self) -> float:
        """Buffering a cap: shelf grab, put, retrieve, taking the carrier away."""
        timing = self.timing
        return 3 * timing.handle + timing.cs + timing.transfer + 10.0

    def use_time(self, step: Step) -> float:
        """How long a product keeps others from a machine: put, processing, pick-up.

        A cap mount also uses up the buffered cap, so the next product waits
        for a new one as well.
        """
        timing = self.timing
        if step.kind == "deliver":
            return timing.handle
        use = 2 * timing.handle + timing.processing(step.kind) + timing.transfer + 5.0
        if step.kind == "cap":
            use += self.cap_buffer_time
        return use

    def supply_wait(self, job: Job) -> float:
        """Extra seconds the job waits for its cap when none is buffered for it yet."""
        for step in job.steps[job.done :]:
            if step.kind == "cap":
                if self.cap[step.machine]:
                    return 0.0
                if self.retrieving[step.machine]:
                    return self.timing.cs / 2
                return self.cap_buffer_time
        return 0.0

    def remaining_time(self, job: Job, lean: bool = False) -> float:
        """Game seconds until the job's product is in the DS (estimate).

        With `lean`, no waiting overhead: the least time it could take.
        """
        key = (job.order.id, job.id, job.done, job.at, job.ready, job.started, lean)
        cached = self._estimates.get(key)
        if cached is None:
            cached = self._estimates[key] = self._remaining_time(job, lean)
        return cached

    def _remaining_time(self, job: Job, lean: bool) -> float:
        timing = self.timing
        overhead = 0.0 if lean else STEP_OVERHEAD
        t = 0.0
        if not job.started:
            t += BASE_FETCH_TRAVEL + timing.bs + timing.transfer + timing.handle + overhead
            here = f"{self.bs}-O"
        elif job.at is not None:
            here = f"{job.at}-O"
            if not job.ready:
                t += timing.processing(job.steps[job.done - 1].kind) / 2
            t += timing.handle
        else:
            here = f"{job.steps[job.done - 1].machine}-O" if job.done else f"{self.bs}-O"
        for step in job.steps[job.done :]:
            entry = f"{step.machine}-I"
            t += self.travel(here, entry) + timing.handle + overhead
            if step.kind == "deliver":
                break
            t += timing.processing(step.kind) + timing.transfer + timing.handle
            t += self.travel(entry, f"{step.machine}-O")
            here = f"{step.machine}-O"
        return t


def order_points(order: Order, register_at: float, cc: dict[str, int]) -> int:
    """Points a delivery of `order` registered at `register_at` pays (rules §7.4)."""
    rings = sum(CC_POINTS.get(cc.get(color, 0), 5) for color in order.ring_colors)
    precap = PRECAP_POINTS.get(order.complexity, 0) if order.ring_colors else 0
    end = order.delivery_period_end
    if register_at <= end:
        delivery = DELIVERY_POINTS
    elif register_at - end < MAX_LATENESS:
        delivery = int(DELIVERY_POINTS - 1.5 * int(register_at - end))
    else:
        delivery = LATE_POINTS
    return rings + precap + CAP_POINTS + delivery
