"""The fork server ("zygote") process of the local backend: game processes as forks.

A tournament game starts four or more Python processes (rcll-refbox,
run-game, an rcll-agent per team or robot), and each spends 50–110 ms of CPU
importing sim_ctrl before it plays. This process imports the game's entry
points once, then forks a child per game process on request. The child turns
itself into what exec would have started: it runs the console script's own
code as `__main__` with the request's argv, environment and working
directory, stdout and stderr on the log file the runner opened, stdin on
/dev/null, its own session, the signal handlers and standard streams a fresh
interpreter has, and its `/proc/<pid>/cmdline`, `environ` and `comm` as an
exec'd script's (cleanup and the tests find game processes by their
environment).

Started only by `sim_ctrl.runner.backends.forkserver` (the runner side, which
also says which commands are forked: `script_module`) as
`python -c BOOTSTRAP ROOM`: ROOM is padding that gives a child's command
line room in the memory the kernel shows as `/proc/<pid>/cmdline`; the
environment carries a padding variable for `environ`. It speaks JSON
messages over a SOCK_SEQPACKET socket (one message per packet; the log file
as SCM_RIGHTS): runner to server `spawn` {id, argv, env, cwd, cpus (optional: the child's
CPU affinity, `sim_ctrl.runner.placement`)} and `reap`
{pid}; server to runner `ready` {pid}, `spawned` {id, pid}, `refused` {id,
reason}, `exited` {pid, code} and `reaped` {pid, user, sys}. A child stays a
zombie until the runner asks to reap it, as the backend keeps its own
children, so its pid (the process group id) is not reused meanwhile.

It has no threads (each fork checks), no event loop, no logging handlers and
imports only the standard library until it preloads the game modules. When
the runner's end of the socket closes (the runner exited or was killed) it
SIGKILLs every child's process group and exits; each child also has a
parent-death signal on it, and the runner starts it with one on itself.
"""

from __future__ import annotations

import atexit
import builtins
import contextlib
import ctypes
import gc
import importlib
import io
import json
import os
import re
import selectors
import signal
import socket
import sys
import types
from pathlib import Path
from typing import Any, NoReturn

ENTRY_MODULES = ("sim_ctrl.cli.refbox", "sim_ctrl.cli.rungame", "sim_ctrl.cli.agent")
"""The console scripts' modules (rcll-refbox, run-game, rcll-agent): a script whose
`main` comes from one of them is forked; anything else is exec'd."""
PRELOAD = (
    *ENTRY_MODULES,
    "sim_ctrl.cli.fastpath",
    "sim_ctrl.agents.idle",
    "sim_ctrl.agents.greedy",
    "sim_ctrl.agents.pddl.agent",
    "sim_ctrl.agents.clips.team",
    "encodings.idna",
    "importlib.readers",
    "importlib.resources.readers",
)
"""Imported before the first fork: the entry points, the reference agents rcll-agent
would import, and what game processes import as they run (`python -X importtime`:
the idna codec for host names, the pddl agent's resource reader); a module that
fails to import is left to the child."""
COMMANDS = {
    "sim_ctrl.cli.refbox": "refbox",
    "sim_ctrl.cli.rungame": "run_game",
    "sim_ctrl.cli.agent": "agent",
}
"""The command function of each entry module: its command line parameters are read
(`sim_ctrl.cli.fastpath`, cached) before the first fork."""
ROOM_ENV = "SIM_CTRL_FORK_SERVER_ROOM"
"""Padding variable in the fork server's environment: room for a child's `environ`."""
MAX_MESSAGE = 1 << 20
"""Bytes of the largest request (argv and environment of one process)."""
STARTUP_PREFIXES = ("PYTHON", "LC_")
STARTUP_NAMES = ("LANG", "TZ")
"""Variables an interpreter reads as it starts (hash seed, paths, flags, stdio and
time zone): a child whose values differ from the fork server's is exec'd."""

_PR_SET_NAME = 15
_PR_SET_PDEATHSIG = 1
_PR_SET_MM = 35
_PR_SET_MM_ARG_END = 9
_PR_SET_MM_ENV_END = 11
_SCRIPT = re.compile(r"^from ([\w.]+) import main$", re.MULTILINE)


def startup_variables(env: dict[str, str]) -> dict[str, str]:
    """The variables of `env` an interpreter reads at start-up (see STARTUP_NAMES)."""
    return {k: v for k, v in env.items() if k.startswith(STARTUP_PREFIXES) and k != ROOM_ENV} | {
        k: env[k] for k in STARTUP_NAMES if k in env
    }


def script_module(path: str) -> str | None:
    """The entry module a console script runs, if it is one of ENTRY_MODULES and
    the script's interpreter is this one (its `#!` line names sys.executable)."""
    try:
        with open(path, "rb") as script:
            head = script.read(4096)
    except OSError:
        return None
    first, _, rest = head.partition(b"\n")
    if first != b"#!" + os.fsencode(sys.executable):
        return None
    found = _SCRIPT.search(rest.decode("utf-8", "replace"))
    return found.group(1) if found and found.group(1) in ENTRY_MODULES else None


def encode(message: dict[str, Any]) -> bytes:
    return json.dumps(message, separators=(",", ":")).encode()


# ---- the server ------------------------------------------------------------------------
class _Room:
    """The memory the kernel shows as this process's cmdline and environ."""

    def __init__(self) -> None:
        fields = Path("/proc/self/stat").read_text().rpartition(")")[2].split()
        self.arg_start, self.arg_end, self.env_start, self.env_end = map(int, fields[45:49])

    def fits(self, cmdline: bytes, environ: bytes) -> bool:
        return (
            len(cmdline) <= self.arg_end - self.arg_start
            and len(environ) <= self.env_end - self.env_start
        )

    def write(self, cmdline: bytes, environ: bytes, prctl: Any) -> None:
        """Write both (NUL-padded); with CAP_SYS_RESOURCE also cut the areas to size."""
        for start, end, data, op in (
            (self.arg_start, self.arg_end, cmdline, _PR_SET_MM_ARG_END),
            (self.env_start, self.env_end, environ, _PR_SET_MM_ENV_END),
        ):
            ctypes.memmove(start, data.ljust(end - start, b"\0"), end - start)
            if prctl is not None and data:
                prctl(_PR_SET_MM, op, start + len(data), 0, 0)  # EPERM without the capability


def _prctl() -> Any:
    try:
        function = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    function.argtypes += [ctypes.c_ulong]
    function.restype = ctypes.c_int
    return function


def _child_exit_code(pid: int) -> int | None:
    """The child's exit code (negative: its signal) without reaping it; None if it runs."""
    info = os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
    if info is None:
        return None
    return info.si_status if info.si_code == os.CLD_EXITED else -info.si_status


class _Server:
    def __init__(self, control_fd: int, handlers: dict[int, Any]):
        self.pid = os.getpid()
        self.handlers = handlers
        self.control = socket.socket(fileno=control_fd)
        self.control.set_inheritable(False)
        self.children: dict[int, bool] = {}
        """pid -> whether its exit was reported."""
        self.scripts: dict[str, tuple[tuple[int, int], types.CodeType]] = {}
        self.startup = startup_variables(dict(os.environ))
        self.room = _Room()
        self.prctl = _prctl()
        self.wake_read, self.wake_write = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        signal.set_wakeup_fd(self.wake_write, warn_on_full_buffer=False)
        signal.signal(signal.SIGCHLD, lambda _signum, _frame: None)
        self.selector = selectors.DefaultSelector()
        self.selector.register(self.control, selectors.EVENT_READ)
        self.selector.register(self.wake_read, selectors.EVENT_READ)

    def run(self) -> tuple[types.CodeType, dict[str, Any]]:
        """Serve until the runner hangs up (then exit); returns only in a child."""
        self.send({"op": "ready", "pid": self.pid})
        while True:
            for key, _ in self.selector.select():
                if key.fileobj is not self.control:
                    with contextlib.suppress(BlockingIOError):
                        while os.read(self.wake_read, 512):
                            pass
                    self.report_exits()
                    continue
                message, fds, flags, _ = socket.recv_fds(self.control, MAX_MESSAGE, 2)
                if not message and not fds:
                    self.stop()
                    sys.exit(0)
                child = self.handle(message, fds, flags)
                if child is not None:
                    return child

    def send(self, message: dict[str, Any]) -> None:
        self.control.send(encode(message))

    def handle(
        self, message: bytes, fds: list[int], flags: int
    ) -> tuple[types.CodeType, dict[str, Any]] | None:
        try:
            request = json.loads(message)
            op = request["op"]
        except (ValueError, KeyError, TypeError):
            op, request = "?", {}
        if op == "reap":
            self.reap(int(request["pid"]))
            return None
        ident = request.get("id")
        if op != "spawn" or len(fds) != 1 or flags & socket.MSG_TRUNC:
            for fd in fds:
                os.close(fd)
            self.send({"op": "refused", "id": ident, "reason": f"bad request {message[:80]!r}"})
            return None
        return self.spawn(ident, request, fds[0])

    def spawn(
        self, ident: Any, request: dict[str, Any], log_fd: int
    ) -> tuple[types.CodeType, dict[str, Any]] | None:
        argv: list[str] = request["argv"]
        env: dict[str, str] = request["env"]
        cmdline = b"".join(os.fsencode(part) + b"\0" for part in [sys.executable, *argv])
        environ = b"".join(os.fsencode(f"{k}={v}") + b"\0" for k, v in env.items())
        reason = None
        code = self.script(argv[0])
        if code is None:
            reason = f"{argv[0]} is not a console script of {', '.join(ENTRY_MODULES)}"
        elif startup_variables(env) != self.startup:
            reason = "its PYTHON*, LANG, LC_* or TZ variables differ from the fork server's"
        elif not self.room.fits(cmdline, environ):
            reason = "its command line or environment is larger than the fork server's room"
        elif len(os.listdir("/proc/self/task")) != 1:
            reason = "the fork server has threads"
        if reason is not None or code is None:
            os.close(log_fd)
            self.send({"op": "refused", "id": ident, "reason": reason})
            return None
        sys.stdout.flush()
        sys.stderr.flush()
        # As Popen does with exec: answer once the child is what it will be (argv,
        # environment, folder in place), or say why it could not become it.
        started_read, started_write = os.pipe2(os.O_CLOEXEC)
        try:
            pid = os.fork()
        except OSError as error:
            for fd in (log_fd, started_read, started_write):
                os.close(fd)
            self.send({"op": "refused", "id": ident, "reason": f"fork failed: {error}"})
            return None
        if pid == 0:
            os.close(started_read)
            try:
                return self.become(request, log_fd, code, cmdline, environ, started_write)
            except BaseException as error:
                with contextlib.suppress(BaseException):
                    os.write(started_write, f"{type(error).__name__}: {error}".encode()[:4000])
                os._exit(127)
        for fd in (log_fd, started_write):
            os.close(fd)
        with open(started_read, "rb") as started:
            failure = started.read().decode("utf-8", "replace")
        if failure:
            os.waitpid(pid, 0)
            self.send({"op": "refused", "id": ident, "reason": f"the child failed: {failure}"})
            return None
        self.children[pid] = False
        self.send({"op": "spawned", "id": ident, "pid": pid})
        return None

    def script(self, path: str) -> types.CodeType | None:
        """The console script's compiled code, if it is to be forked (cached per file)."""
        try:
            stat = os.stat(path)
        except OSError:
            return None
        key = (stat.st_mtime_ns, stat.st_size)
        cached = self.scripts.get(path)
        if cached is not None and cached[0] == key:
            return cached[1]
        if script_module(path) is None:
            return None
        with open(path, "rb") as script:
            code = compile(script.read(), path, "exec")
        self.scripts[path] = (key, code)
        return code

    def report_exits(self) -> None:
        for pid, reported in list(self.children.items()):
            if reported:
                continue
            try:
                code = _child_exit_code(pid)
            except ChildProcessError:
                code = -signal.SIGKILL
            if code is not None:
                self.children[pid] = True
                self.send({"op": "exited", "pid": pid, "code": code})

    def reap(self, pid: int) -> None:
        if pid not in self.children:
            self.send({"op": "reaped", "pid": pid, "user": 0.0, "sys": 0.0})
            return
        self.report_exits()
        if not self.children[pid]:
            return  # still running: the runner asks again after its exit
        try:
            _, _, usage = os.wait4(pid, 0)
            user, system = usage.ru_utime, usage.ru_stime
        except ChildProcessError:
            user = system = 0.0
        del self.children[pid]
        self.send({"op": "reaped", "pid": pid, "user": user, "sys": system})

    def stop(self) -> None:
        """The runner is gone: take every child's process group along."""
        for pid, reported in self.children.items():
            if not reported:
                for kill in (os.killpg, os.kill):
                    with contextlib.suppress(OSError):
                        kill(pid, signal.SIGKILL)

    # ---- in the child --------------------------------------------------------------
    def become(
        self,
        request: dict[str, Any],
        log_fd: int,
        code: types.CodeType,
        cmdline: bytes,
        environ: bytes,
        started: int,
    ) -> tuple[types.CodeType, dict[str, Any]]:
        """Turn this fresh fork into the process exec would have started; close
        `started` when done."""
        os.setsid()
        if request.get("cpus"):  # first: whatever the child starts inherits the affinity
            with contextlib.suppress(OSError):  # a CPU no longer allowed: leave it as it is
                os.sched_setaffinity(0, request["cpus"])
        if self.prctl is not None:
            self.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != self.pid:  # the server died before the signal was armed
            os.kill(os.getpid(), signal.SIGKILL)
        signal.set_wakeup_fd(-1)
        for signum, handler in self.handlers.items():
            with contextlib.suppress(OSError, ValueError, TypeError):
                signal.signal(signum, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, [])
        self.selector.close()
        self.control.close()
        os.close(self.wake_read)
        os.close(self.wake_write)
        null = os.open(os.devnull, os.O_RDWR)
        os.dup2(null, 0)
        os.dup2(log_fd, 1)
        os.dup2(log_fd, 2)
        os.closerange(3, started)
        os.closerange(started + 1, os.sysconf("SC_OPEN_MAX"))
        os.chdir(request["cwd"])

        argv: list[str] = request["argv"]
        os.environ.clear()  # libc's environ then points nowhere into the room
        os.environ.update(request["env"])
        self.room.write(cmdline, environ, self.prctl)
        if self.prctl is not None:
            name = _c_string(Path(argv[0]).name[:15])
            self.prctl(_PR_SET_NAME, ctypes.addressof(name), 0, 0, 0)
        sys.argv = list(argv)
        sys.orig_argv = [sys.executable, *argv]
        sys.path[0] = os.path.dirname(os.path.realpath(argv[0]))
        _fresh_stdio()
        _fresh_modules()
        main = types.ModuleType("__main__")
        main.__file__ = argv[0]
        main.__cached__ = None  # type: ignore[attr-defined]
        main.__builtins__ = builtins  # type: ignore[attr-defined]
        sys.modules["__main__"] = main
        os.close(started)
        return code, main.__dict__


def _c_string(text: str) -> Any:
    return ctypes.create_string_buffer(os.fsencode(text))


def _fresh_stdio() -> None:
    """sys.stdin/stdout/stderr as a starting interpreter makes them (pylifecycle's
    create_stdio) on the new descriptors 0, 1 and 2, with the server's encodings."""
    old = (sys.__stdin__, sys.__stdout__, sys.__stderr__)
    streams = []
    for fd, stream, name in zip((0, 1, 2), old, ("<stdin>", "<stdout>", "<stderr>"), strict=True):
        write = fd != 0
        unbuffered = write and stream is not None and stream.write_through
        buffer: Any = open(  # noqa: SIM115 - they are the process's streams until it exits
            fd, "wb" if write else "rb", -1 if not unbuffered else 0, closefd=False
        )
        raw = buffer if unbuffered else buffer.raw
        raw.name = name
        text = io.TextIOWrapper(
            buffer,
            encoding=stream.encoding if stream is not None else None,
            errors=stream.errors if stream is not None else None,
            newline="\n",
            line_buffering=not unbuffered and (raw.isatty() or fd == 2),
            write_through=unbuffered,
        )
        text.mode = "w" if write else "r"  # type: ignore[misc]
        streams.append(text)
    sys.stdin, sys.stdout, sys.stderr = streams
    sys.__stdin__, sys.__stdout__, sys.__stderr__ = streams  # type: ignore[misc]


def _fresh_modules() -> None:
    """What must not leak from the server: a random state (also reseeded at fork),
    an event loop policy, logging configuration."""
    import random

    random.seed()
    asyncio = sys.modules.get("asyncio")
    if asyncio is not None:
        asyncio.set_event_loop_policy(None)
    logging = sys.modules.get("logging")
    if logging is not None:
        for handler in list(logging.root.handlers):
            logging.root.removeHandler(handler)
        logging.root.setLevel(logging.WARNING)
        logging.disable(logging.NOTSET)


def _signal_handlers() -> dict[int, Any]:
    """Every signal's handler now (at start-up: what a fresh interpreter has)."""
    handlers: dict[int, Any] = {}
    for signum in signal.valid_signals():
        with contextlib.suppress(OSError, ValueError):
            handler = signal.getsignal(signum)
            if handler is not None:
                handlers[signum] = handler
    return handlers


def _preload() -> None:
    for module in PRELOAD:
        with contextlib.suppress(Exception):
            importlib.import_module(module)
    with contextlib.suppress(Exception):
        from sim_ctrl.cli import fastpath

        for module, command in COMMANDS.items():
            fastpath._params(getattr(sys.modules[module], command))
    gc.collect()
    gc.freeze()  # the children's collections skip what they share (fewer copied pages)


def run(code: types.CodeType, namespace: dict[str, Any]) -> NoReturn:
    """Run the console script in a forked child, and exit as Python's own exit would
    up to tearing down the modules: wait for the threads, run the atexit functions,
    flush stdout and stderr, then `os._exit`. Tearing down the modules would write
    to (so copy) page after page of the server's memory: ~14 ms of CPU a process
    for nothing a game process needs (it closes its files itself)."""
    status, interrupted = 0, False
    try:
        exec(code, namespace)
    except SystemExit as error:
        status = _exit_status(error.code)
    except BaseException as error:  # as the interpreter reports it, without this frame
        interrupted = isinstance(error, KeyboardInterrupt)
        with contextlib.suppress(Exception):
            sys.stdout.flush()  # as Python does before it reports
        error.__traceback__ = error.__traceback__.tb_next  # type: ignore[union-attr]
        sys.excepthook(type(error), error, error.__traceback__)
        status = 1
    threading = sys.modules.get("threading")
    if threading is not None:
        threading._shutdown()
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
    except Exception:
        status = 120  # as Python exits when stdout cannot be flushed
    with contextlib.suppress(Exception):
        sys.stderr.flush()
    if interrupted:  # as Python ends after an unhandled KeyboardInterrupt
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)
    os._exit(status)


def _exit_status(code: object) -> int:
    """The exit status of `SystemExit(code)`, printing a non-integer code as Python does."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    with contextlib.suppress(Exception):
        sys.stdout.flush()  # as Python does before it reports
        print(code, file=sys.stderr)
    return 1


def serve(control_fd: int) -> tuple[types.CodeType, dict[str, Any]]:
    """The fork server's main loop (see the module docstring).

    Returns:
        Only in a forked child: the console script's code and its `__main__`
        namespace, which the bootstrap passes to `run`. The server itself exits.
    """
    handlers = _signal_handlers()
    os.environ.pop(ROOM_ENV, None)
    _preload()
    return _Server(control_fd, handlers).run()
