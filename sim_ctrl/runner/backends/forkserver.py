"""The runner's side of the local backend's fork server (`sim_ctrl.zygote`).

`shared()` gives this runner's one fork server, started on first use and
shared by every `LocalBackend` of the process; `ForkServer.spawn` asks it
for a child and returns a `ForkedChild`, which the backend holds as it holds
a `subprocess.Popen` (pid, args, poll, wait). `forkable(argv)` says whether
a command is one of sim_ctrl's own entry points (a console script of
`sim_ctrl.zygote.ENTRY_MODULES` run by this interpreter); the backend
exec's anything else, and anything the server refuses (an environment that
changes how an interpreter starts, one too large for its room).

The server is started from a thread of its own that lives as long as it
(it reads the server's messages), with the parent-death signal on it: when
the runner dies the server is SIGKILLed, and its children with it (each has
the signal on it too); when the runner's socket closes the server kills its
children's groups and exits. If it cannot start, `shared()` says so once in
the log and returns None: the backend starts processes with exec, as it does
when `SIM_CTRL_FORK_SERVER=0` turns it off (`fork_server_enabled`).

Called by `sim_ctrl.runner.backends.local`.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import itertools
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sim_ctrl import lifeline, zygote
from sim_ctrl.config import (
    ENV_FORK_SERVER,
    FORK_SERVER,
    FORK_SERVER_ARGV_ROOM_BYTES,
    FORK_SERVER_ENV_ROOM_BYTES,
    FORK_SERVER_REPLY_TIMEOUT_SECONDS,
    FORK_SERVER_START_TIMEOUT_SECONDS,
)
from sim_ctrl.runner import placement

log = logging.getLogger(__name__)

BOOTSTRAP = (
    "import sys; sys.path[0] = {bin!r}; from sim_ctrl.zygote import run, serve; run(*serve({fd}))"
)
"""The fork server's `python -c` program: sys.path[0] as a console script in the
interpreter's folder has it; in a child, `run` runs the script's code."""
OFF_VALUES = frozenset({"0", "false", "no", "off"})


def fork_server_enabled(environ: dict[str, str] | None = None) -> bool:
    """`FORK_SERVER`, unless `SIM_CTRL_FORK_SERVER` says 0/false/no/off (or 1/true/yes/on)."""
    value = (os.environ if environ is None else environ).get(ENV_FORK_SERVER, "").strip().lower()
    if not value:
        return FORK_SERVER
    return value not in OFF_VALUES


def forkable(argv: list[str]) -> bool:
    """Whether argv runs one of sim_ctrl's game entry points with this interpreter."""
    if not argv:
        return False
    try:
        stat = os.stat(argv[0])
    except OSError:
        return False
    return _script_module(argv[0], stat.st_mtime_ns, stat.st_size) is not None


@functools.lru_cache(maxsize=64)
def _script_module(path: str, _mtime: int, _size: int) -> str | None:
    return zygote.script_module(path)


class ForkServerError(Exception):
    """The fork server could not start or stopped answering."""


@dataclass(eq=False)
class ForkedChild:
    """A process the fork server forked: what the backend uses of a Popen."""

    server: ForkServer
    pid: int
    args: list[str]
    returncode: int | None = None
    """Its exit code once it ended; negative: the signal that killed it."""
    cpu: tuple[float, float] | None = None
    """(user, system) CPU seconds, once reaped (with those of its reaped children)."""
    _exited: threading.Event = field(default_factory=threading.Event)
    _reaped: threading.Event = field(default_factory=threading.Event)

    def poll(self) -> int | None:
        """The exit code, or None while it runs (does not reap it)."""
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for its end, then have the server reap it (its pid may then be reused).

        Raises:
            subprocess.TimeoutExpired: still running (or not reaped) after `timeout`.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        if not self._exited.wait(timeout):
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        if not self._reaped.is_set():
            self.server.ask_reap(self)
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not self._reaped.wait(left):
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        assert self.returncode is not None
        return self.returncode

    def ended(self, code: int) -> None:
        self.returncode = code
        self._exited.set()

    def reaped(self, cpu: tuple[float, float] | None) -> None:
        self.cpu = cpu
        self._reaped.set()


@dataclass
class _Request:
    args: list[str]
    done: threading.Event = field(default_factory=threading.Event)
    child: ForkedChild | None = None
    reason: str = ""


class ForkServer:
    """One fork server process and the thread that reads its messages.

    Args:
        env: the server's environment (the backend's base environment: a child
            whose start-up variables differ from it is refused).
        start_timeout: wall seconds the server may take to import and say ready.

    Raises:
        ForkServerError: it did not start.
    """

    def __init__(self, env: dict[str, str], start_timeout: float):
        self.process: subprocess.Popen[bytes] | None = None
        self.pid = 0
        self.alive = False
        self.started = time.monotonic()
        self._sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._send_lock = threading.Lock()
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._requests: dict[int, _Request] = {}
        self._children: dict[int, ForkedChild] = {}
        self._failure = ""
        ready = threading.Event()
        self._reader = threading.Thread(
            target=self._run, args=(theirs, env, ready), name="fork server", daemon=True
        )
        self._reader.start()
        if not ready.wait(start_timeout) or not self.alive:
            failure = self._failure or f"not ready after {start_timeout:g} s"
            self.close()
            raise ForkServerError(failure)

    # ---- the reader thread ---------------------------------------------------------
    def _run(self, theirs: socket.socket, env: dict[str, str], ready: threading.Event) -> None:
        bin_dir = str(Path(sys.executable).parent)
        code = BOOTSTRAP.format(bin=bin_dir, fd=theirs.fileno())
        room = {zygote.ROOM_ENV: "x" * FORK_SERVER_ENV_ROOM_BYTES}
        try:
            # Started from this thread, which lives as long as the server: the
            # parent-death signal fires when the runner dies, not when a worker ends.
            self.process = subprocess.Popen(
                [sys.executable, "-c", code, " " * FORK_SERVER_ARGV_ROOM_BYTES],
                env={**env, **room},
                cwd="/",
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                pass_fds=[theirs.fileno()],
                start_new_session=True,
                preexec_fn=lifeline.parent_death_hook(),
            )
        except OSError as error:
            self._failure = f"cannot start {sys.executable}: {error}"
            ready.set()
            return
        finally:
            theirs.close()
        try:
            self._read(ready)
        except Exception:
            log.exception("fork server %d: reading its messages failed", self.pid)
        finally:
            self._gone()
            ready.set()

    def _read(self, ready: threading.Event) -> None:
        while True:
            data = self._sock.recv(zygote.MAX_MESSAGE)
            if not data:
                return
            message: dict[str, Any] = json.loads(data)
            op = message.get("op")
            if op == "ready":
                self.pid = int(message["pid"])
                self.alive = True
                ready.set()
            elif op in ("spawned", "refused"):
                with self._lock:
                    request = self._requests.pop(int(message.get("id") or 0), None)
                    if request is not None and op == "spawned":
                        pid = int(message["pid"])
                        request.child = ForkedChild(self, pid, request.args)
                        self._children[pid] = request.child
                if request is not None:
                    request.reason = str(message.get("reason", ""))
                    request.done.set()
            elif op == "exited":
                with self._lock:
                    child = self._children.get(int(message["pid"]))
                if child is not None:
                    child.ended(int(message["code"]))
            elif op == "reaped":
                with self._lock:
                    child = self._children.pop(int(message["pid"]), None)
                if child is not None:
                    child.reaped((float(message["user"]), float(message["sys"])))

    def _gone(self) -> None:
        """The server ended, or this runner closed it or could not read it: it hears
        nothing more. With the socket closed a live server kills its children and
        exits; a dead one's children died with it (their parent-death signal)."""
        was_alive, self.alive = self.alive, False
        with contextlib.suppress(OSError):
            self._sock.close()
        if self.process is not None:
            try:
                self.process.wait(timeout=FORK_SERVER_REPLY_TIMEOUT_SECONDS)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        with self._lock:
            requests, self._requests = list(self._requests.values()), {}
            children, self._children = list(self._children.values()), {}
        for request in requests:
            request.reason = "the fork server is gone"
            request.done.set()
        for child in children:
            if child.returncode is None:
                child.ended(-signal.SIGKILL)
            child.reaped(None)
        code = None if self.process is None else self.process.returncode
        if not was_alive and not self._failure:
            self._failure = f"it exited with code {code} before it was ready"
        if was_alive and not _closing:
            log.warning(
                "the fork server (pid %s) is gone (exit code %s); %d process(es) of it ended",
                self.pid,
                code,
                len(children),
            )

    # ---- requests ----------------------------------------------------------------
    def spawn(
        self,
        argv: list[str],
        env: dict[str, str],
        cwd: Path,
        log_fd: int,
        cpus: placement.Placement | None = None,
    ) -> ForkedChild:
        """Fork a child running argv with env in cwd, stdout and stderr on log_fd, on
        the CPUs of `cpus` (None: those of the fork server) before it runs any code.

        Raises:
            ForkServerError: the server refused it (the reason says why; exec it
                instead) or is gone.
        """
        request = _Request(list(argv))
        with self._lock:
            if not self.alive:
                raise ForkServerError("the fork server is gone")
            ident = next(self._ids)
            self._requests[ident] = request
        request_doc: dict[str, Any] = {"op": "spawn", "id": ident, "argv": argv, "env": env}
        request_doc["cwd"] = str(cwd)
        if cpus is not None:
            request_doc["cpus"] = sorted(cpus.cpus)
        message = zygote.encode(request_doc)
        try:
            with self._send_lock:
                socket.send_fds(self._sock, [message], [log_fd])
        except OSError as error:
            with self._lock:
                self._requests.pop(ident, None)
            raise ForkServerError(f"cannot reach the fork server: {error}") from error
        if not request.done.wait(FORK_SERVER_REPLY_TIMEOUT_SECONDS):
            # A server that does not answer may still fork: stop it and its children.
            self.close()
            raise ForkServerError(
                f"no answer within {FORK_SERVER_REPLY_TIMEOUT_SECONDS:g} s; stopped it"
            )
        if request.child is None:
            raise ForkServerError(request.reason or "refused")
        return request.child

    def ask_reap(self, child: ForkedChild) -> None:
        try:
            with self._send_lock:
                self._sock.send(zygote.encode({"op": "reap", "pid": child.pid}))
        except OSError:
            child.reaped(None)  # the server is gone: init reaps it

    def cpu_seconds(self) -> float:
        """The server's own CPU seconds so far (imports and forks; /proc, 10 ms ticks)."""
        try:
            fields = Path(f"/proc/{self.pid}/stat").read_text().rpartition(")")[2].split()
        except OSError:
            return 0.0
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def close(self) -> None:
        """Stop the server (it kills the children it still has) and wait for it."""
        with contextlib.suppress(OSError):
            self._sock.shutdown(socket.SHUT_RDWR)
        if threading.current_thread() is not self._reader:
            self._reader.join(FORK_SERVER_REPLY_TIMEOUT_SECONDS)
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()


# ---- the runner's one fork server ---------------------------------------------------
_shared_lock = threading.Lock()
_shared: ForkServer | None = None
_shared_pid = 0
_failed_pid = 0
_closing = False


def shared(env: dict[str, str]) -> ForkServer | None:
    """This process's fork server, started on first use; None if it cannot start
    (said once in the log: processes then start with exec)."""
    global _shared, _shared_pid, _failed_pid
    with _shared_lock:
        pid = os.getpid()
        if _shared is not None and _shared_pid == pid and _shared.alive:
            return _shared
        if _failed_pid == pid or _closing:
            return None
        started = time.monotonic()
        try:
            server = ForkServer(env, FORK_SERVER_START_TIMEOUT_SECONDS)
        except ForkServerError as error:
            _failed_pid = pid
            log.warning(
                "the fork server could not start (%s): game processes start with exec", error
            )
            return None
        log.info(
            "fork server pid %d ready in %.2f s: sim_ctrl's game processes are forked from it",
            server.pid,
            time.monotonic() - started,
        )
        _shared, _shared_pid = server, pid
        return server


@atexit.register
def close_shared() -> None:
    """Stop this process's fork server (at exit; tests call it to start afresh: the
    next `shared()` tries again, also after a server that could not start)."""
    global _shared, _closing, _failed_pid
    with _shared_lock:
        server, _shared = _shared, None
        _failed_pid = 0
        if server is not None and _shared_pid == os.getpid():
            _closing = True
            try:
                server.close()
            finally:
                _closing = False
