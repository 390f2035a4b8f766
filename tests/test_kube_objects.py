"""What the Kubernetes backend adds to a game, checked as data: the NetworkPolicies
(which pod may reach which, evaluated with the NetworkPolicy rules), the pod
hardening, the namespace labels, and how pod statuses read as failures."""

from __future__ import annotations

from typing import Any

import kubernetes_validate
import pytest

from sim_ctrl.config import KUBERNETES_VERSION, REFBOX_PORT, default_templates_dir
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.runner.backends import kube_objects as objs
from sim_ctrl.runner.backends.base import GameContext

Obj = dict[str, Any]
NAMESPACE = "sim-t-000001-greedy-vs-pddl-1"
KUBE_DNS = {"namespace": "kube-system", "labels": {"k8s-app": "kube-dns"}}
INTERNET = {"namespace": None, "labels": {}}
"""An address outside the cluster: no pod, no namespace."""
OTHER_GAME = {"namespace": "sim-t-000002-idle-vs-greedy-1", "labels": {"sim-ctrl/component": "sim"}}


@pytest.fixture(scope="module")
def game() -> list[Obj]:
    renderer = TemplateRenderer(default_templates_dir())
    params = renderer.render_parameters("T", "greedy", "pddl")
    return renderer.render_game(
        params,
        namespace=NAMESPACE,
        job_name="T:000001:greedy-vs-pddl",
        game_seed=1,
        control_key="k" * 32,
    )


# ---- a NetworkPolicy evaluator (the rules of networking.k8s.io/v1) ---------------------
def selects(selector: Obj, labels: dict[str, str]) -> bool:
    for key, value in (selector.get("matchLabels") or {}).items():
        if labels.get(key) != value:
            return False
    for expression in selector.get("matchExpressions") or []:
        key, operator, values = expression["key"], expression["operator"], expression.get("values")
        if operator == "In" and labels.get(key) not in values:
            return False
        if operator == "NotIn" and key in labels and labels[key] in values:
            return False
        if operator == "Exists" and key not in labels:
            return False
        if operator == "DoesNotExist" and key in labels:
            return False
    return True


def peer_matches(peer: Obj, policy_namespace: str, other: Obj) -> bool:
    if "ipBlock" in peer:
        return other["namespace"] is None  # our policies have none; an ipBlock would match
    if other["namespace"] is None:
        return False
    if "namespaceSelector" in peer:
        namespace_labels = {"kubernetes.io/metadata.name": other["namespace"]}
        if not selects(peer["namespaceSelector"], namespace_labels):
            return False
    elif other["namespace"] != policy_namespace:
        return False
    return "podSelector" not in peer or selects(peer["podSelector"], other["labels"])


def port_matches(rule: Obj, port: int, protocol: str) -> bool:
    ports = rule.get("ports")
    if not ports:
        return True
    return any(p.get("port") == port and p.get("protocol", "TCP") == protocol for p in ports)


def allowed(
    policies: list[Obj], direction: str, pod: Obj, other: Obj, port: int, protocol: str
) -> bool:
    """Whether the policies of `pod`'s namespace let it send to (Egress) or receive from
    (Ingress) `other` on that port: isolated pods need a rule that allows it."""
    kind, peers = ("egress", "to") if direction == "Egress" else ("ingress", "from")
    applying = [
        p
        for p in policies
        if p["metadata"]["namespace"] == pod["namespace"]
        and selects(p["spec"]["podSelector"], pod["labels"])
        and direction in p["spec"]["policyTypes"]
    ]
    if not applying:
        return True
    for policy in applying:
        for rule in policy["spec"].get(kind) or []:
            if not port_matches(rule, port, protocol):
                continue
            if not rule.get(peers) or any(
                peer_matches(peer, pod["namespace"], other) for peer in rule[peers]
            ):
                return True
    return False


def can_reach(
    policies: list[Obj], source: Obj, target: Obj, port: int, protocol: str = "TCP"
) -> bool:
    egress = allowed(policies, "Egress", source, target, port, protocol)
    if target["namespace"] != NAMESPACE:  # the other side's policies are not ours
        return egress
    return egress and allowed(policies, "Ingress", target, source, port, protocol)


def pods(game: list[Obj]) -> dict[str, Obj]:
    return {
        o["metadata"]["name"]: {"namespace": NAMESPACE, "labels": o["metadata"]["labels"]}
        for o in game
        if o["kind"] == "Pod"
    }


# ---- the policies ----------------------------------------------------------------
def test_the_policies_are_valid_objects(game: list[Obj]) -> None:
    for policy in objs.network_policies(game, NAMESPACE):
        kubernetes_validate.validate(policy, KUBERNETES_VERSION, strict=True)


def test_team_pods_reach_only_the_refbox_port_and_dns(game: list[Obj]) -> None:
    policies = objs.network_policies(game, NAMESPACE)
    by_name = pods(game)
    sim = by_name["rcll-sim"]
    teams = [p for name, p in by_name.items() if name != "rcll-sim"]
    assert len(teams) == 2
    for team in teams:
        assert can_reach(policies, team, sim, REFBOX_PORT)
        assert not can_reach(policies, team, sim, REFBOX_PORT + 1)
        assert can_reach(policies, team, KUBE_DNS, 53, "UDP")
        assert can_reach(policies, team, KUBE_DNS, 53, "TCP")
        assert not can_reach(policies, team, KUBE_DNS, 443)
        assert not can_reach(policies, team, INTERNET, 443)
        assert not can_reach(policies, team, OTHER_GAME, REFBOX_PORT)
        for other in teams:  # not even the other team, nor itself through the network
            assert not can_reach(policies, team, other, 8080)
        assert not can_reach(policies, sim, team, 8080)  # the refbox does not call agents


def test_the_sim_pod_reaches_nothing_outside_its_namespace(game: list[Obj]) -> None:
    policies = objs.network_policies(game, NAMESPACE)
    sim = pods(game)["rcll-sim"]
    assert can_reach(policies, sim, sim, REFBOX_PORT)  # run-game to the refbox
    assert can_reach(policies, sim, KUBE_DNS, 53, "UDP")  # to resolve "refbox"
    assert not can_reach(policies, sim, INTERNET, 443)
    assert not can_reach(policies, sim, OTHER_GAME, REFBOX_PORT)
    assert not can_reach(policies, OTHER_GAME, sim, REFBOX_PORT)
    assert not can_reach(policies, INTERNET, sim, REFBOX_PORT)


def test_a_pod_without_the_component_label_is_treated_as_a_team_pod(game: list[Obj]) -> None:
    policies = objs.network_policies(game, NAMESPACE)
    stray = {"namespace": NAMESPACE, "labels": {"app": "mine"}}
    sim = pods(game)["rcll-sim"]
    assert can_reach(policies, stray, sim, REFBOX_PORT)
    assert not can_reach(policies, stray, INTERNET, 80)


# ---- hardening and labels ----------------------------------------------------------
def test_every_pod_is_hardened_and_keeps_its_limits(game: list[Obj]) -> None:
    for pod in (o for o in game if o["kind"] == "Pod"):
        hard = objs.harden_pod(pod, ["registry-login"])
        kubernetes_validate.validate(hard, KUBERNETES_VERSION, strict=True)
        spec = hard["spec"]
        assert spec["automountServiceAccountToken"] is False
        assert spec["terminationGracePeriodSeconds"] == objs.TERMINATION_GRACE_SECONDS
        assert spec["securityContext"]["runAsNonRoot"] is True
        assert spec["securityContext"]["runAsUser"] != 0
        assert spec["imagePullSecrets"] == [{"name": "registry-login"}]
        for before, after in zip(pod["spec"]["containers"], spec["containers"], strict=True):
            security = after["securityContext"]
            assert security["readOnlyRootFilesystem"] is True
            assert security["allowPrivilegeEscalation"] is False
            assert security["capabilities"] == {"drop": ["ALL"]}
            assert after["resources"] == before["resources"]
            assert {"name": "tmp", "mountPath": "/tmp"} in after["volumeMounts"]
        assert "securityContext" not in pod["spec"]  # the rendered object is not changed


def test_the_namespace_carries_job_tournament_claim_runner_and_store() -> None:
    context = GameContext(
        job_name="T:000001:greedy-vs-pddl",
        namespace=NAMESPACE,
        claim="0123456789abcdef",
        runner="host-12/1",
        store="fedcba9876543210",
        tournament="T",
    )
    namespace = objs.game_namespace_object(context, "T.000001.greedy-vs-pddl")
    kubernetes_validate.validate(namespace, KUBERNETES_VERSION, strict=True)
    labels = namespace["metadata"]["labels"]
    assert labels["sim-ctrl/job"] == "T.000001.greedy-vs-pddl"
    assert labels["sim-ctrl/tournament"] == "T"
    assert labels["sim-ctrl/claim"] == "0123456789abcdef"
    assert labels["sim-ctrl/runner"] == "host-12_1"
    assert labels["sim-ctrl/store"] == "fedcba9876543210"
    assert namespace["metadata"]["annotations"]["sim-ctrl/job-name"] == context.job_name


# ---- statuses ----------------------------------------------------------------------
def pod_with(status: Obj, component: str = "team") -> Obj:
    return {
        "metadata": {"name": "p", "labels": {"sim-ctrl/component": component}},
        "spec": {"containers": [{"name": "c", "image": "i"}]},
        "status": status,
    }


def terminated(code: int) -> Obj:
    return {"name": "c", "image": "i", "state": {"terminated": {"exitCode": code}}}


def test_a_team_container_that_exits_non_zero_is_no_failure() -> None:
    assert (
        objs.infrastructure_failure(
            pod_with({"phase": "Failed", "containerStatuses": [terminated(1)]})
        )
        is None
    )


@pytest.mark.parametrize(
    ("status", "expected"),
    [
        (
            {
                "containerStatuses": [
                    {
                        "name": "c",
                        "image": "i",
                        "state": {
                            "waiting": {
                                "reason": "ImagePullBackOff",
                                "message": "Back-off pulling image",
                            }
                        },
                    }
                ]
            },
            "ImagePullBackOff: Back-off pulling image",
        ),
        (
            {
                "containerStatuses": [
                    {"name": "c", "state": {"waiting": {"reason": "CreateContainerConfigError"}}}
                ]
            },
            "CreateContainerConfigError",
        ),
        ({"phase": "Failed", "reason": "Evicted", "message": "low on memory"}, "Evicted"),
    ],
)
def test_infrastructure_failures_name_their_reason(status: Obj, expected: str) -> None:
    failure = objs.infrastructure_failure(pod_with(status))
    assert failure is not None and expected in failure


def test_a_failed_sim_pod_without_an_exit_code_is_a_failure() -> None:
    assert objs.infrastructure_failure(pod_with({"phase": "Failed"}, component="sim"))
    # With an exit code the controller reports it, with the container's logs.
    assert not objs.infrastructure_failure(
        pod_with({"phase": "Failed", "containerStatuses": [terminated(2)]}, component="sim")
    )


def test_unschedulable_is_read_from_the_conditions() -> None:
    pod = pod_with(
        {
            "conditions": [
                {
                    "type": "PodScheduled",
                    "status": "False",
                    "reason": "Unschedulable",
                    "message": "0/3 nodes are available",
                }
            ]
        }
    )
    assert objs.unschedulable_message(pod) == "0/3 nodes are available"
    assert objs.unschedulable_message(pod_with({})) is None
