"""The run-sim-jobs records: how a run is configured, how it is stopped, what it reports.

`RunOptions` (the run-sim-jobs options), `Shutdown` (the escalating stop
request), and the results: `Result` and `Timings` of one try in a
`JobOutcome`, the `ProgressUpdate` sent after each game and the
`RunSummary` with the exit code. Plain data, no I/O.

Built by `sim_ctrl.cli.run` and the benchmark; filled in by `runner.job`
(one game) and `runner.controller` (the worker loop), which re-exports
every name here.
"""

from __future__ import annotations

import os
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

from sim_ctrl.config import (
    GAME_TIMEOUT_SECONDS,
    HEARTBEAT_SECONDS,
    LEASE_SECONDS,
    RETRY_BACKOFF_SECONDS,
)
from sim_ctrl.jobs.model import JobState

__all__ = [
    "EXIT_FAILURES",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "JobOutcome",
    "ProgressCallback",
    "ProgressUpdate",
    "Result",
    "RunOptions",
    "RunSummary",
    "Shutdown",
    "Timings",
    "default_worker_name",
]

EXIT_OK = 0
EXIT_FAILURES = 1
EXIT_INTERRUPTED = 130


def default_worker_name() -> str:
    return f"{socket.gethostname()}-{os.getpid()}"


@dataclass
class RunOptions:
    """How `run_sim_jobs` runs (the run-sim-jobs options); times in wall seconds."""

    tournament: str | None = None
    """Only jobs of this tournament; None: any."""
    parallel: int = 1
    """Games at the same time (worker threads)."""
    run_at_most: int | None = None
    """Claim at most this many jobs in total; None: until none is left."""
    retain_logs: bool = False
    logs_basedir: Path | None = None
    """Where retained logs go (the backend factory reads it)."""
    include_recently_failed: bool = False
    """Claim jobs whose last try failed without waiting out the retry backoff."""
    lease_seconds: float = LEASE_SECONDS
    heartbeat_seconds: float = HEARTBEAT_SECONDS
    retry_backoff_seconds: float = RETRY_BACKOFF_SECONDS
    game_timeout: float = GAME_TIMEOUT_SECONDS
    worker: str = field(default_factory=default_worker_name)
    """The runner's name in the store (claimed_by); threads add /1, /2, ..."""
    wait_for_jobs: bool = True
    """When nothing can be claimed but jobs are pending in their backoff or running
    elsewhere, wait for them (a dead runner's lease expires) instead of exiting."""

    def __post_init__(self) -> None:
        if self.parallel < 1:
            raise ValueError("parallel must be at least 1")
        if self.run_at_most is not None and self.run_at_most < 0:
            raise ValueError("run_at_most must not be negative")
        if not 0 < self.heartbeat_seconds < self.lease_seconds:
            raise ValueError(
                f"heartbeat_seconds ({self.heartbeat_seconds:g}) must be more than 0 and less "
                f"than lease_seconds ({self.lease_seconds:g})"
            )
        if self.game_timeout <= 0:
            raise ValueError("game_timeout must be more than 0")


class Result(StrEnum):
    COMPLETED = "completed"
    REQUEUED = "requeued"
    """The try failed; the job is pending again."""
    FAILED = "failed"
    """The try failed and it was the last one."""
    LOST = "lost"
    """The claim was no longer ours (or the store could not record the outcome);
    the lease decides what happens to the job."""


@dataclass
class Timings:
    """Wall seconds of the phases of one game."""

    claim: float = 0.0
    render: float = 0.0
    launch: float = 0.0
    game: float = 0.0
    collect: float = 0.0
    store: float = 0.0
    teardown: float = 0.0

    @property
    def overhead(self) -> float:
        """The controller's own time per game: claim + render + launch + collect + store."""
        return self.claim + self.render + self.launch + self.collect + self.store


@dataclass
class JobOutcome:
    job_name: str
    attempt: int
    namespace: str
    result: Result
    reason: str = ""
    interrupted: bool = False
    timings: Timings = field(default_factory=Timings)


@dataclass(frozen=True)
class ProgressUpdate:
    """What the progress display shows, sent after each game (and once at the start)."""

    done: int
    """Jobs this run completed."""
    failed: int
    """Tries this run that failed (requeued, failed or lost)."""
    remaining: int
    """Jobs still to play (pending or running), within run_at_most."""
    running: int
    """Games this run is playing right now."""
    elapsed: float
    eta_seconds: float | None
    last: JobOutcome | None = None


ProgressCallback = Callable[[ProgressUpdate], None]


@dataclass
class RunSummary:
    """What a run did, as the store sees it at the end.

    `jobs` holds the state in the store of every job this run claimed, read
    after the last game (not counted along the way: a write that failed, or
    seemed to fail but landed, would make such counts lie). `outcomes` are
    this run's tries, as the runner saw them.
    """

    jobs: dict[str, JobState | None] = field(default_factory=dict)
    """Job name -> its state in the store at the end (None: not in the store)."""
    store_error: str = ""
    """Why the store could not be read at the end (then `jobs` is empty)."""
    interrupted: bool = False
    errors: list[str] = field(default_factory=list)
    """Worker errors that ended a worker (the store could not be reached, or was gone)."""
    outcomes: list[JobOutcome] = field(default_factory=list)
    wall_seconds: float = 0.0

    def _count(self, *states: JobState | None) -> int:
        return sum(1 for state in self.jobs.values() if state in states)

    @property
    def completed(self) -> int:
        return self._count(JobState.COMPLETED)

    @property
    def requeued(self) -> int:
        """Pending again: a try failed and tries are left."""
        return self._count(JobState.PENDING)

    @property
    def failed(self) -> int:
        return self._count(JobState.FAILED)

    @property
    def lost(self) -> int:
        """Still running (a claim whose outcome was not recorded: its lease decides)
        or no longer in the store."""
        return self._count(JobState.RUNNING, None)

    @property
    def cancelled(self) -> int:
        return self._count(JobState.CANCELLED)

    @property
    def claimed(self) -> int:
        """Tries this run played."""
        return len(self.outcomes)

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return EXIT_INTERRUPTED
        if self.errors or self.store_error or self.completed != len(self.jobs):
            return EXIT_FAILURES
        return EXIT_OK


class Shutdown:
    """A stop request, escalating: first stop claiming, then abort the running games.

    Thread-safe; `request` may be called from a signal handler.
    """

    def __init__(self) -> None:
        self.stop_claiming = threading.Event()
        self.abort_games = threading.Event()
        self.reason = ""

    def request(self, reason: str) -> int:
        """Escalate one level; return the level reached (1: stop claiming, 2: abort)."""
        if not self.stop_claiming.is_set():
            self.reason = reason
            self.stop_claiming.set()
            return 1
        self.reason = reason
        self.abort_games.set()
        return 2
