"""Pod planning (`runner.backends.pods`), shared by the local and Docker backends:
the shipped templates and hand-written manifests read into plans, as data."""

from __future__ import annotations

from typing import Any

import pytest

from sim_ctrl.config import default_templates_dir
from sim_ctrl.errors import PermanentError
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.runner.backends.base import GameContext
from sim_ctrl.runner.backends.pods import cpu_cores, memory_bytes, plan_game

CONTEXT = GameContext(job_name="T:000001:greedy-vs-idle", namespace="sim-t-000001-1")
KEY_FILE = "/run/secrets/sim-ctrl/crypto_key"


def shipped_game(cyan: str = "greedy", magenta: str = "idle") -> list[dict[str, Any]]:
    renderer = TemplateRenderer(default_templates_dir())
    params = renderer.render_parameters("T", cyan, magenta)
    return renderer.render_game(
        params,
        namespace=CONTEXT.namespace,
        job_name=CONTEXT.job_name,
        game_seed=7,
        control_key="k" * 32,
    )


def test_the_shipped_game_as_pods_services_and_team_pods() -> None:
    plan = plan_game(shipped_game(), CONTEXT, pod_ip=lambda pod: f"10.0.0.{len(pod)}")
    assert [p.name for p in plan.pods] == ["rcll-sim", "agent-cyan", "agent-magenta"]
    sim, cyan, magenta = plan.pods
    assert (sim.is_team, cyan.is_team, cyan.team_color, magenta.team_color) == (
        False,
        True,
        "cyan",
        "magenta",
    )
    assert plan.aliases(sim) == [
        "refbox",
        "refbox.sim-t-000001-1",
        "refbox.sim-t-000001-1.svc",
        "refbox.sim-t-000001-1.svc.cluster.local",
    ]
    assert plan.aliases(cyan) == []
    refbox, run_game = sim.containers
    assert refbox.env["RCLL_REFBOX_KEY_CYAN"] == "key-greedy"
    assert refbox.env["RCLL_REFBOX_KEY_MAGENTA"] == "key-idle"
    assert {"RCLL_REFBOX_KEY_CYAN", "RCLL_REFBOX_CONTROL_KEY"} <= refbox.secret_env
    assert "RCLL_REFBOX_SEED" not in refbox.secret_env
    assert (refbox.cpu_limit, refbox.memory_limit, refbox.ports) == (1.0, 2**30, [4444])
    assert (run_game.cpu_limit, run_game.memory_limit) == (0.5, 256 * 2**20)
    assert run_game.argv == ["run-game", "--host", "refbox", "--port", "4444"]


def test_a_team_gets_its_own_key_as_a_file_and_nothing_else_secret() -> None:
    plan = plan_game(shipped_game(), CONTEXT)
    for pod, key in ((plan.pods[1], b"key-greedy"), (plan.pods[2], b"key-idle")):
        (agent,) = pod.containers
        assert [(f.path, f.content, f.secret) for f in agent.files] == [(KEY_FILE, key, True)]
        assert agent.secret_env == frozenset()
        assert agent.argv[-2:] == ["--key-file", KEY_FILE]
        for value in (b"key-greedy", b"key-idle", b"k" * 32):
            assert not any(value in part.encode() for part in [*agent.argv, *agent.env.values()])


def test_env_refs_expansion_and_field_refs() -> None:
    objects = [
        {"kind": "ConfigMap", "metadata": {"name": "cfg"}, "data": {"seed": 42}},
        {"kind": "Secret", "metadata": {"name": "s"}, "data": {"pw": "aHVudGVyMg=="}},
        {
            "kind": "Pod",
            "metadata": {"name": "p", "labels": {"app": "x"}},
            "spec": {
                "containers": [
                    {
                        "name": "c",
                        "image": "img",
                        "command": ["run", "$(SEED)"],
                        "args": ["$(POD_IP)", "$$(SEED)"],
                        "workingDir": "/work",
                        "envFrom": [{"secretRef": {"name": "s"}, "prefix": "S_"}],
                        "env": [
                            {
                                "name": "SEED",
                                "valueFrom": {"configMapKeyRef": {"name": "cfg", "key": "seed"}},
                            },
                            {
                                "name": "POD_IP",
                                "valueFrom": {"fieldRef": {"fieldPath": "status.podIP"}},
                            },
                            {
                                "name": "NS",
                                "valueFrom": {"fieldRef": {"fieldPath": "metadata.namespace"}},
                            },
                        ],
                    }
                ]
            },
        },
    ]
    (container,) = plan_game(objects, CONTEXT, pod_ip=lambda pod: "10.1.2.3").containers
    assert container.argv == ["run", "42", "10.1.2.3", "$(SEED)"]
    assert container.env["S_pw"] == "hunter2" and container.secret_env == {"S_pw"}
    assert (container.env["NS"], container.working_dir) == (CONTEXT.namespace, "/work")
    assert (container.cpu_limit, container.memory_limit) == (None, None)


@pytest.mark.parametrize(("text", "cores"), [("1", 1.0), ("500m", 0.5), ("2", 2.0), (0.25, 0.25)])
def test_cpu_quantities(text: object, cores: float) -> None:
    assert cpu_cores(text, "x") == cores


@pytest.mark.parametrize(
    ("text", "size"),
    [("1536Mi", 1536 * 2**20), ("1Gi", 2**30), ("512M", 512 * 10**6), (1048576, 2**20)],
)
def test_memory_quantities(text: object, size: int) -> None:
    assert memory_bytes(text, "x") == size


def test_bad_quantities_and_unknown_volumes_are_permanent_errors() -> None:
    with pytest.raises(PermanentError, match="not a memory quantity"):
        memory_bytes("lots", "container c of pod p")
    pod = {
        "kind": "Pod",
        "metadata": {"name": "p"},
        "spec": {
            "volumes": [{"name": "v", "hostPath": {"path": "/etc"}}],
            "containers": [
                {"name": "c", "image": "i", "volumeMounts": [{"name": "v", "mountPath": "/x"}]}
            ],
        },
    }
    with pytest.raises(PermanentError, match="volume v is of a kind"):
        plan_game([pod], CONTEXT)
