"""What the Kubernetes backend sends and how it reads pod statuses: pure functions on dicts.

The backend (`backends.kubernetes`) sends a game's rendered objects as they
are, plus what a cluster needs around them, all built here without touching
the API:

- `game_namespace_object`: the game's Namespace, labelled with job,
  tournament, claim token and runner (`LABEL_*`; the exact values also as
  annotations, since label values are restricted);
- `harden_pod`: every pod gets `automountServiceAccountToken: false`, 5 s to
  stop when the game is over (not 30), runs as
  a non-root user with a read-only root filesystem (plus an emptyDir on
  /tmp), no privilege escalation, all capabilities dropped and the
  runtime's seccomp profile; image pull secrets are attached when configured;
- `network_policies`: default deny, DNS for every pod, team pods may reach
  only the ports of the Services that select the sim pod, the sim pod may
  reach only pods of its own component in its namespace; no egress to
  anything else (the internet included). Which pod is whose comes from the
  `sim-ctrl/component` label of the templates (`sim` or `team`); a pod
  without it is treated as a team's (the stricter side).

and reads pods back: `container_outcomes` (the `ContainerOutcome`s of the
backend interface) and `infrastructure_failure` (the DESIGN failure
semantics: an image that cannot be pulled, a config error, an eviction, a
failed sim pod; a team container's exit is not a failure).

Called by `backends.kubernetes`; the tests check the objects as data.
"""

from __future__ import annotations

import copy
import hashlib
import re
from collections.abc import Iterable
from typing import Any

from sim_ctrl.runner.backends.base import ContainerOutcome, GameContext, Manifest

LABEL_MANAGED = "app.kubernetes.io/managed-by"
MANAGED_BY = "sim-ctrl"
LABEL_JOB = "sim-ctrl/job"
LABEL_TOURNAMENT = "sim-ctrl/tournament"
LABEL_CLAIM = "sim-ctrl/claim"
"""A digest of the claim token (`GameContext.claim`)."""
LABEL_STORE = "sim-ctrl/store"
"""A digest naming the job store (`GameContext.store`)."""
LABEL_RUNNER = "sim-ctrl/runner"
COMPONENT_LABEL = "sim-ctrl/component"
"""Pod label set by the templates: `sim` for the simulation base pod, `team` for team pods."""
SIM_COMPONENT = "sim"
TEAM_COMPONENT = "team"
ANNOTATION_JOB = "sim-ctrl/job-name"
ANNOTATION_TOURNAMENT = "sim-ctrl/tournament-name"
ANNOTATION_RUNNER = "sim-ctrl/runner-name"

NON_ROOT_UID = 65532
"""The user every pod runs as (the distroless "nonroot" id; no image needs root here)."""
TMP_VOLUME = "tmp"
TMP_SIZE_LIMIT = "64Mi"
"""The writable /tmp of each container (the root filesystem is read-only)."""
DNS_PORT = 53
TERMINATION_GRACE_SECONDS = 5
"""Seconds a game's pod gets to stop when its namespace is deleted (Kubernetes' default
is 30): its cores are free sooner, and namespace deletion is what limits the game rate
of a large tournament (docs/kubernetes.md)."""

IMAGE_FAILURES = frozenset(
    {
        "ErrImagePull",
        "ImagePullBackOff",
        "InvalidImageName",
        "ErrImageNeverPull",
        "CreateContainerConfigError",
        "CreateContainerError",
        "RunContainerError",
    }
)
"""Waiting reasons that fail the try at once: the cluster cannot start the container."""
POD_FAILURE_REASONS = frozenset(
    {"Evicted", "NodeLost", "Preempting", "Shutdown", "UnexpectedAdmissionError", "Terminated"}
)
"""Pod `status.reason`s of the node rather than the program (any pod, a team's too)."""

_LABEL_MAX = 63


def label_safe(text: str) -> str:
    """`text` as a label value: `[A-Za-z0-9._-]`, at most 63, alphanumeric at both ends.

    Long values keep 54 characters and get 8 hex digits of their SHA-1.
    """
    value = re.sub(r"[^A-Za-z0-9._-]", "_", text.replace(":", ".")).strip("._-")
    if len(value) > _LABEL_MAX:
        digest = hashlib.sha1(text.encode("utf-8")).hexdigest()[:8]
        value = value[:54].rstrip("._-") + "-" + digest
    return value


def job_label(objects: Iterable[Manifest], context: GameContext) -> str:
    """The job label the templates put on the objects (so `-l sim-ctrl/job=` finds both)."""
    for obj in objects:
        value = ((obj.get("metadata") or {}).get("labels") or {}).get(LABEL_JOB)
        if value:
            return str(value)
    return label_safe(context.job_name)


def game_namespace_object(context: GameContext, job: str) -> Manifest:
    """The Namespace of one game try."""
    labels = {
        LABEL_MANAGED: MANAGED_BY,
        LABEL_JOB: job,
        LABEL_TOURNAMENT: label_safe(context.tournament),
        LABEL_CLAIM: label_safe(context.claim),
        LABEL_RUNNER: label_safe(context.runner),
        LABEL_STORE: label_safe(context.store),
    }
    return {
        "apiVersion": "v1",
        "kind": "Namespace",
        "metadata": {
            "name": context.namespace,
            "labels": {k: v for k, v in labels.items() if v},
            "annotations": {
                ANNOTATION_JOB: context.job_name,
                ANNOTATION_TOURNAMENT: context.tournament,
                ANNOTATION_RUNNER: context.runner,
            },
        },
    }


def is_sim_pod(pod: Manifest) -> bool:
    labels = (pod.get("metadata") or {}).get("labels") or {}
    return labels.get(COMPONENT_LABEL) == SIM_COMPONENT


def harden_pod(pod: Manifest, pull_secrets: list[str]) -> Manifest:
    """A copy of `pod` with the security settings of the module docstring.

    Settings a template made stricter stay; the limits are the manifest's own.
    """
    pod = copy.deepcopy(pod)
    spec = pod.setdefault("spec", {})
    spec["automountServiceAccountToken"] = False
    spec.setdefault("enableServiceLinks", False)
    spec.setdefault("terminationGracePeriodSeconds", TERMINATION_GRACE_SECONDS)
    pod_security = spec.setdefault("securityContext", {})
    pod_security.update({"runAsNonRoot": True, "seccompProfile": {"type": "RuntimeDefault"}})
    pod_security.setdefault("runAsUser", NON_ROOT_UID)
    pod_security.setdefault("runAsGroup", NON_ROOT_UID)
    volumes = spec.setdefault("volumes", [])
    if not any(v.get("name") == TMP_VOLUME for v in volumes):
        volumes.append({"name": TMP_VOLUME, "emptyDir": {"sizeLimit": TMP_SIZE_LIMIT}})
    for container in [*spec.get("initContainers", []), *spec.get("containers", [])]:
        security = container.setdefault("securityContext", {})
        security.update(
            {
                "allowPrivilegeEscalation": False,
                "privileged": False,
                "readOnlyRootFilesystem": True,
                "runAsNonRoot": True,
                "capabilities": {"drop": ["ALL"]},
            }
        )
        mounts = container.setdefault("volumeMounts", [])
        if not any(m.get("mountPath") == "/tmp" for m in mounts):
            mounts.append({"name": TMP_VOLUME, "mountPath": "/tmp"})
    if pull_secrets:
        names = [s.get("name") for s in spec.get("imagePullSecrets", [])]
        spec["imagePullSecrets"] = [
            *spec.get("imagePullSecrets", []),
            *({"name": name} for name in pull_secrets if name not in names),
        ]
    return pod


def copied_secret(source: Manifest, namespace: str) -> Manifest:
    """An image pull Secret read from the runner's namespace, to create in a game's."""
    metadata = source.get("metadata") or {}
    return {
        "apiVersion": "v1",
        "kind": "Secret",
        "metadata": {
            "name": metadata.get("name"),
            "namespace": namespace,
            "labels": {LABEL_MANAGED: MANAGED_BY},
        },
        "type": source.get("type") or "kubernetes.io/dockerconfigjson",
        "data": dict(source.get("data") or {}),
    }


def _service_ports_to_sim(objects: list[Manifest]) -> list[dict[str, Any]]:
    """The target ports of every Service whose selector picks a sim pod."""
    sim_labels = [
        (p.get("metadata") or {}).get("labels") or {}
        for p in objects
        if p.get("kind") == "Pod" and is_sim_pod(p)
    ]
    ports: list[dict[str, Any]] = []
    for service in objects:
        if service.get("kind") != "Service":
            continue
        spec = service.get("spec") or {}
        selector = spec.get("selector") or {}
        if not selector or not any(
            all(labels.get(k) == v for k, v in selector.items()) for labels in sim_labels
        ):
            continue
        for port in spec.get("ports") or []:
            entry = {
                "protocol": port.get("protocol", "TCP"),
                "port": port.get("targetPort", port["port"]),
            }
            if entry not in ports:
                ports.append(entry)
    return ports


def network_policies(objects: list[Manifest], namespace: str) -> list[Manifest]:
    """The game's NetworkPolicies (see the module docstring)."""
    sim = {"matchLabels": {COMPONENT_LABEL: SIM_COMPONENT}}
    not_sim = {
        "matchExpressions": [
            {"key": COMPONENT_LABEL, "operator": "NotIn", "values": [SIM_COMPONENT]}
        ]
    }
    refbox_ports = _service_ports_to_sim(objects)

    def policy(name: str, spec: dict[str, Any]) -> Manifest:
        return {
            "apiVersion": "networking.k8s.io/v1",
            "kind": "NetworkPolicy",
            "metadata": {
                "name": name,
                "namespace": namespace,
                "labels": {LABEL_MANAGED: MANAGED_BY},
            },
            "spec": spec,
        }

    dns = {
        "to": [
            {
                "namespaceSelector": {
                    "matchLabels": {"kubernetes.io/metadata.name": "kube-system"}
                },
                "podSelector": {"matchLabels": {"k8s-app": "kube-dns"}},
            }
        ],
        "ports": [
            {"protocol": "UDP", "port": DNS_PORT},
            {"protocol": "TCP", "port": DNS_PORT},
        ],
    }
    return [
        policy("default-deny", {"podSelector": {}, "policyTypes": ["Ingress", "Egress"]}),
        policy("allow-dns", {"podSelector": {}, "policyTypes": ["Egress"], "egress": [dns]}),
        policy(
            "sim-within-namespace",
            {
                "podSelector": sim,
                "policyTypes": ["Ingress", "Egress"],
                "ingress": [{"from": [{"podSelector": sim}]}],
                "egress": [{"to": [{"podSelector": sim}]}],
            },
        ),
        policy(
            "teams-to-refbox",
            {
                "podSelector": not_sim,
                "policyTypes": ["Egress"],
                "egress": [{"to": [{"podSelector": sim}], "ports": refbox_ports}],
            },
        ),
        policy(
            "refbox-from-teams",
            {
                "podSelector": sim,
                "policyTypes": ["Ingress"],
                "ingress": [{"from": [{"podSelector": not_sim}], "ports": refbox_ports}],
            },
        ),
    ]


# ---- reading pods back ---------------------------------------------------------------
def container_outcomes(pods: list[Manifest], live: dict[str, Manifest]) -> list[ContainerOutcome]:
    """One outcome per container of the created `pods`, from their `live` state by name."""
    outcomes = []
    for pod in pods:
        name = pod["metadata"]["name"]
        status = (live.get(name) or {}).get("status") or {}
        by_name = {s.get("name"): s for s in status.get("containerStatuses") or []}
        for container in (pod.get("spec") or {}).get("containers") or []:
            state = (by_name.get(container["name"]) or {}).get("state") or {}
            if "terminated" in state:
                done = state["terminated"] or {}
                outcomes.append(
                    ContainerOutcome(
                        name,
                        container["name"],
                        "terminated",
                        int(done.get("exitCode", 0)),
                        str(done.get("reason") or ""),
                    )
                )
            elif "running" in state:
                outcomes.append(ContainerOutcome(name, container["name"], "running"))
            else:
                waiting = state.get("waiting") or {}
                outcomes.append(
                    ContainerOutcome(
                        name,
                        container["name"],
                        "waiting",
                        reason=str(waiting.get("reason") or status.get("phase") or "Pending"),
                    )
                )
    return outcomes


def unschedulable_message(pod: Manifest) -> str | None:
    """The scheduler's message when the pod is Unschedulable, else None."""
    for condition in ((pod.get("status") or {}).get("conditions")) or []:
        if (
            condition.get("type") == "PodScheduled"
            and condition.get("status") == "False"
            and condition.get("reason") == "Unschedulable"
        ):
            return str(condition.get("message") or "Unschedulable")
    return None


def infrastructure_failure(pod: Manifest) -> str | None:
    """Why this pod fails the try at once (not counting Unschedulable, which has a grace)."""
    name = (pod.get("metadata") or {}).get("name")
    status = pod.get("status") or {}
    reason = status.get("reason")
    if reason in POD_FAILURE_REASONS:
        return f"pod {name}: {reason}: {status.get('message') or 'no message'}"
    for container in [
        *(status.get("initContainerStatuses") or []),
        *(status.get("containerStatuses") or []),
    ]:
        waiting = (container.get("state") or {}).get("waiting") or {}
        if waiting.get("reason") in IMAGE_FAILURES:
            return (
                f"pod {name} container {container.get('name')}: {waiting['reason']}: "
                f"{waiting.get('message') or 'no message'} (image {container.get('image')})"
            )
    exited = [
        c
        for c in status.get("containerStatuses") or []
        if ((c.get("state") or {}).get("terminated") or {}).get("exitCode", 0) != 0
    ]
    if status.get("phase") == "Failed" and is_sim_pod(pod) and not exited:
        # A container that exited non-zero is reported by the controller, with its logs.
        return f"sim pod {name} failed: {reason or 'no reason'}: {status.get('message') or ''}"
    return None
