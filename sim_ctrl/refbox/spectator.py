"""What a following controller sees of the field while the game runs.

A controller connection that follows the game (`sim-ctrl watch`,
`sim-ctrl view --live`) hears, besides `game_state` and `points`, what a
spectator of the RCLL sees on the field, so that the live viewer can draw
it with the replay's renderer:

- `game_setup`, once: the teams, the navgraph and the machines (name, team,
  type, zone, pose) and robots (name, team, number), exactly as the game
  report lists them (without what the report adds only at the end:
  productions, planned down periods, ring colours of the ring stations),
  followed by the `points` entries of the game so far when the controller
  joined late (later entries reach every controller as they come);
- `game_events` whenever there is news: `{"game_time", "events": [...],
  "orders": [...]}`,
  entries of the report's event log (`machine_state`, `drive`, the `skill`
  and `workpiece_lost` entries that change what a robot carries, `delivery`,
  `order_activated`) and the report record of each order when it is
  activated.

Nothing is sent that the report does not hold; orders come when they are
activated, down periods when the machine goes down. The feed is bounded in
rate: per machine, and per robot for its drives and for what it carries, at
most one entry per `SPECTATOR_INTERVAL` game seconds (a change within the
interval is held back and only the latest one is sent when it ends);
deliveries and order activations are sent as they come (the game bounds
them). A skill string is at most the parser's 1,024 characters.

`RefboxServer._tell_controllers` (server.py) keeps one `SpectatorFeed` per
following controller and calls `news` after each round; this module knows
nothing of sockets.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.vocabulary import Team

if TYPE_CHECKING:
    from sim_ctrl.sim.game import Game

GAME_SETUP = "game_setup"
GAME_EVENTS = "game_events"
POINTS = "points"

SPECTATOR_INTERVAL = 1.0
"""Game seconds between two entries about the same machine, or the same robot's
drives or load (the rate bound of `game_events`)."""

CARRY_SKILLS = ("get_product_from", "bring_product_to")
"""Skills whose end changes what the robot holds (the viewer shows the load)."""

_LOST_BY = re.compile(r"\bby ([CM]-R\d+)\b")
_SKILL_FIELDS = ("t", "type", "robot", "skill", "status")


def _key(event: dict[str, Any]) -> tuple[str, str] | None:
    """The rate-bounded subject of a log entry; None: not for spectators."""
    kind = event["type"]
    if kind == "machine_state":
        return ("machine", event["machine"])
    if kind == "drive":
        return ("drive", event["robot"])
    if kind == "skill":
        if event.get("status") == "FINAL" and str(event.get("skill", "")).startswith(CARRY_SKILLS):
            return ("load", event["robot"])
        return None
    if kind == "workpiece_lost":
        found = _LOST_BY.search(str(event.get("reason", "")))
        return ("load", found.group(1)) if found else None
    return None


def _public(event: dict[str, Any]) -> dict[str, Any]:
    """The entry as sent: a skill without its id and message."""
    if event["type"] == "skill":
        return {k: event[k] for k in _SKILL_FIELDS if k in event}
    return event


def game_setup(game: Game) -> dict[str, Any]:
    """The static part of the field, as the report has it (the `game_setup` params)."""
    report_machines = []
    for name, machine in game.machines.items():
        placement = game.placements[name]
        report_machines.append(
            {
                "name": name,
                "team": str(machine.team),
                "type": str(machine.type),
                "zone": f"Z{machine.zone}",
                "pose": [round(placement.x, 3), round(placement.y, 3), round(placement.yaw, 3)],
            }
        )
    return {
        "teams": [game.teams[t].name if t in game.teams else "" for t in Team],
        "navgraph": game.navgraph.to_dict(),
        "machines": report_machines,
        "robots": [
            {"name": r.name, "team": str(r.team), "number": r.number} for r in game.robots.values()
        ],
        "production-end": game.config.production_time,
    }


class SpectatorFeed:
    """What one following controller has been told of the field so far."""

    def __init__(self, interval: float = SPECTATOR_INTERVAL, points_missed: int = 0) -> None:
        self.interval = interval
        self.seen = 0
        """How many entries of the game's event log have been looked at."""
        self.points_missed = points_missed
        """Point entries told to the other controllers before this one followed:
        sent with `game_setup`, so that a late follower's score adds up."""
        self.set_up = False
        self._held: dict[tuple[str, str], dict[str, Any]] = {}
        self._sent_at: dict[tuple[str, str], float] = {}

    def news(self, game: Game) -> list[dict[str, Any]]:
        """The notifications due now (none when nothing changed)."""
        notes = []
        if not self.set_up:
            self.set_up = True
            notes.append(msg.notification(GAME_SETUP, game_setup(game)))
            for entry in game.scoreboard.entries[: self.points_missed]:
                notes.append(msg.notification(POINTS, entry.to_report()))
        now = game.now
        events: list[dict[str, Any]] = []
        orders: list[dict[str, Any]] = []
        log = game.events
        for event in log[self.seen :]:
            kind = event["type"]
            if kind == "delivery":
                events.append(event)
            elif kind == "order_activated":
                events.append(event)
                orders.append(game.parameters.order(event["order"]).to_report())
            else:
                key = _key(event)
                if key is not None:
                    self._held[key] = _public(event)
        self.seen = len(log)
        for key in [k for k in self._held if now - self._sent_at.get(k, -1e9) >= self.interval]:
            events.append(self._held.pop(key))
            self._sent_at[key] = now
        if events or orders:
            events.sort(key=lambda e: e["t"])
            notes.append(
                msg.notification(
                    GAME_EVENTS, {"game_time": round(now, 3), "events": events, "orders": orders}
                )
            )
        return notes
