"""The Kubernetes backend against the fake API server and kubelet (tests/fake_kube).

The official client talks HTTP to the fake server unchanged; the fake kubelet
runs the pods as local processes. Whole games run through the controller
(`run_sim_jobs`) with games shortened by a refbox `--rule`, and faults are
injected on the server: dropped watches, 410 Gone, a leftover namespace (409),
403, 429 and 500 answers, an image that cannot be pulled, a pod that cannot be
scheduled.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fake_kube import SHORT_GAME, FakeKube, short_templates

from sim_ctrl.errors import PermanentError
from sim_ctrl.jobs.model import Job, JobState
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_sim_job
from sim_ctrl.runner.backends import kube_objects as objs
from sim_ctrl.runner.backends.kubernetes import KubernetesBackend, KubeSettings
from sim_ctrl.runner.controller import (
    Result,
    RunOptions,
    RunSummary,
    game_namespace,
    run_sim_jobs,
)
from sim_ctrl.store.base import JobStore


@pytest.fixture(scope="module")
def templates(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return short_templates(tmp_path_factory.mktemp("kube") / "templates", SHORT_GAME)


@pytest.fixture
def kube(tmp_path: Path) -> Iterator[FakeKube]:
    with FakeKube(tmp_path, unschedulable_seconds=0.5) as fake:
        yield fake


def one_game(store: JobStore, templates: Path, cyan: str = "greedy", magenta: str = "idle") -> Job:
    return create_sim_job(store, TemplateRenderer(templates), "T", cyan, magenta, seed=5)


def play(
    db: str, templates: Path, kube: FakeKube, logs: Path | None = None, **options: Any
) -> RunSummary:
    return run_sim_jobs(
        db,
        TemplateRenderer(templates),
        lambda: kube.backend(logs),
        RunOptions(
            tournament="T",
            include_recently_failed=True,
            retry_backoff_seconds=0.0,
            **options,
        ),
    )


def results(summary: RunSummary) -> list[Result]:
    """The run's tries in order, as the runner saw them."""
    return [outcome.result for outcome in summary.outcomes]


def wait_gone(kube: FakeKube, namespace: str) -> None:
    with kube.cluster.changed:
        kube.cluster.changed.wait_for(lambda: namespace not in kube.namespaces(), timeout=20)
    assert namespace not in kube.namespaces()


# ---- the watch -------------------------------------------------------------------
def test_a_game_completes_with_one_list_and_one_watch_and_its_namespace_goes(
    kube: FakeKube, db: str, store: JobStore, templates: Path, tmp_path: Path
) -> None:
    job = one_game(store, templates)
    summary = play(db, templates, kube, logs=tmp_path / "logs")
    assert summary.completed == 1, summary.outcomes
    calls = kube.cluster.calls()
    assert calls["list pods"] == 1 and calls["watch pods"] == 1
    assert calls["create pods"] == 3 and calls["create networkpolicies"] == 5
    namespace = game_namespace(job.name, 1)
    wait_gone(kube, namespace)
    assert calls["delete namespaces"] == 1
    # The game's pods went in one request before the namespace was deleted.
    deletes = [
        (verb, resource, ns)
        for verb, resource, ns, _ in kube.cluster.requests
        if verb.startswith("delete")
    ]
    assert deletes == [("deletecollection", "pods", namespace), ("delete", "namespaces", "")]
    # Every container's log, with timestamps, was kept before the namespace went.
    kept = sorted(
        p.relative_to(tmp_path / "logs" / namespace).as_posix()
        for p in (tmp_path / "logs" / namespace).rglob("*.log")
    )
    assert kept == [
        "agent-cyan/agent.log",
        "agent-magenta/agent.log",
        "rcll-sim/refbox.log",
        "rcll-sim/run-game.log",
    ]
    report_line = (tmp_path / "logs" / namespace / "rcll-sim" / "run-game.log").read_text()
    first = report_line.splitlines()[0]
    assert first[:4].isdigit() and first.split(" ", 1)[0].endswith("Z")
    assert store.report(job.name) is not None


def test_a_watch_dropped_mid_game_is_re_listed_and_the_game_completes(
    kube: FakeKube, db: str, store: JobStore, templates: Path
) -> None:
    one_game(store, templates)
    kube.cluster.drop_watch(times=2)
    summary = play(db, templates, kube)
    assert summary.completed == 1, summary.outcomes
    calls = kube.cluster.calls()
    assert calls["watch pods"] >= 3 and calls["list pods"] >= 3


def test_410_gone_is_answered_by_a_new_list(
    kube: FakeKube, db: str, store: JobStore, templates: Path
) -> None:
    one_game(store, templates)
    kube.cluster.expire_watch(times=1)
    summary = play(db, templates, kube)
    assert summary.completed == 1, summary.outcomes
    assert kube.cluster.calls()["list pods"] >= 2


# ---- API errors --------------------------------------------------------------------
def test_a_leftover_namespace_of_a_dead_claim_is_replaced(
    kube: FakeKube, db: str, store: JobStore, templates: Path
) -> None:
    job = one_game(store, templates)
    namespace = game_namespace(job.name, 1)
    kube.cluster.create(
        "namespaces",
        "",
        {"metadata": {"name": namespace, "labels": {objs.LABEL_CLAIM: "deadclaim"}}},
    )
    summary = play(db, templates, kube)
    assert summary.completed == 1, summary.outcomes
    statuses = [(v, r, s) for v, r, _, s in kube.cluster.requests if r == "namespaces"]
    assert ("create", "namespaces", 409) in statuses
    created = [o for o in kube.cluster.created if o.get("kind") == "Namespace"]
    assert created[-1]["metadata"]["labels"][objs.LABEL_CLAIM] != "deadclaim"


def test_403_is_a_permanent_error_naming_verb_and_resource(
    kube: FakeKube, db: str, store: JobStore, templates: Path
) -> None:
    job = one_game(store, templates)
    kube.cluster.fail("create", "pods", 403, times=None)
    summary = play(db, templates, kube, run_at_most=1)
    assert summary.requeued == 1
    reason = summary.outcomes[0].reason
    assert "permanent error" in reason
    assert "forbids create on pods in namespace" in reason
    assert "manifests/rbac.yaml" in reason
    # Permanent: not retried within the try.
    assert kube.cluster.calls()["create pods"] == 1
    wait_gone(kube, game_namespace(job.name, 1))


def test_429_and_500_are_retried_with_backoff(
    kube: FakeKube, db: str, store: JobStore, templates: Path
) -> None:
    one_game(store, templates)
    kube.cluster.fail("create", "namespaces", 500, times=1)
    kube.cluster.fail("create", "configmaps", 429, times=2)
    kube.cluster.fail("list", "pods", 503, times=1)
    summary = play(db, templates, kube)
    assert summary.completed == 1, summary.outcomes
    answered = [(v, r, s) for v, r, _, s in kube.cluster.requests]
    assert answered.count(("create", "configmaps", 429)) == 2
    assert ("create", "namespaces", 500) in answered
    assert ("list", "pods", 503) in answered


def test_api_errors_beyond_the_retries_fail_the_try(
    tmp_path: Path, db: str, store: JobStore, templates: Path
) -> None:
    with FakeKube(tmp_path, api_attempts=3) as kube:
        one_game(store, templates)
        kube.cluster.fail("create", "services", 500, times=3)
        summary = play(db, templates, kube)
    assert results(summary) == [Result.REQUEUED, Result.COMPLETED]
    assert "create services" in summary.outcomes[0].reason
    assert "500" in summary.outcomes[0].reason


# ---- infrastructure failures ---------------------------------------------------------
def test_an_image_that_cannot_be_pulled_fails_the_try_which_is_retried(
    kube: FakeKube, db: str, store: JobStore, templates: Path
) -> None:
    job = one_game(store, templates)
    first = game_namespace(job.name, 1)
    kube.kubelet.pull_fails = lambda pod, image: (
        pod["metadata"]["namespace"] == first and "agent" in image
    )
    summary = play(db, templates, kube)
    assert results(summary) == [Result.REQUEUED, Result.COMPLETED], summary.outcomes
    reason = summary.outcomes[0].reason
    assert "ErrImagePull" in reason or "ImagePullBackOff" in reason
    assert "sim-ctrl/agent" in reason
    done = store.get(job.name)
    assert done is not None and done.status is JobState.COMPLETED and done.tries == 2


def test_a_pod_unschedulable_for_too_long_fails_the_try(
    kube: FakeKube, db: str, store: JobStore, templates: Path
) -> None:
    one_game(store, templates)
    kube.kubelet.unschedulable = lambda pod: pod["metadata"]["name"] == "agent-magenta"
    summary = play(db, templates, kube, run_at_most=1)
    assert summary.requeued == 1
    assert "agent-magenta was Unschedulable" in summary.outcomes[0].reason
    assert "Insufficient cpu" in summary.outcomes[0].reason


# ---- configuration and cleanup ---------------------------------------------------------
def test_without_a_kubeconfig_the_error_says_what_to_set(tmp_path: Path) -> None:
    with pytest.raises(PermanentError, match="set KUBECONFIG"):
        KubernetesBackend(settings=KubeSettings(kubeconfig=str(tmp_path / "missing")))


def test_an_unknown_context_is_a_clear_error(kube: FakeKube) -> None:
    with pytest.raises(PermanentError, match="no Kubernetes configuration"):
        KubernetesBackend(settings=KubeSettings(kubeconfig=str(kube.kubeconfig), context="nope"))


def test_cleanup_deletes_the_namespaces_of_claims_that_are_not_live(kube: FakeKube) -> None:
    for name, claim, store in (
        ("sim-a-1", "c1", "s1"),
        ("sim-b-1", "c2", "s1"),
        ("sim-c-1", "c3", "s2"),
    ):
        kube.cluster.create(
            "namespaces",
            "",
            {
                "metadata": {
                    "name": name,
                    "labels": {
                        objs.LABEL_MANAGED: objs.MANAGED_BY,
                        objs.LABEL_CLAIM: claim,
                        objs.LABEL_STORE: store,
                    },
                    "annotations": {objs.ANNOTATION_JOB: f"T:{name}"},
                }
            },
        )
    removed = kube.backend().cleanup("s1", lambda job, claim: claim == "c1")
    assert removed == ["namespace sim-b-1 (job T:sim-b-1, claim c2)"]
    wait_gone(kube, "sim-b-1")
    assert sorted(kube.namespaces()) == ["sim-a-1", "sim-c-1"]


def test_image_pull_secrets_are_copied_into_the_game_and_named_by_every_pod(
    tmp_path: Path, db: str, store: JobStore, templates: Path
) -> None:
    with FakeKube(tmp_path, pull_secrets=("regcred",)) as kube:
        kube.cluster.create("namespaces", "", {"metadata": {"name": "sim-ctrl"}})
        kube.cluster.create(
            "secrets",
            "sim-ctrl",
            {
                "metadata": {"name": "regcred", "namespace": "sim-ctrl"},
                "type": "kubernetes.io/dockerconfigjson",
                "data": {".dockerconfigjson": "e30="},
            },
        )
        one_game(store, templates)
        summary = play(db, templates, kube)
        created = list(kube.cluster.created)
    assert summary.completed == 1, summary.outcomes
    copies = [o for o in created if o["kind"] == "Secret" and o["metadata"]["name"] == "regcred"]
    assert [c["metadata"]["namespace"] for c in copies] == [
        "sim-ctrl",
        game_namespace("T:000001:greedy-vs-idle", 1),
    ]
    assert copies[1]["data"] == {".dockerconfigjson": "e30="}
    pods = [o for o in created if o["kind"] == "Pod"]
    assert pods and all(p["spec"]["imagePullSecrets"] == [{"name": "regcred"}] for p in pods)


def test_a_missing_image_pull_secret_says_what_to_create(
    tmp_path: Path, db: str, store: JobStore, templates: Path
) -> None:
    with FakeKube(tmp_path, pull_secrets=("regcred",)) as kube:
        one_game(store, templates)
        summary = play(db, templates, kube, run_at_most=1)
    reason = summary.outcomes[0].reason
    assert "image pull secret regcred is not in namespace sim-ctrl" in reason
    assert "kubectl create secret docker-registry" in reason
