"""The `greedy` reference agent: incremental task choice, no long plans.

In the spirit of the seed §10 CLIPS agent: whenever a robot is idle it takes
the most valuable step that is feasible now, with mutual exclusion on
machines between the team's robots. This first version delivers C0 products
(base from the BS, cap buffered from a shelf carrier and mounted at the CS,
delivered at the DS gate within the order's window) and recovers from failed
skills, lost prepares and machines that break or go down by dropping what it
holds and choosing again.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from sim_ctrl.protocol.tasks import (
    Acquire,
    ActionFailed,
    Prepare,
    Skill,
    Task,
    TaskAgent,
    WaitUntil,
)
from sim_ctrl.protocol.world import Order

SHELF_SPOTS = ("LEFT", "MIDDLE", "RIGHT")
BS_DISPENSING = frozenset({"PROCESSING", "PROCESSED", "READY-AT-OUTPUT"})
# Rough game seconds from starting a C0 to its delivery: used to pick orders.
C0_LEAD_TIME = 170.0
# Accept an order whose window ends this long before we could deliver (late: +5).
LATE_SLACK = 40.0


class GreedyAgent(TaskAgent):
    name = "greedy"

    def setup(self, hello: dict[str, Any]) -> None:
        super().setup(hello)
        prefix = hello["color"][0]
        self.prefix = prefix
        config = hello.get("config", {})
        self.cs_for_cap = {
            config.get("cs1_cap_color", "CAP_GREY"): f"{prefix}-CS1",
            config.get("cs2_cap_color", "CAP_BLACK"): f"{prefix}-CS2",
        }
        self.cap_buffered = dict.fromkeys(self.cs_for_cap.values(), False)
        self.shelf_taken = dict.fromkeys(self.cs_for_cap.values(), 0)
        self.reserved: Counter[int] = Counter()
        self.entering: set[str] = set()
        ds_time = config.get("ds_processing_time", [20.0, 40.0])
        self.ds_min = float(ds_time[0])
        nodes = {node["name"]: node for node in hello["navgraph"]["nodes"]}
        self.exclusive = {
            name
            for name, node in nodes.items()
            if {"mps", "entry"} & set(node.get("properties", {}))
        }
        entry = nodes.get(f"{prefix}-ins-in")
        ex, ey = (entry["x"], entry["y"]) if entry else (0.0, 3.0)
        waypoints = sorted(
            (name for name, node in nodes.items() if not node.get("properties")),
            key=lambda name: (math.dist((nodes[name]["x"], nodes[name]["y"]), (ex, ey)), name),
        )
        self.parking = {
            robot: waypoints[i % len(waypoints)] if waypoints else f"{prefix}-ins-in"
            for i, robot in enumerate(hello["robots"])
        }

    # ---- choosing ---------------------------------------------------------
    def next_task(self, robot: str) -> Task | None:
        world = self.world
        assert world is not None
        info = world.robots.get(robot)
        if info is None:
            return None
        for cs in self.cap_buffered:
            if world.machine_state(cs) == "BROKEN":
                self.cap_buffered[cs] = False  # a broken CS loses its cap (rules §3.8)
        if not info.in_field:
            return None if robot in self.entering else self._enter(robot)
        if info.holding:
            return self._discard(robot)
        blocked = self._blocked_output()
        if blocked is not None:
            return self._clear_output(robot, blocked)
        choice = self._pick_order()
        if choice is not None:
            order, cs = choice
            return self._produce_c0(robot, order, cs)
        for cs, buffered in self.cap_buffered.items():
            if not buffered and cs not in self.locks and self._cs_usable(cs):
                return self._fill_cap(robot, cs)
        if info.location in self.exclusive:
            return self._park(robot)
        return None

    def _cs_usable(self, cs: str) -> bool:
        assert self.world is not None
        return self.world.machine_state(cs) in ("IDLE", "")

    def _blocked_output(self) -> str | None:
        """An own machine holding a piece at its output that no task will fetch."""
        assert self.world is not None
        for name, machine in self.world.machines.items():
            if machine.state == "READY-AT-OUTPUT" and name not in self.locks:
                return name
        return None

    def _pick_order(self) -> tuple[Order, str] | None:
        world = self.world
        assert world is not None
        best: tuple[float, int, Order, str] | None = None
        for order in world.orders.values():
            if order.complexity != "C0":
                continue
            remaining = order.remaining(world.color) - self.reserved[order.id]
            if remaining <= 0:
                continue
            cs = self.cs_for_cap.get(order.cap_color)
            if cs is None or not self.cap_buffered[cs] or cs in self.locks:
                continue
            start, end = order.delivery_period_begin, order.delivery_period_end
            if world.time + C0_LEAD_TIME > end + LATE_SLACK:
                continue  # cannot make it any more
            if start - world.time > C0_LEAD_TIME + 60:
                continue  # too early: we would hold the product for long
            key = (end, order.id)
            if best is None or key < (best[0], best[1]):
                best = (end, order.id, order, cs)
        return None if best is None else (best[2], best[3])

    # ---- tasks --------------------------------------------------------------
    def _enter(self, robot: str) -> Task:
        self.entering.add(robot)
        number = int(robot.rsplit("R", 1)[1])
        try:
            yield Skill(
                robot,
                f'drive_into_field{{team="{self.world.color if self.world else ""}", '
                f"wait={6.0 * (number - 1):.1f}}}",
            )
        finally:
            self.entering.discard(robot)

    def _park(self, robot: str) -> Task:
        yield Skill(robot, f'ppgoto{{place="{self.parking[robot]}"}}')

    def _discard(self, robot: str) -> Task:
        yield Skill(robot, 'ax12gripper{command="OPEN"}')

    def _clear_output(self, robot: str, machine: str) -> Task:
        yield Acquire(machine, timeout=0.0)
        yield Skill(robot, f'get_product_from{{place="{machine}", side="output"}}')
        self.release(robot, machine)
        yield Skill(robot, 'ax12gripper{command="OPEN"}')

    def _fill_cap(self, robot: str, cs: str) -> Task:
        """Buffer a cap at `cs` from a shelf carrier; discard the empty base."""
        yield Acquire(cs, timeout=0.0)
        spot = SHELF_SPOTS[self.shelf_taken[cs] % len(SHELF_SPOTS)]
        try:
            yield Skill(robot, f'get_product_from{{place="{cs}", shelf="{spot}"}}')
        except ActionFailed as failure:
            if "empty" in str(failure):
                self.shelf_taken[cs] += 1
            raise
        self.shelf_taken[cs] += 1
        yield Prepare(cs, {"operation": "RETRIEVE_CAP"})
        yield Skill(robot, f'bring_product_to{{place="{cs}", side="input"}}')
        yield WaitUntil(
            lambda w: w.machine_state(cs) in ("READY-AT-OUTPUT", "BROKEN"),
            timeout=120.0,
            what=f"{cs} to retrieve the cap",
        )
        assert self.world is not None
        if self.world.machine_state(cs) == "BROKEN":
            raise ActionFailed(f"{cs} broke while retrieving the cap")
        self.cap_buffered[cs] = True
        yield Skill(robot, f'get_product_from{{place="{cs}", side="output"}}')
        self.release(robot, cs)
        yield Skill(robot, 'ax12gripper{command="OPEN"}')

    def _produce_c0(self, robot: str, order: Order, cs: str) -> Task:
        """Base from the BS, cap at `cs`, deliver at the DS (seed Figure 4, C0)."""
        order_id = order.id
        bs, _ds = f"{self.prefix}-BS", f"{self.prefix}-DS"
        self.reserved[order_id] += 1
        try:
            yield Acquire(cs, timeout=0.0)
            yield Acquire(bs, timeout=60.0)
            yield Skill(robot, f'ppgoto{{place="{bs}-O"}}')
            yield Prepare(bs, {"side": "OUTPUT", "color": order.base_color}, accepted=BS_DISPENSING)
            yield WaitUntil(
                lambda w: w.machine_state(bs) == "READY-AT-OUTPUT",
                timeout=30.0,
                what=f"{bs} to dispense",
            )
            yield Skill(robot, f'get_product_from{{place="{bs}", side="output"}}')
            self.release(robot, bs)
            yield Skill(robot, f'ppgoto{{place="{cs}-I"}}')
            yield Prepare(cs, {"operation": "MOUNT_CAP"})
            yield Skill(robot, f'bring_product_to{{place="{cs}", side="input"}}')
            self.cap_buffered[cs] = False
            yield WaitUntil(
                lambda w: w.machine_state(cs) in ("READY-AT-OUTPUT", "BROKEN"),
                timeout=120.0,
                what=f"{cs} to mount the cap",
            )
            assert self.world is not None
            if self.world.machine_state(cs) == "BROKEN":
                raise ActionFailed(f"{cs} broke while mounting the cap")
            yield Skill(robot, f'get_product_from{{place="{cs}", side="output"}}')
            self.release(robot, cs)
            yield from self._deliver(robot, order)
        finally:
            self.reserved[order_id] -= 1

    def _deliver(self, robot: str, order: Order) -> Task:
        ds = f"{self.prefix}-DS"
        assert self.world is not None
        start = order.delivery_period_begin
        if self.world.time < start - self.ds_min:
            yield Skill(robot, f'ppgoto{{place="{self.parking[robot]}"}}')
            yield WaitUntil(lambda w: w.time >= start - self.ds_min, what="the window")
        yield Acquire(ds, timeout=120.0)
        yield Skill(robot, f'ppgoto{{place="{ds}-I"}}')
        gate = order.delivery_gate
        stale = self.prepared.get(ds)
        if self.world.machine_state(ds) == "PREPARED" and stale is not None:
            # A delivery failed after its prepare and a DS cannot be unprepared:
            # deliver at the gate it waits with rather than block it forever.
            gate = stale["gate"]
        yield Prepare(ds, {"gate": gate}, timeout=90.0)
        yield Skill(robot, f'bring_product_to{{place="{ds}", side="input"}}')
        self.release(robot, ds)
