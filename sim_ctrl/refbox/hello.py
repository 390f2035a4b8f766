"""Saying hello to the refbox: who may join a game, and for how long one may wait.

`_hello` checks a connection's hello (a controller needs the controller key;
a team client its team's name and crypto key, a robot client one of its
team's robots), refuses a team's connection beyond `max_team_connections`,
and greets a client that joins mid-game with everything its team knows.
Failed hellos are throttled per source address (`guard.HelloThrottle`).
Connections that say no hello within `hello_timeout` are closed
(`_hello_overdue`), and at most `max_pending_connections` may wait for their
hello (`_check_pending` closes the oldest). `_take_token` applies the rate
limits per connection and per team. A mixin of
`sim_ctrl.refbox.server.RefboxServer`, which holds the state it uses.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
from typing import TYPE_CHECKING, Any

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.vocabulary import AgentStatus, GamePhase, Team
from sim_ctrl.refbox.client import Client
from sim_ctrl.refbox.guard import HelloThrottle, TokenBucket

if TYPE_CHECKING:
    from sim_ctrl.refbox.settings import RefboxSettings
    from sim_ctrl.sim.game import Game

log = logging.getLogger(__name__)

PENDING_GRACE = 0.1
"""Wall seconds a new connection may wait for hello before it can be closed to make
room for newer ones (see `Hello._check_pending`)."""


class Hello:
    """Admission of connections (mixed into RefboxServer)."""

    if TYPE_CHECKING:
        settings: RefboxSettings
        game: Game
        clients: list[Client]
        keys: dict[Team, str]
        control_key: str
        hello_throttle: HelloThrottle
        evicted_connections: int
        _loop: asyncio.AbstractEventLoop | None
        _team_buckets: dict[Team, TokenBucket]
        _pending_check: asyncio.TimerHandle | None
        _overdue: int
        _hellos: dict[Team, int]
        _started: asyncio.Event
        _followers: int

        def _status(self) -> dict[str, Any]: ...
        def _teams_ready(self) -> bool: ...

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
            self._followers += client.follow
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


def _same_key(given: Any, expected: str) -> bool:
    """Compare a key from a hello in constant time; anything but a string is wrong."""
    return isinstance(given, str) and hmac.compare_digest(given.encode(), expected.encode())


def _worth_logging(count: int) -> bool:
    """Log the first few of a repeated event, then every thousandth: a flood of
    connections must not flood the log."""
    return count <= 5 or count % 1000 == 0
