"""print-results benchmark: wall time and peak memory on a tournament of ~2,000 games.

Run with `.venv/bin/python benchmarks/bench_results.py` (options: --teams N,
--iterations N, --store PATH to keep and reuse the store file). It builds an
SQLite store the way a tournament fills one: create_tournament with N teams
(copies of the greedy team template) and `iterations` rounds, every job
claimed and completed with a real, full-size game report (a few real games
are played and their reports reused with each job's seed, teams and a score
drawn from known team strengths). Then it runs the `print-results` console
script as a child process, with ratings (the default) and `--format json`,
and prints each run's wall time and peak resident memory (the child's
ru_maxrss) against the goal (<= 2 s, <= 300 MiB):

- "backfill": the store as a sim_ctrl before report summaries left it (the
  summaries deleted), so the first print-results computes and stores them;
- "summaries": the usual case, every job's summary stored at completion;
- "--validate" (with --validate): the full schema check of every whole
  report (minutes and gigabytes: jsonschema walks 2,000 event logs).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from sim_ctrl.agents import make_agent
from sim_ctrl.config import default_templates_dir
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_tournament
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.store.sqlite import SqliteJobStore

TOURNAMENT = "Bench"
GOAL_SECONDS = 2.0
GOAL_MIB = 300.0
BIN = Path(sys.executable).parent


def real_reports(count: int) -> list[dict[str, Any]]:
    """`count` full reports of real greedy-vs-greedy games."""
    reports = []
    for seed in range(1, count + 1):
        game = Game(
            seed,
            TeamSetup("a", make_agent("greedy"), 3, "greedy"),
            TeamSetup("b", make_agent("greedy"), 3, "greedy"),
        )
        reports.append(game.play())
    return reports


def build(path: Path, teams: int, iterations: int) -> int:
    """Fill the store at `path`; return the number of games."""
    with tempfile.TemporaryDirectory() as folder:
        templates = Path(folder) / "templates"
        shutil.copytree(default_templates_dir(), templates)
        names = [f"team{i}" for i in range(teams)]
        for name in names:
            shutil.copy(templates / "team-greedy.j2", templates / f"team-{name}.j2")
        store = SqliteJobStore(path)
        jobs = create_tournament(
            store, TemplateRenderer(templates), TOURNAMENT, names, iterations, seed=1
        )
    strength = dict(zip(names, np.linspace(-60, 60, teams), strict=True))
    rng = np.random.default_rng(1)
    templates_reports = real_reports(3)
    for n, job in enumerate(jobs):
        claim = store.claim("bench", lease_seconds=600, retry_backoff_seconds=0)
        assert claim is not None
        report = dict(templates_reports[n % len(templates_reports)])
        points = [
            max(0, int(150 + strength[team] + rng.normal(0, 60)))
            for team in (job.team_cyan, job.team_magenta)
        ]
        winner = (
            "DRAW" if points[0] == points[1] else ("CYAN" if points[0] > points[1] else "MAGENTA")
        )
        report.update(
            {
                "seed": job.seed,
                "teams": [job.team_cyan, job.team_magenta],
                "total-points": points,
                "game-points": points,
                "winner": winner,
                "overtime": False,
            }
        )
        store.complete(claim.job.name, claim.token, report)
    store.close()
    return len(jobs)


def run(path: Path, *extra: str) -> tuple[float, float, float]:
    """Wall seconds, CPU seconds and peak MiB (the child's own rusage) of one run."""
    command = [str(BIN / "print-results"), "--db", str(path), "-t", TOURNAMENT, *extra]
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        process = subprocess.Popen(command, stdout=out, stderr=err)
        _, status, usage = os.wait4(process.pid, 0)  # reaps it: its own rusage
        elapsed = time.perf_counter() - start
        process.returncode = os.waitstatus_to_exitcode(status)
        if process.returncode != 0:
            err.seek(0)
            sys.exit(f"print-results failed ({process.returncode}): {err.read().decode()[-2000:]}")
    return elapsed, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--teams", type=int, default=8)
    parser.add_argument("--iterations", type=int, default=36, help="8 teams x 36: 2,016 games")
    parser.add_argument(
        "--validate", action="store_true", help="also time --validate (minutes: full schema)"
    )
    parser.add_argument("--store", type=Path, help="keep the store here (reused when it exists)")
    args = parser.parse_args()
    folder = tempfile.mkdtemp(prefix="bench-results-")
    path = args.store or Path(folder) / "jobs.sqlite"
    if not path.exists():
        start = time.perf_counter()
        games = build(path, args.teams, args.iterations)
        print(f"built {games} games in {time.perf_counter() - start:.0f} s: {path}")
    size = path.stat().st_size / 2**20
    print(f"store {path}: {size:.0f} MiB")
    with sqlite3.connect(path) as conn:
        conn.execute("DELETE FROM summaries")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (wall time suffers)")
    goal = f"goal <= {GOAL_SECONDS:g} s, <= {GOAL_MIB:g} MiB"
    print(f"{'run':<12} {'wall s':>8} {'cpu s':>8} {'peak MiB':>9}  {goal}")
    rows = [
        ("backfill", ("--format", "json")),
        ("summaries", ("--format", "json")),
        ("table", ()),
    ]
    if args.validate:
        rows.append(("--validate", ("--format", "json", "--validate")))
    for label, extra in rows:
        seconds, cpu, peak = run(path, *extra)
        ok = "ok" if seconds <= GOAL_SECONDS and peak <= GOAL_MIB else "over"
        note = "" if label in ("summaries", "table") else " (not the goal's case)"
        print(f"{label:<12} {seconds:8.2f} {cpu:8.2f} {peak:9.0f}  {ok}{note}")
    if not args.store:
        shutil.rmtree(folder)


if __name__ == "__main__":
    main()
