"""Whole tournaments on the Kubernetes backend through the fake API server and kubelet.

A 6-game tournament gives the same standings as on the local backend, every
object the backend created passes kubernetes-validate, and it used only the
verbs its ClusterRole grants; a runner SIGKILLed mid-game (run-sim-jobs in a
subprocess, speaking to the fake server through a kubeconfig) leaves its
namespace to the next runner, which sweeps it and completes the job once.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import kubernetes_validate
import pytest
from fake_kube import SHORT_GAME, FakeKube, short_templates

from sim_ctrl.config import KUBERNETES_VERSION
from sim_ctrl.jobs.model import JobState
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_sim_job, create_tournament
from sim_ctrl.results.standings import standings
from sim_ctrl.runner.backends.kubernetes import API_PERMISSIONS
from sim_ctrl.runner.backends.local import LocalBackend
from sim_ctrl.runner.controller import RunOptions, game_namespace, run_sim_jobs
from sim_ctrl.store.base import open_store

RUN_SIM_JOBS = Path(sys.executable).parent / "run-sim-jobs"
TEAMS = ["greedy", "pddl", "idle"]
WAIT = 120.0


@pytest.fixture(scope="module")
def templates(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return short_templates(tmp_path_factory.mktemp("kube") / "templates", SHORT_GAME)


@pytest.fixture(scope="module")
def scoring_templates(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Games long enough for greedy and pddl to score (300 s of production)."""
    return short_templates(
        tmp_path_factory.mktemp("kube") / "templates",
        # A generous step timeout: on a busy machine a skipped step changes a game.
        ["--rule", "production_time=300", "--step-timeout", "30"],
    )


def tournament_standings(db: str, templates: Path, factory, parallel: int = 2):  # type: ignore[no-untyped-def]
    store = open_store(db)
    try:
        create_tournament(store, TemplateRenderer(templates), "K", TEAMS, 1, seed=11)
        summary = run_sim_jobs(
            db, TemplateRenderer(templates), factory, RunOptions(tournament="K", parallel=parallel)
        )
        assert summary.completed == 6, [o.reason for o in summary.outcomes]
        jobs = store.list_jobs("K")
        return [
            (line.team, line.games, line.wins, line.points_for, line.points_against)
            for line in standings(jobs, store.reports("K"))
        ]
    finally:
        store.close()


def test_a_tournament_on_kubernetes_has_the_standings_of_the_local_backend(
    tmp_path: Path, scoring_templates: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The pddl agent's planner breaks some ties in set order, which depends on the
    # per-process str hash seed: fix it so that both runs play the same games.
    monkeypatch.setenv("PYTHONHASHSEED", "0")
    templates = scoring_templates
    local = tournament_standings(
        f"sqlite:///{tmp_path / 'local.sqlite'}", templates, lambda: LocalBackend()
    )
    with FakeKube(tmp_path) as kube:
        on_kube = tournament_standings(
            f"sqlite:///{tmp_path / 'kube.sqlite'}", templates, lambda: kube.backend()
        )
        created = list(kube.cluster.created)
        used = set(kube.cluster.calls())
    assert on_kube == local
    assert sum(points for *_, points, _ in on_kube) > 0  # games were played, not skipped

    # Every object passes kubernetes-validate (one of each kind and name suffices).
    distinct = {(o["kind"], o["metadata"]["name"]): o for o in created}
    assert {kind for kind, _ in distinct} == {
        "Namespace",
        "NetworkPolicy",
        "Secret",
        "ConfigMap",
        "Service",
        "Pod",
    }
    for obj in distinct.values():
        kubernetes_validate.validate(obj, KUBERNETES_VERSION, strict=True)
    # Only what the ClusterRole grants (manifests/rbac.yaml, tested in test_manifests).
    granted = {
        f"{verb} {resource}" for resource, verbs in API_PERMISSIONS.items() for verb in verbs
    }
    assert used <= granted, used - granted


def test_a_runner_killed_mid_game_leaves_its_namespace_to_be_swept(
    tmp_path: Path, templates: Path
) -> None:
    db = f"sqlite:///{tmp_path / 'jobs.sqlite'}"
    store = open_store(db)
    job = create_sim_job(store, TemplateRenderer(templates), "T", "greedy", "idle", seed=4)
    first_try = game_namespace(job.name, 1)
    with FakeKube(tmp_path) as kube:
        # The first try's pods never start: the runner is surely mid-game when killed.
        kube.kubelet.hold = lambda pod: pod["metadata"]["namespace"] == first_try
        env = {**os.environ, "KUBECONFIG": str(kube.kubeconfig), "TMPDIR": str(tmp_path)}
        env.pop("SIM_CTRL_DB", None)
        args = [
            str(RUN_SIM_JOBS),
            "--db",
            db,
            "--templates",
            str(templates),
            "--backend",
            "kubernetes",
            "--lease-seconds",
            "2",
            "--heartbeat-seconds",
            "0.3",
            "--include-recently-failed",
            "--no-progress",
        ]
        first = subprocess.Popen(
            [*args, "--worker", "first"],
            env=env,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        try:
            deadline = time.monotonic() + WAIT
            while len([p for p in kube.cluster.list("pods", first_try)]) < 3:
                assert time.monotonic() < deadline, "the first try never created its pods"
                assert first.poll() is None, first.communicate()[0]
                time.sleep(0.05)
            first.send_signal(signal.SIGKILL)
            first.wait(timeout=WAIT)
            assert first_try in kube.namespaces()  # nobody tore it down

            second = subprocess.run(
                [*args, "--worker", "second"],
                env=env,
                text=True,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                timeout=WAIT,
            )
        finally:
            if first.poll() is None:
                first.kill()
            first.communicate()
        assert second.returncode == 0, second.stdout
        with kube.cluster.changed:
            kube.cluster.changed.wait_for(lambda: not kube.namespaces(), timeout=WAIT)
        assert kube.namespaces() == []
    done = store.get(job.name)
    assert done is not None and done.status is JobState.COMPLETED and done.tries == 2
    assert list(store.reports("T")) == [job.name]
    store.close()


def test_the_e2e_script_plays_its_tournament_on_the_cluster_kubeconfig_names(
    tmp_path: Path,
) -> None:
    script = Path(__file__).resolve().parent.parent / "scripts" / "k8s-e2e"
    with FakeKube(tmp_path) as kube:
        env = {
            **{k: v for k, v in os.environ.items() if not k.startswith("SIM_CTRL_")},
            "KUBECONFIG": str(kube.kubeconfig),
            "HOME": str(tmp_path),  # kubectl's cache
            "TMPDIR": str(tmp_path),
        }
        done = subprocess.run(
            [str(script)],
            env=env,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            timeout=4 * WAIT,
        )
        created = [o for o in kube.cluster.created if o["kind"] == "Namespace"]
    assert done.returncode == 0, done.stdout
    assert "k8s-e2e: passed" in done.stdout
    assert "greedy" in done.stdout and "idle" in done.stdout  # the standings
    assert len(created) == 2  # one namespace per game
