"""The referee's side of the conversation with a team: greetings, the
notifications a team may see, and checking and applying its requests.

A team reads only its own machines and robots and the public information
(game state, orders, ring info); it commands only its own robots and
machines (rules §3.2.2–§3.2.3). Every request is validated here and answered
with a result or a JSON-RPC error; nothing a team sends can stop the game.
Called by `Game` for in-process agents and by the refbox server for remote
ones.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.messages import RequestError, is_number, short_repr
from sim_ctrl.protocol.vocabulary import (
    BaseColor,
    CsOperation,
    MachineSide,
    RingColor,
    Team,
    machine_names,
)
from sim_ctrl.sim.navgraph import NavGraphError
from sim_ctrl.sim.skills import SkillError

if TYPE_CHECKING:
    from sim_ctrl.sim.game import Game
    from sim_ctrl.sim.robots import Robot

log = logging.getLogger(__name__)

ORDER_BASE_COLORS = (BaseColor.RED, BaseColor.BLACK, BaseColor.SILVER)


def _enum_param(params: dict[str, Any], key: str, allowed: list[str]) -> str | None:
    value = params.get(key)
    if value is None:
        return None
    if not isinstance(value, str) or value.upper() not in allowed:
        raise RequestError(
            msg.INVALID_PARAMS,
            f"{key} must be one of {', '.join(allowed)}, not {short_repr(value)}",
        )
    return value.upper()


class Referee:
    def __init__(self, game: Game):
        self.game = game
        self._failures_logged: set[tuple[str, str]] = set()
        self._team_names = {team: setup.name for team, setup in game.teams.items()}
        """The names game_state says (the teams are fixed when the game is made)."""
        self._robots: dict[Team, list[Robot]] = {}
        """Each team's robots in game order (for robot_info; made on first use)."""

    # ---- greeting -------------------------------------------------------
    def hello(self, team: Team) -> dict[str, Any]:
        """What an agent learns when it joins (the `hello` result)."""
        game = self.game
        setup = game.teams[team]
        return {
            "protocol_version": msg.PROTOCOL_VERSION,
            "team": setup.name,
            "color": str(team),
            "robots": [robot.name for robot in game.robots.values() if robot.team is team],
            "machines": machine_names(team),
            "seed": game.seed,
            "config": game.config.to_dict(),
            "navgraph": game.navgraph.to_dict(),
        }

    # ---- notifications ---------------------------------------------------
    def info(self, team: Team, method: str) -> dict[str, Any]:
        game = self.game
        if method == msg.GAME_STATE:
            names = self._team_names
            return {
                "game_time": round(game.now, 3),
                "phase": str(game.phase),
                "state": str(game.state),
                "overtime": game.overtime,
                "points_cyan": game.scoreboard.game_state_points(Team.CYAN),
                "points_magenta": game.scoreboard.game_state_points(Team.MAGENTA),
                "team_cyan": names.get(Team.CYAN, ""),
                "team_magenta": names.get(Team.MAGENTA, ""),
            }
        if method == msg.MACHINE_INFO:
            return {"team_color": str(team), "machines": [m.info() for m in game.machines_of(team)]}
        if method == msg.ORDER_INFO:
            orders = [o.to_info() for o in game.parameters.orders if o.is_active(game.now)]
            return {"orders": orders}
        if method == msg.RING_INFO:
            return {"rings": game.parameters.ring_info()}
        if method == msg.ROBOT_INFO:
            robots = self._robots.get(team)
            if robots is None:
                robots = self._robots[team] = [r for r in game.robots.values() if r.team is team]
            return {"team_color": str(team), "robots": [r.info() for r in robots]}
        raise ValueError(f"no info for {method}")

    # ---- requests --------------------------------------------------------
    def handle(self, team: Team, request: Any) -> dict[str, Any] | None:
        """Apply one request; return the response (None for a notification).

        A refused request is recorded with `Game.rejected`; a failure of the
        referee itself while handling it is that request's INTERNAL_ERROR.
        """
        if not isinstance(request, dict) or not isinstance(request.get("method"), str):
            raw_id = request.get("id") if isinstance(request, dict) else None
            text = "a request is an object with a method"
            self.game.rejected(team, "", msg.INVALID_REQUEST, text)
            return msg.error(raw_id if msg.valid_id(raw_id) else None, msg.INVALID_REQUEST, text)
        request_id = request.get("id")
        if not msg.valid_id(request_id):
            text = "id must be a string, a number or null"
            self.game.rejected(team, str(request["method"])[:60], msg.INVALID_REQUEST, text)
            return msg.error(None, msg.INVALID_REQUEST, text)
        method = request["method"]
        params = request.get("params", {})
        try:
            if not isinstance(params, dict):
                raise RequestError(msg.INVALID_PARAMS, "params must be an object")
            handler = getattr(self, "_" + method, None) if method in msg.REQUESTS else None
            if handler is None:
                raise RequestError(msg.METHOD_NOT_FOUND, f"unknown method {short_repr(method)}")
            value = handler(team, params)
        except RequestError as failure:
            self.game.rejected(team, method, failure.code, failure.message)
            return msg.error(request_id, failure.code, failure.message)
        except Exception as error:  # a referee bug must not end the game
            self._internal_error(team, method, error)
            text = f"internal error while handling {method}; the game goes on"
            self.game.rejected(team, method, msg.INTERNAL_ERROR, text)
            return msg.error(request_id, msg.INTERNAL_ERROR, text)
        return None if request_id is None else msg.result(request_id, value)

    def _internal_error(self, team: Team, method: str, error: Exception) -> None:
        """Log a handler failure with its traceback the first time per method and
        exception type, and as one line after that."""
        key = (method, type(error).__name__)
        if key in self._failures_logged:
            log.warning("%s from %s: %s again", method, team, type(error).__name__)
            return
        self._failures_logged.add(key)
        log.exception("internal error handling %s from %s", method, team)

    def _require_running(self) -> None:
        if not self.game.running:
            raise RequestError(msg.NOT_RUNNING, f"the game is in {self.game.phase}")

    def _own_robot(self, team: Team, params: dict[str, Any]) -> Robot:
        name = params.get("robot")
        robot = self.game.robots.get(name) if isinstance(name, str) else None
        if robot is None:
            raise RequestError(msg.INVALID_PARAMS, f"unknown robot {short_repr(name)}")
        if robot.team is not team:
            raise RequestError(msg.FORBIDDEN, f"{name} belongs to the other team")
        return robot

    def _prepare_machine(self, team: Team, params: dict[str, Any]) -> dict[str, Any]:
        name = params.get("machine")
        machine = self.game.machines.get(name) if isinstance(name, str) else None
        if machine is None:
            raise RequestError(msg.INVALID_PARAMS, f"unknown machine {short_repr(name)}")
        if machine.team is not team:
            # Rejected, no penalty (docs/rules.md §3).
            raise RequestError(msg.FORBIDDEN, f"Prepare received for invalid machine {name}")
        instruction: dict[str, Any] = {}
        side = _enum_param(params, "side", [str(s) for s in MachineSide])
        color = _enum_param(params, "color", [str(c) for c in ORDER_BASE_COLORS])
        ring = _enum_param(params, "ring_color", [str(c) for c in RingColor])
        operation = _enum_param(params, "operation", [str(o) for o in CsOperation])
        gate = params.get("gate")
        if gate is not None and (not isinstance(gate, int) or isinstance(gate, bool) or gate < 0):
            raise RequestError(
                msg.INVALID_PARAMS, f"gate must be a whole number >= 0, not {short_repr(gate)}"
            )
        for key, value in (
            ("side", side),
            ("color", color),
            ("ring_color", ring),
            ("operation", operation),
            ("gate", gate),
        ):
            if value is not None:
                instruction[key] = value
        self._require_running()
        game = self.game
        if game.engine.stream(str(team)).chance(game.config.prepare_loss_probability):
            # docs/protocol.md: 10 % of broadcasts are lost; the agent sees it only in
            # the machine state.
            game.log_team_event(team, "prepare_lost", machine=machine.name, **instruction)
            return {"sent": True}
        outcome = machine.prepare(instruction)
        game.log_team_event(team, "prepare", machine=machine.name, outcome=outcome, **instruction)
        return {"sent": True}

    def _exec_skill(self, team: Team, params: dict[str, Any]) -> dict[str, Any]:
        robot = self._own_robot(team, params)
        skill = params.get("skill")
        if not isinstance(skill, str):
            raise RequestError(msg.INVALID_PARAMS, "skill must be a skill string")
        self._require_running()
        try:
            skill_id = robot.exec_skill(skill)
        except SkillError as failure:
            raise RequestError(msg.INVALID_PARAMS, str(failure)) from failure
        return {"robot": robot.name, "id": skill_id}

    def _cancel_skill(self, team: Team, params: dict[str, Any]) -> dict[str, Any]:
        robot = self._own_robot(team, params)
        return {"robot": robot.name, "cancelled": robot.cancel_skill()}

    def _send_beacon(self, team: Team, params: dict[str, Any]) -> dict[str, Any]:
        robot = self._own_robot(team, params)
        pose = params.get("pose")
        if pose is not None and not (
            isinstance(pose, dict) and all(is_number(pose.get(k)) for k in ("x", "y"))
        ):
            raise RequestError(msg.INVALID_PARAMS, "pose must be an object with numbers x and y")
        beacon = {
            "robot": robot.name,
            "number": robot.number,
            "team_color": str(team),
            "time": round(self.game.now, 3),
            "pose": pose if pose is not None else robot.info()["pose"],
        }
        self.game.send(team, msg.notification(msg.BEACON, beacon))
        return {}

    def _node_or_pose(self, value: Any, key: str) -> str | tuple[float, float]:
        if isinstance(value, str):
            return value
        if isinstance(value, dict) and all(is_number(value.get(k)) for k in "xy"):
            return (float(value["x"]), float(value["y"]))
        raise RequestError(msg.INVALID_PARAMS, f"{key} must be a node name or an object {{x, y}}")

    def _search_path(self, team: Team, params: dict[str, Any]) -> dict[str, Any]:
        start = self._node_or_pose(params.get("from"), "from")
        goal = params.get("to")
        if not isinstance(goal, str):
            raise RequestError(msg.INVALID_PARAMS, "to must be a node name")
        graph = self.game.navgraph
        try:
            if isinstance(start, tuple):
                path = graph.search_path_from_pose(start[0], start[1], goal)
            else:
                path = graph.search_path(start, goal)
        except NavGraphError as failure:
            raise RequestError(msg.INVALID_PARAMS, str(failure)) from failure
        return {"path": list(path.nodes), "cost": round(path.cost, 3)}

    def _get_pairwise_costs(self, team: Team, params: dict[str, Any]) -> dict[str, Any]:
        nodes = params.get("nodes")
        if not isinstance(nodes, list) or not all(isinstance(n, str) for n in nodes):
            raise RequestError(msg.INVALID_PARAMS, "nodes must be a list of node names")
        try:
            costs = self.game.navgraph.pairwise_costs(nodes)
        except NavGraphError as failure:
            raise RequestError(msg.INVALID_PARAMS, str(failure)) from failure
        return {"costs": [{"from": a, "to": b, "cost": round(c, 3)} for a, b, c in costs]}

    def _sync(self, team: Team, params: dict[str, Any]) -> dict[str, Any]:
        return {"game_time": round(self.game.now, 3)}
