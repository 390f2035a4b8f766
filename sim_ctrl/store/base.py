"""The `JobStore` contract that every store implements identically.

Semantics (DESIGN "Job states", issue 4):
- job names are unique; a tournament is stored whole or not at all;
- `claim` is one atomic operation: it first settles expired leases (an
  expired running job counts as a failed try: back to pending, or failed
  after max_tries), then takes the first pending job (by name) that is not
  in its retry backoff, sets it running with a fresh claim token and a
  lease, and counts the try;
- `heartbeat`, `complete` and `fail` act only for the current token (a
  token stays current after its lease ran out until a claim settles it);
- a completed job has exactly one report.

`open_store(url)` picks the implementation: `sqlite:///path` (or a plain
path) or `mongodb://...`. Called by the CLI and the runner; the contract
tests in tests/test_store_contract.py run against every store.
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from sim_ctrl.store.records import Claim, Job, JobParams, JobState

log = logging.getLogger(__name__)


class JobStore(abc.ABC):
    """A queue of game jobs and their reports."""

    # ---- writing jobs -------------------------------------------------
    @abc.abstractmethod
    def reserve_numbers(self, tournament: str, count: int) -> int:
        """Atomically reserve `count` consecutive job numbers of `tournament`;
        return the first (numbers start at 1 and are never reused)."""

    @abc.abstractmethod
    def add_jobs(self, jobs: Sequence[Job]) -> None:
        """Store all of `jobs` or none (a duplicate name stores nothing).

        Raises:
            DuplicateJobError: a name exists already (nothing was stored).
        """

    @abc.abstractmethod
    def tournament_exists(self, tournament: str) -> bool: ...

    @abc.abstractmethod
    def tournaments(self) -> list[str]: ...

    # ---- reading -----------------------------------------------------------
    @abc.abstractmethod
    def get(self, name: str) -> Job | None: ...

    @abc.abstractmethod
    def list_jobs(
        self, tournament: str | None = None, states: Iterable[JobState] | None = None
    ) -> list[Job]:
        """Jobs sorted by name."""

    @abc.abstractmethod
    def counts(self, tournament: str | None = None) -> dict[JobState, int]:
        """How many jobs are in each state (all states present, maybe 0)."""

    @abc.abstractmethod
    def report(self, name: str) -> dict[str, Any] | None:
        """The game report of a completed job."""

    @abc.abstractmethod
    def reports(self, tournament: str) -> dict[str, dict[str, Any]]:
        """All reports of a tournament, by job name."""

    def summaries(self, tournament: str, *, brief: bool = False) -> dict[str, dict[str, Any]]:
        """The report summary (`sim_ctrl.store.summary.summarize`) of every
        completed job of a tournament, by job name: what print-results reads
        instead of the whole reports.

        A job completed before summaries existed (or with an older summary
        layout) gets its summary computed from its report now and stored with
        it; when storing fails (a read-only store) the summary is still
        returned and the failure logged. With `brief` the stored summaries come
        without their per-entry lists (`summary.DETAILS`: point entries, orders,
        deliveries), which the standings do not read.

        Raises:
            StoreError: reading failed.
        """
        from sim_ctrl.errors import StoreError
        from sim_ctrl.store.summary import is_current, summarize

        result: dict[str, dict[str, Any]] = {}
        backfill: dict[str, tuple[str, dict[str, Any]]] = {}
        for name, (token, summary) in self._stored_summaries(tournament, brief).items():
            if is_current(summary):
                assert summary is not None
                result[name] = dict(summary)
                continue
            report = self.report(name)
            if report is None:  # requeued meanwhile
                continue
            result[name] = summarize(report)
            backfill[name] = (token, result[name])
        if backfill:
            try:
                self._save_summaries(backfill)
                log.info("stored %d missing report summaries of %s", len(backfill), tournament)
            except StoreError as error:
                log.warning("could not store %d report summaries: %s", len(backfill), error)
        return result

    @abc.abstractmethod
    def _stored_summaries(
        self, tournament: str, brief: bool = False
    ) -> dict[str, tuple[str, Mapping[str, Any] | None]]:
        """Every completed job of a tournament, by name: (its claim token, the
        summary stored with that token or None). `summaries` reads the report
        of a job without one (and skips a completed job with no report).
        `brief`: leave out the `summary.DETAILS` fields (a store may ignore it)."""

    @abc.abstractmethod
    def _save_summaries(self, summaries: Mapping[str, tuple[str, dict[str, Any]]]) -> None:
        """Store summaries by job name, each with the token of the report it
        summarises (a report replaced since keeps no stale summary)."""

    # ---- the queue -------------------------------------------------------
    @abc.abstractmethod
    def claim(
        self,
        worker: str,
        *,
        tournament: str | None = None,
        lease_seconds: float,
        retry_backoff_seconds: float,
        include_recently_failed: bool = False,
        now: float | None = None,
    ) -> Claim | None:
        """Claim the next runnable job, or None when there is none right now."""

    @abc.abstractmethod
    def heartbeat(
        self, name: str, token: str, lease_seconds: float, now: float | None = None
    ) -> bool:
        """Extend the lease; False if the token is no longer current."""

    @abc.abstractmethod
    def complete(
        self, name: str, token: str, report: dict[str, Any], now: float | None = None
    ) -> bool:
        """Mark completed and store the report; False (nothing stored) if the
        token is no longer current.

        Idempotent for the token that completed the job: a repeat (say, after a
        lost reply) returns True and keeps the report stored first."""

    @abc.abstractmethod
    def fail(
        self,
        name: str,
        token: str,
        reason: str,
        now: float | None = None,
        *,
        permanent: bool = False,
    ) -> JobState | None:
        """Record a failed try: pending again (tries < max_tries) or failed;
        with `permanent` (retrying cannot help) failed at once.
        Returns the new state, or None if the token is no longer current."""

    # ---- operator actions ----------------------------------------------------
    @abc.abstractmethod
    def cancel(self, names: Iterable[str] | None = None, tournament: str | None = None) -> int:
        """Cancel pending jobs (by name, or all of a tournament); return how many.

        Raises:
            ValueError: neither names nor a tournament given (cancelling
                everything is never the default).
        """

    @abc.abstractmethod
    def update_params(self, name: str, params: JobParams) -> bool:
        """Replace the parameters of a pending job; False if it is not pending."""

    @abc.abstractmethod
    def requeue(self, name: str, reason: str, now: float | None = None) -> bool:
        """Send a completed, failed or cancelled job back to pending with fresh
        tries, dropping its report (print-results --requeue-invalid, requeue-jobs).

        Earlier failures are kept and a note `Failure(attempt=0, reason=
        "requeued: <reason>")` is appended (attempt 0: not a try); the retry
        backoff is cleared. False if the job is not completed, failed or cancelled."""

    def close(self) -> None:  # noqa: B027 - a no-op unless a store holds connections
        """Release connections."""


class DuplicateJobError(Exception):
    """A job name is taken already; `names` lists the taken names."""

    def __init__(self, message: str, names: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.names = list(names)

    @classmethod
    def of(cls, names: Sequence[str]) -> DuplicateJobError:
        """The error both stores raise for `names` (sorted by the caller)."""
        shown = ", ".join(names[:5]) + (f" (and {len(names) - 5} more)" if len(names) > 5 else "")
        return cls(f"job name(s) taken already, nothing was stored: {shown}", names)


def open_store(url: str, *, create: bool = True) -> JobStore:
    """Open the store a URL names.

    `sqlite:///abs/path.sqlite`, `sqlite://relative.sqlite` or a plain path
    gives SQLite (the file and its folder are created); `mongodb://…` or
    `mongodb+srv://…` gives MongoDB through pymongo (database from the URL
    path, default `sim_ctrl`); `mongomock://` an in-memory MongoDB for tests.

    With `create=False` (the read-only commands) a missing SQLite file is an
    error instead of a new, empty store.

    Raises:
        BadStoreUrlError: any other scheme, with the accepted forms, or a
            missing SQLite file with `create=False`.
    """
    from sim_ctrl.errors import BadStoreUrlError

    if url.startswith(("mongodb://", "mongodb+srv://", "mongomock://")):
        from sim_ctrl.store.mongo import MongoJobStore

        return MongoJobStore.from_url(url)
    if url.startswith("sqlite:"):
        from sim_ctrl.store.sqlite import SqliteJobStore

        if not create:
            _require_file(url[len("sqlite://") :])
        return SqliteJobStore.from_url(url)
    if "://" in url:
        raise BadStoreUrlError(
            f"unsupported store URL {url!r}: use sqlite:///path/to/jobs.sqlite, a file path, "
            "or mongodb://host:port/database"
        )
    from sim_ctrl.store.sqlite import SqliteJobStore

    if not create:
        _require_file(url)
    return SqliteJobStore(url)


def _require_file(path: str) -> None:
    from pathlib import Path

    from sim_ctrl.errors import BadStoreUrlError

    if path != ":memory:" and not Path(path).expanduser().exists():
        raise BadStoreUrlError(
            f"no job store at {path}: create a tournament first (create-tournament) "
            "or point --db / SIM_CTRL_DB at the store you used"
        )
