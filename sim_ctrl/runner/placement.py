"""CPU placement: which CPU a lockstep game's processes run on.

A lockstep game is a strict chain of round trips (the refbox writes a step,
the agents think and sync, the refbox reads), so its processes never gain
from running on two CPUs at once, and when the OS puts them on different
CPUs every message wakes an idle one (tens of µs each way on a VM; docs/local.md
"CPU placement" has the figures). `Placer` gives each game one CPU of the
runner's own allowed set (`os.sched_getaffinity(0)`), least-used first, so a
runner's concurrent games (`run-sim-jobs --parallel N`) spread over its CPUs
and share them when N exceeds them. `place_game` is the policy: with
`--cpu-placement auto` (`CPU_PLACEMENT`) a game whose refbox runs in lockstep
time gets a CPU, anything else (realtime, or a game whose refbox this module
cannot read) none; `off` places nothing.

A runner sees only its own games: two runners on one machine cannot see each
other's placement and may stack games on the same CPU. Give each runner its
own CPUs (`taskset -c 0 run-sim-jobs ...`, `taskset -c 1 run-sim-jobs ...`:
each places within its set) or turn placement off.

Called by the local and Docker backends (`placer()` is the process-wide one
they share) and by benchmarks/bench_cpu.py, which launches processes itself.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from sim_ctrl.config import CPU_PLACEMENT, CPU_PLACEMENT_MODES, ENV_CPU_PLACEMENT
from sim_ctrl.refbox.settings import ENV_PREFIX, RefboxSettings

log = logging.getLogger(__name__)

REFBOX_COMMAND = "rcll-refbox"
"""The command whose time mode decides whether a game is lockstep."""
TIME_MODE_FLAG = "--time-mode"
CONFIG_FLAG = "--config"
TIME_MODE_ENV = f"{ENV_PREFIX}TIME_MODE"
DEFAULT_TIME_MODE = RefboxSettings.time_mode
"""What an rcll-refbox plays without a flag, variable or file saying otherwise."""


@dataclass(frozen=True)
class Placement:
    """The CPUs one game's processes are allowed to run on."""

    cpus: frozenset[int]

    @property
    def cpu_list(self) -> str:
        """As taskset, Docker's `cpuset_cpus` and /proc's Cpus_allowed_list write it: "1"."""
        return ",".join(str(cpu) for cpu in sorted(self.cpus))


class Placer:
    """Hands out one CPU per game from a set, least-used first (thread-safe).

    Args:
        cpus: the CPUs to place on (default: this process's allowed set).
    """

    def __init__(self, cpus: Iterable[int] | None = None):
        chosen = sorted(set(os.sched_getaffinity(0) if cpus is None else cpus))
        if not chosen:
            raise ValueError("a placer needs at least one CPU")
        self.cpus = chosen
        self._games = dict.fromkeys(chosen, 0)
        self._lock = threading.Lock()
        self._turn = os.getpid() % len(chosen)
        """Where the search for the least-used CPU starts: ties rotate, so a runner
        that plays one game at a time does not keep every game on its first CPU, and
        runners (or benchmarks) that cannot see each other do not all start on the
        same one."""

    def place(self) -> Placement | None:
        """One CPU for a game (release it with `release`); None when the set has one CPU
        (nothing to choose: the processes inherit that one CPU anyway)."""
        if len(self.cpus) < 2:
            return None
        with self._lock:
            order = self.cpus[self._turn :] + self.cpus[: self._turn]
            cpu = min(order, key=lambda c: self._games[c])
            self._games[cpu] += 1
            self._turn = (self.cpus.index(cpu) + 1) % len(self.cpus)
        return Placement(frozenset({cpu}))

    def release(self, placement: Placement | None) -> None:
        """The game of `placement` has ended (None: it had none)."""
        if placement is None:
            return
        with self._lock:
            for cpu in placement.cpus:
                if self._games.get(cpu, 0) > 0:
                    self._games[cpu] -= 1

    def games(self) -> dict[int, int]:
        """Games placed on each CPU now."""
        with self._lock:
            return dict(self._games)


_placer_lock = threading.Lock()
_placer: Placer | None = None


def placer() -> Placer:
    """This runner's placer, shared by every backend of the process (made on first use,
    from the runner's allowed CPUs at that moment)."""
    global _placer
    with _placer_lock:
        if _placer is None:
            _placer = Placer()
        return _placer


def placement_mode(value: str | None = None, environ: Mapping[str, str] | None = None) -> str:
    """The placement mode: `value`, else `SIM_CTRL_CPU_PLACEMENT`, else `CPU_PLACEMENT`.

    Raises:
        ValueError: not one of `CPU_PLACEMENT_MODES` (the message says which are).
    """
    if value is None:
        value = (os.environ if environ is None else environ).get(ENV_CPU_PLACEMENT, "")
    mode = value.strip().lower() or CPU_PLACEMENT
    if mode not in CPU_PLACEMENT_MODES:
        raise ValueError(
            f"CPU placement {value!r} is not one of {', '.join(CPU_PLACEMENT_MODES)} "
            f"(--cpu-placement or {ENV_CPU_PLACEMENT})"
        )
    return mode


Container = tuple[Sequence[str], Mapping[str, str]]
"""A container of a game as placement reads it: its argv (command + args) and env."""


def game_time_mode(containers: Iterable[Container]) -> str | None:
    """The time mode of the game's refbox (`rcll-refbox` in any container), as the refbox
    reads it: `--time-mode`, else `RCLL_REFBOX_TIME_MODE`, else its default; None when
    there is no refbox, or a `--config` file may set it (not read here)."""
    for argv, env in containers:
        if not argv or Path(argv[0]).name != REFBOX_COMMAND:
            continue
        flag = _flag_value(argv[1:], TIME_MODE_FLAG)
        if flag is not None:
            return flag
        if env.get(TIME_MODE_ENV):
            return env[TIME_MODE_ENV]
        if _flag_value(argv[1:], CONFIG_FLAG) is not None:
            return None
        return DEFAULT_TIME_MODE
    return None


def place_game(
    mode: str, containers: Iterable[Container], chooser: Placer | None = None
) -> Placement | None:
    """The CPUs of a game to be started: one for a lockstep game when `mode` is auto,
    None (leave affinity alone) otherwise.

    Args:
        mode: "auto" or "off" (`placement_mode`).
        containers: the game's containers (see `game_time_mode`).
        chooser: the placer (default: `placer()`, this runner's).
    """
    if mode == "off" or game_time_mode(containers) != "lockstep":
        return None
    return (chooser or placer()).place()


def affinity_hook(
    placement: Placement | None, then: Callable[[], None] | None = None
) -> Callable[[], None] | None:
    """A `Popen(preexec_fn=...)` that sets the child's affinity to `placement` before
    exec (so the process and every child and thread it starts inherit it), then runs
    `then`. None when there is nothing to do. A CPU that is no longer allowed leaves
    the affinity as it is (placement is an optimisation, never a failure)."""
    if placement is None:
        return then
    cpus = placement.cpus

    def pin() -> None:  # runs in the child between fork and exec
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cpus)
        if then is not None:
            then()

    return pin


def describe(placement: Placement | None) -> str:
    """For logs: "on CPU 1" or "unplaced"."""
    return f"on CPU {placement.cpu_list}" if placement else "unplaced"


def _flag_value(args: Sequence[str], flag: str) -> str | None:
    """The value of `flag X` or `flag=X` (the last one wins, as with typer), else None."""
    found = None
    for index, arg in enumerate(args):
        if arg == flag and index + 1 < len(args):
            found = args[index + 1]
        elif arg.startswith(flag + "="):
            found = arg[len(flag) + 1 :]
    return found
