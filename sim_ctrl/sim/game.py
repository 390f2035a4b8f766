"""One game of the production phase: the referee, its clock and its agents.

`Game` builds the field, machines, orders and robots from one seed, runs the
phases PRE_GAME → PRODUCTION (900 s, +300 s overtime on a tie) → POST_GAME and
drives the agents: after the events of a game instant it hands each team the
notifications it earned and applies the requests the agent returns, until
nobody has news, then moves the clock to the next event. `play()` returns the
game report (see `report.py`). It is the `MachineHost` and `RobotHost` of its
machines and robots; requests are checked by `referee.Referee`.

Used by the `sim-ctrl play` command, the refbox server and the tests.
"""

from __future__ import annotations

import logging
import traceback
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.agent import Agent
from sim_ctrl.protocol.sleep import Inbox, parse_news_machines, parse_not_news
from sim_ctrl.protocol.vocabulary import (
    AgentStatus,
    GamePhase,
    GameState,
    Team,
    machine_names,
)
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.engine import Engine, Signal
from sim_ctrl.sim.field import place_machines
from sim_ctrl.sim.machines import Machine, build_machine
from sim_ctrl.sim.navgraph import NavGraph
from sim_ctrl.sim.orders import GameParameters, parameterize
from sim_ctrl.sim.referee import Referee
from sim_ctrl.sim.robots import Robot
from sim_ctrl.sim.scoring import (
    OBSTRUCTION_OVER_CAP_REASON,
    Product,
    Scoreboard,
    obstruction_entry,
    off_limits_entry,
    resolve_delivery,
)
from sim_ctrl.sim.workpieces import Workpiece, WorkpieceFactory

log = logging.getLogger(__name__)

KEPT_REJECTIONS = 20
"""Refused requests per team kept whole (message cut) as request_error events;
the rest are only counted by error code in the team's agent record."""
REJECTION_MESSAGE_CHARS = 200
"""Longest error message a kept request_error event holds, characters."""
TEAM_EVENT_KINDS = ("skill", "drive", "prepare", "prepare_lost", "off_limits")
"""Event kinds a team's own requests cause, one or two per request: what
`Game.team_event_cap` limits (the refbox sets it; see RefboxSettings.max_team_events)."""


@dataclass
class TeamSetup:
    """Who plays one colour: a name, its agent and robots.

    `agent` is an in-process agent; None means nobody drives the team, unless
    `remote` is set: then clients over the wire drive it (the refbox server)
    and their status starts as MISSING until one connects.
    """

    name: str
    agent: Agent | None = None
    robots: int = 3
    agent_name: str = ""
    remote: bool = False


@dataclass
class AgentRecord:
    """How a team's agent behaved (report field `agents`)."""

    name: str
    status: AgentStatus
    message: str = ""
    calls: int = 0
    requests: int = 0
    errors: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_report(self) -> dict[str, Any]:
        return {
            "agent": self.name,
            "status": str(self.status),
            "message": self.message,
            "calls": self.calls,
            "requests": self.requests,
            "errors": self.errors,
            **self.extra,
        }


class Game:
    def __init__(
        self,
        seed: int,
        cyan: TeamSetup | None,
        magenta: TeamSetup | None = None,
        config: RulesConfig | None = None,
    ):
        self.seed = seed
        self.config = config or RulesConfig()
        self.engine = Engine(seed)
        self.teams: dict[Team, TeamSetup] = {}
        for team, setup in ((Team.CYAN, cyan), (Team.MAGENTA, magenta)):
            if setup is not None and setup.name:
                if not 0 <= setup.robots <= self.config.max_robots:
                    raise ValueError(
                        f"{team} has {setup.robots} robots; allowed 0..{self.config.max_robots}"
                    )
                self.teams[team] = setup
        self.phase = GamePhase.PRE_GAME
        self.state = GameState.WAIT_START
        self.overtime = False
        self.end_time: float | None = None
        self.events: list[dict[str, Any]] = []
        self.deliveries: list[dict[str, Any]] = []
        self.scoreboard = Scoreboard()
        self.workpieces = WorkpieceFactory()

        # Parameterization, in a fixed draw order: placement, then game parameters.
        self.placements = place_machines(self.engine.rng)
        self.parameters: GameParameters = parameterize(self.engine.rng, self.config)
        self.navgraph = NavGraph.build(self.placements)
        self.machines: dict[str, Machine] = {}
        for team in Team:
            for name in machine_names(team):
                self.machines[name] = build_machine(
                    self,
                    name,
                    team,
                    self.placements[name].zone,
                    rs_colors=self.parameters.rs_colors,
                    requirements=self.parameters.ring_requirements,
                )
        self._machines_of: dict[Team, list[Machine]] = {}
        self.robots: dict[str, Robot] = {}
        for team, setup in self.teams.items():
            for number in range(1, setup.robots + 1):
                robot = Robot(self, team, number)
                self.robots[robot.name] = robot
        self._occupied: dict[str, str] = {}
        self._signals: dict[str, Signal] = {}
        self._exclusive = {
            name
            for name, node in self.navgraph.nodes.items()
            if "mps" in node.properties or "entry" in node.properties
        }
        self._node_owner: dict[str, Team] = {}
        for name, node in self.navgraph.nodes.items():
            props = node.properties
            if "mps" in props and props["mps"] in self.machines:
                self._node_owner[name] = self.machines[props["mps"]].team
            elif props.get("entry") in ("CYAN", "MAGENTA"):
                self._node_owner[name] = Team(props["entry"])
            elif props.get("start") in ("CYAN", "MAGENTA"):
                self._node_owner[name] = Team(props["start"])

        self.agents: dict[Team, AgentRecord] = {}
        self.rejections: dict[Team, Counter[int]] = {team: Counter() for team in Team}
        self.team_event_cap: int | None = None
        """Events of TEAM_EVENT_KINDS kept per team in the event log; the rest are only
        counted (None: no cap; in-process agents are the platform's own code)."""
        self.team_events: dict[Team, list[int]] = {team: [0, 0] for team in Team}
        """Per team: [kept, dropped] events of TEAM_EVENT_KINDS."""
        self._outbox: dict[Team, list[dict[str, Any]]] = {team: [] for team in Team}
        self._dirty: dict[Team, set[str]] = {team: set() for team in Team}
        self.inboxes: dict[Team, Inbox] = {team: Inbox() for team in Team}
        """Per team: the sleep of its in-process agent (`Agent.sleep_until`, `not_news`)."""
        self.referee = Referee(self)

    # ------------------------------------------------------------------
    # Running
    # ------------------------------------------------------------------
    @property
    def now(self) -> float:
        return self.engine.now

    @property
    def running(self) -> bool:
        return self.phase is GamePhase.PRODUCTION and self.state is GameState.RUNNING

    def play(self) -> dict[str, Any]:
        """Play the whole game as fast as possible; return the report."""
        self.start()
        while self.phase is not GamePhase.POST_GAME:
            self.step_agents()
            if not self.engine.run_instant():
                break
        self.step_agents()
        return self.report()

    def start(self) -> None:
        """Greet the agents and start production at game time 0."""
        for team, setup in self.teams.items():
            self._setup_agent(team, setup)
        self.phase = GamePhase.PRODUCTION
        self.state = GameState.RUNNING
        self.log_event("game_state", phase=str(self.phase), state=str(self.state))
        for order in self.parameters.orders:
            self.engine.schedule_at(order.activate_at, self._activate_order, order.id)
        for period in self.parameters.down_periods:
            for team in Team:
                machine = self.machines[f"{team.prefix}-{period.machine}"]
                self.engine.schedule_at(period.start, machine.go_down)
                self.engine.schedule_at(period.end, machine.come_up)
        self.engine.schedule_at(self.config.production_time, self._production_time_over)
        self.engine.schedule(self.config.game_state_period, self._tick)
        for team in self.teams:
            self._dirty[team].update(
                {msg.GAME_STATE, msg.MACHINE_INFO, msg.ORDER_INFO, msg.RING_INFO, msg.ROBOT_INFO}
            )

    def _tick(self) -> None:
        if self.phase is GamePhase.POST_GAME:
            return
        for team in self.teams:
            self._dirty[team].add(msg.GAME_STATE)
        self.engine.schedule(self.config.game_state_period, self._tick)

    def _production_time_over(self) -> None:
        cyan, magenta = (self.scoreboard.game_state_points(team) for team in Team)
        # Overtime decides between two teams; a single-team game simply ends.
        if cyan == magenta and not self.overtime and len(self.teams) == 2:
            # A tie at 900 s gives 300 s of overtime, whatever the score (§1.5).
            self.overtime = True
            self.log_event("overtime", points=[cyan, magenta])
            self.engine.schedule(self.config.overtime, self._end_game)
            for team in self.teams:
                self._dirty[team].add(msg.GAME_STATE)
        else:
            self._end_game()

    def _end_game(self) -> None:
        if self.phase is GamePhase.POST_GAME:
            return
        self.phase = GamePhase.POST_GAME
        self.state = GameState.PAUSED
        self.end_time = self.now
        for robot in self.robots.values():
            robot.cancel_skill()
        self.log_event("game_state", phase=str(self.phase), state=str(self.state))
        for team in self.teams:
            self._dirty[team].add(msg.GAME_STATE)

    def _activate_order(self, order_id: int) -> None:
        if self.phase is GamePhase.POST_GAME:
            return
        self.log_event("order_activated", order=order_id)
        self._mark_all(msg.ORDER_INFO)

    # ------------------------------------------------------------------
    # Agents
    # ------------------------------------------------------------------
    def _setup_agent(self, team: Team, setup: TeamSetup) -> None:
        name = setup.agent_name or (setup.agent.name if setup.agent else "")
        if setup.remote:
            self.agents[team] = AgentRecord(name, AgentStatus.MISSING)
            return
        if setup.agent is None:
            self.agents[team] = AgentRecord(name, AgentStatus.NONE)
            return
        record = self.agents[team] = AgentRecord(name, AgentStatus.OK)
        try:
            setup.agent.setup(self.referee.hello(team))
        except Exception as error:  # an agent fault is the team's problem
            self._agent_crashed(team, record, error)

    def _agent_crashed(self, team: Team, record: AgentRecord, error: BaseException) -> None:
        record.status = AgentStatus.CRASHED
        record.message = f"{type(error).__name__}: {error}"
        log.warning("agent of %s crashed at %.1f s:\n%s", team, self.now, traceback.format_exc())
        self.log_event(
            "agent_status", team=str(team), status=str(record.status), message=record.message
        )

    def collect_messages(self, team: Team) -> list[dict[str, Any]]:
        """Everything `team` should hear now: fresh infos, then queued messages
        (who of the team is due to hear them: `sim_ctrl.protocol.sleep.Inbox`)."""
        if not self._dirty[team] and not self._outbox[team]:
            return []  # most rounds: nothing at all for this team
        queued, self._outbox[team] = self._outbox[team], []
        dirty, self._dirty[team] = self._dirty[team], set()
        infos = [
            msg.notification(method, self.referee.info(team, method))
            for method in msg.NOTIFICATIONS
            if method in dirty
        ]
        return infos + queued

    def has_news(self, team: Team) -> bool:
        """Whether `team` has anything to hear now (else `collect_messages` gives
        nothing): most lockstep instants, for most teams, it has not."""
        return bool(self._dirty[team] or self._outbox[team])

    def sleep_through_tick(self, team: Team, inboxes: list[Inbox]) -> bool:
        """Whether all `team` has to hear is the periodic game_state (in
        production) and all its listeners (`inboxes`, at least one) sleep: then
        the game_state is dropped and each listener owes itself the current one
        (`Inbox.owed`). Used by `step_agents` and the refbox's lockstep rounds."""
        if not (
            inboxes
            and self.phase is GamePhase.PRODUCTION
            and not self._outbox[team]
            and self._dirty[team] == {msg.GAME_STATE}
            and all(inbox.asleep(self.now) for inbox in inboxes)
        ):
            return False
        self._dirty[team].discard(msg.GAME_STATE)
        for inbox in inboxes:
            inbox.owed = True
        return True

    def game_state(self, team: Team) -> dict[str, Any]:
        """The current game_state notification for `team`."""
        return msg.notification(msg.GAME_STATE, self.referee.info(team, msg.GAME_STATE))

    def deliver(
        self, team: Team, inbox: Inbox, messages: list[dict[str, Any]]
    ) -> list[dict[str, Any]] | None:
        """`messages` of this round for one listener of `team`: its batch, or
        None while it sleeps through them (`Inbox.offer`)."""
        return inbox.offer(
            self.now,
            messages,
            lambda: self.game_state(team),
            final=self.phase is not GamePhase.PRODUCTION,
        )

    def step_agents(self) -> None:
        """Let every agent react at this instant until nobody has news.

        In-process agents think in zero game time; events their requests
        cause at this instant are run before the agents are asked again.
        """
        for _ in range(self.config.max_rounds_per_instant):
            spoke = False
            for team, setup in self.teams.items():
                if not self._dirty[team] and not self._outbox[team]:
                    continue
                record = self.agents.get(team)
                if setup.agent is None or record is None or record.status is not AgentStatus.OK:
                    self.collect_messages(team)  # nobody listens
                    continue
                inbox = self.inboxes[team]
                if self.sleep_through_tick(team, [inbox]):
                    continue
                messages = self.deliver(team, inbox, self.collect_messages(team))
                if messages is None:
                    continue
                record.calls += 1
                try:
                    requests = setup.agent.step(self.now, messages)
                    self._ask(team, inbox, setup.agent)
                except Exception as error:
                    self._agent_crashed(team, record, error)
                    continue
                spoke = True
                self.handle_requests(team, requests)
            self.engine.run_due()
            if not spoke:
                return

    @staticmethod
    def _ask(team: Team, inbox: Inbox, agent: Agent) -> None:
        """Note the agent's sleep after its step, checked as `sync` checks it
        (the kinds only when they changed: agents give the same ones every step)."""
        kinds = agent.not_news()
        if kinds != inbox.not_news:
            kinds = parse_not_news(list(kinds)) if kinds else frozenset()
        machines = agent.news_machines()
        if machines is not None and machines != inbox.news_machines:
            machines = parse_news_machines(list(machines), machine_names(team))
        inbox.ask(
            float(agent.sleep_until()), kinds, None if machines is None else frozenset(machines)
        )

    def handle_requests(self, team: Team, requests: Any) -> None:
        """Apply an in-process agent's requests; answers go to the team's outbox."""
        if not isinstance(requests, list):
            requests = [requests]
        limit = self.config.max_requests_per_step
        for request in requests[:limit]:
            response = self.handle_request(team, request)
            if response is not None:
                self._outbox[team].append(response)
        if len(requests) > limit:
            dropped = len(requests) - limit
            record = self.agents[team]
            record.errors += 1
            record.extra["dropped_requests"] = record.extra.get("dropped_requests", 0) + dropped
            self.rejected(
                team, "", msg.RATE_LIMITED, f"{dropped} requests over the limit of {limit} dropped"
            )
            self._outbox[team].append(
                msg.error(
                    None,
                    msg.RATE_LIMITED,
                    f"too many requests in one step: {limit} applied, {dropped} dropped",
                )
            )

    def handle_request(self, team: Team, request: Any) -> dict[str, Any] | None:
        """Apply one request of `team` now; return the response (None if not asked)."""
        record = self.agents.get(team)
        response = self.referee.handle(team, request)
        if record is not None:
            record.requests += 1
            if response is not None and "error" in response:
                record.errors += 1
        return response

    def rejected(self, team: Team, method: str, code: int, message: str) -> None:
        """Record a refused request of `team`: counted by error code, and the
        first KEPT_REJECTIONS as request_error events, the message cut (a team
        cannot grow the report by sending nonsense)."""
        counts = self.rejections[team]
        counts[code] += 1
        if counts.total() <= KEPT_REJECTIONS:
            self.log_event(
                "request_error",
                team=str(team),
                method=method[:60],
                code=code,
                message=message[:REJECTION_MESSAGE_CHARS],
            )

    def send(self, team: Team, message: dict[str, Any]) -> None:
        if team in self.teams:
            self._outbox[team].append(message)

    def _mark(self, team: Team, method: str) -> None:
        if team in self.teams:
            self._dirty[team].add(method)

    def _mark_all(self, method: str) -> None:
        for team in self.teams:
            self._dirty[team].add(method)

    # ------------------------------------------------------------------
    # Host interface for machines and robots
    # ------------------------------------------------------------------
    def log_event(self, kind: str, **data: Any) -> None:
        self.events.append({"t": round(self.now, 3), "type": kind, **data})

    def log_team_event(self, team: Team, kind: str, /, **data: Any) -> bool:
        """An event `team`'s requests caused (TEAM_EVENT_KINDS): logged while the
        team is under `team_event_cap`, counted as dropped after that, so that one
        team cannot grow the report (and the refbox) by spamming cheap requests."""
        counts = self.team_events[team]
        cap = self.team_event_cap
        if cap is not None and counts[0] >= cap:
            counts[1] += 1
            return False
        counts[0] += 1
        self.log_event(kind, **data)
        return True

    def machine_changed(self, machine: Machine, reason: str = "") -> None:
        data: dict[str, Any] = {"machine": machine.name, "state": str(machine.state)}
        if reason:
            data["reason"] = reason
        self.log_event("machine_state", **data)
        self._mark(machine.team, msg.MACHINE_INFO)

    def award(self, team: Team, points: int, reason: str) -> None:
        if not self.running:
            return
        entry = self.scoreboard.add(self.now, team, points, reason)
        self.log_event("points", team=str(team), points=entry.points, reason=reason)
        # Only the scoring team is told at once; the other hears the score with the
        # next periodic game_state. Otherwise one team's points would add a step to
        # the other team's game, which must not depend on what the other team does.
        self._mark(team, msg.GAME_STATE)

    def delivered(self, machine: Machine, piece: Workpiece, gate: int) -> None:
        product = Product(piece.base_color, tuple(piece.rings), piece.cap)
        outcome = resolve_delivery(
            self.parameters.orders,
            machine.team,
            product,
            gate,
            self.now,
            self.parameters.ring_requirements,
        )
        for points, reason in outcome.entries:
            self.award(machine.team, points, reason)
        record = {
            "game-time": round(self.now, 3),
            "team": str(machine.team),
            "workpiece": piece.id,
            "base-color": str(piece.base_color),
            "ring-colors": [str(ring) for ring in piece.rings],
            "cap-color": str(piece.cap) if piece.cap else None,
            "gate": gate,
            "outcome": str(outcome.kind),
            "order": outcome.order_id,
            "points": outcome.points,
        }
        self.deliveries.append(record)
        self.log_event("delivery", **{k: v for k, v in record.items() if k != "game-time"})
        if outcome.counted:
            self._mark(machine.team, msg.ORDER_INFO)  # the other team: with the next change

    def workpiece_lost(self, piece: Workpiece, reason: str) -> None:
        piece.where = "lost"
        self.log_event("workpiece_lost", workpiece=piece.id, reason=reason)

    def fed(self, robot: Robot, machine: Machine) -> None:
        """A robot put a workpiece into a machine; feeding the opponent's costs 20."""
        self.log_event("workpiece_fed", robot=robot.name, machine=machine.name)
        if machine.team is not robot.team:
            points, reason = obstruction_entry(machine.name)
            self.award(robot.team, points, reason)

    def node_owner(self, node: str) -> Team | None:
        """The team whose machine side or insertion area `node` is; None for the rest."""
        return self._node_owner.get(node)

    def off_limits(self, robot: Robot, skill: str, place: str, penalty: bool) -> None:
        """A skill of `robot` aimed at the other team's `place` was refused;
        take, put and feed cost the obstruction penalty (rules decisions). Past the
        team's event cap, the penalties are summed in one point entry."""
        logged = self.log_team_event(
            robot.team,
            "off_limits",
            robot=robot.name,
            team=str(robot.team),
            skill=skill,
            place=place,
        )
        if penalty:
            points, reason = off_limits_entry(place, skill)
            if logged:
                self.award(robot.team, points, reason)
            elif self.running:
                self.scoreboard.fold(self.now, robot.team, points, OBSTRUCTION_OVER_CAP_REASON)
                self._mark(robot.team, msg.GAME_STATE)

    def is_exclusive(self, node: str) -> bool:
        return node in self._exclusive

    def occupant(self, node: str) -> str | None:
        return self._occupied.get(node)

    def claim(self, node: str, robot: Robot) -> None:
        self._occupied[node] = robot.name

    def release(self, node: str, robot: Robot) -> None:
        if self._occupied.get(node) == robot.name:
            del self._occupied[node]
            self.node_signal(node).fire()

    def node_signal(self, node: str) -> Signal:
        signal = self._signals.get(node)
        if signal is None:
            signal = self._signals[node] = self.engine.signal()
        return signal

    def skill_changed(self, robot: Robot) -> None:
        info = robot.skill_info()
        self.log_team_event(
            robot.team,
            "skill",
            robot=robot.name,
            id=info["id"],
            skill=info["skill"],
            status=info["status"],
            message=info["message"],
        )
        self.send(robot.team, msg.notification(msg.SKILL_STATUS, info))
        self._mark(robot.team, msg.ROBOT_INFO)

    def robot_moved(self, robot: Robot, path: list[str], duration: float) -> None:
        self.log_team_event(
            robot.team, "drive", robot=robot.name, path=path, duration=round(duration, 3)
        )
        self._mark(robot.team, msg.ROBOT_INFO)

    # ------------------------------------------------------------------
    def machines_of(self, team: Team) -> list[Machine]:
        machines = self._machines_of.get(team)
        if machines is None:
            machines = self._machines_of[team] = [
                self.machines[name] for name in machine_names(team)
            ]
        return machines

    def report(self) -> dict[str, Any]:
        from sim_ctrl.sim.report import build_report

        for team, record in self.agents.items():
            counts = self.rejections[team]
            if counts:
                record.extra["rejected"] = {
                    "total": counts.total(),
                    "by_code": {str(code): n for code, n in sorted(counts.items())},
                    "kept": min(counts.total(), KEPT_REJECTIONS),
                }
            if self.team_event_cap is not None:
                kept, dropped = self.team_events[team]
                record.extra["team_events"] = {
                    "cap": self.team_event_cap,
                    "kept": kept,
                    "dropped": dropped,
                }
        return build_report(self)
