"""The MongoDB job store, for runners on many machines (a cluster's database).

`open_store` builds it for `mongodb://…` / `mongodb+srv://…` URLs (through
pymongo; the database is the URL's path, default `sim_ctrl`) and for
`mongomock://`, an in-memory MongoDB the contract tests use. This is the only
module that imports pymongo or mongomock (DESIGN: one module per heavy client).

Collections: `jobs` (one document per job, `Job.to_doc()`, unique on name),
`reports` (one per completed job, unique on name, tagged with the claim
token that completed it), `counters` (the last job number per tournament)
and `store` (one document: the store's identity, a random id drawn when the
database was first used). The report's small summary, which print-results
reads without the report, is kept inside the stored report object under
`SUMMARY_FIELD` (taken out again when the report is read): whatever replaces
the report behind the store (`$set` of `report`, a `replace_one`) replaces or
drops its summary with it, and the next read summarises the report as it is
then — as the SQLite store's triggers do. (A `$set` of one field *inside* a
report keeps the summary: MongoDB has no triggers.) A summary beside the
report, as stores before this layout kept it, is recomputed once and moved
inside.

A database dropped while a runner uses it (by hand, or a MongoDB whose
volume was lost and started empty) would be recreated silently by the next
write, and the runner would report "0 completed" and exit 0; so would a
dropped `jobs`, `reports` or `counters` collection (a job or report asked
for by name that is not there is a normal answer, so no read can tell; the
reports would be lost, the numbering would restart). So each of the three
carries a marker: an index on a field no document has, named after the
store's identity (`_mark_index`; sparse, so it holds no entries), made at
open. Indexes live and die with their collection, and every write first
lists the indexes of the collection it writes (one small command: `jobs`;
`counters` to reserve numbers; `reports` to complete a job, whose update of
the job checks `jobs` only when it matches nothing) and raises
`StoreGoneError` when the marker is gone: the database or the collection was
dropped (the identity document then says which, for the message). The
runner then stops, as with a deleted SQLite file. A collection dropped and
then made again by another process opening the store carries the marker
again, and the runners go on with what is in it.
Every queue step is a single-document atomic operation; a claim is one
`find_one_and_update` (after settling expired leases one job at a time, each
guarded by its token). Queries stay plain and anything summarised is
summed in Python (mongomock does not evaluate every aggregation expression).

Limitation: without a replica set MongoDB has no multi-document transaction,
so `add_jobs` checks the names first, inserts in order and, if a concurrent
writer took a name meanwhile, deletes what it inserted before raising
`DuplicateJobError`; readers may glimpse part of such a batch, and a crash in
that window leaves it partly stored. Documents are stored as their JSON form
(int keys become strings, tuples lists), the same as in the SQLite store.

Mongomock (tests, benchmark) runs `find_one_and_update` as a find and then an
update, so it is not atomic across threads the way a server is: test
concurrency on SQLite, or against a real server.
"""

from __future__ import annotations

import json
import logging
import re
import time
import uuid
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any
from urllib.parse import urlsplit

import pymongo
import pymongo.errors
from pymongo import ReturnDocument

from sim_ctrl.errors import BadStoreUrlError, StoreError, StoreGoneError
from sim_ctrl.store.base import DuplicateJobError, JobStore
from sim_ctrl.store.records import (
    REQUEUEABLE_STATES,
    Claim,
    Failure,
    Job,
    JobParams,
    JobState,
    read_report,
)
from sim_ctrl.store.summary import BRIEF, summarize

log = logging.getLogger(__name__)

SERVER_SELECTION_TIMEOUT_MS = 5000
"""Milliseconds pymongo looks for a server before an operation fails. Short, so
a wrong URL or a stopped server is reported in seconds, not after 30 s."""

DEFAULT_DATABASE = "sim_ctrl"
"""The database when the URL names none (mongodb://host:27017)."""

_NO_ID = {"_id": False}
IDENTITY = "identity"
"""`_id` of the store's identity document in the `store` collection."""
SUMMARY_FIELD = "sim_ctrl:summary"
"""The key of a stored report object under which its summary is kept (never a
report field: a game report's keys are lower-case words and dashes)."""


def _report_of(doc: Mapping[str, Any]) -> dict[str, Any]:
    """The stored report of a `reports` document, without its summary."""
    value = doc["report"]
    if isinstance(value, dict) and SUMMARY_FIELD in value:
        value = {k: v for k, v in value.items() if k != SUMMARY_FIELD}
    return read_report(value)


def _json(value: Any) -> Any:
    """`value` as JSON would store it, so both stores give back the same data."""
    return json.loads(json.dumps(value))


def _redact(url: str) -> str:
    """The URL without its password, fit for messages and logs."""
    return re.sub(r"(//[^:/@]+):[^@/]*@", r"\1:***@", url)


class MongoJobStore(JobStore):
    """A `JobStore` in a MongoDB database.

    Args:
        client: a `pymongo.MongoClient` (or a `mongomock.MongoClient`).
        database: the database name.
        url: the URL the client was made from, for messages (password redacted).

    Raises:
        StoreError: the server cannot be reached (creating the indexes fails).
    """

    def __init__(self, client: Any, database: str = DEFAULT_DATABASE, *, url: str = "") -> None:
        self._client = client
        self.where = _redact(url) if url else f"database {database}"
        db = client[database]
        self._jobs = db["jobs"]
        self._reports = db["reports"]
        self._counters = db["counters"]
        self._meta = db["store"]
        with self._errors("open"):
            self._identity = self._own_identity()
            self._mark = _mark_index(self._identity)
            for marked in (self._jobs, self._reports, self._counters):
                marked.create_index([(self._mark, 1)], name=self._mark, sparse=True)
            self._jobs.create_index("name", unique=True)
            self._jobs.create_index([("status", 1), ("name", 1)])
            self._jobs.create_index([("tournament", 1), ("status", 1), ("name", 1)])
            self._jobs.create_index([("status", 1), ("lease_expires", 1)])
            self._reports.create_index("name", unique=True)
            self._reports.create_index("tournament")

    @classmethod
    def from_url(
        cls, url: str, *, server_selection_timeout_ms: int = SERVER_SELECTION_TIMEOUT_MS
    ) -> MongoJobStore:
        """`mongodb://host[:port]/[database]`, `mongodb+srv://…` or `mongomock://[/database]`.

        Raises:
            BadStoreUrlError: pymongo rejects the URL.
            StoreError: no server answers within the timeout.
        """
        if url.startswith("mongomock://"):
            try:
                import mongomock  # a test dependency, imported only when asked for
            except ImportError as error:
                raise BadStoreUrlError(
                    "mongomock:// needs the mongomock package (the dev extra: "
                    "pip install -e '.[dev]')"
                ) from error

            database = urlsplit(url).path.strip("/") or DEFAULT_DATABASE
            return cls(mongomock.MongoClient(), database, url=url)
        try:
            client: pymongo.MongoClient[dict[str, Any]] = pymongo.MongoClient(
                url, serverSelectionTimeoutMS=server_selection_timeout_ms
            )
            database = client.get_default_database(DEFAULT_DATABASE).name
        except (pymongo.errors.ConfigurationError, ValueError) as error:
            raise BadStoreUrlError(
                f"bad MongoDB store URL {_redact(url)}: {error} "
                "(expected mongodb://host:port/database)"
            ) from error
        try:
            return cls(client, database, url=url)
        except StoreError:
            client.close()
            raise

    @contextmanager
    def _errors(self, what: str) -> Iterator[None]:
        """Turn pymongo errors into StoreError naming the server and what to check."""
        try:
            yield
        except pymongo.errors.ServerSelectionTimeoutError as error:
            detail = _first_clause(str(error))
            raise StoreError(
                f"cannot reach MongoDB at {self.where} ({what}): {detail} — "
                "is the server running and the URL right?"
            ) from error
        except pymongo.errors.PyMongoError as error:
            raise StoreError(f"cannot {what} MongoDB store {self.where}: {error}") from error

    def _own_identity(self) -> str:
        """The store's identity id, drawn now if the database has none yet."""
        drawn = {"id": uuid.uuid4().hex, "created_at": time.time()}
        try:
            doc = self._meta.find_one_and_update(
                {"_id": IDENTITY},
                {"$setOnInsert": drawn},
                upsert=True,
                return_document=ReturnDocument.AFTER,
            )
        except pymongo.errors.DuplicateKeyError:  # another process drew it meanwhile
            doc = self._meta.find_one({"_id": IDENTITY})
        return str(doc["id"])

    def _check_store(self, collection: Any) -> None:
        """Raise `StoreGoneError` if the database or its `collection` (jobs, reports,
        counters) is no longer the one this store opened (its marker index is gone)."""
        if self._mark in collection.index_information():
            return
        doc = self._meta.find_one({"_id": IDENTITY})
        if doc is None:
            what = "was dropped"
        elif doc.get("id") != self._identity:
            what = "was dropped and created again"
        else:
            what = f"lost its {collection.name} collection (dropped)"
        raise StoreGoneError(
            f"MongoDB store {self.where} {what} while this process used it: what it "
            "writes now is lost. Stop every runner, restore the database (or recreate "
            "the tournament) and run again"
        )

    @contextmanager
    def _writing(self, what: str, collection: Any = None) -> Iterator[None]:
        """`_errors`, after checking that the store, and the collection written
        (default `jobs`), are still the ones opened."""
        with self._errors(what):
            self._check_store(self._jobs if collection is None else collection)
            yield

    def close(self) -> None:
        self._client.close()

    @staticmethod
    def _job(doc: dict[str, Any]) -> Job:
        return Job.from_doc({key: value for key, value in doc.items() if key != "_id"})

    # ---- writing jobs --------------------------------------------------------
    def reserve_numbers(self, tournament: str, count: int) -> int:
        if count < 1:
            raise ValueError(f"reserve at least one number, not {count}")
        with self._writing("reserve job numbers in", self._counters):
            doc = self._counters.find_one_and_update(
                {"_id": tournament},
                {"$inc": {"last": count}},
                upsert=True,
                return_document=ReturnDocument.AFTER,
            )
        return int(doc["last"]) - count + 1

    def add_jobs(self, jobs: Sequence[Job]) -> None:
        if not jobs:
            return
        now = time.time()
        docs = []
        for job in jobs:
            doc = _json(job.to_doc())
            doc["created_at"] = job.created_at or now
            doc["updated_at"] = job.updated_at or doc["created_at"]
            docs.append(doc)
        names = [doc["name"] for doc in docs]
        twice = sorted(name for name, seen in Counter(names).items() if seen > 1)
        if twice:
            raise DuplicateJobError.of(twice)
        with self._writing("add jobs to"):
            taken = [d["name"] for d in self._jobs.find({"name": {"$in": names}}, {"name": True})]
            if taken:
                raise DuplicateJobError.of(sorted(taken))
            try:
                self._jobs.insert_many(docs, ordered=True)
            except pymongo.errors.BulkWriteError as error:
                # Someone took a name since the check: undo our part of the batch.
                inserted = int(error.details.get("nInserted", 0))
                if inserted:
                    self._jobs.delete_many({"name": {"$in": names[:inserted]}})
                taken = [
                    names[e["index"]]
                    for e in error.details.get("writeErrors", [])
                    if e.get("code") == 11000
                ]
                if taken:
                    raise DuplicateJobError.of(sorted(taken)) from error
                raise
        log.info("added %d job(s) to %s", len(docs), self.where)

    def tournament_exists(self, tournament: str) -> bool:
        with self._errors("read"):
            return self._jobs.find_one({"tournament": tournament}, {"_id": True}) is not None

    def tournaments(self) -> list[str]:
        with self._errors("read"):
            return sorted(self._jobs.distinct("tournament"))

    # ---- reading -------------------------------------------------------------
    def get(self, name: str) -> Job | None:
        with self._errors("read"):
            doc = self._jobs.find_one({"name": name}, _NO_ID)
        return None if doc is None else self._job(doc)

    def list_jobs(
        self, tournament: str | None = None, states: Iterable[JobState] | None = None
    ) -> list[Job]:
        query: dict[str, Any] = {}
        if tournament is not None:
            query["tournament"] = tournament
        if states is not None:
            query["status"] = {"$in": [str(JobState(state)) for state in states]}
        with self._errors("read"):
            docs = list(self._jobs.find(query, _NO_ID).sort("name", 1))
        return [self._job(doc) for doc in docs]

    def counts(self, tournament: str | None = None) -> dict[JobState, int]:
        query: dict[str, Any] = {} if tournament is None else {"tournament": tournament}
        with self._errors("read"):
            return {
                state: self._jobs.count_documents({**query, "status": str(state)})
                for state in JobState
            }

    def _completed_tokens(self, query: dict[str, Any]) -> dict[str, str]:
        docs = self._jobs.find(
            {**query, "status": str(JobState.COMPLETED)}, {"name": True, "claim_token": True}
        )
        return {doc["name"]: doc["claim_token"] for doc in docs}

    # A report counts only while its job is completed by the token that stored it,
    # so a report left over by an interrupted requeue is never shown.
    def report(self, name: str) -> dict[str, Any] | None:
        with self._errors("read"):
            tokens = self._completed_tokens({"name": name})
            doc = self._reports.find_one({"name": name}, _NO_ID) if tokens else None
        if doc is None or doc["token"] != tokens.get(name):
            return None
        return _report_of(doc)

    def reports(self, tournament: str) -> dict[str, dict[str, Any]]:
        with self._errors("read"):
            tokens = self._completed_tokens({"tournament": tournament})
            docs = list(self._reports.find({"tournament": tournament}, _NO_ID).sort("name", 1))
        return {
            doc["name"]: _report_of(doc) for doc in docs if tokens.get(doc["name"]) == doc["token"]
        }

    def _stored_summaries(self, tournament: str, brief: bool = False) -> dict[str, tuple[str, Any]]:
        with self._errors("read"):
            tokens = self._completed_tokens({"tournament": tournament})
            inside = f"report.{SUMMARY_FIELD}"
            fields = [f"{inside}.{key}" for key in BRIEF] if brief else [inside]
            docs = list(
                self._reports.find(
                    {"tournament": tournament},
                    {"_id": False, "name": True, "token": True, **dict.fromkeys(fields, True)},
                ).sort("name", 1)
            )
        result = {}
        for doc in docs:
            if tokens.get(doc["name"]) != doc["token"]:
                continue
            report = doc.get("report")
            summary = report.get(SUMMARY_FIELD) if isinstance(report, dict) else None
            result[doc["name"]] = (doc["token"], summary)
        return result

    def _save_summaries(self, summaries: Mapping[str, tuple[str, dict[str, Any]]]) -> None:
        with self._errors("store report summaries in"):
            for name, (token, summary) in summaries.items():
                # only into a report object (a report stored as text keeps none)
                self._reports.update_one(
                    {"name": name, "token": token, "report": {"$type": "object"}},
                    {
                        "$set": {f"report.{SUMMARY_FIELD}": _json(summary)},
                        "$unset": {"summary": ""},
                    },
                )

    # ---- the queue -----------------------------------------------------------
    def _settle_expired(self, now: float) -> None:
        """Count every running job whose lease ran out as a failed try, claimable at
        once: its runner died, and the retry backoff is for games that failed."""
        expired = list(
            self._jobs.find(
                {"status": str(JobState.RUNNING), "lease_expires": {"$lte": now}},
                {
                    "name": True,
                    "claim_token": True,
                    "tries": True,
                    "max_tries": True,
                    "claimed_by": True,
                },
            )
        )
        for doc in expired:
            worker = doc.get("claimed_by", "")
            failure = Failure(
                attempt=doc["tries"],
                reason=f"lease expired (runner {worker or '?'} did not report back)",
                at=now,
                worker=worker,
            )
            state = _failed_try_state(doc)
            # Guarded by the token: of several runners settling at once, one counts it.
            settled = self._jobs.update_one(
                {
                    "_id": doc["_id"],
                    "status": str(JobState.RUNNING),
                    "claim_token": doc["claim_token"],
                },
                _failed_try_update(state, failure, worker, now, backoff=False),
            )
            if settled.matched_count:
                log.warning("%s: %s; now %s", doc["name"], failure.reason, state)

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
        query: dict[str, Any] = {"status": str(JobState.PENDING)}
        if tournament is not None:
            query["tournament"] = tournament
        if not include_recently_failed:
            query["$or"] = [
                {"last_failure_at": None},
                {"last_failure_at": {"$lte": now - retry_backoff_seconds}},
            ]
        token = uuid.uuid4().hex
        with self._writing("claim a job in"):
            self._settle_expired(now)
            doc = self._jobs.find_one_and_update(
                query,
                {
                    "$set": {
                        "status": str(JobState.RUNNING),
                        "claim_token": token,
                        "claimed_by": worker,
                        "lease_expires": now + lease_seconds,
                        "updated_at": now,
                    },
                    "$inc": {"tries": 1},
                },
                # No projection here: mongomock loses track of the document when
                # `_id` is projected away (it re-runs the filter to fetch AFTER).
                sort=[("name", 1)],
                return_document=ReturnDocument.AFTER,
            )
        return None if doc is None else Claim(job=self._job(doc), token=token, worker=worker)

    def heartbeat(
        self, name: str, token: str, lease_seconds: float, now: float | None = None
    ) -> bool:
        now = time.time() if now is None else now
        if not token:
            return False
        with self._writing("extend a lease in"):
            result = self._jobs.update_one(
                {"name": name, "claim_token": token, "status": str(JobState.RUNNING)},
                {"$set": {"lease_expires": now + lease_seconds, "updated_at": now}},
            )
        return result.matched_count == 1

    def complete(
        self, name: str, token: str, report: dict[str, Any], now: float | None = None
    ) -> bool:
        now = time.time() if now is None else now
        stored = _json(report)
        if not token:
            return False
        with self._writing("complete a job in", self._reports):
            job = self._jobs.find_one_and_update(
                {"name": name, "claim_token": token, "status": str(JobState.RUNNING)},
                {
                    "$set": {
                        "status": str(JobState.COMPLETED),
                        "lease_expires": None,
                        "updated_at": now,
                    }
                },
                projection={"tournament": True},
            )
            if job is None:
                # A repeat by the runner that completed it: True, and the report
                # stored first stays (it is written now only if the first try died
                # between the two writes).
                job = self._jobs.find_one(
                    {"name": name, "claim_token": token, "status": str(JobState.COMPLETED)},
                    {"tournament": True},
                )
                if job is None:
                    self._check_store(self._jobs)  # not there: is `jobs` still ours?
                    return False
                existing = self._reports.find_one({"name": name}, {"token": True})
                if existing is not None and existing.get("token") == token:
                    return True
            doc = {
                "name": name,
                "tournament": job["tournament"],
                "token": token,
                "stored_at": now,
                "report": {**stored, SUMMARY_FIELD: _json(summarize(report))},
            }
            try:
                # replace, not insert: a report left by an interrupted requeue goes.
                self._reports.replace_one({"name": name}, doc, upsert=True)
            except pymongo.errors.DuplicateKeyError:
                self._reports.replace_one({"name": name}, doc)  # lost an upsert race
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
        guard = {"name": name, "claim_token": token, "status": str(JobState.RUNNING)}
        with self._writing("record a failure in"):
            doc = self._jobs.find_one(guard, {"tries": True, "max_tries": True, "claimed_by": True})
            if doc is None:
                return None
            worker = doc.get("claimed_by", "")
            failure = Failure(doc["tries"], reason, now, worker)
            state = _failed_try_state(doc, permanent=permanent)
            result = self._jobs.update_one(guard, _failed_try_update(state, failure, worker, now))
        if result.matched_count != 1:
            return None
        log.info("%s: try %d failed (%s); now %s", name, failure.attempt, reason, state)
        return state

    # ---- operator actions ----------------------------------------------------
    def cancel(self, names: Iterable[str] | None = None, tournament: str | None = None) -> int:
        if names is None and tournament is None:
            raise ValueError("name the jobs or the tournament to cancel")
        query: dict[str, Any] = {"status": str(JobState.PENDING)}
        if tournament is not None:
            query["tournament"] = tournament
        if names is not None:
            query["name"] = {"$in": list(names)}
        with self._writing("cancel jobs in"):
            result = self._jobs.update_many(
                query, {"$set": {"status": str(JobState.CANCELLED), "updated_at": time.time()}}
            )
        return int(result.modified_count)

    def update_params(self, name: str, params: JobParams) -> bool:
        with self._writing("update a job in"):
            result = self._jobs.update_one(
                {"name": name, "status": str(JobState.PENDING)},
                {"$set": {"params": _json(params.to_doc()), "updated_at": time.time()}},
            )
        return result.matched_count == 1

    def requeue(self, name: str, reason: str, now: float | None = None) -> bool:
        now = time.time() if now is None else now
        note = Failure(attempt=0, reason=f"requeued: {reason}", at=now)
        with self._writing("requeue a job in"):
            before = self._jobs.find_one_and_update(
                {
                    "name": name,
                    "status": {"$in": [str(state) for state in REQUEUEABLE_STATES]},
                },
                {
                    "$set": {
                        "status": str(JobState.PENDING),
                        "tries": 0,
                        "claim_token": "",
                        "claimed_by": "",
                        "lease_expires": None,
                        "last_failure_at": None,
                        "updated_at": now,
                    },
                    "$push": {"failures": note.to_doc()},
                },
                projection={"claim_token": True},
                return_document=ReturnDocument.BEFORE,
            )
            if before is None:
                return False
            # Only the report of the completion undone here: a runner may already
            # have claimed and completed the job again.
            self._reports.delete_one({"name": name, "token": before.get("claim_token", "")})
        log.info("%s: requeued (%s)", name, reason)
        return True


def _mark_index(identity: str) -> str:
    """The name of the marker index of a store's collections, and its field
    (one per identity: a store whose identity was drawn again gets a second one
    rather than a clash with the first)."""
    return f"sim_ctrl_store_{identity}"


def _failed_try_state(doc: dict[str, Any], *, permanent: bool = False) -> JobState:
    """Pending again while tries remain (and the error is not permanent), else failed."""
    retry = doc["tries"] < doc["max_tries"] and not permanent
    return JobState.PENDING if retry else JobState.FAILED


def _failed_try_update(
    state: JobState, failure: Failure, worker: str, now: float, *, backoff: bool = True
) -> dict[str, Any]:
    """The update that records a failed try of a running job; with `backoff` the job
    waits out the retry backoff (`last_failure_at` = now), without (an expired
    lease) it is claimable at once."""
    fields: dict[str, Any] = {
        "status": str(state),
        "claim_token": "",
        "claimed_by": worker if state is JobState.FAILED else "",
        "lease_expires": None,
        "updated_at": now,
    }
    if backoff:
        fields["last_failure_at"] = now
    return {"$set": fields, "$push": {"failures": failure.to_doc()}}


def _first_clause(text: str, limit: int = 200) -> str:
    """The server's own words from a pymongo error, without its timeout settings and
    topology dump: "127.0.0.1:1: [Errno 111] Connection refused"."""
    head = text.split(", Timeout:")[0].split(" (configured timeouts")[0]
    head = head.split(", Topology Description")[0]
    return head[:limit].rstrip(" ,(")
