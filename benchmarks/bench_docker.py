"""Docker backend benchmark: per-game overhead, throughput, image builds.

Run as root with `.venv/bin/python benchmarks/bench_docker.py [--games N] [--parallel P]
[--no-cold]`. It joins (or starts) sim_ctrl's own engine with scripts/docker-engine and
lets go of it at the end, and prints

1. image builds (scripts/build-images): cold (this tree's images removed first, the
   dependencies' layers with them when no other image uses them (the shared
   sim-ctrl/deps image usually stays); the base image and the host's wheel cache stay)
   and warm (everything built: a content-hash check);
2. per-game overhead of the Docker backend: launch (networks, infra containers of
   the pods of several containers, containers created and started) plus teardown,
   separately from the game (launch to the end of run-game); goal <= 2 s;
3. throughput of run-sim-jobs --backend docker --parallel P (default 2) over a
   tournament of the reference agents (lockstep games): games per wall hour,
   goal >= 600.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sim_ctrl.config import default_templates_dir
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_tournament
from sim_ctrl.runner.backends.docker import DockerBackend
from sim_ctrl.runner.controller import RunOptions, run_sim_jobs
from sim_ctrl.store.base import open_store

ROOT = Path(__file__).resolve().parent.parent
GOAL_OVERHEAD_SECONDS = 2.0
GOAL_GAMES_PER_HOUR = 600.0
TEAMS = ["greedy", "pddl", "idle"]
IMAGES = ("rcll-sim", "agent", "controller")


def stats_line(name: str, values: list[float]) -> str:
    ordered = sorted(values)
    p95 = ordered[min(len(ordered) - 1, math.ceil(0.95 * len(ordered)) - 1)]
    return (
        f"   {name:<18} mean {statistics.mean(values):6.2f} s   "
        f"median {statistics.median(values):6.2f} s   p95 {p95:6.2f} s"
    )


def build(env: dict[str, str]) -> tuple[float, str]:
    started = time.perf_counter()
    done = subprocess.run(
        [str(ROOT / "scripts" / "build-images")], env=env, capture_output=True, text=True
    )
    if done.returncode != 0:
        raise SystemExit(f"scripts/build-images failed:\n{done.stderr}")
    return time.perf_counter() - started, done.stdout.strip().rpartition("=")[2]


def play(url: str, tag: str, parallel: int, tournament: str) -> tuple[list, float]:  # type: ignore[type-arg]
    renderer = TemplateRenderer(default_templates_dir())
    options = RunOptions(tournament=tournament, parallel=parallel, worker="bench")
    summary = run_sim_jobs(url, renderer, lambda: DockerBackend(image_tag=tag), options)
    return summary.outcomes, summary.wall_seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--games", type=int, default=12, help="games per measurement")
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--no-cold", action="store_true", help="skip the cold image build")
    args = parser.parse_args()

    holder = str(os.getpid())
    up = subprocess.run(
        [str(ROOT / "scripts" / "docker-engine"), "up", holder], capture_output=True, text=True
    )
    if up.returncode != 0:
        print(f"cannot start the engine: {up.stderr.strip()}", file=sys.stderr)
        return 2
    os.environ["DOCKER_HOST"] = up.stdout.strip().rpartition("DOCKER_HOST=")[2]
    env = dict(os.environ)
    try:
        print("1. image builds (scripts/build-images)")
        _, tag = build(env)
        if not args.no_cold:
            for name in IMAGES:
                subprocess.run(
                    ["docker", "rmi", "-f", f"sim-ctrl/{name}:{tag}", f"sim-ctrl/{name}:latest"],
                    env=env,
                    capture_output=True,
                )
            subprocess.run(["docker", "image", "prune", "-f"], env=env, capture_output=True)
            cold, tag = build(env)
            print(f"   cold {cold:6.1f} s (no sim-ctrl image or layer in the engine)")
        warm, tag = build(env)
        print(f"   warm {warm:6.1f} s (all built: a content-hash check)")

        per_iteration = len(TEAMS) * (len(TEAMS) - 1)
        iterations = max(1, math.ceil(args.games / per_iteration))
        with tempfile.TemporaryDirectory(prefix="bench-docker-") as folder:
            url = f"sqlite:///{Path(folder) / 'jobs.sqlite'}"
            store = open_store(url)
            renderer = TemplateRenderer(default_templates_dir())
            one = create_tournament(store, renderer, "One", TEAMS, iterations, seed=1)
            two = create_tournament(store, renderer, "Two", TEAMS, iterations, seed=2)
            store.close()

            outcomes, _ = play(url, tag, 1, "One")
            done = [o for o in outcomes if o.result == "completed"]
            print(f"\n2. per-game overhead, --parallel 1, {len(done)}/{len(one)} games completed")
            launch = [o.timings.launch for o in done]
            teardown = [o.timings.teardown for o in done]
            overhead = [a + b for a, b in zip(launch, teardown, strict=True)]
            print(stats_line("launch", launch))
            print(stats_line("teardown", teardown))
            print(
                stats_line("launch + teardown", overhead)
                + f"   (goal <= {GOAL_OVERHEAD_SECONDS:.0f} s)"
            )
            print(stats_line("game (not overhead)", [o.timings.game for o in done]))

            outcomes, wall = play(url, tag, args.parallel, "Two")
            completed = [o for o in outcomes if o.result == "completed"]
            rate = len(completed) / wall * 3600
            print(
                f"\n3. throughput, --parallel {args.parallel}: {len(completed)}/{len(two)} games "
                f"in {wall:.1f} s = {rate:.0f} games/h (goal >= {GOAL_GAMES_PER_HOUR:.0f})"
            )
            for outcome in [*outcomes]:
                if outcome.result != "completed":
                    print(f"   {outcome.job_name}: {outcome.result}: {outcome.reason}")
        met = (
            bool(done)
            and statistics.median(overhead) <= GOAL_OVERHEAD_SECONDS
            and rate >= GOAL_GAMES_PER_HOUR
        )
        print(
            f"\nRESULT: goals {'met' if met else 'NOT met'}; load average {os.getloadavg()[0]:.1f}"
        )
        return 0 if met else 1
    finally:
        subprocess.run(
            [str(ROOT / "scripts" / "docker-engine"), "down", holder], capture_output=True
        )


if __name__ == "__main__":
    sys.exit(main())
