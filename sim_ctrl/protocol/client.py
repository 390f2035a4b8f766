"""The client side of the refbox protocol, for Python agents.

`Connection` is a blocking line-protocol connection (`hello`, `call`,
`send`, `receive`; `receive(timeout=...)` waits at most that long and raises
`TimeoutError`, leaving the connection usable; `receive_all` returns every
message that has arrived, a round's news and step from one read).
`run_agent` plays one game with any `sim_ctrl.protocol.agent.Agent` over
the wire: it collects notifications and responses until the referee's
`step`, calls `agent.step`, sends the requests and answers `sync` (saying
how long the agent may sleep and what does not wake it meanwhile,
`Agent.sleep_until` and `Agent.not_news`) — exactly the calls the
simulator makes in process.
Imports nothing but the protocol package (and orjson, which its wire format
uses), so it can ship to teams.
"""

from __future__ import annotations

import itertools
import logging
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.agent import Agent
from sim_ctrl.protocol.wire import decode, decode_lines, encode

log = logging.getLogger(__name__)

STEP = "step"
RECEIVE_BYTES = 65536
"""Bytes asked of the socket per read."""


class ProtocolError(Exception):
    """The refbox answered a request with an error."""

    def __init__(self, code: int, message: str):
        super().__init__(f"{message} (code {code})")
        self.code = code
        self.message = message


class Connection:
    """A blocking connection to a refbox."""

    def __init__(
        self,
        host: str,
        port: int,
        connect_timeout: float = 30.0,
        on_wait: Callable[[OSError], None] | None = None,
    ):
        """Connect, retrying for `connect_timeout` wall seconds; `on_wait` is
        called once, with the error, when the first attempt fails (say that we wait)."""
        deadline = time.monotonic() + connect_timeout
        while True:
            try:
                self._socket = socket.create_connection((host, port), timeout=5.0)
                break
            except OSError as error:
                if time.monotonic() >= deadline:
                    raise
                if on_wait is not None:
                    on_wait(error)
                    on_wait = None
                time.sleep(0.1)
        self._socket.settimeout(None)
        self._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        # Received bytes not yet returned as lines; the first `_scanned` of
        # them hold no newline. Our own buffer, not socket.makefile: after a
        # timeout a makefile reader refuses to read on.
        self._buffer = bytearray()
        self._scanned = 0
        self._closed_by_peer = False
        self._ids = itertools.count(1)
        self.backlog: list[dict[str, Any]] = []

    def send(self, message: dict[str, Any]) -> None:
        self._socket.sendall(encode(message))

    def send_all(self, messages: list[dict[str, Any]]) -> None:
        """Send several messages with one write."""
        self._socket.sendall(b"".join(encode(message) for message in messages))

    def send_lines(self, data: bytes) -> None:
        """Send whole encoded lines (`encode`'s) with one write."""
        self._socket.sendall(data)

    def receive(self, timeout: float | None = None) -> dict[str, Any] | None:
        """The next message (a backlog first); None when the refbox closed.

        Args:
            timeout: wall seconds to wait at most (None: no limit; 0: only
                what has arrived already).

        Raises:
            TimeoutError: no whole message arrived within `timeout`. Nothing
                is lost: a message that arrived in part is completed by the
                next `receive`, and the connection stays usable.
        """
        if self.backlog:
            return self.backlog.pop(0)
        line = self._readline(timeout)
        if not line:
            return None
        return decode(line.rstrip(b"\r\n"))

    def receive_all(self) -> list[dict[str, Any]]:
        """Every whole message that has arrived, waiting for the first (the
        backlog first); [] when the refbox closed. One read and one pass over
        the bytes for a whole round of messages, as the refbox writes it.
        """
        if self.backlog:
            messages, self.backlog = self.backlog, []
            return messages
        while True:
            end = self._buffer.rfind(b"\n")
            if end >= 0:
                data = bytes(self._buffer[: end + 1])
                del self._buffer[: end + 1]
                self._scanned = 0
                return decode_lines(data)
            self._scanned = len(self._buffer)
            if self._closed_by_peer:
                line = bytes(self._buffer)
                self._buffer.clear()
                self._scanned = 0
                return [decode(line.rstrip(b"\r"))] if line else []
            chunk = self._socket.recv(RECEIVE_BYTES)
            if not chunk:
                self._closed_by_peer = True
            elif not self._buffer and chunk.endswith(b"\n"):
                return decode_lines(chunk)  # the usual round: whole lines in one read
            self._buffer += chunk

    def _readline(self, timeout: float | None = None) -> bytes:
        """The next line with its newline; at the end of the stream what is
        left (b"" when nothing).

        Raises:
            TimeoutError: no whole line within `timeout` seconds (the bytes
                received so far stay buffered).
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            end = self._buffer.find(b"\n", self._scanned)
            if end >= 0:
                line = bytes(self._buffer[: end + 1])
                del self._buffer[: end + 1]
                self._scanned = 0
                return line
            self._scanned = len(self._buffer)
            if self._closed_by_peer:
                line = bytes(self._buffer)
                self._buffer.clear()
                self._scanned = 0
                return line
            if deadline is None:
                chunk = self._socket.recv(RECEIVE_BYTES)
            else:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"no message from the refbox within {timeout:g} s")
                self._socket.settimeout(remaining)
                try:
                    chunk = self._socket.recv(RECEIVE_BYTES)
                except TimeoutError:
                    continue  # the deadline check above raises
                finally:
                    self._socket.settimeout(None)
            if not chunk:
                self._closed_by_peer = True
            self._buffer += chunk

    def call(self, method: str, params: dict[str, Any] | None = None) -> Any:
        """Send a request and wait for its answer; other messages wait in `backlog`.

        Raises:
            ProtocolError: the refbox answered with an error.
            ConnectionError: the refbox closed the connection first.
        """
        request_id = f"call-{next(self._ids)}"
        self.send(msg.request(method, params or {}, request_id))
        held: list[dict[str, Any]] = []
        try:
            while True:
                line = self._readline()
                if not line:
                    raise ConnectionError(f"refbox closed the connection during {method}")
                message = decode(line.rstrip(b"\r\n"))
                if message.get("id") == request_id and "method" not in message:
                    if "error" in message:
                        error = message["error"]
                        raise ProtocolError(error["code"], error["message"])
                    return message.get("result")
                held.append(message)
        finally:
            self.backlog.extend(held)

    def hello(
        self, team: str, color: str, key: str, role: str = "central", robot: str = ""
    ) -> dict[str, Any]:
        params: dict[str, Any] = {"team": team, "color": color, "key": key, "role": role}
        if robot:
            params["robot"] = robot
        result: dict[str, Any] = self.call("hello", params)
        return result

    def close(self) -> None:
        self._socket.close()


@dataclass
class RunSummary:
    steps: int = 0
    requests: int = 0
    errors: int = 0
    last_game_time: float = 0.0
    final_phase: str = ""


def sync_params(agent: Agent) -> dict[str, Any]:
    """The `sync` params that tell the refbox how long `agent` may sleep
    (`Agent.sleep_until`): `{"sleep_until": T}`, "news" for no time limit,
    and what does not wake it meanwhile (`Agent.not_news`): `"not_news": [...]`,
    `"news_machines": [...]` (`Agent.news_machines`)."""
    return _sync_params(*_asked(agent))


_Asked = tuple[float, tuple[str, ...], tuple[str, ...] | None]
"""An agent's answers after a step: sleep_until, then (only while it sleeps)
not_news and news_machines, sorted."""


def _asked(agent: Agent) -> _Asked:
    until = float(agent.sleep_until())
    if until <= 0.0:
        return (until, (), None)
    kinds = tuple(sorted(agent.not_news()))
    machines = agent.news_machines()
    return (until, kinds, None if machines is None else tuple(sorted(machines)))


def _sync_params(
    until: float, kinds: tuple[str, ...], machines: tuple[str, ...] | None
) -> dict[str, Any]:
    if until <= 0.0:
        return {}
    params: dict[str, Any] = {"sleep_until": "news" if math.isinf(until) else until}
    if kinds:
        params["not_news"] = list(kinds)
    if machines is not None:
        params["news_machines"] = list(machines)
    return params


class _SyncLine:
    """The encoded `sync` after a step (`sync_params`), encoded anew only when
    the agent's answers changed: most steps repeat the last ones ("news", the
    same kinds and machines)."""

    def __init__(self) -> None:
        self._asked: _Asked | None = None
        self._line = b""

    def __call__(self, agent: Agent) -> bytes:
        asked = _asked(agent)
        if asked != self._asked:
            self._line = encode(msg.request(msg.SYNC, _sync_params(*asked)))
            self._asked = asked
        return self._line


def run_agent(
    agent: Agent,
    host: str,
    port: int,
    *,
    team: str,
    color: str,
    key: str,
    role: str = "central",
    robot: str = "",
    connect_timeout: float = 30.0,
    on_wait: Callable[[OSError], None] | None = None,
) -> RunSummary:
    """Play one game with `agent` against the refbox at host:port.

    Returns when the refbox closes the connection (the game is over).

    Raises:
        ProtocolError: hello was refused (wrong team, colour or key).
        OSError: the refbox could not be reached within `connect_timeout`
            (`on_wait` is called when the first attempt fails).
    """
    connection = Connection(host, port, connect_timeout, on_wait)
    summary = RunSummary()
    try:
        agent.setup(connection.hello(team, color, key, role, robot))
        _play(agent, connection, summary)
    finally:
        connection.close()
    return summary


def _play(agent: Agent, connection: Connection, summary: RunSummary) -> None:
    """Step `agent` at each `step` of the refbox until the connection ends."""
    pending: list[dict[str, Any]] = []
    sync_line = _SyncLine()
    while True:
        try:
            messages = connection.receive_all()
        except ConnectionError:
            return
        if not messages:
            return
        for message in messages:
            method = message.get("method")
            if method == STEP:
                summary.steps += 1
                now = float(message["params"]["game_time"])
                summary.last_game_time = now
                requests = agent.step(now, pending)
                pending = []
                line = sync_line(agent)
                try:
                    # The step's requests and its sync in one write (one system call).
                    connection.send_lines(
                        b"".join([*map(encode, requests), line]) if requests else line
                    )
                except OSError:
                    return
                summary.requests += len(requests)
                continue
            if method == msg.GAME_STATE:
                summary.final_phase = message["params"]["phase"]
            if "error" in message:
                summary.errors += 1
            pending.append(message)
