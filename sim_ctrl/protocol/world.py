"""Typed world state for agents, rebuilt from the referee's notifications.

`World.update(now, messages)` folds notifications (and responses) into
typed records: orders, the team's machines, ring requirements, robots and
their skills, the game state. Used by the task runtime (`tasks.py`), the
reference agents and any Python agent over the wire.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from sim_ctrl.protocol import messages as msg

Message = dict[str, Any]


@dataclass(frozen=True)
class Order:
    id: int
    complexity: str
    base_color: str
    ring_colors: tuple[str, ...]
    cap_color: str
    quantity_requested: int
    quantity_delivered_cyan: int
    quantity_delivered_magenta: int
    delivery_period_begin: int
    delivery_period_end: int
    delivery_gate: int

    @classmethod
    def from_message(cls, data: Message) -> Order:
        return cls(**{**data, "ring_colors": tuple(data["ring_colors"])})

    def delivered(self, color: str) -> int:
        """How many the team of `color` ("CYAN"/"MAGENTA") has delivered."""
        return self.quantity_delivered_cyan if color == "CYAN" else self.quantity_delivered_magenta

    def remaining(self, color: str) -> int:
        return self.quantity_requested - self.delivered(color)


@dataclass(frozen=True)
class Machine:
    name: str
    type: str
    team_color: str
    state: str
    zone: str
    ring_colors: tuple[str, ...] = ()

    @classmethod
    def from_message(cls, data: Message) -> Machine:
        return cls(
            name=data["name"],
            type=data["type"],
            team_color=data["team_color"],
            state=data["state"],
            zone=data.get("zone", ""),
            ring_colors=tuple(data.get("ring_colors", ())),
        )


@dataclass(frozen=True)
class Robot:
    name: str
    number: int
    team_color: str
    x: float
    y: float
    ori: float
    location: str
    in_field: bool
    holding: bool

    @classmethod
    def from_message(cls, data: Message) -> Robot:
        pose = data.get("pose", {})
        return cls(
            name=data["name"],
            number=data["number"],
            team_color=data["team_color"],
            x=pose.get("x", 0.0),
            y=pose.get("y", 0.0),
            ori=pose.get("ori", 0.0),
            location=data.get("location", ""),
            in_field=bool(data.get("in_field", False)),
            holding=bool(data.get("holding", False)),
        )


@dataclass(frozen=True)
class SkillUpdate:
    robot: str
    id: int
    skill: str
    status: str
    message: str = ""


@dataclass
class World:
    """What one team knows."""

    hello: Message
    time: float = 0.0
    phase: str = "PRE_GAME"
    state: str = "WAIT_START"
    overtime: bool = False
    points: tuple[int, int] = (0, 0)
    machines: dict[str, Machine] = field(default_factory=dict)
    orders: dict[int, Order] = field(default_factory=dict)
    ring_requirements: dict[str, int] = field(default_factory=dict)
    robots: dict[str, Robot] = field(default_factory=dict)
    skills: dict[str, SkillUpdate] = field(default_factory=dict)
    responses: dict[Any, Message] = field(default_factory=dict)
    beacons: dict[str, Message] = field(default_factory=dict)
    _seen: dict[str, dict[str, tuple[Message, Any]]] = field(
        default_factory=lambda: {msg.MACHINE_INFO: {}, msg.ROBOT_INFO: {}},
        repr=False,
        compare=False,
    )
    """Per kind (machine_info, robot_info), the last entry of each machine and
    robot by name and the record made of it: an entry that did not change keeps
    its record (most of a game's infos change one entry of many)."""

    @property
    def color(self) -> str:
        return str(self.hello["color"])

    @property
    def prefix(self) -> str:
        return self.color[0]

    @property
    def config(self) -> dict[str, Any]:
        config: dict[str, Any] = self.hello.get("config", {})
        return config

    @property
    def running(self) -> bool:
        return self.phase == "PRODUCTION" and self.state == "RUNNING"

    def machine_state(self, name: str) -> str:
        machine = self.machines.get(name)
        return machine.state if machine is not None else ""

    def update(self, now: float, messages: list[Message]) -> None:
        """Fold a batch of notifications and responses into the state."""
        self.time = now
        for message in messages:
            method = message.get("method")
            params = message.get("params", {})
            if method is None:
                if "id" in message:
                    self.responses[message["id"]] = message
            elif method == msg.GAME_STATE:
                self.phase, self.state = params["phase"], params["state"]
                self.overtime = bool(params.get("overtime", False))
                self.points = (params["points_cyan"], params["points_magenta"])
                self.time = max(self.time, float(params["game_time"]))
            elif method == msg.MACHINE_INFO:
                self.machines = _records(
                    self._seen[msg.MACHINE_INFO], params["machines"], Machine.from_message
                )
            elif method == msg.ORDER_INFO:
                self.orders = {o["id"]: Order.from_message(o) for o in params["orders"]}
            elif method == msg.RING_INFO:
                self.ring_requirements = {
                    ring["ring_color"]: ring["raw_material"] for ring in params["rings"]
                }
            elif method == msg.ROBOT_INFO:
                self.robots = _records(
                    self._seen[msg.ROBOT_INFO], params["robots"], Robot.from_message
                )
            elif method == msg.SKILL_STATUS:
                self.skills[params["robot"]] = SkillUpdate(
                    params["robot"],
                    params["id"],
                    params["skill"],
                    params["status"],
                    params.get("message", ""),
                )
            elif method == msg.BEACON:
                self.beacons[params["robot"]] = params


def _records(
    seen: dict[str, tuple[Message, Any]], entries: list[Message], make: Callable[[Message], Any]
) -> dict[str, Any]:
    """The records of an info's entries by name, each made anew only when its
    entry changed since the last info (`seen`, updated)."""
    records = {}
    for entry in entries:
        name = entry["name"]
        last = seen.get(name)
        if last is None or last[0] != entry:
            last = seen[name] = (entry, make(entry))
        records[name] = last[1]
    return records
