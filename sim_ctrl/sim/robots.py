"""Robots and the skills they execute.

A `Robot` runs one skill at a time as an engine process: `drive_into_field`,
`ppgoto`, `get_product_from`, `bring_product_to` and `ax12gripper`, given as
rc11-sim-ctrl's skill strings. Durations are drawn from the rules configuration
(uncontrollable for the agents), grabs can miss and puts can drop. A machine
side (and a team's field entry) holds one robot at a time, of either team: a
robot that finds it taken waits nearby and fails after a timeout. The `Game`
is the robot's `RobotHost`.

The other team's machines are off limits (rules decisions): a skill that
would take from, put into or feed an opponent's machine is refused at once
(FAILED) and costs the obstruction penalty; a `ppgoto` that would stop at an
opponent's machine side or insertion area is refused without penalty. A
failure message names only what the robot's own team may know.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Generator
from dataclasses import dataclass
from typing import Any, Protocol

from sim_ctrl.protocol.messages import short_repr
from sim_ctrl.protocol.vocabulary import MachineSide, ShelfSpot, SkillStatus, Team
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.engine import Engine, Process, Signal, Wait
from sim_ctrl.sim.field import START_SPOTS
from sim_ctrl.sim.machines import CapStation, Machine, RingStation
from sim_ctrl.sim.navgraph import NavGraph, NavGraphError
from sim_ctrl.sim.skills import SkillCall, parse_and_validate
from sim_ctrl.sim.workpieces import Workpiece

log = logging.getLogger(__name__)


class SkillFailed(Exception):
    """Raised inside a skill process: the skill ends FAILED with this message."""


class RobotHost(Protocol):
    engine: Engine
    config: RulesConfig
    navgraph: NavGraph
    machines: dict[str, Machine]
    robots: dict[str, Robot]

    def is_exclusive(self, node: str) -> bool: ...

    def occupant(self, node: str) -> str | None: ...

    def claim(self, node: str, robot: Robot) -> None: ...

    def release(self, node: str, robot: Robot) -> None: ...

    def node_signal(self, node: str) -> Signal: ...

    def skill_changed(self, robot: Robot) -> None: ...

    def robot_moved(self, robot: Robot, path: list[str], duration: float) -> None: ...

    def workpiece_lost(self, piece: Workpiece, reason: str) -> None: ...

    def fed(self, robot: Robot, machine: Machine) -> None: ...

    def node_owner(self, node: str) -> Team | None: ...

    def off_limits(self, robot: Robot, skill: str, place: str, penalty: bool) -> None: ...


@dataclass
class SkillRun:
    id: int
    text: str
    status: SkillStatus = SkillStatus.RUNNING
    message: str = ""


@dataclass
class _Drive:
    start: float
    duration: float
    nodes: list[str]
    lengths: list[float]  # cumulative, one per node


SkillBody = Generator[float | Wait, Any, None]


class Robot:
    def __init__(self, host: RobotHost, team: Team, number: int):
        self.host = host
        self.team = team
        self.number = number
        self.rng = host.engine.stream(str(team))
        """The team's stream: skill durations and grab/put failures."""
        self.name = f"{team.prefix}-R{number}"
        self._team_text = str(team)
        self.node = f"{team.prefix}-ins-{number}"
        self.x, self.y = START_SPOTS[team][number - 1]
        self.yaw = math.pi / 2
        self.in_field = False
        self.holding: Workpiece | None = None
        self.skill: SkillRun | None = None
        self._process: Process | None = None
        self._drive: _Drive | None = None
        self._skill_ids = 0

    # ---- observation --------------------------------------------------
    def info(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "number": self.number,
            "team_color": self._team_text,
            "pose": {"x": round(self.x, 3), "y": round(self.y, 3), "ori": round(self.yaw, 3)},
            "location": self.node,
            "in_field": self.in_field,
            "holding": self.holding is not None,
        }

    def skill_info(self) -> dict[str, Any]:
        skill = self.skill
        assert skill is not None
        return {
            "robot": self.name,
            "id": skill.id,
            "skill": skill.text,
            "status": str(skill.status),
            "message": skill.message,
        }

    # ---- commands -----------------------------------------------------
    def exec_skill(self, text: str) -> int:
        """Start a skill; a running one is preempted (as actionlib does).

        Raises:
            SkillError: the string does not parse or names a bad argument.
        """
        call = parse_and_validate(text)
        if self._process is not None and self._process.alive:
            self._end_skill(SkillStatus.FAILED, "preempted by a new skill")
        self._skill_ids += 1
        self.skill = SkillRun(self._skill_ids, str(call))
        self.host.skill_changed(self)
        run = self.skill
        self._process = self.host.engine.process(self._run(call, run))
        return run.id

    def cancel_skill(self) -> bool:
        """Stop the running skill (FAILED "cancelled"); False if none runs."""
        if self._process is None or not self._process.alive:
            return False
        self._end_skill(SkillStatus.FAILED, "cancelled")
        return True

    def _end_skill(self, status: SkillStatus, message: str) -> None:
        process, self._process = self._process, None
        if process is not None and process.alive:
            process.interrupt()
        self._stop_where_we_are()
        if self.skill is not None and self.skill.status is SkillStatus.RUNNING:
            self.skill.status = status
            self.skill.message = message
            self.host.skill_changed(self)

    # ---- the skill process --------------------------------------------
    def _run(self, call: SkillCall, run: SkillRun) -> SkillBody:
        try:
            self._check_off_limits(call)
            yield from self._dispatch(call)
        except SkillFailed as failure:
            status, message = SkillStatus.FAILED, str(failure)
        except Exception:  # a simulator bug fails the skill, not the game
            log.exception("skill %s of %s failed inside the simulator", call, self.name)
            status, message = SkillStatus.FAILED, "internal error in the simulator"
        else:
            status, message = SkillStatus.FINAL, ""
        if self.skill is run and run.status is SkillStatus.RUNNING:
            self._process = None
            run.status, run.message = status, message
            self.host.skill_changed(self)

    def _check_off_limits(self, call: SkillCall) -> None:
        """Refuse a skill aimed at the other team's machines (rules decisions)."""
        place = str(call.args.get("place", ""))
        if call.name in ("get_product_from", "bring_product_to"):
            machine = self.host.machines.get(place)
            if machine is not None and machine.team is not self.team:
                self.host.off_limits(self, call.name, machine.name, penalty=True)
                raise SkillFailed(
                    f"{machine.name} belongs to the other team: its machines are off limits "
                    "(obstruction penalty)"
                )
        elif call.name == "ppgoto" and self._foreign(place):
            self.host.off_limits(self, call.name, place, penalty=False)
            raise SkillFailed(f"{place} belongs to the other team: robots may not stop there")

    def _foreign(self, node: str) -> bool:
        """A machine side or insertion node of the other team."""
        owner = self.host.node_owner(node)
        return owner is not None and owner is not self.team

    def _dispatch(self, call: SkillCall) -> SkillBody:
        args = call.args
        if call.name == "drive_into_field":
            yield from self._drive_into_field(str(args["team"]), float(args.get("wait", 0.0)))
        elif call.name == "ppgoto":
            yield from self._goto(self._node(str(args["place"])))
        elif call.name == "get_product_from":
            yield from self._get_product(call)
        elif call.name == "bring_product_to":
            yield from self._bring_product(call)
        elif call.name == "ax12gripper":
            yield self.host.config.gripper_time
            if args["command"] == "OPEN" and self.holding is not None:
                piece, self.holding = self.holding, None
                self.host.workpiece_lost(piece, f"discarded by {self.name}")
        else:  # pragma: no cover - validate_skill knows every skill name
            raise SkillFailed(f"unknown skill {call.name}")

    def _drive_into_field(self, team: str, wait: float) -> SkillBody:
        if team != self.team:
            raise SkillFailed(f"{self.name} plays for {self.team}, not {team}")
        if self.in_field:
            raise SkillFailed(f"{self.name} is already in the field")
        if wait > 0:
            yield wait
        entry = f"{self.team.prefix}-ins-in"
        yield from self._wait_for(entry)
        duration = self.rng.between(self.host.config.drive_into_field_time)
        yield from self._move([self.node, entry], duration)
        self.in_field = True

    def _node(self, place: str) -> str:
        if place not in self.host.navgraph.nodes:
            if place in self.host.machines:
                raise SkillFailed(f"unknown place {place!r}: use {place}-I or {place}-O")
            raise SkillFailed(f"unknown place {short_repr(place)}")
        return place

    def _goto(self, goal: str) -> SkillBody:
        if not self.in_field:
            raise SkillFailed(f"{self.name} has not entered the field (drive_into_field first)")
        if goal == self.node:
            return
        graph = self.host.navgraph
        try:
            path = graph.search_path(self.node, goal)
        except NavGraphError as error:
            raise SkillFailed(str(error)) from error
        nodes = list(path.nodes)
        if self.host.is_exclusive(goal) and self.host.occupant(goal) not in (None, self.name):
            # Drive up to the node before the goal and wait there for the side.
            if len(nodes) > 2:
                yield from self._travel(nodes[:-1])
            yield from self._wait_for(goal)
            nodes = [self.node, goal]
        elif self.host.is_exclusive(goal):
            self.host.claim(goal, self)  # reserve the side before driving there
        yield from self._travel(nodes)

    def _travel(self, nodes: list[str]) -> SkillBody:
        graph = self.host.navgraph
        length = sum(graph.cost(a, b) for a, b in itertools.pairwise(nodes))
        noise = self.rng.between(self.host.config.travel_noise)
        duration = length / self.host.config.robot_speed * noise
        yield from self._move(nodes, duration)

    def _wait_for(self, node: str) -> SkillBody:
        """Wait until `node` is free, then claim it; fail after the timeout."""
        deadline = self.host.engine.now + self.host.config.place_wait_timeout
        while self.host.occupant(node) not in (None, self.name):
            remaining = deadline - self.host.engine.now
            if remaining <= 0:
                raise SkillFailed(self._still_occupied(node))
            yield Wait(self.host.node_signal(node), remaining)
        self.host.claim(node, self)

    def _still_occupied(self, node: str) -> str:
        """Why a wait for `node` failed; names the occupant only if it is a teammate."""
        waited = f"{self.host.config.place_wait_timeout:g} s"
        occupant = self.host.occupant(node)
        robot = self.host.robots.get(occupant) if occupant is not None else None
        if robot is not None and robot.team is self.team:
            return f"{node} stayed occupied by {occupant} for {waited}"
        return f"{node} stayed occupied for {waited}"

    def _move(self, nodes: list[str], duration: float) -> SkillBody:
        graph = self.host.navgraph
        lengths = [0.0]
        for a, b in itertools.pairwise(nodes):
            lengths.append(lengths[-1] + math.dist(graph.position(a), graph.position(b)))
        if self.host.is_exclusive(self.node) and self.node != nodes[-1]:
            self.host.release(self.node, self)
        self._drive = _Drive(self.host.engine.now, duration, nodes, lengths)
        self.host.robot_moved(self, nodes, duration)
        yield duration
        self._drive = None
        self._arrive(nodes[-1], nodes[-2] if len(nodes) > 1 else None)

    def _arrive(self, node: str, came_from: str | None) -> None:
        position = self.host.navgraph.position(node)
        if came_from is not None:
            previous = self.host.navgraph.position(came_from)
            if previous != position:
                self.yaw = math.atan2(position[1] - previous[1], position[0] - previous[0])
        self.node = node
        self.x, self.y = position

    def _stop_where_we_are(self) -> None:
        """After an interrupted drive: stand at the last node passed."""
        drive, self._drive = self._drive, None
        if drive is None:
            return
        total = drive.duration
        done = 1.0 if total <= 0 else (self.host.engine.now - drive.start) / total
        travelled = done * drive.lengths[-1]
        index = max(i for i, length in enumerate(drive.lengths) if length <= travelled + 1e-9)
        # Never stop on a side or entry that someone else holds, nor at one of
        # the other team's machines.
        while index < len(drive.nodes) - 1 and (
            self.host.occupant(drive.nodes[index]) not in (None, self.name)
            or self._foreign(drive.nodes[index])
        ):
            index += 1
        node = drive.nodes[index]
        for other in drive.nodes:
            if other != node and self.host.occupant(other) == self.name:
                self.host.release(other, self)
        if self.host.is_exclusive(node):
            self.host.claim(node, self)
        self._arrive(node, drive.nodes[index - 1] if index > 0 else None)
        self.host.robot_moved(self, [node], 0.0)

    # ---- manipulation -------------------------------------------------
    def _machine(self, place: str) -> Machine:
        machine = self.host.machines.get(place)
        if machine is None:
            raise SkillFailed(f"unknown machine {short_repr(place)}")
        return machine

    def _get_product(self, call: SkillCall) -> SkillBody:
        machine = self._machine(str(call.args["place"]))
        if self.holding is not None:
            raise SkillFailed(f"{self.name} already holds a workpiece")
        shelf = call.args.get("shelf")
        side = (
            MachineSide.INPUT if shelf is not None else MachineSide(str(call.args["side"]).upper())
        )
        yield from self._goto(f"{machine.name}-{'I' if side is MachineSide.INPUT else 'O'}")
        config = self.host.config
        yield self.rng.between(config.align_time) + self.rng.between(
            config.grab_time
        )
        if shelf is not None:
            if not isinstance(machine, CapStation):
                raise SkillFailed(f"{machine.name} has no shelf")
            if machine.shelf.get(ShelfSpot(str(shelf))) is None:
                raise SkillFailed(f"shelf spot {shelf} of {machine.name} is empty")
        elif machine.piece_at(side) is None:
            raise SkillFailed(f"no workpiece at {machine.name} {side.lower()}")
        if self.rng.chance(config.grab_failure_probability):
            raise SkillFailed("missed the workpiece")
        if shelf is not None:
            assert isinstance(machine, CapStation)
            piece = machine.take_from_shelf(ShelfSpot(str(shelf)))
        else:
            piece = machine.take_output(side)
        assert piece is not None
        piece.where = f"robot:{self.name}"
        self.holding = piece

    def _bring_product(self, call: SkillCall) -> SkillBody:
        machine = self._machine(str(call.args["place"]))
        if self.holding is None:
            raise SkillFailed(f"{self.name} holds no workpiece")
        side = str(call.args["side"])
        if side == "output":
            raise SkillFailed("workpieces are put on the input side or the slide")
        slide = bool(call.args.get("slide", False))
        if slide and not isinstance(machine, RingStation):
            raise SkillFailed(f"{machine.name} has no slide")
        yield from self._goto(f"{machine.name}-I")
        config = self.host.config
        yield self.rng.between(config.align_time) + self.rng.between(
            config.put_time
        )
        if self.holding is None:  # pragma: no cover - nothing takes it meanwhile
            raise SkillFailed(f"{self.name} holds no workpiece")
        if not slide and not machine.input_free():
            raise SkillFailed(f"the input of {machine.name} is occupied")
        piece, self.holding = self.holding, None
        if self.rng.chance(config.drop_probability):
            self.host.workpiece_lost(piece, f"dropped by {self.name}")
            raise SkillFailed("dropped the workpiece")
        self.host.fed(self, machine)
        if slide:
            assert isinstance(machine, RingStation)
            machine.feed_slide(piece)
        else:
            machine.feed_input(piece)
