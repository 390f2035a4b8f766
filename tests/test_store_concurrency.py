"""Many runners on one SQLite file: every job is claimed exactly once.

Eight processes open the same file and claim (then complete) in a loop until
no job is left, as eight `run-sim-jobs` on one machine would. The claim's
single `BEGIN IMMEDIATE` transaction is what keeps two of them from taking
the same job. Threads sharing one store object share its one connection,
serialised by the store's lock.
"""

from __future__ import annotations

import multiprocessing
import threading
from collections import Counter
from pathlib import Path
from typing import Any

from sim_ctrl.jobs.model import Job, JobParams, JobState, TemplateParameter
from sim_ctrl.store.sqlite import SqliteJobStore

RUNNERS = 8
JOBS = 500
TOURNAMENT = "C"


def claim_until_empty(path: str, worker: str, start: Any, results: Any) -> None:
    """A runner: claim and complete at once until the queue is empty; report names."""
    store = SqliteJobStore(path)
    claimed: list[tuple[str, bool]] = []
    try:
        start.wait()
        while (got := store.claim(worker, lease_seconds=600, retry_backoff_seconds=0)) is not None:
            done = store.complete(got.job.name, got.token, {"runner": worker})
            claimed.append((got.job.name, done))
    finally:
        store.close()
        results.put((worker, claimed))


def test_eight_processes_claim_each_of_500_jobs_exactly_once(tmp_path: Path) -> None:
    path = tmp_path / "jobs.sqlite"
    store = SqliteJobStore(path)
    params = JobParams({}, "", [TemplateParameter("game.yaml.j2")])
    names = [f"{TOURNAMENT}:{n:06d}:A-vs-B" for n in range(1, JOBS + 1)]
    store.add_jobs([Job(name, TOURNAMENT, "A", "B", n, params) for n, name in enumerate(names)])

    context = multiprocessing.get_context("spawn")  # no state shared by forking
    start = context.Event()
    results = context.Queue()
    runners = [
        context.Process(target=claim_until_empty, args=(str(path), f"r{i}", start, results))
        for i in range(RUNNERS)
    ]
    for runner in runners:
        runner.start()
    start.set()
    by_runner = dict(results.get(timeout=60) for _ in runners)
    for runner in runners:
        runner.join(timeout=10)
        assert runner.exitcode == 0

    claims = [name for claimed in by_runner.values() for name, _ in claimed]
    assert Counter(claims) == Counter(names)  # each exactly once
    assert all(done for claimed in by_runner.values() for _, done in claimed)
    assert store.counts(TOURNAMENT)[JobState.COMPLETED] == JOBS
    reports = store.reports(TOURNAMENT)
    assert sorted(reports) == names
    for worker, claimed in by_runner.items():
        for name, _ in claimed:
            assert reports[name] == {"runner": worker}
            job = store.get(name)
            assert job is not None and (job.tries, job.claimed_by) == (1, worker)
    store.close()


def test_threads_sharing_one_sqlite_store_claim_each_job_once(tmp_path: Path) -> None:
    """One store object (one connection behind a lock) used by eight threads."""
    store = SqliteJobStore(tmp_path / "jobs.sqlite")
    params = JobParams({}, "", [TemplateParameter("game.yaml.j2")])
    names = [f"{TOURNAMENT}:{n:06d}:A-vs-B" for n in range(1, 201)]
    store.add_jobs([Job(name, TOURNAMENT, "A", "B", n, params) for n, name in enumerate(names)])
    claimed: list[tuple[str, bool]] = []

    def run(worker: str) -> None:
        while (got := store.claim(worker, lease_seconds=600, retry_backoff_seconds=0)) is not None:
            done = store.complete(got.job.name, got.token, {"runner": worker})
            claimed.append((got.job.name, done))  # list.append is atomic under the GIL

    threads = [threading.Thread(target=run, args=(f"t{i}",)) for i in range(RUNNERS)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert Counter(name for name, _ in claimed) == Counter(names)
    assert all(done for _, done in claimed)
    assert store.counts(TOURNAMENT)[JobState.COMPLETED] == len(names)
    store.close()
