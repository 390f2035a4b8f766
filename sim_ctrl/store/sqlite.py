"""The SQLite job store: the embedded default, one file shared by many runners.

`open_store` builds it for `sqlite:///abs/path`, `sqlite://rel/path` or a
plain path (the CLI default is a file in the user's data directory,
`sim_ctrl.config.default_db_url`). Several runner processes may open the same
file: the database runs in WAL mode, every write is one `BEGIN IMMEDIATE`
transaction (so writers queue on SQLite's lock, waiting up to
`BUSY_TIMEOUT_SECONDS`), and a claim settles expired leases and takes one job
inside a single transaction.

Layout: `jobs` keeps the queue fields as columns (the claim query filters and
sorts on them) and the rest of the job as a JSON `doc`; `reports` holds one
game report per completed job, tagged with the claim token that completed it;
`counters` holds the last job number reserved per tournament; `summaries`
the small summary of each report (`sim_ctrl.store.summary`), tagged with the
report's token, which print-results reads instead of the reports.

The file must be on a local disk: WAL needs memory shared between the
processes, which network filesystems do not give. A store remembers the
identity of the file it opened (device and inode) and checks it before and
after every transaction: if the file was deleted or replaced (say, by
`rm` and a new `create-tournament`), writes would go to the unlinked file
and be lost, so every call raises `StoreGoneError` instead. One connection per store
object, shared by threads behind a lock. sqlite3
errors become `StoreError` (temporary) naming the file and what to check.
"""

from __future__ import annotations

import json
import logging
import os
import sqlite3
import threading
import time
import uuid
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sim_ctrl.errors import BadStoreUrlError, StoreError, StoreGoneError
from sim_ctrl.store.base import DuplicateJobError, JobStore
from sim_ctrl.store.records import Claim, Failure, Job, JobParams, JobState, read_report
from sim_ctrl.store.summary import DETAILS, summarize

log = logging.getLogger(__name__)

BUSY_TIMEOUT_SECONDS = 30.0
"""Wall seconds a write waits for another process's transaction before it gives
up with a StoreError. Claims and completions take milliseconds; 30 s covers a
slow disk or a long tournament insert without hanging a runner forever."""

SCHEMA_VERSION = 2
"""`PRAGMA user_version` of the layout below; a newer file is refused. Layout 2
added the `summaries` table (a layout-1 file gets it when opened)."""

_IN_CHUNK = 500
"""Names per `IN (...)` list, well below SQLite's limit on bound variables."""

_SCHEMA = (
    """CREATE TABLE IF NOT EXISTS jobs (
        name TEXT PRIMARY KEY,
        tournament TEXT NOT NULL,
        status TEXT NOT NULL,
        seed INTEGER NOT NULL,
        tries INTEGER NOT NULL,
        max_tries INTEGER NOT NULL,
        claim_token TEXT NOT NULL DEFAULT '',
        claimed_by TEXT NOT NULL DEFAULT '',
        lease_expires REAL,
        last_failure_at REAL,
        created_at REAL NOT NULL,
        updated_at REAL NOT NULL,
        failures TEXT NOT NULL DEFAULT '[]',
        doc TEXT NOT NULL
    )""",
    "CREATE INDEX IF NOT EXISTS jobs_by_status ON jobs (status, name)",
    "CREATE INDEX IF NOT EXISTS jobs_by_tournament ON jobs (tournament, status, name)",
    "CREATE INDEX IF NOT EXISTS jobs_by_lease ON jobs (status, lease_expires)",
    "CREATE INDEX IF NOT EXISTS jobs_by_failure ON jobs (status, last_failure_at)",
    """CREATE TABLE IF NOT EXISTS reports (
        name TEXT PRIMARY KEY,
        tournament TEXT NOT NULL,
        token TEXT NOT NULL,
        stored_at REAL NOT NULL,
        report TEXT NOT NULL
    )""",
    "CREATE INDEX IF NOT EXISTS reports_by_tournament ON reports (tournament)",
    """CREATE TABLE IF NOT EXISTS counters (
        tournament TEXT PRIMARY KEY,
        last INTEGER NOT NULL
    )""",
    """CREATE TABLE IF NOT EXISTS summaries (
        name TEXT PRIMARY KEY,
        token TEXT NOT NULL,
        summary TEXT NOT NULL
    )""",
    # A report changed or removed by anything but complete() (another tool, a hand
    # edit, a damaged page rewritten) drops its summary, so the next read
    # summarises the report as it is now.
    """CREATE TRIGGER IF NOT EXISTS summaries_follow_report_updates
        AFTER UPDATE ON reports BEGIN DELETE FROM summaries WHERE name = OLD.name; END""",
    """CREATE TRIGGER IF NOT EXISTS summaries_follow_report_deletes
        AFTER DELETE ON reports BEGIN DELETE FROM summaries WHERE name = OLD.name; END""",
)

# Job fields kept as columns; the others go into the JSON `doc` column.
_COLUMNS = (
    "name",
    "tournament",
    "status",
    "seed",
    "tries",
    "max_tries",
    "claim_token",
    "claimed_by",
    "lease_expires",
    "last_failure_at",
    "created_at",
    "updated_at",
    "failures",
)


def _hint(error: sqlite3.Error) -> str:
    """What to check for an sqlite3 error, in the user's terms."""
    text = str(error).lower()
    if "unable to open" in text or "readonly" in text or "read-only" in text:
        return "is the folder writable?"
    if "locked" in text or "busy" in text:
        return (
            f"another process held the store for more than {BUSY_TIMEOUT_SECONDS:g} s; "
            "try again, or use MongoDB for many runners"
        )
    if "not a database" in text or "malformed" in text:
        return "is this file a sim_ctrl SQLite store?"
    if "disk" in text or "full" in text:
        return "is the disk full?"
    return "check the file and its folder"


def _dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"))


class SqliteJobStore(JobStore):
    """A `JobStore` in one SQLite file (or `:memory:`).

    Args:
        path: the database file; its folder and the file are created.

    Raises:
        StoreError: the folder or file cannot be created or opened.
    """

    def __init__(self, path: str | Path) -> None:
        self._memory = str(path) == ":memory:"
        self.path: Path = Path(path) if self._memory else Path(path).expanduser()
        self._lock = threading.RLock()
        self._conn = self._open()
        self._stat_path = os.path.abspath(self.path)  # as opened, even if the cwd changes
        self._identity = None if self._memory else self._file_identity()

    @classmethod
    def from_url(cls, url: str) -> SqliteJobStore:
        """`sqlite:///abs/path`, `sqlite://relative/path` or `sqlite://:memory:`.

        Raises:
            BadStoreUrlError: not of these forms.
            StoreError: the file cannot be created or opened.
        """
        if not url.startswith("sqlite://") or not url[len("sqlite://") :]:
            raise BadStoreUrlError(
                f"bad SQLite store URL {url!r}: use sqlite:///absolute/path.sqlite "
                "or sqlite://relative/path.sqlite"
            )
        return cls(url[len("sqlite://") :])

    # ---- connection and transactions ----------------------------------------
    def _error(self, what: str, error: sqlite3.Error) -> StoreError:
        return StoreError(f"cannot {what} SQLite store {self.path}: {error} — {_hint(error)}")

    def _file_identity(self) -> tuple[int, int] | None:
        """(st_dev, st_ino) of the file at `path` now; None when nothing is there."""
        try:
            info = os.stat(self._stat_path)
        except FileNotFoundError:
            return None
        except OSError as error:
            raise StoreError(
                f"cannot check SQLite store {self.path}: {error.strerror or error} — "
                "is its folder readable?"
            ) from error
        return (info.st_dev, info.st_ino)

    def _check_file(self) -> None:
        """Raise `StoreGoneError` if `path` is no longer the file this store opened."""
        if self._identity is None:
            return
        now = self._file_identity()
        if now == self._identity:
            return
        what = "deleted" if now is None else "replaced by another file"
        raise StoreGoneError(
            f"SQLite store {self.path} was {what} while this process used it: what it "
            "writes now is lost. Stop every runner, put the store back (or recreate the "
            "tournament) and run again"
        )

    def _open(self) -> sqlite3.Connection:
        if not self._memory:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as error:
                raise StoreError(
                    f"cannot create the folder of SQLite store {self.path}: "
                    f"{error.strerror or error} — is {self.path.parent} a writable folder?"
                ) from error
        conn: sqlite3.Connection | None = None
        try:
            conn = sqlite3.connect(
                str(self.path),
                timeout=BUSY_TIMEOUT_SECONDS,
                isolation_level=None,  # we issue BEGIN IMMEDIATE / COMMIT ourselves
                check_same_thread=False,  # shared by threads behind self._lock
            )
            conn.row_factory = sqlite3.Row
            conn.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_SECONDS * 1000)}")
            if not self._memory:
                conn.execute("PRAGMA journal_mode = WAL")
                # WAL + NORMAL never corrupts the file; a power cut may lose the last
                # commits, which the queue survives (a lost claim's game runs again).
                conn.execute("PRAGMA synchronous = NORMAL")
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            if version > SCHEMA_VERSION:
                conn.close()
                raise StoreError(
                    f"SQLite store {self.path} has layout {version}, this sim_ctrl "
                    f"knows {SCHEMA_VERSION}: upgrade sim_ctrl"
                )
            if version < SCHEMA_VERSION:
                conn.execute("BEGIN IMMEDIATE")
                for statement in _SCHEMA:
                    conn.execute(statement)
                conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                conn.execute("COMMIT")
        except sqlite3.Error as error:
            if conn is not None:
                conn.close()
            raise self._error("open", error) from error
        return conn

    @contextmanager
    def _write(self, what: str) -> Iterator[sqlite3.Connection]:
        """One `BEGIN IMMEDIATE` … `COMMIT` transaction; rolled back on any error."""
        with self._lock:
            self._check_file()
            conn = self._conn
            try:
                conn.execute("BEGIN IMMEDIATE")
            except sqlite3.Error as error:
                raise self._error(what, error) from error
            try:
                yield conn
                self._check_file()  # deleted while we waited for the lock: do not commit
                conn.execute("COMMIT")
            except BaseException as error:
                if conn.in_transaction:
                    try:
                        conn.execute("ROLLBACK")
                    except sqlite3.Error:
                        log.exception("rollback failed on %s", self.path)
                if isinstance(error, sqlite3.Error):
                    raise self._error(what, error) from error
                raise

    @contextmanager
    def _read(self, what: str) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._check_file()
            try:
                yield self._conn
            except sqlite3.Error as error:
                raise self._error(what, error) from error

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    # ---- rows <-> jobs -------------------------------------------------------
    @staticmethod
    def _row(job: Job, now: float) -> tuple[Any, ...]:
        doc = job.to_doc()
        doc["created_at"] = job.created_at or now
        doc["updated_at"] = job.updated_at or doc["created_at"]
        doc["failures"] = _dumps(doc["failures"])
        rest = {key: value for key, value in doc.items() if key not in _COLUMNS}
        return (*(doc[column] for column in _COLUMNS), _dumps(rest))

    @staticmethod
    def _job(row: sqlite3.Row) -> Job:
        doc: dict[str, Any] = json.loads(row["doc"])
        for column in _COLUMNS:
            doc[column] = row[column]
        doc["failures"] = json.loads(row["failures"])
        return Job.from_doc(doc)

    # ---- writing jobs --------------------------------------------------------
    def reserve_numbers(self, tournament: str, count: int) -> int:
        if count < 1:
            raise ValueError(f"reserve at least one number, not {count}")
        with self._write("reserve job numbers in") as conn:
            row = conn.execute(
                "SELECT last FROM counters WHERE tournament = ?", (tournament,)
            ).fetchone()
            last = row["last"] if row else 0
            conn.execute(
                "INSERT INTO counters (tournament, last) VALUES (?, ?) "
                "ON CONFLICT (tournament) DO UPDATE SET last = excluded.last",
                (tournament, last + count),
            )
        return int(last) + 1

    def add_jobs(self, jobs: Sequence[Job]) -> None:
        if not jobs:
            return
        now = time.time()
        rows = [self._row(job, now) for job in jobs]
        names = [job.name for job in jobs]
        twice = sorted(name for name, seen in Counter(names).items() if seen > 1)
        if twice:
            raise DuplicateJobError.of(twice)
        placeholders = ", ".join("?" * (len(_COLUMNS) + 1))
        with self._write("add jobs to") as conn:
            taken: list[str] = []
            for start in range(0, len(names), _IN_CHUNK):
                chunk = names[start : start + _IN_CHUNK]
                taken += [
                    row["name"]
                    for row in conn.execute(
                        f"SELECT name FROM jobs WHERE name IN ({', '.join('?' * len(chunk))})",
                        chunk,
                    )
                ]
            if taken:
                raise DuplicateJobError.of(sorted(taken))
            conn.executemany(
                f"INSERT INTO jobs ({', '.join(_COLUMNS)}, doc) VALUES ({placeholders})", rows
            )
        log.info("added %d job(s) to %s", len(rows), self.path)

    def tournament_exists(self, tournament: str) -> bool:
        with self._read("read") as conn:
            row = conn.execute(
                "SELECT 1 FROM jobs WHERE tournament = ? LIMIT 1", (tournament,)
            ).fetchone()
        return row is not None

    def tournaments(self) -> list[str]:
        with self._read("read") as conn:
            rows = conn.execute("SELECT DISTINCT tournament FROM jobs ORDER BY tournament")
            return [row["tournament"] for row in rows]

    # ---- reading -------------------------------------------------------------
    def get(self, name: str) -> Job | None:
        with self._read("read") as conn:
            row = conn.execute("SELECT * FROM jobs WHERE name = ?", (name,)).fetchone()
        return None if row is None else self._job(row)

    def list_jobs(
        self, tournament: str | None = None, states: Iterable[JobState] | None = None
    ) -> list[Job]:
        where, args = ["1 = 1"], []
        if tournament is not None:
            where.append("tournament = ?")
            args.append(tournament)
        if states is not None:
            wanted = [str(JobState(state)) for state in states]
            if not wanted:
                return []
            where.append(f"status IN ({', '.join('?' * len(wanted))})")
            args += wanted
        with self._read("read") as conn:
            rows = conn.execute(
                f"SELECT * FROM jobs WHERE {' AND '.join(where)} ORDER BY name", args
            ).fetchall()
        return [self._job(row) for row in rows]

    def counts(self, tournament: str | None = None) -> dict[JobState, int]:
        sql = "SELECT status, COUNT(*) AS n FROM jobs"
        args: tuple[str, ...] = ()
        if tournament is not None:
            sql += " WHERE tournament = ?"
            args = (tournament,)
        result = dict.fromkeys(JobState, 0)
        with self._read("read") as conn:
            for row in conn.execute(sql + " GROUP BY status", args):
                result[JobState(row["status"])] = int(row["n"])
        return result

    # A report counts only while its job is completed by the token that stored it,
    # so a report left over from before a requeue is never shown.
    _REPORTS = (
        "SELECT r.name, r.report FROM reports r JOIN jobs j ON j.name = r.name "
        "AND j.claim_token = r.token AND j.status = 'completed'"
    )

    def report(self, name: str) -> dict[str, Any] | None:
        with self._read("read") as conn:
            row = conn.execute(self._REPORTS + " WHERE r.name = ?", (name,)).fetchone()
        return None if row is None else read_report(row["report"])

    def reports(self, tournament: str) -> dict[str, dict[str, Any]]:
        with self._read("read") as conn:
            rows = conn.execute(
                self._REPORTS + " WHERE r.tournament = ? ORDER BY r.name", (tournament,)
            ).fetchall()
        return {row["name"]: read_report(row["report"]) for row in rows}

    def _stored_summaries(self, tournament: str, brief: bool = False) -> dict[str, tuple[str, Any]]:
        # From the jobs and summaries tables only: the reports table's rows are
        # large, and touching 2,000 of them costs more than the rest of print-results.
        # json_remove (SQLite's JSON1, built in since 3.38) drops the lists in C
        column = (
            "json_remove(s.summary, " + ", ".join(f"'$.{k}'" for k in DETAILS) + ")"
            if brief
            else "s.summary"
        )
        with self._read("read") as conn:
            rows = conn.execute(
                f"SELECT j.name, j.claim_token, {column} AS summary FROM jobs j "
                "LEFT JOIN summaries s ON s.name = j.name AND s.token = j.claim_token "
                "WHERE j.tournament = ? AND j.status = 'completed' ORDER BY j.name",
                (tournament,),
            ).fetchall()
        return {
            row["name"]: (row["claim_token"], row["summary"] and read_report(row["summary"]))
            for row in rows
        }

    def _save_summaries(self, summaries: Mapping[str, tuple[str, dict[str, Any]]]) -> None:
        with self._write("store report summaries in") as conn:
            conn.executemany(
                "INSERT OR REPLACE INTO summaries (name, token, summary) VALUES (?, ?, ?)",
                [(name, token, _dumps(summary)) for name, (token, summary) in summaries.items()],
            )

    # ---- the queue -----------------------------------------------------------
    def _settle_expired(self, conn: sqlite3.Connection, now: float) -> None:
        """Count every running job whose lease ran out as a failed try, claimable at
        once: its runner died, and the retry backoff is for games that failed."""
        rows = conn.execute(
            "SELECT name, tries, max_tries, claimed_by, failures FROM jobs "
            "WHERE status = 'running' AND lease_expires <= ?",
            (now,),
        ).fetchall()
        for row in rows:
            worker = row["claimed_by"]
            failure = Failure(
                attempt=row["tries"],
                reason=f"lease expired (runner {worker or '?'} did not report back)",
                at=now,
                worker=worker,
            )
            state = _record_failed_try(conn, row, row["name"], failure, now, backoff=False)
            log.warning("%s: %s; now %s", row["name"], failure.reason, state)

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
        now = time.time() if now is None else now
        sql = "SELECT name FROM jobs WHERE status = 'pending'"
        args: list[Any] = []
        if tournament is not None:
            sql += " AND tournament = ?"
            args.append(tournament)
        if not include_recently_failed:
            sql += " AND (last_failure_at IS NULL OR last_failure_at <= ?)"
            args.append(now - retry_backoff_seconds)
        token = uuid.uuid4().hex
        with self._write("claim a job in") as conn:
            self._settle_expired(conn, now)
            row = conn.execute(sql + " ORDER BY name LIMIT 1", args).fetchone()
            if row is None:
                return None
            conn.execute(
                "UPDATE jobs SET status = 'running', tries = tries + 1, claim_token = ?, "
                "claimed_by = ?, lease_expires = ?, updated_at = ? WHERE name = ?",
                (token, worker, now + lease_seconds, now, row["name"]),
            )
            job = self._job(
                conn.execute("SELECT * FROM jobs WHERE name = ?", (row["name"],)).fetchone()
            )
        return Claim(job=job, token=token, worker=worker)

    def heartbeat(
        self, name: str, token: str, lease_seconds: float, now: float | None = None
    ) -> bool:
        now = time.time() if now is None else now
        with self._write("extend a lease in") as conn:
            cursor = conn.execute(
                "UPDATE jobs SET lease_expires = ?, updated_at = ? "
                "WHERE name = ? AND claim_token = ? AND status = 'running'",
                (now + lease_seconds, now, name, token),
            )
            return cursor.rowcount == 1

    def complete(
        self, name: str, token: str, report: dict[str, Any], now: float | None = None
    ) -> bool:
        now = time.time() if now is None else now
        text = _dumps(report)
        summary = _dumps(summarize(report))
        if not token:
            return False
        with self._write("complete a job in") as conn:
            cursor = conn.execute(
                "UPDATE jobs SET status = 'completed', lease_expires = NULL, updated_at = ? "
                "WHERE name = ? AND claim_token = ? AND status = 'running'",
                (now, name, token),
            )
            if cursor.rowcount == 0:
                # A repeat by the runner that completed it is fine; its report stays.
                row = conn.execute(
                    "SELECT status FROM jobs WHERE name = ? AND claim_token = ?", (name, token)
                ).fetchone()
                return row is not None and row["status"] == JobState.COMPLETED
            tournament = conn.execute(
                "SELECT tournament FROM jobs WHERE name = ?", (name,)
            ).fetchone()["tournament"]
            conn.execute(
                "INSERT OR REPLACE INTO reports (name, tournament, token, stored_at, report) "
                "VALUES (?, ?, ?, ?, ?)",
                (name, tournament, token, now, text),
            )
            conn.execute(
                "INSERT OR REPLACE INTO summaries (name, token, summary) VALUES (?, ?, ?)",
                (name, token, summary),
            )
        return True

    def fail(
        self,
        name: str,
        token: str,
        reason: str,
        now: float | None = None,
        *,
        permanent: bool = False,
    ) -> JobState | None:
        now = time.time() if now is None else now
        if not token:
            return None
        with self._write("record a failure in") as conn:
            row = conn.execute(
                "SELECT tries, max_tries, claimed_by, failures FROM jobs "
                "WHERE name = ? AND claim_token = ? AND status = 'running'",
                (name, token),
            ).fetchone()
            if row is None:
                return None
            failure = Failure(row["tries"], reason, now, row["claimed_by"])
            state = _record_failed_try(conn, row, name, failure, now, permanent=permanent)
        log.info("%s: try %d failed (%s); now %s", name, failure.attempt, reason, state)
        return state

    # ---- operator actions ----------------------------------------------------
    def cancel(self, names: Iterable[str] | None = None, tournament: str | None = None) -> int:
        if names is None and tournament is None:
            raise ValueError("name the jobs or the tournament to cancel")
        now = time.time()
        sql = "UPDATE jobs SET status = 'cancelled', updated_at = ? WHERE status = 'pending'"
        extra: list[Any] = []
        if tournament is not None:
            sql += " AND tournament = ?"
            extra.append(tournament)
        cancelled = 0
        with self._write("cancel jobs in") as conn:
            if names is None:
                cancelled = conn.execute(sql, [now, *extra]).rowcount
            else:
                wanted = list(names)
                for start in range(0, len(wanted), _IN_CHUNK):
                    chunk = wanted[start : start + _IN_CHUNK]
                    cancelled += conn.execute(
                        f"{sql} AND name IN ({', '.join('?' * len(chunk))})",
                        [now, *extra, *chunk],
                    ).rowcount
        return cancelled

    def update_params(self, name: str, params: JobParams) -> bool:
        now = time.time()
        with self._write("update a job in") as conn:
            row = conn.execute(
                "SELECT doc FROM jobs WHERE name = ? AND status = 'pending'", (name,)
            ).fetchone()
            if row is None:
                return False
            doc = json.loads(row["doc"])
            doc["params"] = params.to_doc()
            conn.execute(
                "UPDATE jobs SET doc = ?, updated_at = ? WHERE name = ?", (_dumps(doc), now, name)
            )
        return True

    def requeue(self, name: str, reason: str, now: float | None = None) -> bool:
        now = time.time() if now is None else now
        with self._write("requeue a job in") as conn:
            row = conn.execute(
                "SELECT failures FROM jobs WHERE name = ? AND status IN "
                "('completed', 'failed', 'cancelled')",
                (name,),
            ).fetchone()
            if row is None:
                return False
            note = Failure(attempt=0, reason=f"requeued: {reason}", at=now)
            conn.execute(
                "UPDATE jobs SET status = 'pending', tries = 0, failures = ?, claim_token = '', "
                "claimed_by = '', lease_expires = NULL, last_failure_at = NULL, updated_at = ? "
                "WHERE name = ?",
                (_dumps([*json.loads(row["failures"]), note.to_doc()]), now, name),
            )
            conn.execute("DELETE FROM reports WHERE name = ?", (name,))
            conn.execute("DELETE FROM summaries WHERE name = ?", (name,))
        log.info("%s: requeued (%s)", name, reason)
        return True


def _record_failed_try(
    conn: sqlite3.Connection,
    row: sqlite3.Row,
    name: str,
    failure: Failure,
    now: float,
    *,
    permanent: bool = False,
    backoff: bool = True,
) -> JobState:
    """Append `failure` and send the running job back to pending, or to failed
    once its tries are used up (or at once when `permanent`). With `backoff`
    the job waits out the retry backoff (`last_failure_at` = now); without
    (an expired lease) it is claimable at once. `row` holds the job's tries,
    max_tries, claimed_by and failures. Returns the new state."""
    retry = row["tries"] < row["max_tries"] and not permanent
    state = JobState.PENDING if retry else JobState.FAILED
    conn.execute(
        "UPDATE jobs SET status = ?, failures = ?, "
        "last_failure_at = CASE WHEN ? THEN ? ELSE last_failure_at END, claim_token = '', "
        "claimed_by = ?, lease_expires = NULL, updated_at = ? WHERE name = ?",
        (
            str(state),
            _dumps([*json.loads(row["failures"]), failure.to_doc()]),
            backoff,
            now,
            row["claimed_by"] if state is JobState.FAILED else "",
            now,
            name,
        ),
    )
    return state
