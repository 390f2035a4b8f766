"""PDDL problems for the `pddl` agent, generated from the world state.

The agent's knowledge base, in the ROSPlan sense: `World` (what the
referee says: machine states, orders, ring specs, robots) plus `Knowledge`
(what the agent counts itself because the team channel does not publish it:
buffered caps, slide bases, emptied shelf spots, which workpiece a robot or a
machine holds). `build_problem` turns both into a small problem about one
goal for a few robots and the machines that goal needs, in the object naming
the action mapping expects (robots ``r-1``…, machines ``c-bs``…, locations
the lower-cased navgraph nodes plus ``start``). Called by the agent before
every (re)plan; pure, so tests call it on a hand-made world.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from sim_ctrl.protocol.world import Order, World

log = logging.getLogger(__name__)

RING_NUMS = ("zero", "one", "two", "three")
"""The domain's ring-num constants by value: slide counters and ring positions."""

SHELF_SPOTS = ("LEFT", "MIDDLE", "RIGHT")
"""Shelf spots in the order the agent empties them (get_product_from)."""

MAX_FRESH_BASES = 4
"""Most unused bases one problem offers: one for the product, three for slides
(an RS takes at most three, docs/rules.md); more only slow the grounding down."""

CARRIER_BASE = "BASE_CLEAR"
"""Base colour of the cap carriers on the shelves (docs/simulator.md)."""

FILLER_BASE = "BASE_RED"
"""Colour of bases dispensed only to load a slide or clear a machine: any colour does."""

# Machine states the planner may act on as they are; everything else (PROCESSING,
# PROCESSED, a PREPARED with an instruction we do not know) leaves a machine
# without a state fact, so no action touches it until it settles.
_SETTLING = ("WAIT-IDLE",)
_RECOVERING = ("BROKEN", "DOWN")


@dataclass(frozen=True)
class Piece:
    """A workpiece's composition: base, rings bottom to top, cap (None: none).

    ``base`` is None for a piece whose composition the agent lost track of.
    """

    base: str | None
    rings: tuple[str, ...] = ()
    cap: str | None = None

    def with_ring(self, color: str) -> Piece:
        return replace(self, rings=(*self.rings, color))

    def with_cap(self, cap: str | None) -> Piece:
        return replace(self, cap=cap)

    def progress(self, order: Order) -> int | None:
        """How many of `order`'s rings this piece carries, if it can still become it."""
        if self.base != order.base_color:
            return None
        done = len(self.rings)
        if self.rings != order.ring_colors[:done]:
            return None
        if self.cap is not None and (self.cap != order.cap_color or done != len(order.ring_colors)):
            return None
        return done


UNKNOWN_PIECE = Piece(None)
"""What a robot or machine holds when the agent does not know what it is."""


@dataclass
class Knowledge:
    """Facts the agent keeps itself (the referee does not publish them to the team).

    Attributes:
        cap_buffered: CS name to the colour of its buffered cap, or None.
        slide: RS name to the additional bases loaded on its slide.
        shelf_taken: CS name to the shelf spots emptied since the last refill.
        pieces: robot or machine name to the workpiece it holds (a machine:
            inside or at its output).
    """

    cap_buffered: dict[str, str | None] = field(default_factory=dict)
    slide: dict[str, int] = field(default_factory=dict)
    shelf_taken: dict[str, set[str]] = field(default_factory=dict)
    pieces: dict[str, Piece] = field(default_factory=dict)

    def next_shelf_spot(self, cs: str) -> str:
        """The first spot not emptied yet; all emptied means refilled (docs/rules.md)."""
        taken = self.shelf_taken.get(cs, set())
        return next((spot for spot in SHELF_SPOTS if spot not in taken), SHELF_SPOTS[0])

    def take_shelf_spot(self, cs: str, spot: str) -> None:
        taken = self.shelf_taken.setdefault(cs, set())
        taken.add(spot)
        if len(taken) >= len(SHELF_SPOTS):
            taken.clear()  # the simulator refills an empty shelf (docs/rules.md)


@dataclass(frozen=True)
class DeliverGoal:
    """Produce and deliver one product for `order`."""

    order: Order

    def describe(self) -> str:
        return f"deliver order {self.order.id} ({self.order.complexity})"


@dataclass(frozen=True)
class BufferCapGoal:
    """Buffer a cap at `cs`; the carrier's base goes onto `slide` (an RS) or is discarded.

    ``retrieved``: the cap is in; what is left is to clear the CS output.
    """

    cs: str
    slide: str | None = None
    retrieved: bool = False

    def describe(self) -> str:
        where = f"onto the {self.slide} slide" if self.slide else "discarded"
        return f"buffer a cap at {self.cs} (carrier {where})"


@dataclass(frozen=True)
class FillSlideGoal:
    """Put one more additional base (fresh from the BS) onto the slide of `rs`."""

    rs: str

    def describe(self) -> str:
        return f"load a base onto the {self.rs} slide"


@dataclass(frozen=True)
class ClearGoal:
    """Bring `machine` back to IDLE: it waits PREPARED for a piece no plan brings.

    A fresh base goes in (it gets the ring or cap the machine was prepared
    for, or the DS swallows it) and the robot gets rid of what comes out.
    """

    machine: str

    def describe(self) -> str:
        return f"clear {self.machine}"


Goal = DeliverGoal | BufferCapGoal | FillSlideGoal | ClearGoal


@dataclass(frozen=True)
class Problem:
    """A rendered problem and what its objects stand for.

    Attributes:
        text: The PDDL problem.
        names: PDDL object name to the world's name (robots, machines, locations).
        pieces: workpiece object to its composition (None: a fresh base).
        origin: workpiece object to where it is: a robot or machine name,
            "shelf:<CS>:<SPOT>" or "new".
        goal: The goal it was built for.
    """

    text: str
    names: dict[str, str]
    pieces: dict[str, Piece | None]
    origin: dict[str, str]
    goal: Goal


def robot_object(name: str) -> str:
    """The mapping's robot object for a robot name: "C-R2" -> "r-2"."""
    number = name.rsplit("R", 1)[-1]
    return f"r-{number}"


def pddl(name: str) -> str:
    return name.lower()


def cap_station_for(world: World, cap: str) -> str:
    """The CS whose shelf holds caps of colour `cap` (rules decisions: CS1 grey)."""
    config = world.config
    if config.get("cs1_cap_color", "CAP_GREY") == cap:
        return f"{world.prefix}-CS1"
    return f"{world.prefix}-CS2"


def shelf_cap(world: World, cs: str) -> str:
    config = world.config
    if cs.endswith("CS1"):
        return str(config.get("cs1_cap_color", "CAP_GREY"))
    return str(config.get("cs2_cap_color", "CAP_BLACK"))


def ring_station_for(world: World, color: str) -> str | None:
    for name, machine in world.machines.items():
        if machine.type == "RS" and color in machine.ring_colors:
            return name
    return None


def machines_for(world: World, goal: Goal) -> list[str]:
    """The machines a goal needs (its problem leaves out the others)."""
    if isinstance(goal, BufferCapGoal):
        return [goal.cs] + ([goal.slide] if goal.slide else [])
    if isinstance(goal, FillSlideGoal):
        return [f"{world.prefix}-BS", goal.rs]
    if isinstance(goal, ClearGoal):
        return [f"{world.prefix}-BS", goal.machine]
    order = goal.order
    names = [f"{world.prefix}-BS", cap_station_for(world, order.cap_color), f"{world.prefix}-DS"]
    for color in order.ring_colors:
        rs = ring_station_for(world, color)
        if rs is not None and rs not in names:
            names.append(rs)
    return names


def ring_bases_needed(world: World, order: Order, done: int = 0) -> dict[str, int]:
    """Additional bases each RS needs for `order`'s rings after the first `done`."""
    needed: dict[str, int] = {}
    for color in order.ring_colors[done:]:
        rs = ring_station_for(world, color)
        if rs is not None:
            needed[rs] = needed.get(rs, 0) + world.ring_requirements.get(color, 0)
    return needed


def build_problem(
    world: World,
    knowledge: Knowledge,
    robots: Sequence[str],
    goal: Goal,
    *,
    prepared: Mapping[str, Mapping[str, Any]] | None = None,
    assume_idle: Collection[str] = (),
) -> Problem:
    """Render the problem of reaching `goal` with `robots` from the current state.

    Args:
        world: The referee's view.
        knowledge: The agent's own bookkeeping.
        robots: The robots the plan may use (one to three).
        goal: What to achieve.
        prepared: Machine name to the instruction it is PREPARED with, as the
            task runtime verified it (`TaskAgent.prepared`).
        assume_idle: Machines another job of ours is using and will free;
            the problem shows them IDLE and the dispatcher waits for them.

    Returns:
        The problem.
    """
    prepared = prepared or {}
    builder = _Builder(world, knowledge, goal, prepared, assume_idle)
    for robot in robots:
        builder.add_robot(robot)
    for machine in machines_for(world, goal):
        builder.add_machine(machine)
    builder.add_goal()
    return builder.render()


class _Builder:
    def __init__(
        self,
        world: World,
        knowledge: Knowledge,
        goal: Goal,
        prepared: Mapping[str, Mapping[str, Any]],
        assume_idle: Collection[str],
    ) -> None:
        self.world = world
        self.knowledge = knowledge
        self.goal = goal
        self.order = goal.order if isinstance(goal, DeliverGoal) else None
        self.prepared = prepared
        self.assume_idle = set(assume_idle)
        self.objects: dict[str, str] = {}  # object -> type
        self.init: list[str] = []
        self.goals: list[str] = []
        self.names: dict[str, str] = {}
        self.pieces: dict[str, Piece | None] = {}
        self.origin: dict[str, str] = {}
        self.robots: list[str] = []
        self.nodes = {node["name"]: node for node in world.hello["navgraph"]["nodes"]}
        self.team = world.color.lower()
        self.objects[self.team] = "team-color"

    # ---- objects -----------------------------------------------------------
    def _object(self, name: str, type_: str, world_name: str | None = None) -> str:
        self.objects[name] = type_
        if world_name is not None:
            self.names[name] = world_name
        return name

    def _location_of(self, robot: str) -> str:
        info = self.world.robots.get(robot)
        node = info.location if info is not None else ""
        if node and pddl(node) in self.objects and self.objects[pddl(node)] == "location":
            return pddl(node)
        return "start"

    def _add_piece(
        self, name: str, piece: Piece | None, origin: str, type_: str = "workpiece"
    ) -> None:
        self._object(name, type_)
        self.pieces[name] = piece
        self.origin[name] = origin
        if piece is None:
            return
        if type_ != "cap-carrier":
            self.init.append(f"(wp-usable {name})")
        if piece.base is None:
            return  # unknown: it can only be discarded or fed to a slide
        self.init.append(f"(wp-base-color {name} {pddl(piece.base)})")
        self.init.append(f"(wp-cap-color {name} {pddl(piece.cap or 'CAP_NONE')})")
        done = piece.progress(self.order) if self.order is not None else None
        if done is not None:
            self.init.append(f"(wp-rings {name} {RING_NUMS[done]})")

    def add_robot(self, robot: str) -> None:
        self.robots.append(robot)

    def _add_robots(self) -> None:
        for robot in self.robots:
            obj = self._object(robot_object(robot), "robot", robot)
            self.init.append(f"(robot-team {obj} {self.team})")
            info = self.world.robots.get(robot)
            if info is None or not info.in_field:
                self.init.append(f"(robot-waiting {obj})")
            else:
                self.init.append(f"(entered-field {obj})")
                self.init.append(f"(at {obj} {self._location_of(robot)})")
                self.init.append(f"(unaligned {obj})")
            if info is not None and info.holding:
                piece = self.knowledge.pieces.get(robot, UNKNOWN_PIECE)
                wp = f"wp-{obj}"
                self._add_piece(wp, piece, robot)
                self.init.append(f"(holding {obj} {wp})")
            else:
                self.init.append(f"(can-hold {obj})")

    # ---- machines ----------------------------------------------------------
    def add_machine(self, name: str) -> None:
        machine = self.world.machines.get(name)
        if machine is None:
            log.debug("no machine info for %s yet", name)
            return
        obj = self._object(pddl(name), "mps", name)
        self.init.append(f"(mps-type {obj} {machine.type.lower()})")
        for side, suffix in self._sides(machine.type):
            node = f"{name}-{suffix}"
            if node in self.nodes:
                loc = self._object(pddl(node), "location", node)
                self.init.append(f"(side-location {obj} {side} {loc})")
                self.init.append(f"(has-side {obj} {side})")
        state = self._state(name, machine.state)
        if state is not None:
            self.init.append(f"(mps-state {obj} {state})")
        if machine.type == "CS":
            self._cap_station(name, obj, state)
        elif machine.type == "RS":
            self._ring_station(name, obj, machine.ring_colors, state)
        elif machine.type == "DS" and state == "prepared":
            gate = self.prepared[name]["gate"]
            self.init.append(f"(ds-prepared-gate {obj} gate-{gate})")
        elif machine.type == "BS" and isinstance(self.goal, DeliverGoal):
            self._fresh_bases(1 + self._extra_bases(), self.goal.order.base_color)
        elif machine.type == "BS":
            self._fresh_bases(1, FILLER_BASE)
        if state == "ready-at-output":
            wp = f"wp-{obj}"
            self._add_piece(wp, self.knowledge.pieces.get(name, UNKNOWN_PIECE), name)
            self.init.append(f"(wp-at {wp} {obj} output)")

    @staticmethod
    def _sides(type_: str) -> list[tuple[str, str]]:
        if type_ == "BS":
            return [("output", "O")]
        if type_ == "DS":
            return [("input", "I")]
        return [("input", "I"), ("output", "O")]

    def _state(self, name: str, state: str) -> str | None:
        """The state fact the planner starts from, or None: not usable now."""
        if name in self.assume_idle or state in _SETTLING:
            return "idle"
        if state in _RECOVERING:
            # It comes back: IDLE after BROKEN, its old state after DOWN. Plan with
            # that state and let the dispatcher wait; a piece inside is left alone.
            if name in self.knowledge.pieces:
                return None
            return "prepared" if state == "DOWN" and name in self.prepared else "idle"
        if state == "PREPARED":
            return "prepared" if name in self.prepared else None
        if state in ("IDLE", "READY-AT-OUTPUT"):
            return state.lower()
        return None

    def _cap_station(self, name: str, obj: str, state: str | None) -> None:
        buffered = self.knowledge.cap_buffered.get(name)
        if buffered:
            self.init.append(f"(cs-buffered {obj} {pddl(buffered)})")
        else:
            self.init.append(f"(cs-empty {obj})")
        if state == "prepared":
            op = self.prepared[name]["operation"]
            fact = "cs_retrieve" if op == "RETRIEVE_CAP" else "cs_mount"
            self.init.append(f"(cs-prepared-for {obj} {fact})")
        if not buffered:
            spot = self.knowledge.next_shelf_spot(name)
            cc = f"cc-{obj}"
            self._add_piece(
                cc,
                Piece(CARRIER_BASE, (), shelf_cap(self.world, name)),
                f"shelf:{name}:{spot}",
                "cap-carrier",
            )
            self.init.append(f"(wp-on-shelf {cc} {obj} {spot.lower()})")

    def _ring_station(self, name: str, obj: str, colors: Iterable[str], state: str | None) -> None:
        loaded = self.knowledge.slide.get(name, 0)
        for color in colors:
            req = self.world.ring_requirements.get(color, 0)
            self.init.append(f"(rs-ring-spec {obj} {pddl(color)} {RING_NUMS[req]})")
            self.init.append(f"(rs-has-color {obj} {pddl(color)})")
        if state == "prepared":
            color = self.prepared[name]["ring_color"]
            self.init.append(f"(rs-prepared-color {obj} {pddl(color)})")
            loaded -= self.world.ring_requirements.get(color, 0)
        loaded = min(max(loaded, 0), len(RING_NUMS) - 1)
        self.init.append(f"(rs-filled-with {obj} {RING_NUMS[loaded]})")

    def _fresh_bases(self, count: int, color: str) -> None:
        self.init.append(f"(base-wanted {pddl(color)})")
        for i in range(1, count + 1):
            name = self._object(f"wp-new{i}", "workpiece")
            self.pieces[name] = None
            self.origin[name] = "new"
            self.init.append(f"(wp-unused {name})")

    def _extra_bases(self) -> int:
        """Unused bases beyond the product's: what the rings still need on slides."""
        assert self.order is not None
        needed = ring_bases_needed(self.world, self.order)
        extra = sum(max(0, n - self.knowledge.slide.get(rs, 0)) for rs, n in needed.items())
        return min(extra, MAX_FRESH_BASES - 1)

    # ---- goal --------------------------------------------------------------
    def add_goal(self) -> None:
        goal = self.goal
        if isinstance(goal, DeliverGoal):
            order = goal.order
            obj = self._object(f"o{order.id}", "order")
            self.init.append(f"(order-base-color {obj} {pddl(order.base_color)})")
            self.init.append(f"(order-cap-color {obj} {pddl(order.cap_color)})")
            self.init.append(f"(order-gate {obj} gate-{order.delivery_gate})")
            self.init.append(f"(order-ring-count {obj} {RING_NUMS[len(order.ring_colors)]})")
            for position, color in enumerate(order.ring_colors, start=1):
                self.init.append(f"(order-ring {obj} {RING_NUMS[position]} {pddl(color)})")
            self.goals.append(f"(order-fulfilled {obj})")
            return
        if isinstance(goal, FillSlideGoal):
            self._slide_goal(goal.rs)
            return
        if isinstance(goal, ClearGoal):
            self.goals.append(f"(mps-state {pddl(goal.machine)} idle)")
            self._free_grippers()
            return
        cs = pddl(goal.cs)
        if not goal.retrieved:
            self.goals.append(f"(cs-buffered {cs} {pddl(shelf_cap(self.world, goal.cs))})")
        self.goals.append(f"(mps-state {cs} idle)")
        if goal.slide is not None:
            self._slide_goal(goal.slide)
        else:
            self._free_grippers()

    def _slide_goal(self, rs: str) -> None:
        after = min(self.knowledge.slide.get(rs, 0) + 1, len(RING_NUMS) - 1)
        self.goals.append(f"(rs-filled-with {pddl(rs)} {RING_NUMS[after]})")
        self._free_grippers()

    def _free_grippers(self) -> None:
        for robot in self.robots:
            self.goals.append(f"(can-hold {robot_object(robot)})")

    def render(self) -> Problem:
        self._add_robots()
        statics = [f"(rs-inc {a} {b})" for a, b in itertools.pairwise(RING_NUMS)]
        statics += [
            f"(rs-sub {RING_NUMS[a]} {RING_NUMS[b]} {RING_NUMS[a - b]})"
            for a in range(len(RING_NUMS))
            for b in range(a + 1)
        ]
        by_type: dict[str, list[str]] = {}
        for name, type_ in self.objects.items():
            by_type.setdefault(type_, []).append(name)
        objects = "\n    ".join(f"{' '.join(names)} - {t}" for t, names in by_type.items())
        init = "\n    ".join([*self.init, *statics])
        goal = " ".join(self.goals)
        text = (
            f"(define (problem rcll-{self.team}-{int(self.world.time)})\n"
            f"  (:domain rcll-production-strips)\n"
            f"  (:objects\n    {objects})\n"
            f"  (:init\n    {init})\n"
            f"  (:goal (and {goal})))\n"
        )
        return Problem(text, self.names, self.pieces, self.origin, self.goal)
