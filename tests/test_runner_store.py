"""The runner and its store: a store deleted or replaced mid-run stops the runner,
and the closing summary is the store's view, whatever the runner believed.

The SQLite store checks its file's identity (the runner's reaction, end to
end, is in test_run_sim_jobs.py); the MongoDB store the identity document it
keeps in its database (mongomock here, the runner's reaction in process). The
summary tests run the controller in process on the local backend with a store
wrapper whose writes fail as a full disk or a lost reply would, and compare
the summary with the store.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sim_ctrl.config import default_templates_dir
from sim_ctrl.errors import StoreError, StoreGoneError
from sim_ctrl.jobs.model import JobState
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_sim_job
from sim_ctrl.runner import controller
from sim_ctrl.runner.backends.local import LocalBackend
from sim_ctrl.runner.controller import Result, RunOptions
from sim_ctrl.store.base import JobStore, open_store
from sim_ctrl.store.records import Claim, Job
from sim_ctrl.testing import templates_copy

WAIT = 30.0
"""Wall seconds a game of a test may take."""


def remove_store(path: Path) -> None:
    for suffix in ("", "-wal", "-shm"):
        Path(f"{path}{suffix}").unlink(missing_ok=True)


# ---- the store's file identity -------------------------------------------------------
def test_a_deleted_store_file_makes_every_call_an_error(tmp_path: Path) -> None:
    path = tmp_path / "jobs.sqlite"
    store = open_store(str(path))
    create_sim_job(store, TemplateRenderer(default_templates_dir()), "T", "greedy", "idle")
    remove_store(path)
    with pytest.raises(StoreGoneError, match=r"jobs\.sqlite was deleted"):
        store.claim("w", lease_seconds=5, retry_backoff_seconds=0)
    with pytest.raises(StoreGoneError):
        store.counts()
    store.close()


def test_a_replaced_store_file_is_an_error_and_the_new_one_is_not_touched(
    tmp_path: Path,
) -> None:
    path = tmp_path / "jobs.sqlite"
    renderer = TemplateRenderer(default_templates_dir())
    store = open_store(str(path))
    create_sim_job(store, renderer, "T", "greedy", "idle")
    remove_store(path)
    new = open_store(str(path))
    job = create_sim_job(new, renderer, "T", "greedy", "idle")
    with pytest.raises(StoreGoneError, match="replaced by another file"):
        store.claim("w", lease_seconds=5, retry_backoff_seconds=0)
    with pytest.raises(StoreGoneError):
        store.heartbeat(job.name, "token", 5)
    untouched = new.get(job.name)
    assert untouched is not None and untouched.status is JobState.PENDING
    store.close()
    new.close()


# ---- the summary is the store's ------------------------------------------------------
class FlakyStore:
    """A store whose complete / fail misbehave: `before` raises without writing (a full
    disk), `after` writes and then raises (the reply was lost)."""

    def __init__(self, inner: JobStore, complete: str, fail: str):
        self.inner = inner
        self.complete_mode = complete
        self.fail_mode = fail

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def _flaky(self, mode: str, call: Any, *args: Any, **kwargs: Any) -> Any:
        if mode == "before":
            raise StoreError("database or disk is full (simulated)")
        result = call(*args, **kwargs)
        if mode == "after":
            raise StoreError("the reply was lost (simulated)")
        return result

    def complete(self, *args: Any, **kwargs: Any) -> Any:
        return self._flaky(self.complete_mode, self.inner.complete, *args, **kwargs)

    def fail(self, *args: Any, **kwargs: Any) -> Any:
        return self._flaky(self.fail_mode, self.inner.fail, *args, **kwargs)


@pytest.fixture
def db(tmp_path: Path) -> Iterator[str]:
    yield f"sqlite:///{tmp_path / 'jobs.sqlite'}"


@pytest.mark.parametrize(
    ("complete", "fail", "state"),
    [
        ("after", "ok", JobState.COMPLETED),  # the runner thinks it lost the game
        ("before", "ok", JobState.PENDING),
        ("before", "after", JobState.PENDING),  # the runner thinks the outcome is lost
        ("before", "before", JobState.RUNNING),
    ],
)
def test_the_summary_is_what_the_store_says_even_when_its_writes_fail(
    tmp_path: Path,
    db: str,
    monkeypatch: pytest.MonkeyPatch,
    complete: str,
    fail: str,
    state: JobState,
) -> None:
    templates = templates_copy(tmp_path, ["--rule", "production_time=60", "--rule", "overtime=0"])
    store = open_store(db)
    job = create_sim_job(store, TemplateRenderer(templates), "T", "greedy", "idle", seed=2)
    real_open = controller.open_store

    def flaky_open(url: str, **kwargs: Any) -> Any:
        return FlakyStore(real_open(url, **kwargs), complete, fail)

    monkeypatch.setattr(controller, "open_store", flaky_open)
    options = RunOptions(
        run_at_most=1,
        lease_seconds=30,
        heartbeat_seconds=0.2,
        retry_backoff_seconds=3600,
        game_timeout=WAIT,
        worker="flaky",
    )

    summary = controller.run_sim_jobs(
        db, TemplateRenderer(templates), lambda: LocalBackend(), options
    )

    stored = store.get(job.name)
    assert stored is not None and stored.status is state
    assert summary.jobs == {job.name: state}
    seen = {
        "completed": summary.completed,
        "requeued": summary.requeued,
        "failed": summary.failed,
        "lost": summary.lost,
    }
    expected = {"completed": 0, "requeued": 0, "failed": 0, "lost": 0}
    expected[{"completed": "completed", "pending": "requeued", "running": "lost"}[state]] = 1
    assert seen == expected
    assert [outcome.result for outcome in summary.outcomes] != [Result.COMPLETED]
    assert summary.exit_code == (0 if state is JobState.COMPLETED else 1)
    store.close()


# ---- the MongoDB store's identity ----------------------------------------------------
def _mongo(client: Any, database: str = "sim_ctrl") -> JobStore:
    from sim_ctrl.store.mongo import MongoJobStore

    return MongoJobStore(client, database, url="mongomock://")


def _claimed(store: JobStore, renderer: TemplateRenderer) -> tuple[Job, Claim]:
    """A new job of tournament T (greedy vs idle), claimed by worker w."""
    job = create_sim_job(store, renderer, "T", "greedy", "idle")
    claim = store.claim("w", lease_seconds=5, retry_backoff_seconds=0)
    assert claim is not None
    return job, claim


def test_a_dropped_mongodb_database_makes_every_write_an_error() -> None:
    mongomock = pytest.importorskip("mongomock")
    client = mongomock.MongoClient()
    store = _mongo(client)
    job, claim = _claimed(store, TemplateRenderer(default_templates_dir()))
    client.drop_database("sim_ctrl")
    with pytest.raises(StoreGoneError, match="MongoDB store mongomock:// was dropped"):
        store.heartbeat(job.name, claim.token, 5)
    with pytest.raises(StoreGoneError):
        store.complete(job.name, claim.token, {"points": 1})
    with pytest.raises(StoreGoneError):
        store.claim("w", lease_seconds=5, retry_backoff_seconds=0)
    # Nothing was written back: the writes did not recreate the database.
    assert "sim_ctrl" not in client.list_database_names()


def test_a_dropped_mongodb_jobs_collection_makes_every_write_an_error() -> None:
    mongomock = pytest.importorskip("mongomock")
    client = mongomock.MongoClient()
    renderer = TemplateRenderer(default_templates_dir())
    store = _mongo(client)
    job, claim = _claimed(store, renderer)
    client["sim_ctrl"]["jobs"].drop()  # the rest of the database stays
    with pytest.raises(StoreGoneError, match="mongomock:// lost its jobs collection"):
        store.heartbeat(job.name, claim.token, 5)
    with pytest.raises(StoreGoneError):
        store.complete(job.name, claim.token, {"points": 1})
    with pytest.raises(StoreGoneError):
        store.claim("w", lease_seconds=5, retry_backoff_seconds=0)
    assert "jobs" not in client["sim_ctrl"].list_collection_names()  # nothing written back
    # Opened again (create-tournament, a new runner), the collection is the store's
    # again, marked at open: the first process goes on with the jobs in it.
    again = _mongo(client)
    create_sim_job(again, renderer, "T", "greedy", "idle")
    assert store.claim("w", lease_seconds=5, retry_backoff_seconds=0) is not None


def test_a_dropped_mongodb_reports_collection_is_noticed_before_a_report_is_written() -> None:
    mongomock = pytest.importorskip("mongomock")
    client = mongomock.MongoClient()
    renderer = TemplateRenderer(default_templates_dir())
    store = _mongo(client)
    first, claim = _claimed(store, renderer)
    assert store.complete(first.name, claim.token, {"points": 1})
    job, claim = _claimed(store, renderer)
    client["sim_ctrl"]["reports"].drop()  # the first game's report is gone
    with pytest.raises(StoreGoneError, match="mongomock:// lost its reports collection"):
        store.complete(job.name, claim.token, {"points": 1})
    assert "reports" not in client["sim_ctrl"].list_collection_names()  # nothing written
    again = store.get(job.name)
    assert again is not None and again.status is JobState.RUNNING  # not completed either
    # Opened again, the (new, empty) collection is the store's: completing goes on.
    _mongo(client)
    assert store.complete(job.name, claim.token, {"points": 1})
    assert store.report(job.name) == {"points": 1}


def test_a_dropped_mongodb_counters_collection_is_noticed_before_numbering_restarts() -> None:
    mongomock = pytest.importorskip("mongomock")
    client = mongomock.MongoClient()
    renderer = TemplateRenderer(default_templates_dir())
    store = _mongo(client)
    create_sim_job(store, renderer, "T", "greedy", "idle")
    client["sim_ctrl"]["counters"].drop()
    with pytest.raises(StoreGoneError, match="mongomock:// lost its counters collection"):
        store.reserve_numbers("T", 1)
    assert "counters" not in client["sim_ctrl"].list_collection_names()
    # The queue itself is untouched: claiming still works.
    assert store.claim("w", lease_seconds=5, retry_backoff_seconds=0) is not None


def test_a_mongodb_database_created_again_is_an_error_and_the_new_one_is_not_touched() -> None:
    mongomock = pytest.importorskip("mongomock")
    client = mongomock.MongoClient()
    renderer = TemplateRenderer(default_templates_dir())
    store = _mongo(client)
    create_sim_job(store, renderer, "T", "greedy", "idle")
    client.drop_database("sim_ctrl")
    new = _mongo(client)
    job = create_sim_job(new, renderer, "T", "greedy", "idle")
    with pytest.raises(StoreGoneError, match="dropped and created again"):
        store.claim("w", lease_seconds=5, retry_backoff_seconds=0)
    untouched = new.get(job.name)
    assert untouched is not None and untouched.status is JobState.PENDING
    assert new.claim("w", lease_seconds=5, retry_backoff_seconds=0) is not None


def test_run_sim_jobs_stops_with_an_error_when_its_mongodb_is_dropped_mid_game(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    mongomock = pytest.importorskip("mongomock")
    client = mongomock.MongoClient()
    # A realtime game lasts long enough to drop the database while it runs.
    templates = templates_copy(tmp_path, ["--time-mode", "realtime"])
    store = _mongo(client)
    jobs = [
        create_sim_job(store, TemplateRenderer(templates), "T", "greedy", "idle", seed=seed)
        for seed in (1, 2)
    ]
    monkeypatch.setattr(controller, "open_store", lambda url, **kwargs: _mongo(client))
    options = RunOptions(
        parallel=1,
        lease_seconds=30,
        heartbeat_seconds=0.2,
        retry_backoff_seconds=0,
        game_timeout=WAIT,
        worker="dropped",
    )

    def drop_when_running() -> None:
        deadline = time.monotonic() + WAIT
        while time.monotonic() < deadline:
            if client["sim_ctrl"]["jobs"].find_one({"status": "running"}):
                client.drop_database("sim_ctrl")
                return
            time.sleep(0.05)

    dropper = threading.Thread(target=drop_when_running, daemon=True)
    dropper.start()
    summary = controller.run_sim_jobs(
        "mongomock://", TemplateRenderer(templates), lambda: LocalBackend(), options
    )
    dropper.join(WAIT)
    assert summary.exit_code == 1
    assert summary.completed == 0
    assert any("was dropped" in error for error in summary.errors), summary.errors
    assert [o.result for o in summary.outcomes] != [Result.COMPLETED] * len(jobs)
