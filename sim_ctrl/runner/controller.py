"""The run-sim-jobs controller: claim a job, play its game on a backend, store the report.

Written once for every backend (STYLE rule 3). `run_job` plays one claimed
job: it renders each of the job's template parameters into Kubernetes
objects (with `namespace`, `job_name` and `game_seed`), launches them all,
waits until the union of the `sufficient_containers` has terminated
(heartbeating the claim from a background thread), takes the game report
from the last JSON line of the run-game container's output, validates it
and completes the job; teardown always runs. `run_sim_jobs` runs `parallel`
worker threads, each with its own store connection, claiming until no job
is left (or `run_at_most` games were claimed), and sums up.

Failure semantics (DESIGN "Failure semantics"): every failure of a try is
recorded with `JobStore.fail(reason)`, so the job is requeued until its
tries are used up and then failed, with one reason per try. Infrastructure
failures are: a container of the sim pod (a pod that holds a sufficient
container) exiting non-zero, e.g. a crashed refbox, which fails the try at
once; run-game exiting non-zero or printing no valid report; the game
timeout; a backend error. A `PermanentError` (bad template, image without
local command) fails the try the same way, with "permanent error" in the
reason: the tries still count, which keeps the store semantics simple (a
fixed template and `update-jobs` let the remaining tries succeed). A team
agent that crashes is not a failure here: the game goes on and the report
says so. If the claim is no longer ours (lease expired and another runner
took the job), the game is dropped without touching the job.

Stopping (`Shutdown`): the first request stops claiming and lets running
games finish; the second aborts them, recording "interrupted" as the
reason of the try (the job is requeued), and tears them down.

Exit codes of `RunSummary.exit_code`: 0 every claimed job completed (or
nothing to do), 1 some try failed, was lost or the store failed, 130 the
run was interrupted (SIGINT or SIGTERM).

Called by `sim_ctrl.cli.run` (run-sim-jobs) and the benchmark.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Protocol

from sim_ctrl.config import (
    GAME_TIMEOUT_SECONDS,
    HEARTBEAT_SECONDS,
    LEASE_SECONDS,
    RETRY_BACKOFF_SECONDS,
)
from sim_ctrl.errors import PermanentError, StoreError, TemporaryError
from sim_ctrl.jobs.model import Claim, Job, JobState, TemplateParameter
from sim_ctrl.runner.backends.base import (
    Backend,
    ContainerOutcome,
    GameContext,
    Handle,
    Manifest,
    WaitOutcome,
)
from sim_ctrl.sim.report import validate_report
from sim_ctrl.store.base import JobStore, open_store

log = logging.getLogger(__name__)

REPORT_CONTAINER = "run-game"
"""The container whose output ends with the game report (seed §13.1)."""
WAIT_SLICE_SECONDS = 0.1
"""Wall seconds per backend.wait call: how quickly a crash or an abort is noticed."""
IDLE_POLL_SECONDS = 0.5
"""Wall seconds between claim attempts while jobs wait out their retry backoff or
run elsewhere (their lease may expire; then this runner takes them over)."""
LOG_TAIL_LINES = 4
"""Lines of a failed container's output quoted in the failure reason."""
REASON_MAX_CHARS = 1500
"""Longest failure reason stored (the logs hold the rest)."""
NAMESPACE_MAX = 63
"""DNS-1123 label length limit (Kubernetes namespaces)."""

EXIT_OK = 0
EXIT_FAILURES = 1
EXIT_INTERRUPTED = 130


class Renderer(Protocol):
    """What the controller needs of `sim_ctrl.jobs.render.TemplateRenderer`."""

    def render_manifests(
        self, param: TemplateParameter, *, namespace: str, job_name: str, game_seed: int
    ) -> list[dict[str, Any]]: ...


BackendFactory = Callable[[], Backend]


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
    completed: int = 0
    requeued: int = 0
    failed: int = 0
    lost: int = 0
    interrupted: bool = False
    errors: list[str] = field(default_factory=list)
    """Worker errors that ended a worker (the store could not be reached)."""
    outcomes: list[JobOutcome] = field(default_factory=list)
    wall_seconds: float = 0.0

    @property
    def claimed(self) -> int:
        return len(self.outcomes)

    @property
    def exit_code(self) -> int:
        if self.interrupted:
            return EXIT_INTERRUPTED
        if self.requeued or self.failed or self.lost or self.errors:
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


class _Interrupted(Exception):
    pass


class _LeaseLost(Exception):
    pass


# ---- one job ---------------------------------------------------------------------
def game_namespace(job_name: str, attempt: int) -> str:
    """A DNS-1123 namespace for one try: `T:000007:A-vs-B`, try 2 -> `sim-t-000007-a-vs-b-2`.

    Names too long for 63 characters are cut and made unique with a hash.
    """
    base = "sim-" + (re.sub(r"[^a-z0-9]+", "-", job_name.lower()).strip("-") or "job")
    suffix = f"-{attempt}"
    if len(base) + len(suffix) > NAMESPACE_MAX:
        digest = hashlib.sha1(job_name.encode()).hexdigest()[:8]
        base = base[: NAMESPACE_MAX - len(suffix) - len(digest) - 1].rstrip("-") + "-" + digest
    return base + suffix


def render_game(renderer: Renderer, job: Job, namespace: str) -> tuple[list[Manifest], list[str]]:
    """All objects of the job's game and the union of its sufficient containers.

    Raises:
        PermanentError: a template is missing or does not render (TemplateError).
    """
    objects: list[Manifest] = []
    sufficient: list[str] = []
    for param in job.params.template_parameters:
        objects.extend(
            renderer.render_manifests(
                param, namespace=namespace, job_name=job.name, game_seed=job.seed
            )
        )
        sufficient.extend(c for c in param.sufficient_containers if c not in sufficient)
    if not objects:
        raise PermanentError(f"job {job.name} has no manifests to run: re-create it")
    return objects, sufficient


def run_job(
    store: JobStore,
    claim: Claim,
    renderer: Renderer,
    backend: Backend,
    options: RunOptions,
    *,
    shutdown: Shutdown | None = None,
    claim_seconds: float = 0.0,
) -> JobOutcome:
    """Play one claimed job to its end and record the outcome in the store.

    Never raises for a failed game: the failure is recorded with
    `store.fail` and returned. The store must be usable from a second thread
    (the heartbeats); both stores are.

    Args:
        store: where the job was claimed.
        claim: the claim (job and token).
        renderer: renders the template parameters into Kubernetes objects.
        backend: runs the objects.
        options: timeouts, lease and heartbeat interval.
        shutdown: checked while the game runs; an abort fails the try as interrupted.
        claim_seconds: how long the claim took (reported in the timings).

    Returns:
        What happened, with the reason of a failed try and the timings.
    """
    job = claim.job
    namespace = game_namespace(job.name, job.tries)
    context = GameContext(job_name=job.name, namespace=namespace)
    outcome = JobOutcome(job.name, job.tries, namespace, Result.LOST)
    timings = outcome.timings
    timings.claim = claim_seconds
    heartbeat = _Heartbeat(store, claim, options.lease_seconds, options.heartbeat_seconds)
    heartbeat.start()
    handle: Handle | None = None
    try:
        started = time.perf_counter()
        objects, sufficient = render_game(renderer, job, namespace)
        timings.render = time.perf_counter() - started
        if shutdown is not None and shutdown.abort_games.is_set():
            raise _Interrupted(shutdown.reason)

        started = time.perf_counter()
        handle = backend.launch(objects, context)
        timings.launch = time.perf_counter() - started

        started = time.perf_counter()
        waited = _wait_for_game(backend, handle, sufficient, options, shutdown, heartbeat)
        timings.game = time.perf_counter() - started

        started = time.perf_counter()
        report = collect_report(backend, handle, waited, sufficient, job)
        timings.collect = time.perf_counter() - started

        started = time.perf_counter()
        stored = store.complete(job.name, claim.token, report)
        timings.store = time.perf_counter() - started
        if stored:
            outcome.result = Result.COMPLETED
        else:
            outcome.reason = "the claim was taken over before the report was stored"
            log.warning("%s: %s; report dropped", job.name, outcome.reason)
    except _LeaseLost:
        outcome.reason = "the lease was lost (another runner may have taken the job)"
        log.warning("%s: %s; game abandoned", job.name, outcome.reason)
    except _Interrupted as stop:
        outcome.interrupted = True
        _record_failure(store, claim, outcome, f"interrupted: the runner was stopped ({stop})")
    except Exception as error:
        if isinstance(error, PermanentError):
            reason = f"permanent error (a retry will not help until it is fixed): {error}"
        elif isinstance(error, TemporaryError):
            reason = str(error)
        else:
            log.exception("%s: unexpected error", job.name)
            reason = f"internal error: {type(error).__name__}: {error}"
        _record_failure(store, claim, outcome, reason)
    finally:
        if handle is not None:
            started = time.perf_counter()
            try:
                backend.teardown(handle)
            except Exception:
                log.exception("%s: teardown of %s failed", job.name, namespace)
            timings.teardown = time.perf_counter() - started
        heartbeat.stop()
    log.info(
        "%s (try %d): %s in %.2f s%s",
        job.name,
        job.tries,
        outcome.result,
        timings.game,
        f": {outcome.reason}" if outcome.reason else "",
    )
    return outcome


def _record_failure(store: JobStore, claim: Claim, outcome: JobOutcome, reason: str) -> None:
    reason = _shorten(reason, REASON_MAX_CHARS)
    outcome.reason = reason
    started = time.perf_counter()
    try:
        state = store.fail(claim.job.name, claim.token, reason)
    except StoreError as error:
        log.error("%s: cannot record the failure (%s): %s", claim.job.name, reason, error)
        outcome.result = Result.LOST
        return
    finally:
        outcome.timings.store = time.perf_counter() - started
    if state is None:
        outcome.result = Result.LOST
    elif state is JobState.FAILED:
        outcome.result = Result.FAILED
    else:
        outcome.result = Result.REQUEUED


def _wait_for_game(
    backend: Backend,
    handle: Handle,
    sufficient: list[str],
    options: RunOptions,
    shutdown: Shutdown | None,
    heartbeat: _Heartbeat,
) -> WaitOutcome:
    """Wait in short slices, so that a crash, an abort or a lost lease is noticed at once.

    Raises:
        TemporaryError: a container of the sim pod crashed, or the game timed out.
        _Interrupted, _LeaseLost.
    """
    deadline = time.monotonic() + options.game_timeout
    sim_pods: set[str] | None = None
    while True:
        remaining = deadline - time.monotonic()
        waited = backend.wait(handle, sufficient, max(0.0, min(WAIT_SLICE_SECONDS, remaining)))
        if waited.finished:
            return waited
        if sim_pods is None:
            sim_pods = _pods_of(waited, sufficient)
        crashed = [
            c
            for c in waited.containers
            if c.pod in sim_pods and c.state == "terminated" and c.exit_code not in (0, None)
        ]
        if crashed:
            raise TemporaryError(
                "the game's infrastructure failed: "
                + "; ".join(_describe(backend, handle, c) for c in crashed)
            )
        if shutdown is not None and shutdown.abort_games.is_set():
            raise _Interrupted(shutdown.reason)
        if heartbeat.lost.is_set():
            raise _LeaseLost
        if remaining <= WAIT_SLICE_SECONDS:
            running = ", ".join(c.key for c in waited.containers if c.state == "running")
            raise TemporaryError(
                f"the game did not end within {options.game_timeout:g} s "
                f"(still running: {running or 'nothing'})"
            )


def _pods_of(waited: WaitOutcome, sufficient: list[str]) -> set[str]:
    """The pods holding sufficient containers: the sim pod, off limits for teams (seed §13.1)."""
    if not sufficient:
        return set()
    return {c.pod for c in waited.containers if c.key in sufficient or c.container in sufficient}


def collect_report(
    backend: Backend, handle: Handle, waited: WaitOutcome, sufficient: list[str], job: Job
) -> dict[str, Any]:
    """The game report from the run-game container's output, validated.

    The report is the last line of the output that parses as a JSON object;
    it must pass `validate_report` and be the report of this job's game
    (its teams and seed).

    Raises:
        TemporaryError: run-game failed, printed no report, or an invalid one.
    """
    candidates = [c for c in waited.containers if c.container == REPORT_CONTAINER] or [
        c for c in waited.containers if c.key in sufficient or c.container in sufficient
    ]
    if not candidates:
        raise TemporaryError(f"no {REPORT_CONTAINER} container in the game to read a report from")
    source = candidates[0]
    problems = [
        _describe(backend, handle, c)
        for c in waited.containers
        if c.pod == source.pod and c.state == "terminated" and c.exit_code not in (0, None)
    ]
    if problems:
        raise TemporaryError("the game's infrastructure failed: " + "; ".join(problems))
    output = backend.logs(handle, source.pod, source.container)
    report = last_json_object(output)
    if report is None:
        raise TemporaryError(
            f"{source.key} printed no game report; its output ends: {_tail(output)!r}"
        )
    try:
        validate_report(report)
    except ValueError as error:
        raise TemporaryError(f"{source.key} printed an invalid report: {error}") from error
    expected = [job.team_cyan, "" if job.team_magenta in ("", "none") else job.team_magenta]
    if report.get("teams") != expected or report.get("seed") != job.seed:
        raise TemporaryError(
            f"{source.key} printed the report of another game: teams {report.get('teams')} "
            f"seed {report.get('seed')}, expected teams {expected} seed {job.seed}"
        )
    return report


def last_json_object(output: str) -> dict[str, Any] | None:
    """The last line of `output` that parses as a JSON object."""
    for line in reversed(output.splitlines()):
        line = line.strip()
        if not line.startswith("{"):
            continue
        try:
            value = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(value, dict):
            return value
    return None


def _describe(backend: Backend, handle: Handle, container: ContainerOutcome) -> str:
    try:
        tail = _tail(backend.logs(handle, container.pod, container.container))
    except Exception as error:  # the logs are a courtesy; the exit code is the news
        tail = f"(no logs: {error})"
    return (
        f"{container.key} exited with code {container.exit_code}"
        f"{f' ({container.reason})' if container.reason else ''}: {tail}"
    )


def _tail(output: str) -> str:
    lines = [line for line in output.strip().splitlines() if line.strip()]
    return _shorten(" | ".join(lines[-LOG_TAIL_LINES:]), 400) if lines else "(no output)"


def _shorten(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Heartbeat(threading.Thread):
    """Extends the claim's lease every `interval` wall seconds until stopped.

    A store error is logged and retried at the next beat (the lease is long
    enough for a few misses); a refused heartbeat means the claim is gone:
    `lost` is set and the game is abandoned.
    """

    def __init__(self, store: JobStore, claim: Claim, lease: float, interval: float):
        super().__init__(name=f"heartbeat {claim.job.name}", daemon=True)
        self.store = store
        self.claim = claim
        self.lease = lease
        self.interval = interval
        self.lost = threading.Event()
        self._stopped = threading.Event()

    def run(self) -> None:
        while not self._stopped.wait(self.interval):
            try:
                alive = self.store.heartbeat(self.claim.job.name, self.claim.token, self.lease)
            except StoreError as error:
                log.warning("%s: heartbeat failed: %s", self.claim.job.name, error)
                continue
            if not alive:
                log.warning("%s: the claim is no longer ours", self.claim.job.name)
                self.lost.set()
                return

    def stop(self) -> None:
        self._stopped.set()
        if self.is_alive() and self is not threading.current_thread():
            self.join()


# ---- many jobs -----------------------------------------------------------------------
class _Run:
    """Shared state of one `run_sim_jobs` call: the claim budget, the tally, progress."""

    def __init__(self, options: RunOptions, on_progress: ProgressCallback | None):
        self.options = options
        self.on_progress = on_progress
        self.summary = RunSummary()
        self.lock = threading.Lock()
        self.claims_left = options.run_at_most
        self.running = 0
        self.started = time.monotonic()

    def take_budget(self) -> bool:
        with self.lock:
            if self.claims_left is None:
                return True
            if self.claims_left <= 0:
                return False
            self.claims_left -= 1
            return True

    def give_back_budget(self) -> None:
        with self.lock:
            if self.claims_left is not None:
                self.claims_left += 1

    def game_started(self) -> None:
        with self.lock:
            self.running += 1

    def record(self, outcome: JobOutcome, store: JobStore) -> None:
        with self.lock:
            self.running -= 1
            self.summary.outcomes.append(outcome)
            if outcome.result is Result.COMPLETED:
                self.summary.completed += 1
            elif outcome.result is Result.REQUEUED:
                self.summary.requeued += 1
            elif outcome.result is Result.FAILED:
                self.summary.failed += 1
            else:
                self.summary.lost += 1
        self.report_progress(store, outcome)

    def report_progress(self, store: JobStore, last: JobOutcome | None = None) -> None:
        if self.on_progress is None:
            return
        try:
            counts = store.counts(self.options.tournament)
        except StoreError as error:
            log.debug("no progress counts: %s", error)
            return
        with self.lock:
            summary = self.summary
            remaining = counts[JobState.PENDING] + counts[JobState.RUNNING]
            if self.claims_left is not None:
                remaining = min(remaining, self.claims_left + self.running)
            elapsed = time.monotonic() - self.started
            finished = summary.claimed
            eta = remaining * elapsed / finished if finished else None
            update = ProgressUpdate(
                done=summary.completed,
                failed=summary.requeued + summary.failed + summary.lost,
                remaining=remaining,
                running=self.running,
                elapsed=elapsed,
                eta_seconds=eta,
                last=last,
            )
            self.on_progress(update)


def run_sim_jobs(
    store_url: str,
    renderer: Renderer,
    backend_factory: BackendFactory,
    options: RunOptions,
    on_progress: ProgressCallback | None = None,
    shutdown: Shutdown | None = None,
) -> RunSummary:
    """Play jobs from the store until none is left, `parallel` at a time.

    Args:
        store_url: opened once per worker thread (`open_store`).
        renderer: shared by the workers (rendering is thread-safe).
        backend_factory: called once per worker thread.
        options: see `RunOptions`.
        on_progress: called after every game (from worker threads, one at a time).
        shutdown: set by signal handlers to stop claiming / abort the games.

    Returns:
        The counts, every outcome and the wall time; `exit_code` as documented above.

    Raises:
        StoreError: the store cannot be opened at all.
        BadStoreUrlError: the URL names no store.
    """
    shutdown = shutdown or Shutdown()
    run = _Run(options, on_progress)
    first = open_store(store_url)  # fail here, in the caller's thread, if the store is unusable
    try:
        run.report_progress(first)
    finally:
        first.close()
    workers = [
        threading.Thread(
            target=_worker,
            name=f"run-sim-jobs worker {index}",
            args=(
                store_url,
                renderer,
                backend_factory,
                options,
                _worker_name(options, index),
                run,
                shutdown,
            ),
            daemon=True,
        )
        for index in range(1, options.parallel + 1)
    ]
    for worker in workers:
        worker.start()
    for worker in workers:
        while worker.is_alive():  # a timeout keeps the main thread responsive to signals
            worker.join(timeout=0.2)
    run.summary.wall_seconds = time.monotonic() - run.started
    run.summary.interrupted = shutdown.stop_claiming.is_set()
    return run.summary


def _worker_name(options: RunOptions, index: int) -> str:
    return options.worker if options.parallel == 1 else f"{options.worker}/{index}"


def _worker(
    store_url: str,
    renderer: Renderer,
    backend_factory: BackendFactory,
    options: RunOptions,
    name: str,
    run: _Run,
    shutdown: Shutdown,
) -> None:
    try:
        store = open_store(store_url)
    except Exception as error:
        log.error("%s: cannot open the store: %s", name, error)
        with run.lock:
            run.summary.errors.append(f"{name}: {error}")
        return
    try:
        backend = backend_factory()
        while not shutdown.stop_claiming.is_set() and run.take_budget():
            started = time.perf_counter()
            claim = store.claim(
                name,
                tournament=options.tournament,
                lease_seconds=options.lease_seconds,
                retry_backoff_seconds=options.retry_backoff_seconds,
                include_recently_failed=options.include_recently_failed,
            )
            claim_seconds = time.perf_counter() - started
            if claim is None:
                run.give_back_budget()
                if options.wait_for_jobs and _jobs_outstanding(store, options):
                    shutdown.stop_claiming.wait(IDLE_POLL_SECONDS)
                    continue
                break
            run.game_started()
            outcome = run_job(
                store,
                claim,
                renderer,
                backend,
                options,
                shutdown=shutdown,
                claim_seconds=claim_seconds,
            )
            run.record(outcome, store)
    except Exception as error:
        log.exception("%s stopped", name)
        with run.lock:
            run.summary.errors.append(f"{name}: {error}")
    finally:
        store.close()


def _jobs_outstanding(store: JobStore, options: RunOptions) -> bool:
    """Jobs that may become claimable: pending (in their backoff) or running elsewhere."""
    counts = store.counts(options.tournament)
    return counts[JobState.PENDING] > 0 or counts[JobState.RUNNING] > 0
