"""The run-sim-jobs controller: claim jobs, play their games on a backend, store the reports.

Written once for every backend (STYLE rule 3). `run_sim_jobs` runs
`parallel` worker threads, each with its own store connection and backend,
claiming until no job is left (or `run_at_most` games were claimed), and
sums up: the summary is what the store says of the jobs this run claimed,
read after the last game with the connection opened first (so a store
deleted or replaced meanwhile is an error, not a view of another file).
Each claimed job is played by `runner.job.run_job`, which renders
the job's objects, launches them, waits for the game, validates and stores
its report, and records every failure of a try with `JobStore.fail` (the
failure semantics are documented there). The options and results are the
records of `runner.model`.

Stopping (`Shutdown`): the first request stops claiming and lets running
games finish; the second aborts them, recording "interrupted" as the
reason of the try, and tears them down. An aborted try counts as failed
like any other: the job is requeued while it has tries left, else failed
(`requeue-jobs` sends failed jobs back).

Exit codes of `RunSummary.exit_code`: 0 every claimed job is completed in
the store (or nothing to do), 1 some job is not (requeued, failed, lost),
the store failed or is gone (`StoreGoneError`: every worker stops at its
next claim or heartbeat), 130 the run was interrupted (SIGINT or SIGTERM).

Called by `sim_ctrl.cli.run` (run-sim-jobs) and the benchmark. The names of
`runner.job` and `runner.model` are re-exported here, so callers and tests
import them from this module as before.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from sim_ctrl.errors import PermanentError, SimCtrlError, StoreError, StoreGoneError
from sim_ctrl.jobs.model import JobState
from sim_ctrl.runner.backends.base import Backend
from sim_ctrl.runner.cleanup import cleanup_leftovers
from sim_ctrl.runner.job import (
    LOG_TAIL_LINES,
    NAMESPACE_MAX,
    REASON_MAX_CHARS,
    REPORT_CONTAINER,
    WAIT_SLICE_SECONDS,
    Renderer,
    collect_report,
    game_namespace,
    last_json_object,
    render_game,
    run_job,
)
from sim_ctrl.runner.model import (
    EXIT_FAILURES,
    EXIT_INTERRUPTED,
    EXIT_OK,
    JobOutcome,
    ProgressCallback,
    ProgressUpdate,
    Result,
    RunOptions,
    RunSummary,
    Shutdown,
    Timings,
    default_worker_name,
)
from sim_ctrl.store.base import JobStore, open_store

__all__ = [
    "EXIT_FAILURES",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "IDLE_POLL_SECONDS",
    "LOG_TAIL_LINES",
    "NAMESPACE_MAX",
    "REASON_MAX_CHARS",
    "REPORT_CONTAINER",
    "WAIT_SLICE_SECONDS",
    "BackendFactory",
    "JobOutcome",
    "ProgressCallback",
    "ProgressUpdate",
    "Renderer",
    "Result",
    "RunOptions",
    "RunSummary",
    "Shutdown",
    "Timings",
    "UnknownTournamentError",
    "collect_report",
    "default_worker_name",
    "game_namespace",
    "last_json_object",
    "render_game",
    "run_job",
    "run_sim_jobs",
]

log = logging.getLogger(__name__)

IDLE_POLL_SECONDS = 0.5
"""Wall seconds between claim attempts while jobs wait out their retry backoff or
run elsewhere (their lease may expire; then this runner takes them over)."""

BackendFactory = Callable[[], Backend]


class UnknownTournamentError(PermanentError):
    """`RunOptions.tournament` names no tournament in the store; `known` lists those there."""

    def __init__(self, tournament: str, known: list[str]) -> None:
        listed = ", ".join(known) if known else "none"
        super().__init__(f"unknown tournament {tournament!r}; tournaments: {listed}")
        self.tournament = tournament
        self.known = known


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
        self.done = 0
        """Tries that completed, as the runner saw them (for the progress line)."""
        self.failed_tries = 0
        self.store_gone = threading.Event()
        """A worker found the store gone: the others claim nothing more either."""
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
                self.done += 1
            else:
                self.failed_tries += 1
        self.report_progress(store, outcome)

    def error(self, worker: str, error: Exception) -> None:
        if isinstance(error, StoreGoneError):
            self.store_gone.set()
        with self.lock:
            self.summary.errors.append(f"{worker}: {error}")

    def report_progress(self, store: JobStore, last: JobOutcome | None = None) -> None:
        if self.on_progress is None:
            return
        try:
            counts = store.counts(self.options.tournament)
        except StoreError as error:
            log.debug("no progress counts: %s", error)
            return
        with self.lock:
            remaining = counts[JobState.PENDING] + counts[JobState.RUNNING]
            if self.claims_left is not None:
                remaining = min(remaining, self.claims_left + self.running)
            elapsed = time.monotonic() - self.started
            finished = self.summary.claimed
            eta = remaining * elapsed / finished if finished else None
            update = ProgressUpdate(
                done=self.done,
                failed=self.failed_tries,
                remaining=remaining,
                running=self.running,
                elapsed=elapsed,
                eta_seconds=eta,
                last=last,
            )
            self.on_progress(update)

    def read_summary(self, store: JobStore) -> None:
        """Fill `summary.jobs` from the store: the state of every job this run claimed."""
        names = list(dict.fromkeys(outcome.job_name for outcome in self.summary.outcomes))
        try:
            jobs = {name: store.get(name) for name in names}
        except SimCtrlError as error:
            log.error("cannot read the summary from the store: %s", error)
            self.summary.store_error = str(error)
            return
        self.summary.jobs = {name: job.status if job else None for name, job in jobs.items()}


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
        BadStoreUrlError: the URL names no store, or no SQLite file is there (a
            runner never creates a store: an empty one has nothing to run).
        UnknownTournamentError: `options.tournament` is not in the store.
    """
    shutdown = shutdown or Shutdown()
    run = _Run(options, on_progress)
    # Fail here, in the caller's thread, if the store is unusable or the tournament
    # unknown. This connection stays open to read the summary at the end.
    first = open_store(store_url, create=False)
    try:
        if options.tournament is not None and not first.tournament_exists(options.tournament):
            raise UnknownTournamentError(options.tournament, first.tournaments())
        run.report_progress(first)
        _cleanup(first, backend_factory)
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
        run.read_summary(first)
    finally:
        first.close()
    run.summary.wall_seconds = time.monotonic() - run.started
    run.summary.interrupted = shutdown.stop_claiming.is_set()
    return run.summary


def _cleanup(store: JobStore, backend_factory: BackendFactory) -> None:
    """Remove what games of dead claims left behind (a runner killed with SIGKILL)."""
    try:
        cleanup_leftovers(store, backend_factory())
    except Exception as error:  # the games can still run; the next start-up tries again
        log.warning("cleanup of dead claims' leftovers failed: %s", error)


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
        store = open_store(store_url, create=False)  # never a new file where one vanished
    except Exception as error:
        log.error("%s: cannot open the store: %s", name, error)
        run.error(name, error)
        return
    try:
        backend = backend_factory()
        while (
            not shutdown.stop_claiming.is_set()
            and not run.store_gone.is_set()
            and run.take_budget()
        ):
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
            if claim.job.tries > 1:  # an earlier try may have left something (a killed runner)
                _cleanup(store, lambda: backend)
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
    except StoreGoneError as error:
        log.error("%s stopped: %s", name, error)
        run.error(name, error)
    except Exception as error:
        log.exception("%s stopped", name)
        run.error(name, error)
    finally:
        store.close()


def _jobs_outstanding(store: JobStore, options: RunOptions) -> bool:
    """Jobs that may become claimable: pending (in their backoff) or running elsewhere."""
    counts = store.counts(options.tournament)
    return counts[JobState.PENDING] > 0 or counts[JobState.RUNNING] > 0
