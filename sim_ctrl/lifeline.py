"""A game's processes end when the runner that started them dies.

Two halves, both used only by the local backend's games:

- the runner side (`sim_ctrl.runner.backends.local`): `child_environment()`
  names this runner in `RUNNER_ENV` of every process it starts, and
  `parent_death_hook()` (a `Popen(preexec_fn=...)`) asks Linux to SIGKILL
  the process when the runner dies (`PR_SET_PDEATHSIG`; Linux sends it when
  the *thread* that started the process ends, which in the runner is the
  worker thread that also tears the game down). `mark_workdir` and
  `sweep_workdirs` find the temporary work folders of runners that are gone.
- the game side: `watch_runner()`, one line in `rcll-refbox`, `run-game` and
  `rcll-agent`, starts a daemon thread that exits the process (and its
  process group, when it leads one) once the runner named in `RUNNER_ENV`
  is gone. It covers what the parent-death signal cannot: a command the
  backend started through a wrapper (a shell), or a platform without prctl.

Without `RUNNER_ENV` (a refbox run by hand, the Docker and Kubernetes
backends, which stop their containers themselves) `watch_runner` does
nothing. It imports only the standard library and `sim_ctrl.config`, so that
it costs the game processes next to nothing.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from sim_ctrl.config import WATCHDOG_POLL_SECONDS

log = logging.getLogger(__name__)

RUNNER_ENV = "SIM_CTRL_RUNNER"
"""`<pid>:<start time>` of the runner that started the process (set by the local
backend only). The start time (clock ticks after boot, /proc/<pid>/stat) tells
the runner from a later process that got the same pid."""
OWNER_FILE = ".sim-ctrl-runner"
"""In a work folder of the local backend: the `RUNNER_ENV` value of its runner."""

_PR_SET_PDEATHSIG = 1


def _start_time(pid: int) -> str | None:
    """The process's start time in clock ticks after boot; None if it does not exist
    or is a zombie ("" when /proc cannot tell: then only the pid identifies it)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return None
    except OSError:
        return ""
    # The command name (field 2) may hold spaces and parentheses: split after its ")".
    fields = stat.rpartition(")")[2].split()
    if fields and fields[0] in ("Z", "X"):  # dead, waiting for its parent to reap it
        return None
    return fields[19] if len(fields) > 19 else ""


def runner_token(pid: int | None = None) -> str:
    """`<pid>:<start time>` of this process (or `pid`)."""
    pid = os.getpid() if pid is None else pid
    return f"{pid}:{_start_time(pid) or ''}"


def runner_alive(token: str) -> bool:
    """Whether the runner a `runner_token` names still runs (a malformed token: True,
    so that nothing is killed or removed on a misreading)."""
    pid_text, _, started = token.strip().partition(":")
    if not pid_text.isdigit():
        return True
    pid = int(pid_text)
    if Path("/proc/self/stat").exists():
        now = _start_time(pid)
        if now is None:
            return False
        return not started or not now or now == started
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# ---- the runner side -------------------------------------------------------------------
def child_environment() -> dict[str, str]:
    """The variables the local backend adds to every process of a game."""
    return {RUNNER_ENV: runner_token()}


@functools.cache
def _load_prctl() -> Callable[..., int] | None:
    """libc's prctl, loaded in the runner (never in the child: after a fork only
    calls are safe), or None off Linux."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # libc, linked into Python
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    return prctl


def parent_death_hook() -> Callable[[], None]:
    """A `Popen(preexec_fn=...)`: the child is SIGKILLed when the thread that
    started it (in the runner: the worker thread that also tears it down) ends.

    If the runner died before the signal was armed (the child's parent is no
    longer the process that called Popen), the child kills itself at once.
    """
    runner = os.getpid()
    prctl = _load_prctl()

    def arm() -> None:  # runs in the child between fork and exec
        if prctl is not None:
            prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != runner:
            os.kill(os.getpid(), signal.SIGKILL)

    return arm


def mark_workdir(folder: Path) -> None:
    """Record this runner as the owner of a temporary work folder."""
    (folder / OWNER_FILE).write_text(runner_token() + "\n", encoding="utf-8")


def sweep_workdirs(parent: Path, prefix: str) -> list[Path]:
    """Remove the folders `parent/<prefix>*` whose owning runner is gone.

    Folders without an owner file (being created right now, or not ours) are
    kept. Returns the folders removed.
    """
    removed: list[Path] = []
    try:
        candidates = [p for p in parent.iterdir() if p.name.startswith(prefix) and p.is_dir()]
    except OSError as error:
        log.debug("no sweep of %s: %s", parent, error)
        return removed
    for folder in candidates:
        try:
            owner = (folder / OWNER_FILE).read_text(encoding="utf-8")
        except OSError:
            continue
        if runner_alive(owner):
            continue
        import shutil  # the runner's side only; game processes import this module too

        shutil.rmtree(folder, ignore_errors=True)
        if not folder.exists():
            removed.append(folder)
    if removed:
        log.info("removed %d work folder(s) of runners that are gone", len(removed))
    return removed


# ---- the game side -----------------------------------------------------------------------
def watch_runner(
    environ: dict[str, str] | None = None, poll_seconds: float = WATCHDOG_POLL_SECONDS
) -> threading.Thread | None:
    """End this process when the runner named in `RUNNER_ENV` is gone.

    Returns the watchdog thread, or None when the variable is not set
    (nothing to watch: not started by the local backend).
    """
    token = (os.environ if environ is None else environ).get(RUNNER_ENV, "")
    if not token:
        return None
    thread = threading.Thread(
        target=_watch, args=(token, poll_seconds), name="runner watchdog", daemon=True
    )
    thread.start()
    return thread


def _watch(token: str, poll_seconds: float) -> None:
    stop = threading.Event()
    while runner_alive(token):
        stop.wait(poll_seconds)
    name = Path(sys.argv[0]).name if sys.argv else "process"
    with contextlib.suppress(OSError):
        os.write(2, f"{name}: the runner ({token}) is gone; stopping\n".encode())
    if os.getpgrp() == os.getpid():  # a container's leader: take its forks along
        with contextlib.suppress(OSError):
            os.killpg(os.getpid(), signal.SIGKILL)
    os._exit(1)
