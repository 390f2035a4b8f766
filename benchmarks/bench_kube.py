"""Kubernetes backend benchmark: API calls and controller overhead per game, and what
a large tournament would cost a real cluster, worked out from those numbers.

Run with `.venv/bin/python benchmarks/bench_kube.py [--games N] [--parallel P]`.

Plays a tournament of the reference agents (lockstep games as the shipped
templates render them) through the fake API server and fake kubelet of
tests/fake_kube with the unchanged official client, and prints

1. the API requests per game, by verb and resource, as the server saw them
   (what the runner sends; a real cluster adds the kubelet's, scheduler's
   and namespace controller's own requests, estimated in part 3);
2. the controller's own time per game by phase (claim, render, launch,
   collect, store; launch includes creating about a dozen objects), the
   teardown, and the same for the local backend on the same games;
3. on paper, from 1 and 2 and the stored documents' sizes: 10,000 games on
   50 nodes, the requests per second at the API server, the watch
   connections, MongoDB's documents, bytes and writes per second, and the
   first bottleneck. The assumptions are printed with the figures.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from fake_kube import FakeKube

from sim_ctrl.agents import AGENTS
from sim_ctrl.config import HEARTBEAT_SECONDS, default_templates_dir
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_tournament
from sim_ctrl.runner.backends.local import LocalBackend
from sim_ctrl.runner.controller import RunOptions, RunSummary, run_sim_jobs
from sim_ctrl.store.base import open_store

PHASES = ("claim", "render", "launch", "collect", "store", "teardown")

# ---- assumptions of the projection (printed with it) ----------------------------------
GAMES = 10_000
NODES = 50
NODE_CORES = 8.0
"""Allocatable cores per node (a common 8-vCPU worker)."""
POD_START_SECONDS = 4.0
"""Namespace + pods scheduled + containers started with cached images, on a real cluster."""
REALTIME_GAME_SECONDS = 20 * 60
"""A game against the wall clock (the rules' 15 min, docs/rules.md, + overtime + setup)."""
NAMESPACE_DELETE_REQUESTS = 2 * 60
"""The namespace controller lists and deletes every namespaced resource type (about 60
in a cluster with a few add-ons) for each namespace it removes."""
NAMESPACE_SYNCS = 10
"""kube-controller-manager --concurrent-namespace-syncs (default)."""
NAMESPACE_DELETE_SECONDS = 5.0
"""One namespace's deletion with its pods' graceful stop (typically 2-10 s)."""
KUBELET_WRITES_PER_POD = 5
"""Status updates per pod (scheduled, creating, running, each container's end, phase)
plus the scheduler's binding."""


def reference_teams(renderer: TemplateRenderer) -> list[str]:
    return [team for team in renderer.known_teams() if team in AGENTS]


def play(folder: Path, teams: list[str], iterations: int, parallel: int, factory) -> RunSummary:  # type: ignore[no-untyped-def]
    db = f"sqlite:///{folder / 'jobs.sqlite'}"
    store = open_store(db)
    renderer = TemplateRenderer(default_templates_dir())
    create_tournament(store, renderer, "Bench", teams, iterations, seed=1)
    store.close()
    summary = run_sim_jobs(db, renderer, factory, RunOptions(tournament="Bench", parallel=parallel))
    return summary


def phase_means(summary: RunSummary) -> dict[str, float]:
    return {
        phase: statistics.mean(getattr(o.timings, phase) for o in summary.outcomes)
        for phase in PHASES
    }


def cpu_requests(renderer: TemplateRenderer, teams: list[str]) -> float:
    """Cores the pods of one game request (the scheduler's view)."""
    params = renderer.render_parameters("Bench", teams[0], teams[1])
    objects = renderer.render_game(
        params, namespace="sim-x-1", job_name="Bench:000001:x", game_seed=1, control_key="k" * 32
    )
    total = 0.0
    for pod in (o for o in objects if o["kind"] == "Pod"):
        for container in pod["spec"]["containers"]:
            cpu = str(container.get("resources", {}).get("requests", {}).get("cpu", "0"))
            total += float(cpu[:-1]) / 1000 if cpu.endswith("m") else float(cpu)
    return total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=1, help="tournament iterations")
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--no-local", action="store_true", help="skip the local comparison")
    args = parser.parse_args()

    renderer = TemplateRenderer(default_templates_dir())
    teams = reference_teams(renderer)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "kube").mkdir()
        with FakeKube(folder / "kube") as kube:
            kube_run = play(
                folder / "kube", teams, args.iterations, args.parallel, lambda: kube.backend()
            )
            calls = kube.cluster.calls()
            store = open_store(f"sqlite:///{folder / 'kube' / 'jobs.sqlite'}")
            reports = store.reports("Bench")
            job_bytes = statistics.mean(
                len(json.dumps(job.to_doc(), default=str)) for job in store.list_jobs("Bench")
            )
            store.close()
        local_run = None
        if not args.no_local:
            (folder / "local").mkdir()
            local_run = play(folder / "local", teams, args.iterations, args.parallel, LocalBackend)

    games = len(kube_run.outcomes)
    print(
        f"== {games} games of {', '.join(teams)} on the fake API server, parallel {args.parallel}"
    )
    print(f"   completed {kube_run.completed}, wall {kube_run.wall_seconds:.1f} s")
    print("\n== 1. API requests per game (runner side), by verb and resource")
    per_game: Counter[str] = Counter()
    for key, count in sorted(calls.items()):
        per_game[key] = count
        print(f"   {key:<28} {count / games:6.2f}")
    runner_requests = sum(calls.values()) / games
    print(f"   {'total':<28} {runner_requests:6.2f}")

    print("\n== 2. controller time per game (mean, ms)")
    kube_phases = phase_means(kube_run)
    local_phases = phase_means(local_run) if local_run else None
    print(f"   {'phase':<10} {'kubernetes':>11} {'local':>9}")
    for phase in PHASES:
        local_text = f"{local_phases[phase] * 1000:9.1f}" if local_phases else "        -"
        print(f"   {phase:<10} {kube_phases[phase] * 1000:11.1f} {local_text}")
    overhead = statistics.mean(o.timings.overhead for o in kube_run.outcomes)
    print(f"   overhead (claim+render+launch+collect+store): {overhead * 1000:.1f} ms per game")
    if local_run:
        local_overhead = statistics.mean(o.timings.overhead for o in local_run.outcomes)
        print(
            f"   local backend: {local_overhead * 1000:.1f} ms; ratio "
            f"{overhead / local_overhead:.1f}x"
        )
    game_seconds = statistics.mean(o.timings.game for o in kube_run.outcomes)

    report_bytes = statistics.mean(len(json.dumps(r)) for r in reports.values())
    pods_per_game = calls["create pods"] / games
    cores = cpu_requests(renderer, teams)
    concurrent = int(NODES * NODE_CORES // cores)
    print(f"\n== 3. on paper: {GAMES} games on {NODES} nodes of {NODE_CORES:g} cores")
    print(
        f"   a game requests {cores:.2f} cores in {pods_per_game:.0f} pods -> "
        f"{concurrent} games at a time ({concurrent} runner threads, e.g. Job parallelism "
        f"{max(1, concurrent // 10)} x --parallel 10)"
    )
    cluster_side = (
        NAMESPACE_DELETE_REQUESTS + KUBELET_WRITES_PER_POD * pods_per_game + pods_per_game
    )
    per_game_total = runner_requests + cluster_side
    namespace_rate = NAMESPACE_SYNCS / NAMESPACE_DELETE_SECONDS
    for mode, seconds in (
        ("lockstep", game_seconds + POD_START_SECONDS),
        ("realtime", REALTIME_GAME_SECONDS),
    ):
        rate = concurrent / seconds
        capped = min(rate, namespace_rate)
        print(
            f"   {mode}: a game holds its pods ~{seconds:.0f} s -> {rate:.2f} games/s by "
            f"capacity; namespace deletion sustains ~{namespace_rate:.1f}/s "
            f"({NAMESPACE_SYNCS} syncs x {NAMESPACE_DELETE_SECONDS:g} s)"
        )
        print(
            f"      -> {capped:.2f} games/s, {GAMES / capped / 3600:.1f} h for {GAMES} games; "
            f"API {capped * runner_requests:.0f} req/s from runners + "
            f"{capped * cluster_side:.0f} req/s from kubelets, scheduler, namespace controller "
            f"(~{per_game_total:.0f} per game)"
        )
        writes = capped * 2 + concurrent / HEARTBEAT_SECONDS
        print(
            f"      MongoDB: {writes:.0f} writes/s (claim + complete per game, and the "
            f"heartbeats of {concurrent} games every {HEARTBEAT_SECONDS:g} s)"
        )
        bottleneck = "namespace deletion" if rate > namespace_rate else "node capacity (cores)"
        print(f"      first bottleneck: {bottleneck}")
    print(
        f"   watch connections: {concurrent} (one pod watch per running game), "
        f"re-opened every watch timeout"
    )
    print(
        f"   MongoDB documents: {GAMES} jobs of ~{job_bytes / 1024:.1f} KiB with reports of "
        f"~{report_bytes / 1024:.0f} KiB -> {GAMES * (job_bytes + report_bytes) / 2**30:.2f} GiB"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
