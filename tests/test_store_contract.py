"""The JobStore contract, run against every store (SQLite files and mongomock).

Each test gets a fresh, empty store. Leases and backoff are tested with
explicit `now` values (seconds on a made-up clock), never by sleeping.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sim_ctrl.errors import BadStoreUrlError, StoreError
from sim_ctrl.jobs.model import Claim, Failure, Job, JobParams, JobState, TemplateParameter
from sim_ctrl.store.base import DuplicateJobError, JobStore, open_store
from sim_ctrl.store.mongo import SUMMARY_FIELD, MongoJobStore
from sim_ctrl.store.sqlite import SqliteJobStore

LEASE = 60.0
BACKOFF = 30.0
T0 = 1_000_000.0


def make_job(name: str, tournament: str = "T", **fields: Any) -> Job:
    """A job with a tiny parameter set; `fields` override Job fields."""
    params = JobParams(
        parameter_vars={"tournament_name": tournament, "team_name_cyan": "A"},
        parameter_doc_yaml="tournament_name: T\n",
        template_parameters=[
            TemplateParameter("sim-refbox.yaml.j2", {"seed": 7}, ["run-game"]),
        ],
    )
    values: dict[str, Any] = {
        "name": name,
        "tournament": tournament,
        "team_cyan": "A",
        "team_magenta": "B",
        "seed": 7,
        "params": params,
        "created_at": 1.0,
        "updated_at": 1.0,
    }
    values.update(fields)
    return Job(**values)


@pytest.fixture(params=["sqlite", "mongomock"])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[JobStore]:
    url = f"sqlite://{tmp_path / 'jobs.sqlite'}" if request.param == "sqlite" else "mongomock://"
    opened = open_store(url)
    yield opened
    opened.close()


def claim(store: JobStore, now: float, worker: str = "w1", **options: Any) -> Claim | None:
    """`store.claim` with this file's lease and backoff unless `options` say otherwise."""
    options.setdefault("lease_seconds", LEASE)
    options.setdefault("retry_backoff_seconds", BACKOFF)
    return store.claim(worker, now=now, **options)


def claimed_name(store: JobStore, now: float, worker: str = "w1", **options: Any) -> str:
    got = claim(store, now, worker, **options)
    assert got is not None, "nothing to claim"
    return got.job.name


def stored(store: JobStore, name: str) -> Job:
    job = store.get(name)
    assert job is not None, f"no job {name}"
    return job


def expired(worker: str) -> str:
    return f"lease expired (runner {worker} did not report back)"


# ---- writing jobs -----------------------------------------------------------------
def test_a_job_round_trips(store: JobStore) -> None:
    job = make_job("T:000001:A-vs-B", iteration=2, template="other.yaml.j2", max_tries=5)
    store.add_jobs([job])
    assert store.get("T:000001:A-vs-B") == job
    assert store.get("nope") is None


def test_add_jobs_stamps_created_at_when_unset(store: JobStore) -> None:
    store.add_jobs([make_job("a", created_at=0.0, updated_at=0.0)])
    got = store.get("a")
    assert got is not None
    assert got.created_at > 1_600_000_000
    assert got.updated_at == got.created_at


def test_a_taken_name_stores_nothing_of_the_batch(store: JobStore) -> None:
    store.add_jobs([make_job("a"), make_job("b")])
    with pytest.raises(DuplicateJobError) as caught:
        store.add_jobs([make_job("c"), make_job("b"), make_job("d")])
    assert caught.value.names == ["b"]
    assert "taken already, nothing was stored: b" in str(caught.value)
    assert [job.name for job in store.list_jobs()] == ["a", "b"]


def test_a_name_twice_in_one_batch_stores_nothing(store: JobStore) -> None:
    with pytest.raises(DuplicateJobError) as caught:
        store.add_jobs([make_job("x"), make_job("y"), make_job("x")])
    assert caught.value.names == ["x"]
    assert store.list_jobs() == []


def test_add_no_jobs_is_fine(store: JobStore) -> None:
    store.add_jobs([])
    assert store.tournaments() == []


def test_reserved_numbers_are_consecutive_and_never_reused(store: JobStore) -> None:
    assert store.reserve_numbers("T", 3) == 1
    assert store.reserve_numbers("T", 2) == 4
    assert store.reserve_numbers("U", 1) == 1
    assert store.reserve_numbers("T", 1) == 6
    with pytest.raises(ValueError):
        store.reserve_numbers("T", 0)
    assert store.reserve_numbers("T", 1) == 7


def test_tournaments_and_tournament_exists(store: JobStore) -> None:
    store.add_jobs([make_job("u1", "U"), make_job("t1", "T"), make_job("t2", "T")])
    assert store.tournaments() == ["T", "U"]
    assert store.tournament_exists("T")
    assert not store.tournament_exists("V")


# ---- reading ----------------------------------------------------------------------
def test_list_jobs_filters_and_sorts_by_name(store: JobStore) -> None:
    store.add_jobs([make_job("t2"), make_job("u1", "U"), make_job("t1")])
    store.cancel(["t2"])
    assert [j.name for j in store.list_jobs()] == ["t1", "t2", "u1"]
    assert [j.name for j in store.list_jobs("T")] == ["t1", "t2"]
    assert [j.name for j in store.list_jobs(states=[JobState.PENDING])] == ["t1", "u1"]
    assert [j.name for j in store.list_jobs("T", [JobState.CANCELLED])] == ["t2"]
    assert store.list_jobs(states=[]) == []


def test_counts_have_every_state(store: JobStore) -> None:
    assert store.counts() == dict.fromkeys(JobState, 0)
    store.add_jobs([make_job("a"), make_job("b"), make_job("c"), make_job("u", "U")])
    got = claim(store, T0)
    assert got is not None
    store.complete(got.job.name, got.token, {"score": 1}, now=T0 + 1)
    claim(store, T0 + 2)
    assert store.counts("T") == {
        JobState.PENDING: 1,
        JobState.RUNNING: 1,
        JobState.COMPLETED: 1,
        JobState.FAILED: 0,
        JobState.CANCELLED: 0,
    }
    assert store.counts()[JobState.PENDING] == 2
    assert store.counts("V") == dict.fromkeys(JobState, 0)


# ---- claiming ---------------------------------------------------------------------
def test_claim_takes_the_first_pending_job_by_name(store: JobStore) -> None:
    store.add_jobs([make_job("c"), make_job("a"), make_job("b")])
    got = claim(store, T0, "runner-1")
    assert got is not None
    assert got.worker == "runner-1"
    assert len(got.token) == 32 and int(got.token, 16) >= 0
    job = got.job
    assert (job.name, job.status, job.tries) == ("a", JobState.RUNNING, 1)
    assert (job.claimed_by, job.claim_token, job.lease_expires) == (
        "runner-1",
        got.token,
        T0 + LEASE,
    )
    assert job.updated_at == T0
    assert store.get("a") == job
    names = [claimed_name(store, T0 + i) for i in (1, 2)]
    assert names == ["b", "c"]
    assert claim(store, T0 + 3) is None


def test_every_claim_gets_a_fresh_token(store: JobStore) -> None:
    store.add_jobs([make_job("a")])
    first = claim(store, T0, lease_seconds=10)
    assert first is not None
    again = claim(store, T0 + 10, include_recently_failed=True)
    assert again is not None and again.job.name == "a"
    assert again.token != first.token


def test_claim_respects_the_tournament(store: JobStore) -> None:
    store.add_jobs([make_job("a", "T"), make_job("b", "U")])
    got = claim(store, T0, tournament="U")
    assert got is not None and got.job.name == "b"
    assert claim(store, T0, tournament="U") is None
    assert claim(store, T0, tournament="V") is None
    got = claim(store, T0)
    assert got is not None and got.job.name == "a"


def test_cancelled_completed_and_failed_jobs_are_not_claimed(store: JobStore) -> None:
    store.add_jobs([make_job("a"), make_job("b", max_tries=1), make_job("c"), make_job("d")])
    store.cancel(["a"])
    got_b = claim(store, T0)
    assert got_b is not None and got_b.job.name == "b"
    assert store.fail("b", got_b.token, "boom", now=T0) is JobState.FAILED
    got_c = claim(store, T0)
    assert got_c is not None and got_c.job.name == "c"
    assert store.complete("c", got_c.token, {}, now=T0)
    got_d = claim(store, T0, include_recently_failed=True)
    assert got_d is not None and got_d.job.name == "d"
    assert claim(store, T0 + 10, include_recently_failed=True) is None


# ---- leases -----------------------------------------------------------------------
def test_heartbeat_extends_the_lease_for_the_current_token_only(store: JobStore) -> None:
    store.add_jobs([make_job("a"), make_job("b")])
    got = claim(store, T0)
    assert got is not None
    assert store.heartbeat("a", got.token, 60, now=T0 + 50)
    assert stored(store, "a").lease_expires == T0 + 110
    # the extended lease holds past the first expiry
    assert claimed_name(store, T0 + 100, "w2") == "b"
    assert stored(store, "a").status is JobState.RUNNING
    assert not store.heartbeat("a", "0" * 32, 60, now=T0 + 60)
    assert not store.heartbeat("a", "", 60, now=T0 + 60)
    assert not store.heartbeat("nope", got.token, 60, now=T0 + 60)


def test_an_expired_lease_is_reclaimed_at_once_as_a_failed_try(store: JobStore) -> None:
    store.add_jobs([make_job("a")])
    first = claim(store, T0, "w1")
    assert first is not None
    assert claim(store, T0 + LEASE - 0.5, "w2") is None  # lease still runs
    # At expiry the try is counted and the job is taken straight back: its runner
    # died, and the retry backoff is for games that failed, not for dead runners.
    second = claim(store, T0 + LEASE, "w2")
    assert second is not None
    assert (second.job.name, second.job.tries, second.job.claimed_by) == ("a", 2, "w2")
    job = stored(store, "a")
    assert job.last_failure_at is None
    assert job.failures == [Failure(1, expired("w1"), T0 + LEASE, "w1")]


def test_an_expired_lease_settled_by_another_claim_leaves_the_job_claimable(
    store: JobStore,
) -> None:
    store.add_jobs([make_job("a", "T"), make_job("u", "U")])
    assert claimed_name(store, T0, "w1", tournament="T") == "a"
    # A claim for another tournament settles the expiry (settling is global) ...
    assert claimed_name(store, T0 + LEASE, "w2", tournament="U") == "u"
    job = stored(store, "a")
    assert (job.status, job.tries, job.claim_token, job.lease_expires) == (
        JobState.PENDING,
        1,
        "",
        None,
    )
    # ... and the next claim takes it without waiting for the backoff.
    assert claimed_name(store, T0 + LEASE + 0.1, "w3", tournament="T") == "a"


def test_a_failed_try_after_an_expired_lease_still_waits_out_the_backoff(
    store: JobStore,
) -> None:
    store.add_jobs([make_job("a")])
    assert claim(store, T0, "w1") is not None
    second = claim(store, T0 + LEASE, "w2")
    assert second is not None
    assert store.fail("a", second.token, "the game crashed", now=T0 + LEASE + 1) is JobState.PENDING
    assert claim(store, T0 + LEASE + 2, "w3") is None
    assert claimed_name(store, T0 + LEASE + 1 + BACKOFF, "w3") == "a"


def test_an_old_token_is_rejected_after_a_reclaim(store: JobStore) -> None:
    store.add_jobs([make_job("a")])
    old = claim(store, T0, "w1")
    assert old is not None
    new = claim(store, T0 + LEASE, "w2", include_recently_failed=True)
    assert new is not None and new.job.name == "a"
    assert not store.heartbeat("a", old.token, LEASE, now=T0 + 61)
    assert not store.complete("a", old.token, {"by": "w1"}, now=T0 + 61)
    assert store.fail("a", old.token, "late", now=T0 + 61) is None
    assert store.report("a") is None
    assert store.heartbeat("a", new.token, LEASE, now=T0 + 61)
    assert store.complete("a", new.token, {"by": "w2"}, now=T0 + 62)
    assert store.report("a") == {"by": "w2"}
    job = stored(store, "a")
    assert [f.reason for f in job.failures] == [expired("w1")]


def test_a_token_stays_current_past_its_lease_until_a_claim_settles_it(
    store: JobStore,
) -> None:
    store.add_jobs([make_job("a")])
    got = claim(store, T0)
    assert got is not None
    assert store.heartbeat("a", got.token, LEASE, now=T0 + LEASE + 5)
    assert store.complete("a", got.token, {"late": True}, now=T0 + 2 * LEASE + 10)
    assert stored(store, "a").failures == []


def test_the_third_expired_lease_fails_the_job_with_every_reason(store: JobStore) -> None:
    store.add_jobs([make_job("a"), make_job("u", "U")])
    times = [T0, T0 + 100, T0 + 200]
    for worker, at in zip(["w1", "w2", "w3"], times, strict=True):
        # each claim settles the expiry before it and takes the job straight back
        got = claim(store, at, worker, tournament="T", include_recently_failed=True)
        assert got is not None and got.job.name == "a"
    # settling is global: a claim for another tournament counts the third expiry
    assert claimed_name(store, T0 + 300, "w4", tournament="U") == "u"
    job = stored(store, "a")
    assert (job.status, job.tries, job.claim_token, job.claimed_by) == (
        JobState.FAILED,
        3,
        "",
        "w3",
    )
    assert job.failures == [
        Failure(1, expired("w1"), T0 + 100, "w1"),
        Failure(2, expired("w2"), T0 + 200, "w2"),
        Failure(3, expired("w3"), T0 + 300, "w3"),
    ]
    assert claim(store, T0 + 10_000, tournament="T", include_recently_failed=True) is None


# ---- failures and backoff -----------------------------------------------------------
def test_fail_records_the_try_and_the_job_waits_out_the_backoff(store: JobStore) -> None:
    store.add_jobs([make_job("a"), make_job("b")])
    got = claim(store, T0, "w1")
    assert got is not None
    assert store.fail("a", got.token, "refbox crashed", now=T0 + 5) is JobState.PENDING
    job = stored(store, "a")
    assert (job.status, job.tries, job.claim_token, job.claimed_by, job.lease_expires) == (
        JobState.PENDING,
        1,
        "",
        "",
        None,
    )
    assert (job.last_failure_at, job.updated_at) == (T0 + 5, T0 + 5)
    assert job.failures == [Failure(1, "refbox crashed", T0 + 5, "w1")]
    assert store.fail("a", got.token, "again", now=T0 + 6) is None  # token spent
    # b runs meanwhile; a is held back until the backoff has passed
    assert claimed_name(store, T0 + 6) == "b"
    assert claim(store, T0 + 5 + BACKOFF - 0.5) is None
    again = claim(store, T0 + 5 + BACKOFF)
    assert again is not None and (again.job.name, again.job.tries) == ("a", 2)


def test_include_recently_failed_skips_the_backoff(store: JobStore) -> None:
    store.add_jobs([make_job("a")])
    got = claim(store, T0)
    assert got is not None
    store.fail("a", got.token, "boom", now=T0)
    assert claim(store, T0 + 1) is None
    again = claim(store, T0 + 1, include_recently_failed=True)
    assert again is not None and again.job.name == "a"


def test_three_failed_tries_fail_the_job_with_every_reason(store: JobStore) -> None:
    store.add_jobs([make_job("a")])
    states = []
    for attempt in (1, 2, 3):
        at = T0 + 100 * attempt
        got = claim(store, at, f"w{attempt}")
        assert got is not None and got.job.tries == attempt
        states.append(store.fail("a", got.token, f"reason {attempt}", now=at + 1))
    assert states == [JobState.PENDING, JobState.PENDING, JobState.FAILED]
    job = stored(store, "a")
    assert (job.status, job.tries, job.claim_token, job.claimed_by) == (
        JobState.FAILED,
        3,
        "",
        "w3",
    )
    assert job.failures == [
        Failure(1, "reason 1", T0 + 101, "w1"),
        Failure(2, "reason 2", T0 + 201, "w2"),
        Failure(3, "reason 3", T0 + 301, "w3"),
    ]


def test_max_tries_is_per_job(store: JobStore) -> None:
    store.add_jobs([make_job("once", max_tries=1)])
    got = claim(store, T0)
    assert got is not None
    assert store.fail("once", got.token, "boom", now=T0) is JobState.FAILED


# ---- completing ---------------------------------------------------------------------
def test_complete_stores_exactly_one_report(store: JobStore) -> None:
    store.add_jobs([make_job("a"), make_job("b"), make_job("u", "U")])
    got = claim(store, T0)
    assert got is not None
    report = {"points": {"cyan": 12, "magenta": 3}, "winner": "A", "events": [1, 2]}
    assert store.complete("a", got.token, report, now=T0 + 9)
    job = stored(store, "a")
    assert (job.status, job.tries, job.lease_expires, job.updated_at) == (
        JobState.COMPLETED,
        1,
        None,
        T0 + 9,
    )
    assert store.report("a") == report
    assert list(store.report("a") or {}) == ["points", "winner", "events"]
    # a repeat by the same runner is accepted and keeps the first report
    assert store.complete("a", got.token, {"second": True}, now=T0 + 10)
    assert store.report("a") == report
    assert store.reports("T") == {"a": report}
    assert store.reports("U") == {}


def test_complete_needs_the_current_token_of_a_running_job(store: JobStore) -> None:
    store.add_jobs([make_job("a"), make_job("b")])
    assert not store.complete("b", "0" * 32, {}, now=T0)  # pending
    got = claim(store, T0)
    assert got is not None
    assert not store.complete("a", "0" * 32, {"x": 1}, now=T0)
    assert not store.complete("a", "", {"x": 1}, now=T0)
    assert not store.complete("nope", got.token, {"x": 1}, now=T0)
    assert store.report("a") is None
    assert stored(store, "a").status is JobState.RUNNING


def test_reports_are_stored_in_their_json_form(store: JobStore) -> None:
    store.add_jobs([make_job("a")])
    got = claim(store, T0)
    assert got is not None
    store.complete("a", got.token, {"by_round": {1: (2, 3)}}, now=T0)
    assert store.report("a") == {"by_round": {"1": [2, 3]}}


# ---- operator actions -----------------------------------------------------------------
def test_cancel_only_touches_pending_jobs(store: JobStore) -> None:
    store.add_jobs([make_job(n) for n in "abcd"] + [make_job("u", "U")])
    running = claim(store, T0)
    assert running is not None and running.job.name == "a"
    done = claim(store, T0)
    assert done is not None
    store.complete("b", done.token, {}, now=T0)
    assert store.cancel(["a", "b", "c", "nope"]) == 1
    assert stored(store, "a").status is JobState.RUNNING
    assert stored(store, "b").status is JobState.COMPLETED
    assert stored(store, "c").status is JobState.CANCELLED
    assert store.cancel(["c"]) == 0
    assert store.cancel(["u"], tournament="T") == 0
    assert store.cancel(tournament="T") == 1  # d
    assert store.counts("U")[JobState.PENDING] == 1
    with pytest.raises(ValueError):
        store.cancel()


def test_update_params_only_for_pending_jobs(store: JobStore) -> None:
    store.add_jobs([make_job("a"), make_job("b")])
    new = JobParams({"x": 1}, "x: 1\n", [TemplateParameter("game.yaml.j2", {"y": [1]}, [])])
    assert store.update_params("a", new)
    job = stored(store, "a")
    assert job.params == new and job.status is JobState.PENDING
    claim(store, T0)  # a (its name sorts first)
    got = claim(store, T0)
    assert got is not None and got.job.name == "b"
    assert not store.update_params("b", new)
    assert stored(store, "b").params != new
    assert not store.update_params("nope", new)


def test_requeue_sends_a_completed_job_back_without_its_report(store: JobStore) -> None:
    store.add_jobs([make_job("a"), make_job("b")])
    got = claim(store, T0, "w1")
    assert got is not None
    store.fail("a", got.token, "boom", now=T0 + 1)
    got = claim(store, T0 + 100, "w2")
    assert got is not None and got.job.name == "a"
    store.complete("a", got.token, {"invalid": True}, now=T0 + 101)
    assert store.requeue("a", "report has no score", now=T0 + 200)
    job = stored(store, "a")
    assert (job.status, job.tries, job.claim_token, job.claimed_by, job.last_failure_at) == (
        JobState.PENDING,
        0,
        "",
        "",
        None,
    )
    assert job.failures == [
        Failure(1, "boom", T0 + 1, "w1"),
        Failure(0, "requeued: report has no score", T0 + 200, ""),
    ]
    assert store.report("a") is None
    assert store.reports("T") == {}
    assert not store.complete("a", got.token, {"invalid": True}, now=T0 + 201)
    # runs again at once (no backoff) with fresh tries, and gets one new report
    again = claim(store, T0 + 201)
    assert again is not None and (again.job.name, again.job.tries) == ("a", 1)
    assert store.complete("a", again.token, {"valid": True}, now=T0 + 202)
    assert store.reports("T") == {"a": {"valid": True}}


def test_requeue_takes_failed_and_cancelled_jobs_but_not_others(store: JobStore) -> None:
    store.add_jobs([make_job("a", max_tries=1), make_job("b"), make_job("c")])
    got = claim(store, T0)
    assert got is not None
    store.fail("a", got.token, "boom", now=T0)
    assert store.requeue("a", "operator retry", now=T0 + 1)
    assert stored(store, "a").status is JobState.PENDING
    assert not store.requeue("a", "pending already")
    claim(store, T0 + 2)  # a
    assert not store.requeue("a", "running")
    store.cancel(["c"])
    assert store.requeue("c", "cancelled by mistake")  # a cancelled job can come back
    assert stored(store, "c").status is JobState.PENDING
    assert not store.requeue("nope", "unknown")


# ---- opening stores ---------------------------------------------------------------------
def test_open_store_url_forms(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    absolute = open_store(f"sqlite://{tmp_path}/abs/jobs.sqlite")  # sqlite:///tmp/...
    relative = open_store("sqlite://rel/jobs.sqlite")
    plain = open_store(str(tmp_path / "plain" / "jobs.sqlite"))
    memory = open_store("sqlite://:memory:")
    mock = open_store("mongomock:///other")
    try:
        assert isinstance(absolute, SqliteJobStore)
        assert absolute.path == tmp_path / "abs" / "jobs.sqlite"
        assert (tmp_path / "rel" / "jobs.sqlite").is_file()
        assert (tmp_path / "plain" / "jobs.sqlite").is_file()
        assert isinstance(memory, SqliteJobStore)
        memory.add_jobs([make_job("a")])
        assert memory.tournaments() == ["T"]
        assert isinstance(mock, MongoJobStore)
    finally:
        for store in (absolute, relative, plain, memory, mock):
            store.close()


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("postgres://db/x", "unsupported store URL"),
        ("sqlite:jobs.sqlite", "bad SQLite store URL"),
        ("sqlite://", "bad SQLite store URL"),
        ("mongodb://", "bad MongoDB store URL"),
        ("mongodb://user:secret@host:port/x", "bad MongoDB store URL mongodb://user:***@"),
    ],
)
def test_bad_urls_say_which_forms_work(url: str, message: str) -> None:
    with pytest.raises(BadStoreUrlError) as caught:
        open_store(url)
    assert message in str(caught.value)
    assert "secret" not in str(caught.value)


def test_an_sqlite_file_keeps_the_jobs(tmp_path: Path) -> None:
    path = tmp_path / "jobs.sqlite"
    first = SqliteJobStore(path)
    first.add_jobs([make_job("a")])
    first.close()
    second = SqliteJobStore(path)
    try:
        assert second.get("a") == make_job("a")
    finally:
        second.close()


def test_an_unwritable_sqlite_folder_is_a_store_error(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(StoreError) as caught:
        SqliteJobStore(blocker / "jobs.sqlite")
    assert f"cannot create the folder of SQLite store {blocker / 'jobs.sqlite'}" in str(
        caught.value
    )
    assert "writable folder?" in str(caught.value)


def test_an_unopenable_sqlite_file_is_a_store_error(tmp_path: Path) -> None:
    folder = tmp_path / "is-a-folder"
    folder.mkdir()
    with pytest.raises(StoreError) as caught:
        SqliteJobStore(folder)
    assert str(caught.value) == (
        f"cannot open SQLite store {folder}: unable to open database file — is the folder writable?"
    )
    assert caught.value.__cause__ is not None


def test_a_file_that_is_no_database_is_a_store_error(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("these are not the jobs you are looking for\n" * 100)
    with pytest.raises(StoreError) as caught:
        SqliteJobStore(path)
    assert "is this file a sim_ctrl SQLite store?" in str(caught.value)


def test_an_unreachable_mongodb_is_a_store_error() -> None:
    with pytest.raises(StoreError) as caught:
        MongoJobStore.from_url(
            "mongodb://user:secret@127.0.0.1:9/sim", server_selection_timeout_ms=200
        )
    assert "cannot reach MongoDB at mongodb://user:***@127.0.0.1:9/sim" in str(caught.value)
    assert "is the server running and the URL right?" in str(caught.value)
    assert "secret" not in str(caught.value)


# ---- Mongo-only fallbacks (paths SQLite's transactions make unnecessary) -----------
def test_mongo_add_jobs_undoes_its_part_when_a_name_is_taken_meanwhile(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    store = MongoJobStore.from_url("mongomock://")
    store.add_jobs([make_job("b")])
    # the name check sees nothing, as if another writer inserted b just after it
    real_find = store._jobs.find
    blind: list[bool] = []

    def find_blind_once(*args: Any, **kwargs: Any) -> Any:
        if not blind:
            blind.append(True)
            return iter(())
        return real_find(*args, **kwargs)

    monkeypatch.setattr(store._jobs, "find", find_blind_once)
    with pytest.raises(DuplicateJobError) as caught:
        store.add_jobs([make_job("a"), make_job("b"), make_job("c")])
    monkeypatch.undo()
    assert caught.value.names == ["b"]
    assert [job.name for job in store.list_jobs()] == ["b"]


def test_mongo_hides_a_report_left_by_an_interrupted_requeue() -> None:
    store = MongoJobStore.from_url("mongomock://")
    store.add_jobs([make_job("a")])
    got = claim(store, T0)
    assert got is not None
    store.complete("a", got.token, {"old": True}, now=T0)
    store.requeue("a", "invalid", now=T0 + 1)
    # as if the requeue died before deleting the report
    store._reports.insert_one(
        {"name": "a", "tournament": "T", "token": got.token, "stored_at": T0, "report": {"old": 1}}
    )
    assert store.report("a") is None
    assert store.reports("T") == {}
    again = claim(store, T0 + 2)
    assert again is not None
    assert store.complete("a", again.token, {"new": True}, now=T0 + 3)
    assert store.report("a") == {"new": True}
    assert store._reports.count_documents({"name": "a"}) == 1


def test_a_permanent_failure_fails_the_job_at_once(store: JobStore) -> None:
    """Retrying cannot help a permanent error (STYLE rule 6): failed after one try."""
    store.add_jobs([make_job("T:000001:A-vs-B")])
    claim = store.claim("w", lease_seconds=60, retry_backoff_seconds=0, now=100.0)
    assert claim is not None
    state = store.fail(claim.job.name, claim.token, "no such image", now=101.0, permanent=True)
    assert state is JobState.FAILED
    job = store.get(claim.job.name)
    assert job is not None and job.status is JobState.FAILED and job.tries == 1
    assert [f.reason for f in job.failures] == ["no such image"]
    assert store.claim("w", lease_seconds=60, retry_backoff_seconds=0, now=200.0) is None


# ---- report summaries ------------------------------------------------------------------
DELIVERED = "Delivered item for order 1"
CAP = "Mounted cap for order 1"


def small_report(seed: int = 7, cyan: int = 40) -> dict[str, Any]:
    """A report with the fields a summary reads (not a whole game report)."""
    return {
        "seed": seed,
        "teams": ["A", "B"],
        "total-points": [cyan, 5],
        "game-points": [cyan, 5],
        "winner": "CYAN",
        "overtime": False,
        "game-time-end": 900.0,
        "agents": {"CYAN": {"agent": "greedy", "status": "OK", "calls": 3}},
        "points": [
            {"game-time": 12.5, "team": "CYAN", "points": cyan, "reason": DELIVERED},
            {"game-time": 30.0, "team": "MAGENTA", "points": 5, "reason": CAP},
        ],
        "orders": [
            {"id": 1, "complexity": "C0", "quantity-requested": 1, "delivery-period": [0, 900]}
        ],
        "deliveries": [
            {"game-time": 12.5, "team": "CYAN", "order": 1, "outcome": "in-window", "points": 20}
        ],
        "events": [{"t": 0.0, "type": "game_state"}] * 50,
    }


def test_complete_stores_a_summary_of_the_report(store: JobStore) -> None:
    from sim_ctrl.store.summary import summarize

    store.add_jobs([make_job("a"), make_job("b"), make_job("u", "U")])
    got = claim(store, T0)
    assert got is not None
    report = small_report()
    assert store.complete("a", got.token, report, now=T0 + 9)
    summary = store.summaries("T")["a"]
    assert summary == summarize(report)
    assert "events" not in summary
    for key in ("seed", "teams", "total-points", "game-points", "winner", "overtime"):
        assert summary[key] == report[key]
    assert summary["agents"] == {"CYAN": {"agent": "greedy", "status": "OK"}}
    assert summary["points"] == [[12.5, 0, 40, "Delivered item"], [30.0, 1, 5, "Mounted cap"]]
    assert summary["deliveries"] == [
        {
            "t": 12.5,
            "team": "CYAN",
            "order": 1,
            "complexity": "C0",
            "outcome": "in-window",
            "points": 20,
            "window": [0.0, 900.0],
        }
    ]
    assert set(store.summaries("T")) == {"a"}  # pending jobs have none
    assert store.summaries("U") == {}


def test_a_requeued_job_loses_its_summary_and_gets_a_new_one(store: JobStore) -> None:
    store.add_jobs([make_job("a")])
    got = claim(store, T0)
    assert got is not None
    store.complete("a", got.token, small_report(cyan=40), now=T0 + 1)
    assert store.requeue("a", "bad", now=T0 + 2)
    assert store.summaries("T") == {}
    again = claim(store, T0 + 3)
    assert again is not None
    store.complete("a", again.token, small_report(cyan=70), now=T0 + 4)
    assert store.summaries("T")["a"]["total-points"] == [70, 5]


def test_a_broken_report_gives_a_summary_with_the_same_fields(store: JobStore) -> None:
    store.add_jobs([make_job("a")])
    got = claim(store, T0)
    assert got is not None
    store.complete("a", got.token, {"seed": "seven", "points": "many"}, now=T0 + 1)
    summary = store.summaries("T")["a"]
    assert summary["seed"] == "seven"
    assert "points" not in summary and "teams" not in summary


def _drop_summaries(store: JobStore) -> None:
    """Make the store look as if its reports were stored before summaries existed."""
    if isinstance(store, SqliteJobStore):
        with store._write("test") as conn:
            conn.execute("DELETE FROM summaries")
    else:
        assert isinstance(store, MongoJobStore)
        store._reports.update_many({}, {"$unset": {f"report.{SUMMARY_FIELD}": ""}})


def _replace_report_behind_the_store(store: JobStore, name: str, report: Any) -> None:
    """Write a job's report as someone editing the database would (not through the store)."""
    if isinstance(store, SqliteJobStore):
        with store._write("test") as conn:
            conn.execute("UPDATE reports SET report = ? WHERE name = ?", (json.dumps(report), name))
    else:
        assert isinstance(store, MongoJobStore)
        store._reports.update_one({"name": name}, {"$set": {"report": report}})


def _delete_report_behind_the_store(store: JobStore, name: str) -> None:
    if isinstance(store, SqliteJobStore):
        with store._write("test") as conn:
            conn.execute("DELETE FROM reports WHERE name = ?", (name,))
    else:
        assert isinstance(store, MongoJobStore)
        store._reports.delete_one({"name": name})


def test_a_report_replaced_behind_the_store_is_summarised_again(
    store: JobStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sim_ctrl.store.records import UNREADABLE_REPORT
    from sim_ctrl.store.summary import summarize

    store.add_jobs([make_job("a"), make_job("b"), make_job("c")])
    for name in "abc":
        got = claim(store, T0)
        assert got is not None
        store.complete(name, got.token, small_report(cyan=40), now=T0 + 1)
    assert {n: s["total-points"] for n, s in store.summaries("T").items()} == {
        n: [40, 5] for n in "abc"
    }
    _replace_report_behind_the_store(store, "a", small_report(cyan=90))
    _replace_report_behind_the_store(store, "b", "not an object")
    summaries = store.summaries("T")
    assert summaries["a"] == summarize(small_report(cyan=90))  # not the stale one
    assert UNREADABLE_REPORT in summaries["b"]  # the unreadable-report stand-in
    assert summaries["c"]["total-points"] == [40, 5]
    assert store.report("a") == small_report(cyan=90)
    assert store.summaries("T", brief=True)["a"]["total-points"] == [90, 5]
    _delete_report_behind_the_store(store, "c")
    assert "c" not in store.summaries("T")

    read: list[str] = []
    report_of = store.report

    def counted(name: str) -> Any:
        read.append(name)
        return report_of(name)

    monkeypatch.setattr(store, "report", counted)
    assert store.summaries("T")["a"]["total-points"] == [90, 5]
    assert "a" not in read  # its new summary was stored


def test_missing_summaries_are_computed_from_the_report_and_stored(
    store: JobStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    from sim_ctrl.store.summary import summarize

    store.add_jobs([make_job("a"), make_job("b")])
    for name in ("a", "b"):
        got = claim(store, T0)
        assert got is not None
        store.complete(name, got.token, small_report(), now=T0 + 1)
    _drop_summaries(store)
    assert store.summaries("T") == {name: summarize(small_report()) for name in "ab"}

    def no_reports(name: str) -> None:
        raise AssertionError(f"read the whole report of {name}")

    monkeypatch.setattr(store, "report", no_reports)
    assert set(store.summaries("T")) == {"a", "b"}  # stored now: no report is read again


def test_a_layout_1_sqlite_file_gets_the_summaries_table(tmp_path: Path) -> None:
    path = tmp_path / "old.sqlite"
    store = SqliteJobStore(path)
    store.add_jobs([make_job("a")])
    got = claim(store, T0)
    assert got is not None
    store.complete("a", got.token, small_report(), now=T0 + 1)
    with store._write("test") as conn:
        conn.execute("DROP TABLE summaries")
        conn.execute("PRAGMA user_version = 1")
    store.close()
    reopened = SqliteJobStore(path)
    assert reopened.summaries("T")["a"]["total-points"] == [40, 5]
    reopened.close()


def test_an_sqlite_report_changed_behind_the_store_loses_its_summary(tmp_path: Path) -> None:
    import sqlite3

    path = tmp_path / "jobs.sqlite"
    store = SqliteJobStore(path)
    store.add_jobs([make_job("a"), make_job("b")])
    for name in "ab":
        got = claim(store, T0)
        assert got is not None
        store.complete(name, got.token, small_report(), now=T0 + 1)
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE reports SET report = '{\"cut' WHERE name = 'a'")
    summaries = store.summaries("T")
    assert "not JSON" in str(summaries["a"])  # the store's unreadable-report stand-in
    assert summaries["b"]["total-points"] == [40, 5]
    store.close()


def test_a_mongo_summary_beside_the_report_is_recomputed_and_moved_inside() -> None:
    from sim_ctrl.store.summary import summarize

    store = MongoJobStore.from_url("mongomock://")
    store.add_jobs([make_job("a")])
    got = claim(store, T0)
    assert got is not None
    store.complete("a", got.token, small_report(), now=T0 + 1)
    # the layout of stores before: the summary beside the report (here a stale one)
    stale = summarize(small_report(cyan=1))
    store._reports.update_one(
        {"name": "a"},
        {"$set": {"report": small_report(), "summary": stale}},
    )
    assert store.summaries("T")["a"] == summarize(small_report())
    doc = store._reports.find_one({"name": "a"})
    assert doc is not None and "summary" not in doc
    assert doc["report"][SUMMARY_FIELD] == summarize(small_report())
    assert store.report("a") == small_report()
    store.close()


def test_brief_summaries_leave_out_the_entry_lists(store: JobStore) -> None:
    from sim_ctrl.store.summary import DETAILS, summarize

    store.add_jobs([make_job("a")])
    got = claim(store, T0)
    assert got is not None
    store.complete("a", got.token, small_report(), now=T0 + 1)
    full = summarize(small_report())
    brief = store.summaries("T", brief=True)["a"]
    assert brief == {k: v for k, v in full.items() if k not in DETAILS}
    assert store.summaries("T")["a"] == full
