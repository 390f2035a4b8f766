"""The refbox server: one game, agents over TCP, lockstep or realtime.

`RefboxServer.run()` listens, greets clients (`hello` checks the team's
crypto key), starts the game when every team's agent is there (or the start
timeout passed, or a controller says `start_game`), plays it and returns the
report. Requests are applied the moment they arrive, at the current game
time, and answered at once; notifications go out after the events of each
game instant, followed by a `step` notification. In lockstep mode the clock
moves on only when every client that got a step answered `sync` (or the
wall-clock step timeout passed: the step is skipped and counted). In
realtime mode game time is `time_scale` x wall time.

Nothing a client sends, or fails to send, can stop the game: bad bytes,
over-long lines, bad ids and unknown methods get JSON-RPC errors, a failure
while handling one request is that request's -32603 error (logged once), a
client or a team that floods is rate limited, one that stops reading is
dropped, a connection that does not say hello within `hello_timeout` is closed
and at most `max_pending_connections` may wait for their hello (see
`guard.py` for the throttling of failed hellos). A controller must give the
controller key; without one configured the server draws a random key
(`control_key`). A client that skips
`max_skipped_steps` steps in a row is *unresponsive*: the game stops waiting
for it (it still gets every notification and step, and each step it does not
sync still counts in its `skipped_steps`) until it sends any message again.
When every open client of a team is unresponsive, the team's agent record
becomes TIMEOUT ("unresponsive since <game time>") and an `agent_status`
event is logged. The status stays TIMEOUT if the team comes back: it did
time out, and the report says so; its `skipped_steps` show how much.

The parts: `client.py` (one connection and its output), `hello.py` (who may
join: hello, keys, connection limits, rate limits), `clock.py` (lockstep
rounds with the chess clock, realtime, sending each step's news),
`connection.py` (reading a connection's lines); this module serves the
connections, dispatches their requests, starts and finishes the game. Run by
the `rcll-refbox` command (`sim_ctrl.cli.refbox`) and the tests.
"""

from __future__ import annotations

import asyncio
import logging
import math
import secrets
from datetime import UTC, datetime
from typing import Any

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.messages import is_number
from sim_ctrl.protocol.sleep import parse_news_machines, parse_not_news
from sim_ctrl.protocol.vocabulary import AgentStatus, GamePhase, Team, machine_names
from sim_ctrl.protocol.wire import WireError, decode, encode
from sim_ctrl.refbox.client import Client, _Round
from sim_ctrl.refbox.clock import Clock, _Lockstep
from sim_ctrl.refbox.connection import Connection
from sim_ctrl.refbox.guard import AcceptErrors, HelloThrottle, TokenBucket
from sim_ctrl.refbox.hello import PENDING_GRACE, Hello
from sim_ctrl.refbox.settings import RefboxSettings
from sim_ctrl.refbox.spectator import SpectatorFeed
from sim_ctrl.refbox.team_channel import TeamChannel, TeamChannelError
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.report import build_report

_ = build_report  # Game.report imports it at the end of the game, when a flood of
# connections may hold every file descriptor (a fast game leaves them little time
# to time out): imported here, it needs none then.

log = logging.getLogger(__name__)

HELLO = "hello"
READ_BYTES = 64 * 1024
"""Bytes read from a connection at most at once."""
GAME_OVER = "game_over"
POINTS = "points"
CONTROL_KEY_BYTES = 16
"""Random bytes of a controller key the refbox draws itself (32 hex digits)."""
TEAM_METHODS = frozenset(msg.REQUESTS)
ROBOT_SCOPED = frozenset({msg.EXEC_SKILL, msg.CANCEL_SKILL, msg.SEND_BEACON})
CHANGES_THE_GAME = frozenset(
    {msg.PREPARE_MACHINE, msg.EXEC_SKILL, msg.CANCEL_SKILL, msg.SEND_BEACON}
)
"""Requests that lockstep applies at the end of a step, in team order, so that
the same seed and the same agents give the same game whatever the timing."""


class RefboxServer(Clock, Hello):
    """One game's referee over TCP (see the module docstring)."""

    def __init__(self, settings: RefboxSettings):
        self.settings = settings
        rules = RulesConfig.from_dict(settings.rules)
        self.keys = {Team.CYAN: settings.key_cyan, Team.MAGENTA: settings.key_magenta}
        self.control_key = settings.control_key or secrets.token_hex(CONTROL_KEY_BYTES)
        """The key a controller must give; drawn at random when the settings have none."""
        self.control_key_drawn = not settings.control_key
        self.hello_throttle = HelloThrottle(
            settings.failed_hellos_per_minute, settings.hello_throttle_delay
        )
        self._team_buckets: dict[Team, TokenBucket] = {}
        self.evicted_connections = 0
        """Connections closed before their hello because max_pending_connections waited."""
        cyan = self._team(settings.team_cyan, settings.robots_cyan)
        magenta = self._team(settings.team_magenta, settings.robots_magenta)
        self.game = Game(settings.seed, cyan, magenta, rules)
        self.game.team_event_cap = settings.max_team_events
        self.clients: list[Client] = []
        """Open connections, and closed team connections until their deferred
        requests are applied (then they are dropped: reconnecting does not grow it)."""
        self._hellos: dict[Team, int] = {team: 0 for team in Team}
        """Team connections that said hello, per team (report agents.<TEAM>.clients)."""
        self._gone_skipped: dict[Team, int] = {team: 0 for team in Team}
        """skipped_steps of the team's connections dropped from `clients`."""
        self.team_channel = TeamChannel()
        self.port = settings.port
        self._started = asyncio.Event()
        self._wake = asyncio.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._t0 = 0.0
        self.report: dict[str, Any] | None = None
        self._connections: set[Connection] = set()
        self._closing = False
        """The game is over: connections accepted now are aborted at once."""
        """Open connections (each one's `lost` is awaited at the end)."""
        self._connection_of: dict[Client, Connection] = {}
        self._started_at: str | None = None
        self._points_told = 0
        self._spectators: dict[Client, SpectatorFeed] = {}
        """Each following controller's view of the field (`_tell_controllers`)."""
        self._failures_logged: set[str] = set()
        self._pending_check: asyncio.TimerHandle | None = None
        self._clock_used: dict[Team, float] = {}
        """Wall seconds each team kept the lockstep game waiting (its chess clock)."""
        self._clock_spent_at: dict[Team, float] = {}
        self._overdue = 0
        self._round: _Round | None = None
        """The lockstep round being waited for (clock.py `_wait_round`)."""
        self._round_deadline = 0.0
        self._round_timer: asyncio.TimerHandle | None = None
        self._lockstep: _Lockstep | None = None
        """Where the lockstep game stands (clock.py `_advance`), while it runs."""
        self._reading = False
        """A connection's lines are being handled (connection.py `_handle`)."""
        self._teams_complete = False
        """Every team had an open client and no connection awaited its hello at
        the last `_flush` (clock.py `_may_join`)."""
        self._followers = 0
        """Controllers that said hello following the game (`_tell_controllers`)."""
        self._state_told: tuple[int, str, int] | None = None

    @staticmethod
    def _team(name: str, robots: int) -> TeamSetup | None:
        return TeamSetup(name, robots=robots, agent_name=name, remote=True) if name else None

    # ------------------------------------------------------------------
    async def run(self, ready: asyncio.Event | None = None) -> dict[str, Any]:
        """Serve one game; return its report. `ready` is set once listening."""
        self._loop = asyncio.get_running_loop()
        self._team_buckets = {
            team: TokenBucket(
                self.settings.team_rate_limit, self.settings.team_rate_burst, self._loop.time()
            )
            for team in Team
        }
        accept_errors = AcceptErrors(self._loop)
        accept_errors.install()
        try:
            return await self._serve(ready)
        finally:
            accept_errors.uninstall()

    async def _serve(self, ready: asyncio.Event | None) -> dict[str, Any]:
        assert self._loop is not None
        read_buffer = memoryview(bytearray(READ_BYTES))
        server = await self._loop.create_server(
            lambda: Connection(self, read_buffer), self.settings.host, self.settings.port
        )
        self.port = server.sockets[0].getsockname()[1]
        log.info("refbox listening on %s:%d", self.settings.host, self.port)
        if ready is not None:
            ready.set()
        try:
            await self._wait_for_start()
            self._start_game()
            if self.settings.time_mode == "lockstep":
                await self._run_lockstep()
            else:
                await self._run_realtime()
            due = self._flush(wait=self.settings.time_mode == "lockstep")
            if due:
                await self._last_syncs(due)
            # Free descriptors before the report is built and written: under a flood
            # of silent connections the process may have none left.
            server.close()
            for client in [c for c in self.clients if not c.role and not c.closed]:
                client.abort()
            report = self._finish()
        finally:
            self._stop_round_timer()
            self._closing = True  # a connection accepted from now on is aborted at once
            server.close()
            for client in list(self.clients):
                await self._drain(client)
                if client.transport.get_write_buffer_size():
                    client.abort()  # it did not read its last messages in time
                else:
                    client.close()
            await asyncio.sleep(0)  # connections accepted last meet `_closing`
            open_connections = [c.lost for c in self._connections if not c.lost.done()]
            if open_connections:
                # Let each connection see its close (its socket is closed then).
                await asyncio.wait(open_connections, timeout=2.0)
            for connection in list(self._connections):
                connection.abort()  # still open (its client gone): no socket may outlive us
            if self._connections:
                await asyncio.sleep(0)
            await server.wait_closed()
        return report

    async def _wait_for_start(self) -> None:
        if self.settings.start == "auto" and not self._teams_ready():
            try:
                await asyncio.wait_for(self._started.wait(), self.settings.start_timeout)
            except TimeoutError:
                log.warning("start timeout: starting without %s", self._missing())
        elif self.settings.start == "manual":
            await self._started.wait()

    def _teams_ready(self) -> bool:
        return not self._missing()

    def _missing(self) -> list[str]:
        missing = []
        for team, setup in self.game.teams.items():
            clients = [c for c in self.clients if c.team is team and not c.closed]
            robots = {c.robot for c in clients if c.role == "robot"}
            expected = {r.name for r in self.game.robots.values() if r.team is team}
            central = any(c.role == "central" for c in clients)
            if not central and not (expected and robots >= expected):
                missing.append(f"{setup.name} ({team})")
        return missing

    def _start_game(self) -> None:
        self.game.start()
        for team, record in self.game.agents.items():
            if any(c.team is team and not c.closed for c in self.clients):
                record.status = AgentStatus.OK
            else:
                record.message = "no agent connected before the start"
        assert self._loop is not None
        self._t0 = self._loop.time()
        self._started_at = datetime.now(UTC).isoformat(timespec="seconds")

    def _finish(self) -> dict[str, Any]:
        for team, record in self.game.agents.items():
            team_clients = [c for c in self.clients if c.team is team]
            record.extra["skipped_steps"] = self._gone_skipped[team] + sum(
                c.skipped_steps for c in team_clients
            )
            record.extra["clients"] = self._hellos[team]
            if self.settings.time_mode == "lockstep":
                spent = self._clock_spent_at.get(team)
                budget = self.settings.wait_budget
                used = min(self._clock_used.get(team, 0.0), budget)
                record.extra["wait_budget"] = {
                    "budget": budget if math.isfinite(budget) else None,
                    "used": round(used, 3),
                    "spent_at": None if spent is None else round(spent, 3),
                }
        report = self.game.report()
        report["start-time"] = self._started_at
        report["end-time"] = datetime.now(UTC).isoformat(timespec="seconds")
        # The report schema allows no new top-level keys; rules.extra is free-form.
        report["rules"].setdefault("extra", {})["refbox"] = {
            "time_mode": self.settings.time_mode,
            "time_scale": self.settings.time_scale,
        }
        self.report = report
        for client in self.clients:
            if client.role == "controller":
                client.send(msg.notification(GAME_OVER, {"report": report}))
        return report

    # ------------------------------------------------------------------
    # Time
    # ------------------------------------------------------------------
    def _drop(self, client: Client) -> None:
        """Forget a closed connection, keeping what the report needs of it."""
        if client in self.clients:
            self.clients.remove(client)
            if client.team is not None:
                self._gone_skipped[client.team] += client.skipped_steps

    # ------------------------------------------------------------------
    # Messages out
    # ------------------------------------------------------------------
    def _tell_controllers(self) -> None:
        """Controllers (sim-ctrl watch, view --live) follow the public game: the
        game state once per game second or on change, every point entry, and
        what a spectator sees of the field (spectator.py; each its own feed)."""
        if not self._followers:
            return  # no controller ever followed this game (run-game does not)
        watchers = [c for c in self.clients if c.role == "controller" and c.follow and not c.closed]
        if not watchers:
            return
        for client in [c for c in self._spectators if c.closed]:
            del self._spectators[client]
        for client in watchers:
            feed = self._spectators.get(client)
            if feed is None:
                feed = self._spectators[client] = SpectatorFeed(points_missed=self._points_told)
            for message in feed.news(self.game):
                client.send(message)
        game = self.game
        entries = game.scoreboard.entries[self._points_told :]
        self._points_told += len(entries)
        state = (int(game.now), str(game.phase), len(game.scoreboard.entries))
        messages = [msg.notification(POINTS, e.to_report()) for e in entries]
        if state != self._state_told:
            self._state_told = state
            any_team = next(iter(game.teams))
            messages.append(
                msg.notification(msg.GAME_STATE, game.referee.info(any_team, msg.GAME_STATE))
            )
        encoded = [encode(message) for message in messages]
        for client in watchers:
            for data in encoded:
                client.send_encoded(data)

    async def _drain(self, client: Client) -> None:
        if client.closed:
            return
        client.flush()
        if not client.transport.get_write_buffer_size():
            # All written: no drain, but still let the loop run once, so that what
            # the client sent meanwhile is read before a close (closing with unread
            # input resets the connection).
            await asyncio.sleep(0)
            return
        connection = self._connection_of.get(client)
        if connection is not None:
            await connection.drain(1.0)

    # ------------------------------------------------------------------
    # Messages in (connection.py reads the lines and hands them here)
    # ------------------------------------------------------------------
    def _accepted(self, connection: Connection, transport: asyncio.Transport) -> Client:
        """A new connection: its Client, counted among the clients, with a hello timer."""
        address = transport.get_extra_info("peername")
        peer = str(address)
        source = str(address[0]) if isinstance(address, tuple) and address else peer
        assert self._loop is not None
        now = self._loop.time()
        bucket = TokenBucket(self.settings.rate_limit, self.settings.rate_burst, now)
        client = Client(transport, peer, bucket, source=source)
        client.accepted_at = now
        self.clients.append(client)
        self._connections.add(connection)
        self._connection_of[client] = connection
        connection.lost.add_done_callback(lambda _: self._connections.discard(connection))
        if self._pending_check is None:
            self._pending_check = self._loop.call_later(PENDING_GRACE, self._check_pending)
        client.hello_timer = self._loop.call_later(
            self.settings.hello_timeout, self._hello_overdue, client
        )
        return client

    def _back(self, client: Client) -> None:
        """An unresponsive client sent something: it is waited for again."""
        client.unresponsive = False
        log.info("%s (%s) is back", client.peer, client.team)

    def _now(self) -> float:
        assert self._loop is not None
        return self._loop.time()

    def _gone(self, client: Client) -> None:
        """The connection ended (once per connection)."""
        self._connection_of.pop(client, None)
        self._client_gone(client)
        if not client.deferred:
            # Requests it sent before closing are still applied with the step
            # (`_apply_deferred` drops it then).
            self._drop(client)

    def _receive_safely(self, client: Client, item: bytes | WireError) -> None:
        """Handle one line; whatever goes wrong is this line's error, not the game's."""
        try:
            if isinstance(item, WireError):
                self._refuse(client, None, item.code, item.message)
            else:
                self._receive(client, item)
        except Exception:
            key = "receive"
            if key not in self._failures_logged:
                self._failures_logged.add(key)
                log.exception("internal error handling a message from %s", client.peer)
            else:
                log.warning("internal error handling a message from %s again", client.peer)
            self._refuse(client, None, msg.INTERNAL_ERROR, "internal error; the game goes on")

    def _refuse(self, client: Client, request_id: Any, code: int, text: str) -> None:
        """Answer with an error; a team client's refusals count in its report."""
        client.send(msg.error(request_id, code, text))
        if client.team is not None:
            self.game.rejected(client.team, "", code, text)

    def _receive(self, client: Client, line: bytes) -> None:
        try:
            message = decode(line)
        except WireError as error:
            self._refuse(client, error.request_id, error.code, error.message)
            return
        request_id = message.get("id")
        method = message.get("method")
        if not isinstance(method, str):
            if "result" in message or "error" in message:
                return  # a response from the client: nothing asked it
            self._refuse(client, request_id, msg.INVALID_REQUEST, "a request needs a method")
            return
        # A sync while the refbox waits for one is free: it is how lockstep moves on,
        # and charging it let a team's own requests stall its game (each refused sync
        # a skipped step). It opens no flood: a valid one ends the wait (the next pays),
        # and a bad one costs the refbox no more than refusing it here would.
        answers_step = method == msg.SYNC and client.awaiting_sync
        if not answers_step and not self._take_token(client):
            self._refuse(client, request_id, msg.RATE_LIMITED, "rate limit exceeded; slow down")
            return
        if method == HELLO:
            self._hello(client, request_id, message.get("params"))
        elif not client.role:
            client.send(msg.error(request_id, msg.INVALID_REQUEST, "send hello first"))
        elif client.role == "controller":
            self._controller_request(client, request_id, method)
        else:
            self._team_request(client, message)

    def _status(self) -> dict[str, Any]:
        game = self.game
        return {
            "phase": str(game.phase),
            "game_time": round(game.now, 3),
            "teams": {str(t): s.name for t, s in game.teams.items()},
            "connected": sorted(
                f"{c.team}:{c.role}{':' + c.robot if c.robot else ''}"
                for c in self.clients
                if c.team is not None and not c.closed
            ),
            "missing": self._missing(),
            "port": self.port,
        }

    def _controller_request(self, client: Client, request_id: Any, method: str) -> None:
        if method == "status":
            client.send(msg.result(request_id, self._status()))
        elif method == "start_game":
            self._started.set()
            client.send(msg.result(request_id, {"starting": True}))
        else:
            client.send(
                msg.error(request_id, msg.METHOD_NOT_FOUND, f"unknown controller method {method!r}")
            )

    def _team_request(self, client: Client, message: dict[str, Any]) -> None:
        assert client.team is not None
        method = message["method"]
        request_id = message.get("id")
        if method == msg.SYNC:
            self._sync(client, request_id, message.get("params"))
            return
        if method == msg.SEND_TEAM_MESSAGE:
            self._team_message(client, message)
            return
        params = message.get("params")
        if (
            client.role == "robot"
            and method in ROBOT_SCOPED
            and isinstance(params, dict)
            and params.get("robot") != client.robot
        ):
            self._refuse(
                client, request_id, msg.FORBIDDEN, f"this connection drives {client.robot} only"
            )
            return
        in_play = self.game.phase is GamePhase.PRODUCTION
        if self.settings.time_mode == "lockstep" and in_play and method in CHANGES_THE_GAME:
            client.deferred.append(message)
            return
        if self.settings.time_mode == "realtime" and in_play:
            self._advance_realtime()
        response = self._handle_safely(client.team, message)
        if response is not None:
            client.send(response)
        if self.settings.time_mode == "realtime":
            self._flush(wait=False)
            self._wake.set()

    def _team_message(self, client: Client, message: dict[str, Any]) -> None:
        """The team channel (team_channel.py): checked now, delivered with the step."""
        try:
            self.team_channel.check(id(client), message.get("params"), self.game.now)
        except TeamChannelError as error:
            client.send(msg.error(message.get("id"), error.code, error.message))
            return
        if self.settings.time_mode == "lockstep" and self.game.phase is GamePhase.PRODUCTION:
            client.deferred.append(message)
            return
        self._deliver_team_message(client, message)
        if self.settings.time_mode == "realtime":
            self._flush(wait=False)

    def _deliver_team_message(self, client: Client, message: dict[str, Any]) -> None:
        """To the team's news: its other clients hear it with their next step."""
        assert client.team is not None
        self.game.send(client.team, TeamChannel.note(client.robot or "central", message["params"]))
        mates = [
            c for c in self.clients if c.team is client.team and c is not client and not c.closed
        ]
        if message.get("id") is not None:
            client.send(msg.result(message["id"], {"delivered": len(mates)}))

    def _sync(self, client: Client, request_id: Any, params: Any) -> None:
        until = params.get("until") if isinstance(params, dict) else None
        if until is not None and not is_number(until):
            self._refuse(client, request_id, msg.INVALID_PARAMS, "until must be a game time")
            return
        sleep = params.get("sleep_until") if isinstance(params, dict) else None
        if sleep is not None and sleep != "news" and not is_number(sleep):
            text = 'sleep_until must be a game time or "news"'
            client.send(msg.error(request_id, msg.INVALID_PARAMS, text))
            return
        if isinstance(params, dict):
            said = (params.get("not_news"), params.get("news_machines"))
        else:
            said = (None, None)
        if said == client.sleep_said:  # agents say the same at most steps: parsed already
            not_news, machines = client.inbox.not_news, client.inbox.news_machines
        else:
            try:
                not_news = parse_not_news(said[0])
                machines = parse_news_machines(
                    said[1], machine_names(client.team) if client.team is not None else ()
                )
            except ValueError as error:
                client.send(msg.error(request_id, msg.INVALID_PARAMS, str(error)))
                return
            client.sleep_said = said
        client.sync_until = float(until) if until is not None else -1.0
        client.inbox.ask(math.inf if sleep == "news" else float(sleep or 0.0), not_news, machines)
        client.missed = 0
        client.awaiting_sync = False
        assert self._loop is not None
        client.synced_at = self._loop.time()
        client.settle()
        if request_id is not None:
            client.send(msg.result(request_id, {"game_time": round(self.game.now, 3)}))

    def _handle_safely(self, team: Team, request: dict[str, Any]) -> dict[str, Any] | None:
        """`Game.handle_request`, with anything it raises turned into this request's
        INTERNAL_ERROR (the referee catches its own failures; this is the last guard)."""
        try:
            return self.game.handle_request(team, request)
        except Exception:
            if "handle" not in self._failures_logged:
                self._failures_logged.add("handle")
                log.exception("internal error applying a request of %s", team)
            else:
                log.warning("internal error applying a request of %s again", team)
            request_id = request.get("id")
            if request_id is None:
                return None
            return msg.error(request_id, msg.INTERNAL_ERROR, "internal error; the game goes on")

    def _client_gone(self, client: Client) -> None:
        team = client.team
        if team is None or self.game.phase is not GamePhase.PRODUCTION:
            return
        if any(c.team is team and not c.closed for c in self.clients):
            self._check_timeout(team)  # those left may all be unresponsive
            return
        record = self.game.agents.get(team)
        if record is not None and record.status is AgentStatus.OK:
            record.status = AgentStatus.DISCONNECTED
            record.message = f"disconnected at {self.game.now:.1f} s"
            self.game.log_event(
                "agent_status", team=str(team), status=str(record.status), message=record.message
            )
