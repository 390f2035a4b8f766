"""Live viewer: follow a running refbox game in the browser (sim-ctrl view --live).

`LiveRelay` connects to the refbox as a controller (like `sim-ctrl watch`)
and keeps what a following controller hears (docs/protocol.md): the game
state (clock, phase, score) once per game second, every point entry,
`game_setup` (navgraph, machines, robots) and `game_events` (the report's
event-log entries a spectator sees — machine states, drives, what robots
carry, deliveries — and each order when it is activated), then the full
report with `game_over`. `serve` runs a small HTTP server on a loopback
port: `/` is the viewer page in live mode, which polls `/updates?since=N`
twice a second, adds what came to its report and draws it with the
replay's renderer (machines by state, robots moving, orders, deliveries,
score) while the game runs; once the game is over it loads `/replay`, the
full replay of the final report.

Called by `sim_ctrl.cli.view`.
"""

from __future__ import annotations

import json
import logging
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, urlsplit

from sim_ctrl.protocol.client import Connection, ProtocolError
from sim_ctrl.viewer.replay import replay_html

log = logging.getLogger(__name__)

POLL_MILLISECONDS = 500
"""How often the live page asks for news (wall milliseconds)."""


def skeleton_report(teams: dict[str, str]) -> dict[str, Any]:
    """A report with no game yet: the live page's starting point."""
    return {
        "teams": [teams.get("CYAN", ""), teams.get("MAGENTA", "")],
        "seed": None,
        "game-time-end": 900.0,
        "navgraph": {"nodes": [], "edges": []},
        "machines": [],
        "robots": [],
        "orders": [],
        "deliveries": [],
        "points": [],
        "events": [],
    }


class LiveRelay:
    """What a controller connection to a refbox has heard so far (thread-safe)."""

    def __init__(self, host: str, port: int, key: str = "", *, start: bool = False) -> None:
        self.host, self.port, self.key, self.start = host, port, key, start
        self.updates: list[dict[str, Any]] = []
        self.report: dict[str, Any] | None = None
        self.teams: dict[str, str] = {}
        self.error = ""
        self.done = threading.Event()
        self._lock = threading.Lock()
        self._connection: Connection | None = None

    def connect(self, timeout: float) -> None:
        """Connect and say hello; raises OSError, ConnectionError or ProtocolError."""
        self._connection = Connection(self.host, self.port, timeout)
        status = self._connection.call("hello", {"role": "controller", "key": self.key})
        self.teams = dict(status.get("teams", {}))
        if self.start:
            self._connection.call("start_game")

    def run(self) -> None:
        """Receive until game_over or the connection ends (call `connect` first)."""
        assert self._connection is not None
        try:
            while True:
                message = self._connection.receive()
                if message is None:
                    self._finish(error="the refbox closed the connection before the game ended")
                    return
                method, params = message.get("method"), message.get("params", {})
                if method == "game_state":
                    self._add({"kind": "state", **params})
                elif method == "points":
                    self._add({"kind": "points", **params})
                elif method == "game_setup":
                    self._add({"kind": "setup", **params})
                elif method == "game_events":
                    self._add({"kind": "events", **params})
                elif method == "game_over":
                    with self._lock:
                        self.report = params.get("report")
                    self._finish()
                    return
        except (ConnectionError, ProtocolError, OSError) as error:
            self._finish(error=str(error))

    def close(self) -> None:
        if self._connection is not None:
            self._connection.close()

    def _add(self, update: dict[str, Any]) -> None:
        with self._lock:
            self.updates.append(update)

    def _finish(self, error: str = "") -> None:
        with self._lock:
            self.error = error
        self.done.set()

    def since(self, index: int) -> dict[str, Any]:
        with self._lock:
            return {
                "updates": self.updates[index:],
                "next": len(self.updates),
                "over": self.report is not None,
                "error": self.error,
                "teams": self.teams,
            }


def make_server(relay: LiveRelay, port: int, host: str = "127.0.0.1") -> ThreadingHTTPServer:
    """The HTTP server of the live page (not started; `serve_forever` it)."""

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            url = urlsplit(self.path)
            if url.path == "/":
                page = replay_html(skeleton_report(relay.teams), title="live game", mode="live")
                self._send(200, "text/html; charset=utf-8", page.encode())
            elif url.path == "/updates":
                since = int((parse_qs(url.query).get("since") or ["0"])[0] or 0)
                body = json.dumps(relay.since(max(0, since))).encode()
                self._send(200, "application/json", body)
            elif url.path == "/replay" and relay.report is not None:
                self._send(200, "text/html; charset=utf-8", replay_html(relay.report).encode())
            elif url.path == "/favicon.ico":
                self._send(204, "image/x-icon", b"")
            else:
                self._send(404, "text/plain", b"not found\n")

        def _send(self, code: int, kind: str, body: bytes) -> None:
            self.send_response(code)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: Any) -> None:
            log.debug("live viewer: " + format, *args)

    return ThreadingHTTPServer((host, port), Handler)
