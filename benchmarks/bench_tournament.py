"""Tournament benchmark: run-sim-jobs throughput and controller overhead, local backend.

Run with `.venv/bin/python benchmarks/bench_tournament.py [--games N] [--parallel P]`.

Creates a tournament of the reference agents (the teams of the shipped
templates whose agent `sim_ctrl.agents.AGENTS` knows) in a temporary SQLite
store, plays it with `run_sim_jobs` on the local backend (lockstep games,
as game.yaml.j2 renders them) and prints

1. throughput: games per wall hour over the whole run (goal >= 1000 with
   --parallel 2 on a 2-core machine);
2. the controller's own time per game, by phase (claim, render, launch,
   collect, store; goal: their sum <= 0.5 s), separately from the game
   itself (launch to the end of run-game) and the teardown.

With `--create-only` it times create-tournament instead (into a temporary
SQLite store, every game rendered and validated as the command does): 3
reference teams x 634 iterations = 3,804 jobs (goal <= 2 s: each pairing is
rendered once) and 62 teams x 1 iteration = 3,782 jobs that are all distinct
pairings (each team a copy of team-greedy.j2 under its own name), where
every pairing is rendered, loaded and checked on its own.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from sim_ctrl.agents import AGENTS
from sim_ctrl.config import default_templates_dir
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_tournament
from sim_ctrl.runner.backends.local import LocalBackend
from sim_ctrl.runner.controller import RunOptions, Timings, run_sim_jobs
from sim_ctrl.store.base import open_store

GOAL_CREATE_SECONDS = 2.0
GOAL_GAMES_PER_HOUR = 1000.0
GOAL_OVERHEAD_SECONDS = 0.5
PHASES = ("claim", "render", "launch", "collect", "store")


def reference_teams(renderer: TemplateRenderer) -> list[str]:
    return [team for team in renderer.known_teams() if team in AGENTS]


def stats_line(name: str, values: list[float]) -> str:
    ordered = sorted(values)
    p95 = ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]
    return (
        f"   {name:<10} mean {statistics.mean(values) * 1000:7.1f} ms"
        f"   median {statistics.median(values) * 1000:7.1f} ms   p95 {p95 * 1000:7.1f} ms"
    )


def time_create(
    renderer: TemplateRenderer, teams: list[str], iterations: int
) -> tuple[int, float, float]:
    """Jobs created, wall and CPU seconds of create_tournament into a fresh store."""
    with tempfile.TemporaryDirectory(prefix="bench-create-") as folder:
        store = open_store(f"sqlite:///{Path(folder) / 'jobs.sqlite'}")
        started, cpu = time.perf_counter(), time.process_time()
        jobs = create_tournament(store, renderer, "Bench", teams, iterations, seed=1)
        elapsed, cpu = time.perf_counter() - started, time.process_time() - cpu
        store.close()
    return len(jobs), elapsed, cpu


def create_only() -> int:
    renderer = TemplateRenderer(default_templates_dir())
    teams = ["greedy", "idle", "pddl"]
    jobs, elapsed, cpu = time_create(renderer, teams, 634)
    print(
        f"create-tournament, {len(teams)} teams x 634 iterations: {jobs} jobs in {elapsed:.2f} s "
        f"(goal <= {GOAL_CREATE_SECONDS:.0f} s), {cpu:.2f} CPU s"
    )
    with tempfile.TemporaryDirectory(prefix="bench-templates-") as folder:
        templates = Path(folder) / "templates"
        shutil.copytree(default_templates_dir(), templates)
        fragment = (templates / "team-greedy.j2").read_text(encoding="utf-8")
        many = [f"Team{number:02d}" for number in range(62)]
        for team in many:
            (templates / f"team-{team}.j2").write_text(fragment, encoding="utf-8")
        settled = time.time() - 5  # the team listing is kept once the folder is a second old
        os.utime(templates, (settled, settled))
        pairings, seconds, cpu_seconds = time_create(TemplateRenderer(templates), many, 1)
    print(
        f"create-tournament, {len(many)} teams x 1 iteration: {pairings} jobs, all distinct "
        f"pairings, in {seconds:.2f} s, {cpu_seconds:.2f} CPU s "
        f"({cpu_seconds / pairings * 1000:.2f} CPU ms per pairing)"
    )
    met = elapsed <= GOAL_CREATE_SECONDS
    print(f"\nRESULT: goal {'met' if met else 'NOT met'}")
    return 0 if met else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--games", type=int, default=40, help="games to play (rounded up)")
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--teams", nargs="*", help="teams (default: the reference agents)")
    parser.add_argument(
        "--create-only", action="store_true", help="time create-tournament instead (see above)"
    )
    args = parser.parse_args()
    if args.create_only:
        return create_only()

    renderer = TemplateRenderer(default_templates_dir())
    teams = args.teams or reference_teams(renderer)
    if len(teams) < 2:
        print(f"need two teams with a reference agent, found {teams}", file=sys.stderr)
        return 2
    per_iteration = len(teams) * (len(teams) - 1)
    iterations = max(1, math.ceil(args.games / per_iteration))
    with tempfile.TemporaryDirectory(prefix="bench-tournament-") as folder:
        url = f"sqlite:///{Path(folder) / 'jobs.sqlite'}"
        store = open_store(url)
        jobs = create_tournament(store, renderer, "Bench", teams, iterations, seed=1)
        store.close()
        print(
            f"tournament: {', '.join(teams)} x {iterations} iterations = {len(jobs)} games, "
            f"--parallel {args.parallel}, local backend, lockstep"
        )
        options = RunOptions(tournament="Bench", parallel=args.parallel, worker="bench")
        summary = run_sim_jobs(url, renderer, LocalBackend, options)

    completed = [o for o in summary.outcomes if o.result == "completed"]
    rate = len(completed) / summary.wall_seconds * 3600
    print(
        f"\n1. throughput: {len(completed)}/{summary.claimed} games completed in "
        f"{summary.wall_seconds:.1f} s = {rate:.0f} games/h (goal >= {GOAL_GAMES_PER_HOUR:.0f})"
    )
    for outcome in summary.outcomes:
        if outcome.result != "completed":
            print(
                f"   {outcome.job_name} try {outcome.attempt}: {outcome.result}: {outcome.reason}"
            )
    if not completed:
        return 1
    timings: list[Timings] = [o.timings for o in completed]
    overhead = [t.overhead for t in timings]
    print("\n2. controller overhead per game (wall time of the worker thread)")
    for phase in PHASES:
        print(stats_line(phase, [getattr(t, phase) for t in timings]))
    print(stats_line("overhead", overhead) + f"   (goal <= {GOAL_OVERHEAD_SECONDS * 1000:.0f} ms)")
    print("   not overhead:")
    print(stats_line("game", [t.game for t in timings]))
    print(stats_line("teardown", [t.teardown for t in timings]))

    met = rate >= GOAL_GAMES_PER_HOUR and statistics.mean(overhead) <= GOAL_OVERHEAD_SECONDS
    print(f"\nRESULT: goals {'met' if met else 'NOT met'}")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
