"""Reclaim benchmark: how long a job waits after its runner is killed with SIGKILL.

Run with `.venv/bin/python benchmarks/bench_reclaim.py [--lease S] [--heartbeat S]
[--backoff S]` (default: the run-sim-jobs defaults of sim_ctrl.config).

Creates one job in a temporary SQLite store and starts `run-sim-jobs` (the
console script, local backend) on it with the game's refbox in realtime
mode, so that the game lasts 15 minutes; once the game is on, SIGKILLs the
runner and at once starts a second runner (shipped templates, a lockstep
game) that waits for the job. Prints, in wall seconds after the kill:

1. when the last process of the killed runner's game was gone (its
   processes end with their runner: parent-death signal and watchdog);
2. whether the killed runner's temporary work folder was left once the
   second runner had started (it sweeps the folders of dead runners);
3. when the second runner claimed the job (at the lease's expiry: an expired
   lease skips the retry backoff)
   and when the job was completed.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sim_ctrl.config import (
    HEARTBEAT_SECONDS,
    LEASE_SECONDS,
    RETRY_BACKOFF_SECONDS,
    default_templates_dir,
)
from sim_ctrl.jobs.model import JobState
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_sim_job
from sim_ctrl.runner.backends.local import WORKDIR_PREFIX
from sim_ctrl.store.base import open_store
from sim_ctrl.testing import runner_game_processes, templates_copy

RUN_SIM_JOBS = Path(sys.executable).parent / "run-sim-jobs"
TIMEOUT = 600.0
"""Wall seconds any phase may take before the benchmark gives up."""


def until(predicate, what: str):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + TIMEOUT
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise SystemExit(f"bench_reclaim: gave up waiting for {what}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lease", type=float, default=LEASE_SECONDS)
    parser.add_argument("--heartbeat", type=float, default=HEARTBEAT_SECONDS)
    parser.add_argument("--backoff", type=float, default=RETRY_BACKOFF_SECONDS)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-reclaim-") as folder:
        root = Path(folder)
        endless = templates_copy(root, ["--time-mode", "realtime"], name="endless")
        db = f"sqlite:///{root / 'jobs.sqlite'}"
        store = open_store(db)
        job = create_sim_job(
            store, TemplateRenderer(default_templates_dir()), "R", "greedy", "greedy", seed=1
        )
        env = {**os.environ, "TMPDIR": str(root)}
        env.pop("SIM_CTRL_DB", None)
        timing = [
            "--lease-seconds",
            str(args.lease),
            "--heartbeat-seconds",
            str(args.heartbeat),
            "--retry-backoff-seconds",
            str(args.backoff),
            "--no-progress",
        ]

        def runner(templates: Path, name: str) -> subprocess.Popen[bytes]:
            command = [str(RUN_SIM_JOBS), "--db", db, "--templates", str(templates)]
            return subprocess.Popen(
                [*command, *timing, "--worker", name],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )

        first = runner(endless, "first")
        until(lambda: len(runner_game_processes(first.pid)) >= 4, "the first runner's game")
        time.sleep(1.0)  # the game is on
        started = len(runner_game_processes(first.pid))
        folders = len(list(root.glob(f"{WORKDIR_PREFIX}*")))
        first.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        first.wait()
        second = runner(default_templates_dir(), "second")
        until(lambda: not runner_game_processes(first.pid), "the killed runner's game to end")
        gone = time.monotonic() - killed

        def reclaimed() -> bool:
            now = store.get(job.name)
            return now is not None and now.tries == 2

        until(reclaimed, "the second runner's claim")
        claimed = time.monotonic() - killed
        until(lambda: second.poll() is not None, "the second runner to finish")
        finished = time.monotonic() - killed
        done = store.get(job.name)
        leaked = sorted(p.name for p in root.glob(f"{WORKDIR_PREFIX}*"))
        store.close()

    print(
        f"lease {args.lease:g} s, heartbeat {args.heartbeat:g} s, retry backoff {args.backoff:g} s"
    )
    print(f"1. the killed runner's game ({started} processes) was gone {gone:.2f} s after the kill")
    print(
        f"2. work folders: {folders} at the kill, {len(leaked)} left after the next runner "
        f"{leaked or ''}".rstrip()
    )
    print(
        f"3. the job was claimed again {claimed:.1f} s after the kill and completed "
        f"{finished:.1f} s after it (state {done.status if done else '?'}, "
        f"exit code {second.returncode})"
    )
    ok = done is not None and done.status is JobState.COMPLETED and not leaked
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
