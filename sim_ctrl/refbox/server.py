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
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import math
import secrets
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.messages import is_number
from sim_ctrl.protocol.vocabulary import AgentStatus, GamePhase, Team
from sim_ctrl.protocol.wire import LineBuffer, WireError, decode, encode
from sim_ctrl.refbox.guard import AcceptErrors, HelloThrottle, TokenBucket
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
STEP = "step"
GAME_OVER = "game_over"
POINTS = "points"
YIELD_SECONDS = 0.001
"""Wall seconds a lockstep game with every team connected runs on at most
without letting the event loop run (instants nobody is waited at: every
client asleep, unresponsive or gone)."""
LAST_SYNC_SECONDS = 0.5
"""Wall seconds the refbox waits at most for the answers to the game's last step."""
MAX_WRITE_BUFFER = 16 * 1024 * 1024
"""A client that lets this much output pile up unread is dropped (bytes)."""
READ_CHUNK = 64 * 1024
PENDING_GRACE = 0.1
"""Wall seconds a new connection may wait for hello before it can be closed to make
room for newer ones (see `RefboxServer._check_pending`)."""
CONTROL_KEY_BYTES = 16
"""Random bytes of a controller key the refbox draws itself (32 hex digits)."""
TEAM_METHODS = frozenset(msg.REQUESTS)
ROBOT_SCOPED = frozenset({msg.EXEC_SKILL, msg.CANCEL_SKILL, msg.SEND_BEACON})
CHANGES_THE_GAME = frozenset(
    {msg.PREPARE_MACHINE, msg.EXEC_SKILL, msg.CANCEL_SKILL, msg.SEND_BEACON}
)
"""Requests that lockstep applies at the end of a step, in team order, so that
the same seed and the same agents give the same game whatever the timing."""


def _end(done: asyncio.Future[None]) -> None:
    if not done.done():
        done.set_result(None)


@dataclass(eq=False)
class _Round:
    """The clients a lockstep round still waits for; `done` when none is left."""

    pending: set[Client]
    done: asyncio.Future[None]


@dataclass(eq=False)
class Client:
    writer: asyncio.StreamWriter
    peer: str
    bucket: TokenBucket
    source: str = ""
    """The peer's address without the port: what failed hellos are counted by."""
    role: str = ""
    team: Team | None = None
    robot: str = ""
    sync_until: float = -1.0
    sleep_until: float = 0.0
    """Game time before which the client asked to be left out of rounds that bring
    its team only the periodic game_state (sync's sleep_until; inf: "news")."""
    follow: bool = True
    """A controller that follows the game (game_state, points); run-game does not."""
    awaiting_sync: bool = False
    synced: asyncio.Event = field(default_factory=asyncio.Event)
    waited_in: _Round | None = None
    synced_at: float = 0.0
    """Event-loop time of the client's last sync (for its team's chess clock)."""
    """The lockstep round waiting for this client's sync, if any."""
    skipped_steps: int = 0
    missed: int = 0
    """Steps waited for in vain in a row (a sync resets it; other messages do not)."""
    missed_since: float = 0.0
    """Game time of the first of the `missed` steps."""
    unresponsive: bool = False
    """Not waited for in lockstep: `missed` reached max_skipped_steps and the
    client has sent nothing since."""
    deferred: list[dict[str, Any]] = field(default_factory=list)
    closed: bool = False
    hello_timer: asyncio.TimerHandle | None = None
    accepted_at: float = 0.0
    """Event-loop time of the accept."""
    outbox: list[bytes] = field(default_factory=list)
    """Encoded messages not yet written: everything sent while the refbox runs
    without waiting (a round's news and step, a batch of answers) goes out in
    one write when it next waits (`flush`, scheduled by the first `send`)."""

    def send(self, message: dict[str, Any]) -> None:
        if self.closed:
            return
        self.send_encoded(self.encode(message))

    def encode(self, message: dict[str, Any]) -> bytes:
        try:
            return encode(message)
        except (ValueError, TypeError, RecursionError) as error:
            # Only a bug can get here (ids and values are checked on the way in);
            # the client still gets an answer it can parse.
            log.error("cannot encode a message for %s: %s", self.peer, error)
            request_id = message.get("id") if msg.valid_id(message.get("id")) else None
            return encode(msg.error(request_id, msg.INTERNAL_ERROR, "internal error"))

    def send_encoded(self, data: bytes) -> None:
        if self.closed:
            return
        if not self.outbox:
            asyncio.get_running_loop().call_soon(self.flush)
        self.outbox.append(data)

    def write_now(self, data: list[bytes]) -> None:
        """Queue `data` after what is waiting and write it all now, in one write
        (a lockstep round's news and step: the refbox waits for the sync next)."""
        if self.closed:
            return
        self.outbox.extend(data)
        self.flush()

    def flush(self) -> None:
        if self.closed or not self.outbox:
            self.outbox.clear()
            return
        if self.writer.transport.get_write_buffer_size() > MAX_WRITE_BUFFER:
            log.warning("%s does not read its messages; dropping it", self.peer)
            self.abort()
            return
        data = b"".join(self.outbox)
        self.outbox.clear()
        self.writer.write(data)

    def close(self) -> None:
        if not self.closed:
            self.flush()
            self.closed = True
            self.settle()
            if self.hello_timer is not None:
                self.hello_timer.cancel()
            self.writer.close()

    def settle(self) -> None:
        """The client synced or is gone: its round need not wait for it."""
        self.synced.set()
        waited_in, self.waited_in = self.waited_in, None
        if waited_in is not None:
            waited_in.pending.discard(self)
            if not waited_in.pending:
                _end(waited_in.done)

    def abort(self) -> None:
        """Close now, discarding unsent output: a graceful close would wait for a
        client that does not read forever, and leak its socket."""
        self.outbox.clear()
        self.close()
        self.writer.transport.abort()


class RefboxServer:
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
        self._handlers: set[asyncio.Task[None]] = set()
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
        server = await asyncio.start_server(
            self._serve_client, self.settings.host, self.settings.port, limit=READ_CHUNK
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
            server.close()
            for client in list(self.clients):
                await self._drain(client)
                if client.writer.transport.get_write_buffer_size():
                    client.abort()  # it did not read its last messages in time
                else:
                    client.close()
            if self._handlers:
                # Let each handler see its connection close rather than be cancelled.
                await asyncio.wait(self._handlers, timeout=2.0)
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
    async def _run_lockstep(self) -> None:
        game = self.game
        assert self._loop is not None
        loop = self._loop
        yield_at = loop.time() + YIELD_SECONDS
        while game.phase is not GamePhase.POST_GAME:
            waited = False
            for _ in range(game.config.max_rounds_per_instant):
                due = self._flush(wait=True)
                if not due:
                    break
                waited = await self._await_syncs(due) or waited
                self._apply_deferred()
                game.engine.run_due()
            if waited:
                yield_at = loop.time() + YIELD_SECONDS
            elif loop.time() >= yield_at or self._may_join():
                # Nothing awaited, so nothing let the event loop run: let it accept
                # late connections and read what clients sent. Once every team is
                # there, not at each such instant: they are many (all agents asleep),
                # and a loop iteration is not free.
                await asyncio.sleep(0)
                yield_at = loop.time() + YIELD_SECONDS
            if not game.engine.run_instant():
                break

    def _may_join(self) -> bool:
        """Whether a team has no open client or a connection awaits its hello:
        then the game must not run ahead of the clients still coming."""
        present = set()
        for client in self.clients:
            if not client.closed:
                if not client.role:
                    return True
                present.add(client.team)
        return any(team not in present for team in self.game.teams)

    async def _await_syncs(self, due: list[Client]) -> bool:
        """Wait up to step_timeout for the due clients that are not unresponsive;
        count a skipped step for each due client that did not sync. Return
        whether anybody was waited for."""
        waiting = [
            c for c in due if not c.closed and not c.unresponsive and self._clock_left(c.team) > 0
        ]
        pending = {c for c in waiting if c.awaiting_sync}
        if pending:
            await self._wait_on_clocks(pending)
        elif waiting:
            await asyncio.sleep(0)  # all synced already: still let the loop run
        for client in due:
            if client.awaiting_sync and not client.closed:
                client.awaiting_sync = False
                client.skipped_steps += 1
                if client in waiting:
                    self._missed(client)
        return bool(waiting)

    async def _wait_round(self, pending: set[Client], seconds: float) -> None:
        """Wait until every client in `pending` synced (or closed), at most `seconds`.
        One future per round, not a task per client: rounds are many and short."""
        assert self._loop is not None
        round_ = _Round(pending, self._loop.create_future())
        for client in pending:
            client.waited_in = round_
        timer = self._loop.call_later(seconds, _end, round_.done)
        try:
            await round_.done
        finally:
            timer.cancel()
            for client in round_.pending:
                client.waited_in = None

    async def _last_syncs(self, due: list[Client]) -> None:
        """Give the clients a moment to answer the last step (the game is over,
        nothing is counted): a connection closed before its sync was read
        would be reset, and the client could lose the last messages."""
        pending = {c for c in due if c.awaiting_sync and not c.closed and not c.unresponsive}
        if pending:
            await self._wait_round(pending, min(self.settings.step_timeout, LAST_SYNC_SECONDS))
        for client in due:
            client.awaiting_sync = False

    def _clock_left(self, team: Team | None) -> float:
        """Wall seconds of waiting left on the team's chess clock (wait_budget)."""
        if team is None:
            return 0.0
        return self.settings.wait_budget - self._clock_used.get(team, 0.0)

    async def _wait_on_clocks(self, pending: set[Client]) -> None:
        """Wait for the pending clients, at most step_timeout and at most what is
        left on each team's chess clock; charge each team the time until its last
        client synced. A team whose clock runs out is not waited for again (it
        plays on at whatever speed it answers); the others are waited for the rest
        of the step timeout (with two teams, two rounds at most)."""
        assert self._loop is not None
        started = self._loop.time()
        while pending:
            teams = {c.team for c in pending}
            rest = self.settings.step_timeout - (self._loop.time() - started)
            limit = min([rest, *(self._clock_left(team) for team in teams)])
            if limit <= 0:
                return
            round_start = self._loop.time()
            await self._wait_round(set(pending), limit)
            now = self._loop.time()
            for team in teams:
                clients = [c for c in pending if c.team is team]
                if any(c.awaiting_sync and not c.closed for c in clients):
                    finished = now
                else:
                    finished = max((c.synced_at for c in clients), default=now)
                self._charge(team, max(0.0, min(finished, now) - round_start))
            pending = {
                c
                for c in pending
                if c.awaiting_sync and not c.closed and self._clock_left(c.team) > 0
            }

    def _charge(self, team: Team | None, seconds: float) -> None:
        if team is None:
            return
        self._clock_used[team] = self._clock_used.get(team, 0.0) + seconds
        if self._clock_left(team) <= 0 and team not in self._clock_spent_at:
            self._clock_spent_at[team] = self.game.now
            log.warning(
                "%s used up its waiting budget of %g s at game time %.1f: not waiting for it",
                team,
                self.settings.wait_budget,
                self.game.now,
            )
            self.game.log_event(
                "wait_budget_spent", team=str(team), budget=self.settings.wait_budget
            )

    def _missed(self, client: Client) -> None:
        """A step was waited for in vain: after max_skipped_steps in a row (a sync
        resets the count, other messages do not: a client back without syncing
        is given one step), stop waiting for the client."""
        if client.missed == 0:
            client.missed_since = self.game.now
        client.missed += 1
        if client.missed >= self.settings.max_skipped_steps and not client.unresponsive:
            client.unresponsive = True
            log.warning(
                "%s (%s) skipped %d steps in a row: not waiting for it until it sends again",
                client.peer,
                client.team,
                client.missed,
            )
            self._check_timeout(client.team)

    def _check_timeout(self, team: Team | None) -> None:
        """Record the team as TIMEOUT once all its open clients are unresponsive."""
        if team is None or self.game.phase is not GamePhase.PRODUCTION:
            return
        clients = [c for c in self.clients if c.team is team and not c.closed]
        if not clients or not all(c.unresponsive for c in clients):
            return
        record = self.game.agents.get(team)
        if record is not None and record.status is AgentStatus.OK:
            since = max(c.missed_since for c in clients)
            record.status = AgentStatus.TIMEOUT
            record.message = (
                f"unresponsive since {since:.1f} s: did not sync within the step timeout "
                f"{self.settings.max_skipped_steps}x in a row"
            )
            self.game.log_event(
                "agent_status", team=str(team), status=str(record.status), message=record.message
            )

    def _apply_deferred(self) -> None:
        """Apply the step's game-changing requests: cyan's, then magenta's."""
        for team in self.game.teams:
            for client in self.clients:
                if client.team is not team:
                    continue
                requests, client.deferred = client.deferred, []
                for request in requests:
                    if request.get("method") == msg.SEND_TEAM_MESSAGE:
                        self._deliver_team_message(client, request)
                        continue
                    response = self._handle_safely(team, request)
                    if response is not None:
                        client.send(response)
        if any(c.closed for c in self.clients):
            for client in [c for c in self.clients if c.closed]:
                self._drop(client)

    def _drop(self, client: Client) -> None:
        """Forget a closed connection, keeping what the report needs of it."""
        if client in self.clients:
            self.clients.remove(client)
            if client.team is not None:
                self._gone_skipped[client.team] += client.skipped_steps

    def _game_time_now(self) -> float:
        assert self._loop is not None
        return (self._loop.time() - self._t0) * self.settings.time_scale

    async def _run_realtime(self) -> None:
        game = self.game
        while game.phase is not GamePhase.POST_GAME:
            self._advance_realtime()
            if game.phase is GamePhase.POST_GAME:
                break
            next_time = game.engine.next_time()
            delay = 1.0 if next_time is None else (next_time - game.now) / self.settings.time_scale
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), max(delay, 0.0))

    def _advance_realtime(self) -> None:
        game = self.game
        target = self._game_time_now()
        while game.phase is not GamePhase.POST_GAME:
            next_time = game.engine.next_time()
            if next_time is None or next_time > target:
                break
            game.engine.run_instant()
            self._flush(wait=False)
        if game.phase is not GamePhase.POST_GAME:
            game.engine.run_until(target)

    # ------------------------------------------------------------------
    # Messages out
    # ------------------------------------------------------------------
    def _flush(self, wait: bool) -> list[Client]:
        """Send each team its news and a step; return the clients due to sync."""
        due = []
        now = self.game.now
        step = b""
        for team in self.game.teams:
            # Nothing while the team sleeps and only the game_state tick is new.
            messages = self.game.collect_messages(team, self._sleep_until(team))
            if not messages:
                continue
            step = step or encode(msg.notification(STEP, {"game_time": round(now, 3)}))
            encoded = [encode(message) for message in messages]
            encoded.append(step)
            # Encoded once for all, unless some client hears only part of it.
            mixed = any(m.get("method") == msg.TEAM_MESSAGE for m in messages)
            for client in self.clients:
                if client.team is not team or client.closed:
                    continue
                if client.role == "robot" or mixed:
                    data = [client.encode(m) for m in self._visible(client, messages)]
                    data.append(step)
                else:
                    data = encoded
                if wait and now >= client.sync_until:
                    client.awaiting_sync = True
                    client.synced.clear()
                    due.append(client)
                    client.write_now(data)  # the sync is awaited next: write at once
                else:
                    for line in data:
                        client.send_encoded(line)
        self._tell_controllers()
        return due

    def _sleep_until(self, team: Team) -> float:
        """Until when `team` sleeps through game_state ticks: the earliest
        sleep_until its open clients asked for with their last sync (0.0: awake),
        as `Game.step_agents` does with an in-process agent's `sleep_until`."""
        return min(
            (c.sleep_until for c in self.clients if c.team is team and not c.closed), default=0.0
        )

    def _tell_controllers(self) -> None:
        """Controllers (sim-ctrl watch, view --live) follow the public game: the
        game state once per game second or on change, every point entry, and
        what a spectator sees of the field (spectator.py; each its own feed)."""
        watchers = [c for c in self.clients if c.role == "controller" and c.follow and not c.closed]
        if not watchers:
            return
        for client in [c for c in self._spectators if c.closed]:
            del self._spectators[client]
        for client in watchers:
            feed = self._spectators.get(client)
            if feed is None:
                feed = self._spectators[client] = SpectatorFeed()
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

    @staticmethod
    def _visible(client: Client, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """A robot client hears the team's news but only its own robot's skills;
        nobody hears their own team messages."""
        me = client.robot or "central"
        return [
            m
            for m in messages
            if not (m.get("method") == msg.TEAM_MESSAGE and m["params"].get("from") == me)
            and (
                client.role != "robot"
                or m.get("method") != msg.SKILL_STATUS
                or m["params"].get("robot") == client.robot
            )
        ]

    @staticmethod
    async def _drain(client: Client) -> None:
        if client.closed:
            return
        client.flush()
        if not client.writer.transport.get_write_buffer_size():
            # All written: no drain (and no wait_for task), but still let the loop
            # run once, so that what the client sent meanwhile is read before a
            # close (closing with unread input resets the connection).
            await asyncio.sleep(0)
            return
        with contextlib.suppress(ConnectionError, TimeoutError):
            await asyncio.wait_for(client.writer.drain(), 1.0)

    # ------------------------------------------------------------------
    # Messages in
    # ------------------------------------------------------------------
    async def _serve_client(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._handlers.add(task)
            task.add_done_callback(self._handlers.discard)
        address = writer.get_extra_info("peername")
        peer = str(address)
        source = str(address[0]) if isinstance(address, tuple) and address else peer
        assert self._loop is not None
        bucket = TokenBucket(self.settings.rate_limit, self.settings.rate_burst, self._loop.time())
        client = Client(writer, peer, bucket, source=source)
        client.accepted_at = self._loop.time()
        self.clients.append(client)
        if self._pending_check is None:
            self._pending_check = self._loop.call_later(PENDING_GRACE, self._check_pending)
        client.hello_timer = self._loop.call_later(
            self.settings.hello_timeout, self._hello_overdue, client
        )
        lines = LineBuffer(self.settings.max_line_bytes)
        try:
            while not client.closed:
                data = await reader.read(READ_CHUNK)
                if not data:
                    break
                for item in lines.feed(data):
                    if client.unresponsive:  # any message: it is waited for again
                        client.unresponsive = False
                        log.info("%s (%s) is back", client.peer, client.team)
                    if not client.role:
                        delay = self.hello_throttle.delay(client.source, self._loop.time())
                        if delay:
                            await asyncio.sleep(delay)
                            if client.closed:
                                break
                    self._receive_safely(client, item)
                    if client.closed:
                        break
                # Answers go out now; the loop runs again at the next read anyway.
                client.flush()
                if not client.closed and client.writer.transport.get_write_buffer_size():
                    await self._drain(client)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            client.close()
            self._client_gone(client)
            if not client.deferred:
                # Requests it sent before closing are still applied with the step
                # (`_apply_deferred` drops it then).
                self._drop(client)

    def _check_pending(self) -> None:
        """Keep at most max_pending_connections waiting for hello, closing the
        oldest. Only connections older than PENDING_GRACE are closed: in a burst
        of accepted connections, an agent's hello is read a moment after its
        accept, and must not lose its place to the silent ones accepted with it."""
        self._pending_check = None
        assert self._loop is not None
        pending = [c for c in self.clients if not c.role and not c.closed]
        excess = len(pending) - self.settings.max_pending_connections
        if excess <= 0:
            return
        old_enough = self._loop.time() - PENDING_GRACE
        for oldest in [c for c in pending if c.accepted_at <= old_enough][:excess]:
            self.evicted_connections += 1
            if _worth_logging(self.evicted_connections):
                log.warning(
                    "%d connections wait for their hello: closing the oldest (%d so far)",
                    len(pending),
                    self.evicted_connections,
                )
            oldest.send(msg.error(None, msg.RATE_LIMITED, "too many connections waiting for hello"))
            oldest.abort()
            excess -= 1
        if excess > 0:
            self._pending_check = self._loop.call_later(PENDING_GRACE, self._check_pending)

    def _hello_overdue(self, client: Client) -> None:
        client.hello_timer = None
        if not client.role and not client.closed:
            self._overdue += 1
            if _worth_logging(self._overdue):
                log.info(
                    "%s said no hello within %g s: closing it (%d so far)",
                    client.peer,
                    self.settings.hello_timeout,
                    self._overdue,
                )
            client.send(
                msg.error(
                    None,
                    msg.INVALID_REQUEST,
                    f"no hello within {self.settings.hello_timeout:g} s; closing",
                )
            )
            client.close()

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
        if not self._take_token(client):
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

    def _take_token(self, client: Client) -> bool:
        """One token from the connection's bucket and, for a team client, the team's."""
        assert self._loop is not None
        now = self._loop.time()
        team_bucket = self._team_buckets.get(client.team) if client.team is not None else None
        if team_bucket is not None and not team_bucket.available(now):
            return False
        if not client.bucket.take(now):
            return False
        if team_bucket is not None:
            team_bucket.take(now)
        return True

    def _hello(self, client: Client, request_id: Any, params: Any) -> None:
        def refuse(code: int, text: str, close: bool = False) -> None:
            client.send(msg.error(request_id, code, text))
            if code == msg.FORBIDDEN:
                assert self._loop is not None
                self.hello_throttle.failed(client.source, self._loop.time())
            if close:
                client.close()

        if client.role:
            return refuse(msg.INVALID_REQUEST, "hello was already said on this connection")
        if not isinstance(params, dict):
            return refuse(msg.INVALID_PARAMS, "hello needs params {team, color, key, role}")
        role = params.get("role", "central")
        if role == "controller":
            if not _same_key(params.get("key"), self.control_key):
                return refuse(msg.FORBIDDEN, "wrong controller key", close=True)
            client.role = role
            self._said_hello(client)
            client.follow = params.get("follow", True) is not False
            client.send(msg.result(request_id, self._status()))
            return None
        if not isinstance(role, str) or role not in ("central", "robot"):
            return refuse(msg.INVALID_PARAMS, "role must be central, robot or controller")
        color = params.get("color")
        if color not in ("CYAN", "MAGENTA"):
            return refuse(msg.INVALID_PARAMS, "color must be CYAN or MAGENTA")
        team = Team(color)
        setup = self.game.teams.get(team)
        if setup is None:
            return refuse(msg.INVALID_PARAMS, f"no {team} team in this game", close=True)
        if params.get("team") != setup.name:
            return refuse(
                msg.FORBIDDEN,
                f"{team} is played by {setup.name!r}, not {msg.short_repr(params.get('team'))}",
                close=True,
            )
        if not _same_key(params.get("key"), self.keys[team]):
            return refuse(msg.FORBIDDEN, f"wrong crypto key for {setup.name}", close=True)
        limit = self.settings.max_team_connections
        if sum(1 for c in self.clients if c.team is team and not c.closed) >= limit:
            return refuse(
                msg.RATE_LIMITED,
                f"{setup.name} already has {limit} open connections (max_team_connections); "
                "close one first",
                close=True,
            )
        robot = ""
        if role == "robot":
            robot = params.get("robot", "")
            own = [r.name for r in self.game.robots.values() if r.team is team]
            if not isinstance(robot, str) or robot not in own:
                return refuse(msg.INVALID_PARAMS, f"robot must be one of {', '.join(own)}")
        client.role, client.team, client.robot = role, team, robot
        self._hellos[team] += 1
        self._said_hello(client)
        hello = self.game.referee.hello(team)
        hello.update(
            role=role,
            robot=robot,
            time_mode=self.settings.time_mode,
            time_scale=self.settings.time_scale,
            step_timeout=self.settings.step_timeout,
        )
        client.send(msg.result(request_id, hello))
        if self.game.phase is GamePhase.PRODUCTION:
            # Joining mid-game (a reconnect): everything the team knows, at once.
            for method in (
                msg.GAME_STATE,
                msg.MACHINE_INFO,
                msg.ORDER_INFO,
                msg.RING_INFO,
                msg.ROBOT_INFO,
            ):
                client.send(msg.notification(method, self.game.referee.info(team, method)))
        record = self.game.agents.get(team)
        if record is not None and record.status in (AgentStatus.MISSING, AgentStatus.DISCONNECTED):
            record.status, record.message = AgentStatus.OK, ""
        if self.settings.start == "auto" and self._teams_ready():
            self._started.set()
        return None

    @staticmethod
    def _said_hello(client: Client) -> None:
        if client.hello_timer is not None:
            client.hello_timer.cancel()
            client.hello_timer = None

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
        client.sync_until = float(until) if until is not None else -1.0
        client.sleep_until = math.inf if sleep == "news" else float(sleep or 0.0)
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


def _same_key(given: Any, expected: str) -> bool:
    """Compare a key from a hello in constant time; anything but a string is wrong."""
    return isinstance(given, str) and hmac.compare_digest(given.encode(), expected.encode())


def _worth_logging(count: int) -> bool:
    """Log the first few of a repeated event, then every thousandth: a flood of
    connections must not flood the log."""
    return count <= 5 or count % 1000 == 0
