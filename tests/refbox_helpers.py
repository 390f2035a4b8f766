"""Harness for tests that talk to a refbox: an in-process server in its own
thread, line clients with timeouts, and `wait_until`.

`running_refbox(...)` starts a `RefboxServer` on 127.0.0.1, port 0, in a
thread with its own asyncio loop and yields a `RefboxThread`; the test talks
to it over real sockets with `LineClient` (a reader thread collects every
message; with `autosync` it answers each `step` with `sync`, as an agent
does) or with the SDK (`AgentThread` runs `run_agent`). Everything a test
waits for is bounded by `WAIT` wall seconds (a whole game: a stall of its
clock that long, see `RefboxThread.join`), and leaving the `with` block
closes the clients and stops the server, so a failing test cannot hang the
suite.

A test refbox waits for what the test does, not for a wall-clock window: the
game starts when every team said hello (`start_timeout` is WAIT), and a
lockstep step waits for each client's sync (`step_timeout` is WAIT), so a test
that holds the game at a client's step holds it however loaded the machine
is. A test of the timeouts themselves sets them. Used by the refbox, integrity,
sleep, golden, spectator, viewer, run-game and team-channel tests, and for
`wait_until` by the process tests (lifeline, fork server).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

from sim_ctrl.agents import make_agent
from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.client import RunSummary, run_agent
from sim_ctrl.protocol.wire import WireError, decode, encode
from sim_ctrl.refbox.server import RefboxServer
from sim_ctrl.refbox.settings import RefboxSettings

HOST = "127.0.0.1"
WAIT = 20.0
"""Wall seconds any single wait in a test may take before it fails."""
CRAWL = 10
"""A game that keeps moving may take this many times its join timeout in all
(`RefboxThread.join`): bounds a game that crawls, not one on a loaded machine."""
CYAN = {"team": "A", "color": "CYAN", "key": "ka"}
MAGENTA = {"team": "B", "color": "MAGENTA", "key": "kb"}
CONTROL_KEY = "kc"
"""The controller key of test refboxes (make_settings)."""
CONTROLLER = {"role": "controller", "key": CONTROL_KEY}
SHORT_GAME = {"production_time": 60.0, "overtime": 10.0}
"""Rules for tests that need only a little of a game (game seconds)."""
BASE_RULES = {"prepare_loss_probability": 0.0}

Message = dict[str, Any]


def make_settings(**overrides: Any) -> RefboxSettings:
    """Test settings: teams A (key ka) and B (key kb), controller key kc, port 0,
    start and step timeouts of WAIT (the module docstring says why).

    `rules` is merged over BASE_RULES (no lost prepares unless asked).
    """
    rules = {**BASE_RULES, **overrides.pop("rules", {})}
    values: dict[str, Any] = {
        "team_cyan": "A",
        "key_cyan": "ka",
        "team_magenta": "B",
        "key_magenta": "kb",
        "control_key": CONTROL_KEY,
        "host": HOST,
        "port": 0,
        "seed": 3,
        "step_timeout": WAIT,
        "start_timeout": WAIT,
        "rules": rules,
    }
    values.update(overrides)
    return RefboxSettings(**values)


def free_port() -> int:
    """A port nobody listens on right now (bind to 0, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((HOST, 0))
        port: int = probe.getsockname()[1]
    return port


def wait_until(predicate: Callable[[], Any], timeout: float = WAIT, what: str = "") -> Any:
    """Poll `predicate` until it returns something truthy; fail after `timeout`."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what or predicate}")
        time.sleep(0.005)


class RefboxThread:
    """A RefboxServer running in a background thread with its own event loop."""

    def __init__(self, settings: RefboxSettings):
        self.settings = settings
        self.server = RefboxServer(settings)
        self.report: dict[str, Any] | None = None
        self.error: BaseException | None = None
        self.clients: list[LineClient] = []
        self.agents: list[AgentThread] = []
        self.sockets: list[socket.socket] = []
        self.started_at = 0.0
        self.finished_at = 0.0
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Future[dict[str, Any]] | None = None
        self._thread = threading.Thread(target=self._main, name="refbox", daemon=True)

    @property
    def port(self) -> int:
        return self.server.port

    def start(self) -> RefboxThread:
        self.started_at = time.monotonic()
        self._thread.start()
        if not self._ready.wait(WAIT):
            raise AssertionError("the refbox did not start listening")
        if self.error is not None:
            raise self.error
        return self

    def _main(self) -> None:
        async def serve() -> dict[str, Any]:
            self._loop = asyncio.get_running_loop()
            ready = asyncio.Event()
            self._task = asyncio.ensure_future(self.server.run(ready))
            waiter = asyncio.ensure_future(ready.wait())
            await asyncio.wait({self._task, waiter}, return_when=asyncio.FIRST_COMPLETED)
            waiter.cancel()
            self._ready.set()
            return await self._task

        try:
            self.report = asyncio.run(serve())
        except BaseException as error:  # handed to the test by join()
            self.error = error
        finally:
            self.finished_at = time.monotonic()
            self._ready.set()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def join(self, timeout: float = WAIT) -> dict[str, Any]:
        """Wait for the game to end; return the report.

        `timeout` bounds a stall, not the game: a whole game's wall time grows with
        the machine's load (each lockstep round is a round trip between threads),
        so the wait fails when the game clock has not moved for `timeout` wall
        seconds, or after CRAWL x `timeout` in all (a game that crawls).

        Raises:
            AssertionError: the game stalled or crawled (the server is stopped).
        """
        started = last_move = time.monotonic()
        seen: tuple[float, str] | None = None
        while True:
            self._thread.join(0.05)
            if not self._thread.is_alive():
                break
            now = time.monotonic()
            game = self.server.game
            position = (game.now, str(game.phase))
            if position != seen:
                seen, last_move = position, now
            elif now - last_move >= timeout:
                self.stop()
                raise AssertionError(
                    f"the refbox game stalled: its clock stood at {seen[0]:.1f} s ({seen[1]}) "
                    f"for {timeout} s"
                )
            if now - started >= CRAWL * timeout:
                self.stop()
                raise AssertionError(
                    f"the refbox game did not end within {CRAWL} x {timeout} s "
                    f"(at {position[0]:.1f} s, {position[1]})"
                )
        if self.error is not None:
            raise self.error
        assert self.report is not None
        return self.report

    @property
    def wall_time(self) -> float:
        """Wall seconds from start() to the end of run()."""
        return self.finished_at - self.started_at

    def stop(self) -> None:
        loop, task = self._loop, self._task
        if loop is not None and task is not None:
            with contextlib.suppress(RuntimeError):  # the loop is already closed
                loop.call_soon_threadsafe(task.cancel)
        self._thread.join(WAIT)

    # ---- clients owned by this refbox (closed when the test leaves) ---------
    def client(
        self, hello: dict[str, str] | None = None, *, autosync: bool = False, **extra: str
    ) -> LineClient:
        """Connect a LineClient; with `hello`, greet (and assert it was accepted)."""
        client = LineClient(self.port, autosync=autosync)
        self.clients.append(client)
        if hello is not None:
            client.hello(**hello, **extra)
        return client

    def raw_socket(self) -> socket.socket:
        sock = socket.create_connection((HOST, self.port), timeout=WAIT)
        self.sockets.append(sock)
        return sock

    def agent(self, name: str, identity: dict[str, str]) -> AgentThread:
        agent = AgentThread(name, self.port, identity)
        self.agents.append(agent)
        return agent.start()

    def close_all(self) -> None:
        for client in self.clients:
            client.close()
        for sock in self.sockets:
            sock.close()
        if self.running:
            self.stop()
        for agent in self.agents:
            agent.thread.join(WAIT)


@contextlib.contextmanager
def running_refbox(**overrides: Any) -> Iterator[RefboxThread]:
    """Start a refbox with `make_settings(**overrides)`; stop it and its clients after."""
    box = RefboxThread(make_settings(**overrides)).start()
    try:
        yield box
    finally:
        box.close_all()


class LineClient:
    """A test client over a real socket: one JSON line per message, with timeouts.

    A reader thread keeps every message received in `messages`; with
    `autosync` it answers each `step` with a `sync` notification at once.
    """

    def __init__(self, port: int, *, autosync: bool = False):
        self.sock = socket.create_connection((HOST, port), timeout=WAIT)
        self.sock.settimeout(None)
        self.autosync = autosync
        self.messages: list[Message] = []
        self.received_at: list[float] = []
        """Wall clock (time.monotonic) at which each of `messages` arrived."""
        self.closed_by_peer = False
        self._ids = itertools.count(1)
        self._steps_taken = 0
        self._send_lock = threading.Lock()
        self._changed = threading.Condition()
        self._hold_when: Callable[[Message], bool] | None = None
        self._held_by: Message | None = None
        self._closing = False
        self._reader = threading.Thread(target=self._read, name="line-client", daemon=True)
        self._reader.start()

    # ---- sending ---------------------------------------------------------------
    def send_raw(self, data: bytes) -> None:
        with self._send_lock:
            self.sock.sendall(data)

    def send(self, message: Message) -> None:
        self.send_raw(encode(message))

    def request(self, method: str, params: Any = None) -> str:
        """Send a request; return its id (see `response`)."""
        request_id = f"t{next(self._ids)}"
        self.send({"method": method, "params": {} if params is None else params, "id": request_id})
        return request_id

    def call(self, method: str, params: Any = None, timeout: float = WAIT) -> Message:
        """Send a request and return its whole response (result or error)."""
        return self.response(self.request(method, params), timeout)

    def result(self, method: str, params: Any = None) -> Any:
        """Call and assert success; return the result."""
        response = self.call(method, params)
        assert "error" not in response, f"{method} {params}: {response['error']}"
        return response["result"]

    def hello(self, **params: str) -> Any:
        return self.result("hello", params)

    def sync(self, until: float | None = None) -> None:
        self.send(msg.request(msg.SYNC, {} if until is None else {"until": until}))

    def start_autosync(self) -> None:
        """Answer every later step at once, and the one pending now."""
        self.autosync = True
        with contextlib.suppress(OSError):
            self.sync()

    def run_until(self, predicate: Callable[[Message], bool], start: int = 0) -> Message:
        """Let the game run (autosync) until a message from index `start` on satisfies
        `predicate`; return that message. The reader thread stops syncing the moment
        it arrives, so the game waits at the step after it however slow the test
        thread is to go on: a lockstep game runs as fast as its clients answer, and
        a test thread that turned autosync off itself could be a whole game late.
        `predicate` sees each message once, in order (it may keep state)."""
        with self._changed:
            for message in self.messages[start:]:
                if predicate(message):
                    return message
            self._hold_when = predicate
            self._held_by = None
            self.autosync = True
        with contextlib.suppress(OSError):
            self.sync()  # the step pending now
        with self._changed:
            self._changed.wait_for(lambda: self._held_by is not None or self.closed_by_peer, WAIT)
            found, self._hold_when = self._held_by, None
            if found is None:
                self.autosync = False
                raise AssertionError(
                    f"no such message within {WAIT} s (closed by peer: {self.closed_by_peer}); "
                    f"last: {self.messages[-3:]}"
                )
            return found

    # ---- receiving -------------------------------------------------------------
    def _read(self) -> None:
        buffer = b""
        try:
            while True:
                data = self.sock.recv(65536)
                if not data:
                    break
                buffer += data
                *lines, buffer = buffer.split(b"\n")
                for line in lines:
                    self._keep(line)
        except OSError:
            pass
        with self._changed:
            self.closed_by_peer = not self._closing
            self._changed.notify_all()

    def _keep(self, line: bytes) -> None:
        try:
            message = decode(line)
        except WireError as error:
            message = {"undecodable": line, "error": error.message}
        with self._changed:
            self.messages.append(message)
            self.received_at.append(time.monotonic())
            if self._hold_when is not None and self._held_by is None and self._hold_when(message):
                self._held_by = message
                self.autosync = False  # before the next step comes in (run_until)
            answer = self.autosync and message.get("method") == "step"
            self._changed.notify_all()
        if answer:
            with contextlib.suppress(OSError):
                self.sync()

    def wait_for(
        self, predicate: Callable[[Message], bool], timeout: float = WAIT, start: int = 0
    ) -> Message:
        """The first message from index `start` on that satisfies `predicate`."""
        deadline = time.monotonic() + timeout
        with self._changed:
            index = start
            while True:
                while index < len(self.messages):
                    if predicate(self.messages[index]):
                        return self.messages[index]
                    index += 1
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.closed_by_peer:
                    raise AssertionError(
                        f"no such message within {timeout} s "
                        f"(closed by peer: {self.closed_by_peer}); last: {self.messages[-3:]}"
                    )
                self._changed.wait(remaining)

    def response(self, request_id: Any, timeout: float = WAIT) -> Message:
        return self.wait_for(lambda m: m.get("id") == request_id and "method" not in m, timeout)

    def steps(self) -> list[float]:
        with self._changed:
            return [m["params"]["game_time"] for m in self.messages if m.get("method") == "step"]

    def next_step(self, timeout: float = WAIT) -> float:
        """Wait for the next step not yet taken; return its game time."""
        wanted = self._steps_taken + 1
        wait_until(lambda: len(self.steps()) >= wanted, timeout, "a step")
        self._steps_taken = wanted
        return self.steps()[wanted - 1]

    def play_step(self, *requests: tuple[str, Any]) -> list[Message]:
        """At the next step: send the requests, sync, return their responses.

        In lockstep, game-changing requests are answered only after the sync.
        """
        self.next_step()
        ids = [self.request(method, params) for method, params in requests]
        self.sync()
        return [self.response(request_id) for request_id in ids]

    def notifications(self, method: str) -> list[dict[str, Any]]:
        with self._changed:
            return [m["params"] for m in self.messages if m.get("method") == method]

    def timed(self, method: str) -> list[tuple[float, dict[str, Any]]]:
        """(wall arrival time, params) of each notification `method`."""
        with self._changed:
            return [
                (at, m["params"])
                for at, m in zip(self.received_at, self.messages, strict=True)
                if m.get("method") == method
            ]

    def errors(self) -> list[dict[str, Any]]:
        with self._changed:
            return [m["error"] for m in self.messages if isinstance(m.get("error"), dict)]

    def wait_closed(self, timeout: float = WAIT) -> bool:
        """True when the peer closed the connection within `timeout`."""
        with self._changed:
            self._changed.wait_for(lambda: self.closed_by_peer, timeout)
            return self.closed_by_peer

    def close(self) -> None:
        self._closing = True
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)
        self._reader.join(WAIT)
        self.sock.close()


class AgentThread:
    """A reference agent playing over TCP through the SDK's `run_agent`."""

    def __init__(self, name: str, port: int, identity: dict[str, str]):
        self.agent = make_agent(name)
        self.port = port
        self.identity = identity
        self.summary: RunSummary | None = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._main, name=f"agent-{name}", daemon=True)

    def start(self) -> AgentThread:
        self.thread.start()
        return self

    def _main(self) -> None:
        try:
            self.summary = run_agent(
                self.agent, HOST, self.port, connect_timeout=WAIT, **self.identity
            )
        except BaseException as error:  # handed to the test by join()
            self.error = error

    def join(self, timeout: float = WAIT) -> RunSummary:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "the agent did not finish"
        if self.error is not None:
            raise self.error
        assert self.summary is not None
        return self.summary
