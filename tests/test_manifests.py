"""manifests/: every object validates with kubernetes-validate, the kustomization lists
every file, the ClusterRole grants exactly the verbs the Kubernetes backend uses, and
the run-sim-jobs Job gives the runner what it reads."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

import kubernetes_validate
import pytest
import yaml

from sim_ctrl.config import (
    ENV_BACKEND,
    ENV_DB,
    ENV_RETAIN_LOGS,
    ENV_RUN_AT_MOST,
    ENV_TOURNAMENT,
    ENV_WORKER,
    KUBERNETES_VERSION,
)
from sim_ctrl.runner.backends.kubernetes import API_PERMISSIONS

MANIFESTS = Path(__file__).resolve().parent.parent / "manifests"
Obj = dict[str, Any]


def documents() -> list[tuple[str, Obj]]:
    found = []
    for path in sorted(MANIFESTS.glob("*.yaml")):
        if path.name == "kustomization.yaml":
            continue
        found.extend((path.name, doc) for doc in yaml.safe_load_all(path.read_text()) if doc)
    return found


def find(kind: str) -> Obj:
    matches = [doc for _, doc in documents() if doc["kind"] == kind]
    assert len(matches) == 1, kind
    return matches[0]


@pytest.mark.parametrize(
    ("name", "doc"), documents(), ids=[f"{n}:{d['kind']}" for n, d in documents()]
)
def test_every_object_validates(name: str, doc: Obj) -> None:
    kubernetes_validate.validate(doc, KUBERNETES_VERSION, strict=True)


def test_the_kustomization_lists_every_file() -> None:
    kustomization = yaml.safe_load((MANIFESTS / "kustomization.yaml").read_text())
    files = sorted(p.name for p in MANIFESTS.glob("*.yaml") if p.name != "kustomization.yaml")
    assert sorted(kustomization["resources"]) == files


@pytest.mark.skipif(shutil.which("kubectl") is None, reason="kubectl is not installed")
def test_kubectl_kustomize_builds_it() -> None:
    built = subprocess.run(
        ["kubectl", "kustomize", str(MANIFESTS)], capture_output=True, text=True, check=True
    ).stdout
    kinds = sorted(doc["kind"] for doc in yaml.safe_load_all(built) if doc)
    assert kinds == sorted(doc["kind"] for _, doc in documents())


def test_the_cluster_role_grants_exactly_what_the_backend_uses() -> None:
    granted: dict[str, set[str]] = {}
    for rule in find("ClusterRole")["rules"]:
        for resource in rule["resources"]:
            granted.setdefault(resource, set()).update(rule["verbs"])
            group = "networking.k8s.io" if resource == "networkpolicies" else ""
            assert rule["apiGroups"] == [group]
    assert granted == {resource: set(verbs) for resource, verbs in API_PERMISSIONS.items()}
    binding = find("ClusterRoleBinding")
    account = find("ServiceAccount")
    assert binding["roleRef"]["name"] == find("ClusterRole")["metadata"]["name"]
    assert binding["subjects"] == [
        {
            "kind": "ServiceAccount",
            "name": account["metadata"]["name"],
            "namespace": account["metadata"]["namespace"],
        }
    ]


def test_the_job_runs_run_sim_jobs_on_the_kubernetes_backend_with_its_pod_name() -> None:
    job = find("Job")
    pod = job["spec"]["template"]["spec"]
    assert job["spec"]["suspend"] is True  # started once the tournament exists
    assert pod["serviceAccountName"] == find("ServiceAccount")["metadata"]["name"]
    (container,) = pod["containers"]
    assert container["image"].startswith("sim-ctrl/controller")
    assert container["command"] == ["run-sim-jobs"]
    env = {e["name"]: e for e in container["env"]}
    assert env[ENV_BACKEND]["value"] == "kubernetes"
    assert env[ENV_WORKER]["valueFrom"] == {"fieldRef": {"fieldPath": "metadata.name"}}
    secret = find("Secret")
    assert env[ENV_DB]["valueFrom"]["secretKeyRef"] == {
        "name": secret["metadata"]["name"],
        "key": "url",
    }
    assert {ENV_TOURNAMENT, ENV_RUN_AT_MOST, ENV_RETAIN_LOGS} <= set(env)


def test_the_store_url_points_at_the_mongodb_statefulset() -> None:
    url = find("Secret")["stringData"]["url"]
    statefulset = find("StatefulSet")
    service = next(
        doc for _, doc in documents() if doc["kind"] == "Service" and doc["spec"].get("clusterIP")
    )
    assert service["spec"]["clusterIP"] == "None"  # headless
    assert statefulset["spec"]["serviceName"] == service["metadata"]["name"]
    host = f"{statefulset['metadata']['name']}-0.{service['metadata']['name']}."
    assert url.startswith(f"mongodb://{host}{service['metadata']['namespace']}.svc")
    assert statefulset["spec"]["volumeClaimTemplates"][0]["spec"]["resources"]


def test_the_e2e_script_says_so_when_there_is_no_cluster() -> None:
    script = MANIFESTS.parent / "scripts" / "k8s-e2e"
    env = {"PATH": "/usr/bin:/bin"}
    done = subprocess.run([str(script)], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "KUBECONFIG is not set" in done.stdout and "nothing was run" in done.stdout
