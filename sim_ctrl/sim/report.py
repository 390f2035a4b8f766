"""The game report: what a finished game leaves behind, as JSON.

Fields follow the referee box's MongoDB game report (rules §10.2: teams,
points, phase-points, total-points, machines, orders) plus what a tournament
and a replay need: the seed, the rules configuration, each team's agent
status, the deliveries, the navgraph and an event log. `REPORT_SCHEMA` (the
published `report.schema.json`) describes it; `validate_report` checks one.
Built by `Game.report()`; read by the CLI, the tournament runner and tests.
"""

from __future__ import annotations

import json
from collections import Counter
from functools import lru_cache
from importlib import resources
from typing import TYPE_CHECKING, Any

from sim_ctrl.protocol.vocabulary import MachineState, MachineType, Team
from sim_ctrl.sim.scoring import reason_kind

if TYPE_CHECKING:
    from sim_ctrl.sim.game import Game

REPORT_VERSION = 1


def build_report(game: Game) -> dict[str, Any]:
    totals = [game.scoreboard.total(team) for team in Team]
    # The game is decided on the game-state points, each phase clipped at 0
    # (rules §1.5, §1.6), as the referee decides overtime; total-points stay
    # unclipped as in the referee's report (§10.2).
    game_points = [game.scoreboard.game_state_points(team) for team in Team]
    if len(game.teams) == 1:
        # A single-team game is won by its team, whichever colour it plays.
        winner = str(next(iter(game.teams)))
    elif not game.teams or game_points[0] == game_points[1]:
        winner = "DRAW"
    else:
        winner = "CYAN" if game_points[0] > game_points[1] else "MAGENTA"
    down = {
        f"{team.prefix}-{p.machine}": [p.start, p.end]
        for p in game.parameters.down_periods
        for team in Team
    }
    productions = Counter(
        event["machine"]
        for event in game.events
        if event["type"] == "machine_state" and event["state"] == MachineState.PROCESSED
    )
    machines = []
    for name, machine in game.machines.items():
        placement = game.placements[name]
        entry: dict[str, Any] = {
            "name": name,
            "team": str(machine.team),
            "type": str(machine.type),
            "zone": f"Z{machine.zone}",
            "pose": [round(placement.x, 3), round(placement.y, 3), round(placement.yaw, 3)],
            "productions": productions.get(name, 0),
            "down-period": down.get(name, [-1, -1]),
        }
        if machine.type is MachineType.RS:
            entry["rs-ring-colors"] = [str(c) for c in game.parameters.rs_colors[name[2:]]]
        machines.append(entry)
    return {
        "report-version": REPORT_VERSION,
        "seed": game.seed,
        "teams": [game.teams[t].name if t in game.teams else "" for t in Team],
        "start-time": None,
        "end-time": None,
        "game-time-end": round(game.end_time if game.end_time is not None else game.now, 3),
        "overtime": game.overtime,
        "winner": winner,
        "points": [entry.to_report() for entry in game.scoreboard.entries],
        "phase-points-cyan": {"PRODUCTION": totals[0]},
        "phase-points-magenta": {"PRODUCTION": totals[1]},
        "total-points": totals,
        "game-points": game_points,
        "machines": machines,
        "orders": [order.to_report() for order in game.parameters.orders],
        "ring-specs": game.parameters.ring_info(),
        "deliveries": list(game.deliveries),
        "robots": [
            {"name": r.name, "team": str(r.team), "number": r.number} for r in game.robots.values()
        ],
        "agents": {str(team): record.to_report() for team, record in game.agents.items()},
        "rules": game.config.to_dict(),
        "navgraph": game.navgraph.to_dict(),
        "events": list(game.events),
    }


@lru_cache(maxsize=1)
def report_schema() -> dict[str, Any]:
    """The published JSON Schema of a game report."""
    text = resources.files("sim_ctrl.sim").joinpath("report.schema.json").read_text("utf-8")
    schema: dict[str, Any] = json.loads(text)
    return schema


@lru_cache(maxsize=1)
def _validator() -> Any:
    import jsonschema

    return jsonschema.Draft202012Validator(report_schema())


@lru_cache(maxsize=1)
def _events_check() -> Any:
    """A check of the event log as strict as the schema's, when the schema's
    `events` is the simple shape it is written with (items: objects with a
    `t` >= 0 and a `type` from a list); None otherwise. Passing it means the
    log is valid; failing it sends the whole report through jsonschema, so
    the error message is jsonschema's either way."""
    events = dict(report_schema()["properties"]["events"])
    events.pop("description", None)
    items = events.get("items") or {}
    props = items.get("properties") or {}
    simple = (
        events.keys() == {"type", "items"}
        and events["type"] == "array"
        and items.keys() == {"type", "required", "properties"}
        and items["type"] == "object"
        and items["required"] == ["t", "type"]
        and props.get("t") == {"type": "number", "minimum": 0}
        and props.keys() == {"t", "type"}
        and set(props["type"]) == {"enum"}
    )
    if not simple:
        return None
    kinds = frozenset(k for k in props["type"]["enum"] if isinstance(k, str))

    def check(log: list[Any]) -> bool:
        for event in log:
            if not isinstance(event, dict):
                return False
            t = event.get("t")
            if isinstance(t, bool) or not isinstance(t, int | float) or not t >= 0:
                return False
            kind = event.get("type")
            if not isinstance(kind, str) or kind not in kinds:
                return False
        return True

    return check


def validate_report(report: dict[str, Any]) -> None:
    """Check a report against the schema.

    Raises:
        ValueError: the report does not match; the message says where.
    """
    events = report.get("events") if isinstance(report, dict) else None
    fast = _events_check()
    if fast is not None and isinstance(events, list) and fast(events):
        # The event log is most of a report (and of its validation time): the
        # rest goes through jsonschema, the log through an equivalent loop.
        report = {**report, "events": []}
    errors = sorted(_validator().iter_errors(report), key=lambda e: list(e.absolute_path))
    if errors:
        first = errors[0]
        where = "/".join(str(p) for p in first.absolute_path) or "(top level)"
        raise ValueError(f"invalid game report at {where}: {first.message}")


def summary_lines(report: dict[str, Any]) -> list[str]:
    """A short human summary: score, deliveries, points by reason."""
    cyan, magenta = report["teams"]
    total_c, total_m = report["total-points"]
    lines = [
        f"seed {report['seed']}: {cyan or '-'} (CYAN) {total_c} : {total_m} {magenta or '-'} "
        f"(MAGENTA), winner {report['winner']}"
        + (" after overtime" if report["overtime"] else "")
        + f", ended at {report['game-time-end']:.0f} s"
    ]
    for index, team in enumerate(("CYAN", "MAGENTA")):
        if not report["teams"][index]:
            continue
        agent = report["agents"].get(team, {})
        deliveries = [d for d in report["deliveries"] if d["team"] == team]
        scored = [d for d in deliveries if d["outcome"] in ("in-window", "late")]
        by_reason: Counter[str] = Counter()
        for entry in report["points"]:
            if entry["team"] == team:
                by_reason[reason_kind(entry["reason"])] += entry["points"]
        reasons = ", ".join(f"{kind} {points:+d}" for kind, points in sorted(by_reason.items()))
        lines.append(
            f"  {team}: agent {agent.get('agent', '?')} [{agent.get('status', '?')}], "
            f"{len(deliveries)} deliveries ({len(scored)} scored)"
            + (f"; {reasons}" if reasons else "")
        )
    return lines
