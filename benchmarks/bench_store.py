"""Store benchmark: claims per second (claim + complete) with 1 and 8 runners.

Run with `.venv/bin/python benchmarks/bench_store.py`. Fills a fresh store with
--jobs jobs, lets the runners claim and at once complete until none is left,
and prints one row per setup: SQLite with 1 and 8 runner processes on one
file, mongomock with 1 runner and with 8 threads sharing one client. The
"twice" column counts jobs claimed by more than one runner (must be 0 for
SQLite; mongomock's find_one_and_update is a find followed by an update, not
atomic across threads, unlike a MongoDB server's; mongomock also scans every
document per operation, so its rows say nothing about a server's speed; no
MongoDB server can run here). A game takes at least a second, so any row
above a few dozen claims per second keeps the store off the critical path.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sim_ctrl.jobs.model import Job, JobParams, TemplateParameter
from sim_ctrl.store.base import JobStore, open_store
from sim_ctrl.store.sqlite import SqliteJobStore

TOURNAMENT = "B"
LEASE_SECONDS = 600.0


def fill(store: JobStore, jobs: int) -> None:
    params = JobParams(
        {"tournament_name": TOURNAMENT}, "tournament_name: B\n", [TemplateParameter("game.yaml.j2")]
    )
    store.add_jobs(
        [
            Job(f"{TOURNAMENT}:{n:06d}:A-vs-B", TOURNAMENT, "A", "B", n, params)
            for n in range(1, jobs + 1)
        ]
    )


@dataclass
class Run:
    """What the runners of one setup did."""

    claimed: list[tuple[str, bool]] = field(default_factory=list)
    """(job name, whether complete accepted the token) per claim."""
    errors: list[str] = field(default_factory=list)
    """Exceptions raised by store calls, as `Type: message`."""

    def add(self, other: Run) -> None:
        self.claimed += other.claimed
        self.errors += other.errors


def drain(store: JobStore, worker: str) -> Run:
    """Claim and complete until the queue is empty; an error is counted and the runner
    goes on, as run-sim-jobs would after a store hiccup."""
    run = Run()
    while True:
        try:
            got = store.claim(worker, lease_seconds=LEASE_SECONDS, retry_backoff_seconds=0)
            if got is None:
                return run
            run.claimed.append(
                (got.job.name, store.complete(got.job.name, got.token, {"by": worker}))
            )
        except Exception as error:
            run.errors.append(f"{type(error).__name__}: {error}")


def sqlite_runner(path: str, worker: str, ready: Any, results: Any) -> None:
    store = SqliteJobStore(path)
    ready.wait()  # every runner has opened the file; the clock starts
    try:
        results.put(drain(store, worker))
    finally:
        store.close()


def bench_sqlite(runners: int, jobs: int) -> tuple[float, Run]:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "jobs.sqlite"
        store = SqliteJobStore(path)
        fill(store, jobs)
        store.close()
        context = multiprocessing.get_context("spawn")
        ready = context.Barrier(runners + 1)
        results = context.Queue()
        processes = [
            context.Process(target=sqlite_runner, args=(str(path), f"r{i}", ready, results))
            for i in range(runners)
        ]
        for process in processes:
            process.start()
        ready.wait()
        start = time.perf_counter()
        total = Run()
        for _ in processes:
            total.add(results.get(timeout=300))
        elapsed = time.perf_counter() - start
        for process in processes:
            process.join()
    return elapsed, total


def bench_mongomock(runners: int, jobs: int) -> tuple[float, Run]:
    store = open_store("mongomock://")
    fill(store, jobs)
    total = Run()
    lock = threading.Lock()

    def runner(worker: str) -> None:
        mine = drain(store, worker)
        with lock:
            total.add(mine)

    threads = [threading.Thread(target=runner, args=(f"t{i}",)) for i in range(runners)]
    start = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    elapsed = time.perf_counter() - start
    store.close()
    return elapsed, total


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=500, help="jobs per run (default 500)")
    args = parser.parse_args(argv)
    setups = [
        ("sqlite", "processes", 1, bench_sqlite),
        ("sqlite", "processes", 8, bench_sqlite),
        ("mongomock", "threads", 1, bench_mongomock),
        ("mongomock", "threads", 8, bench_mongomock),
    ]
    print(
        f"{'store':<10} {'runners':>12} {'jobs':>5} {'seconds':>8} {'claims/s':>9} "
        f"{'twice':>6} {'errors':>7}"
    )
    ok = True
    notes: list[str] = []
    for store, kind, runners, bench in setups:
        elapsed, run = bench(runners, args.jobs)
        twice = sum(1 for seen in Counter(name for name, _ in run.claimed).values() if seen > 1)
        completed = len({name for name, done in run.claimed if done})
        if store == "sqlite" and (twice or run.errors or completed != args.jobs):
            ok = False
        if run.errors:
            notes.append(f"{store} x{runners}: first error: {run.errors[0][:160]}")
        print(
            f"{store:<10} {f'{runners} {kind}':>12} {args.jobs:>5} {elapsed:>8.2f} "
            f"{len(run.claimed) / elapsed:>9.0f} {twice:>6} {len(run.errors):>7}"
        )
    print(
        "twice: jobs claimed by more than one runner. mongomock is not thread-safe "
        "(find_one_and_update is a find, then an update; documents are copied while "
        "other threads change them), so its 8-thread row shows mongomock, not MongoDB."
    )
    for note in notes:
        print(note)
    if not ok:
        print("SQLite claimed a job twice, lost a completion or raised", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
