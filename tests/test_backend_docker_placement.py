"""CPU placement on the Docker backend against a real engine (`docker_engine` in
conftest.py): a lockstep game's containers get `cpuset_cpus` for the game's CPU (the
engine's HostConfig says so, and a process in a container runs there); `off` sets
none; an engine that refuses the cpuset, or has another number of CPUs than this
machine, runs the game without one and the log says so once.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
from collections.abc import Iterator
from typing import Any

import pytest
from conftest import DockerEngine

from sim_ctrl.config import default_templates_dir
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.runner import placement
from sim_ctrl.runner.backends.base import GameContext
from sim_ctrl.runner.backends.docker import DockerBackend, DockerHandle

RUN = secrets.token_hex(3)
"""This session's suffix of namespaces: suites of other trees share the engine."""
ALLOWED = sorted(os.sched_getaffinity(0))
two_cpus = pytest.mark.skipif(len(ALLOWED) < 2, reason="this runner may use one CPU only")


def lockstep_game(namespace: str) -> list[dict[str, Any]]:
    """The shipped greedy-vs-idle game (lockstep), the magenta agent sleeping instead of
    playing, so the game's containers live while the test looks at them."""
    renderer = TemplateRenderer(default_templates_dir())
    objects = renderer.render_game(
        renderer.render_parameters("T", "greedy", "idle"),
        namespace=namespace,
        job_name="T:000001:greedy-vs-idle",
        game_seed=1,
        control_key=secrets.token_hex(8),
    )
    for obj in objects:
        if obj["kind"] == "Pod" and obj["metadata"]["name"] == "agent-magenta":
            (agent,) = obj["spec"]["containers"]
            agent["command"], agent["args"] = ["sleep", "300"], []
    return objects


@pytest.fixture
def make(docker_engine: DockerEngine) -> Iterator[Any]:
    """Makes backends on the test engine; their games are torn down after the test."""
    made: list[tuple[DockerBackend, DockerHandle]] = []

    def backend(**options: Any) -> Any:
        docker_backend = DockerBackend(
            docker_engine.host, image_tag=docker_engine.image_tag, teardown_timeout=5, **options
        )

        def launch(name: str) -> DockerHandle:
            namespace = f"sim-pin-{name}-{RUN}"
            handle = docker_backend.launch(
                lockstep_game(namespace), GameContext(f"T:{namespace}", namespace)
            )
            made.append((docker_backend, handle))
            return handle

        return launch

    yield backend
    for docker_backend, handle in made:
        docker_backend.teardown(handle)


def cpusets(engine: DockerEngine, handle: DockerHandle) -> dict[str, str]:
    """HostConfig.CpusetCpus of each container of the game, infra containers too."""
    ids = {c.key: c.id for c in handle.containers} | {
        f"{pod}/infra": ident for pod, ident in handle.infra.items()
    }
    return {
        key: engine.docker("inspect", "--format", "{{.HostConfig.CpusetCpus}}", ident).strip()
        for key, ident in ids.items()
    }


def magenta_affinity(engine: DockerEngine, handle: DockerHandle) -> list[int]:
    (magenta,) = [c.id for c in handle.containers if c.pod == "agent-magenta"]
    code = "import os; print(sorted(os.sched_getaffinity(0)))"
    return list(json.loads(engine.docker("exec", magenta, "python3", "-c", code)))


@two_cpus
def test_a_lockstep_game_s_containers_get_the_game_s_cpu(
    docker_engine: DockerEngine, make: Any
) -> None:
    launch = make(placer=placement.Placer(ALLOWED))
    handle = launch("on")
    assert handle.placement is not None and len(handle.placement.cpus) == 1
    found = cpusets(docker_engine, handle)
    assert len(found) >= 4 and set(found.values()) == {handle.placement.cpu_list}
    assert magenta_affinity(docker_engine, handle) == sorted(handle.placement.cpus)


def test_off_sets_no_cpuset(docker_engine: DockerEngine, make: Any) -> None:
    handle = make(cpu_placement="off", placer=placement.Placer(ALLOWED))("off")
    assert handle.placement is None
    assert set(cpusets(docker_engine, handle).values()) == {""}
    assert magenta_affinity(docker_engine, handle) == sorted(
        range(int(docker_engine.docker("info", "--format", "{{.NCPU}}")))
    )


def test_a_refused_cpuset_runs_the_game_without_one_said_once(
    docker_engine: DockerEngine, make: Any, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="sim_ctrl.runner.backends.docker")
    launch = make(placer=placement.Placer([998, 999]))  # CPUs no engine here has
    first, second = launch("refused-1"), launch("refused-2")
    for handle in (first, second):
        assert set(cpusets(docker_engine, handle).values()) == {""}
    said = [r.getMessage() for r in caplog.records if "without CPU placement" in r.getMessage()]
    assert len(said) == 1 and "refused cpuset 99" in said[0]


def test_an_engine_with_other_cpus_than_this_machine_places_nothing(
    docker_engine: DockerEngine,
    make: Any,
    caplog: pytest.LogCaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    caplog.set_level(logging.WARNING, logger="sim_ctrl.runner.backends.docker")
    engine_cpus = int(docker_engine.docker("info", "--format", "{{.NCPU}}"))
    monkeypatch.setattr(os, "cpu_count", lambda: engine_cpus + 7)  # as on another machine
    handle = make(placer=placement.Placer(ALLOWED))("remote")
    assert handle.placement is None
    assert set(cpusets(docker_engine, handle).values()) == {""}
    said = [r.getMessage() for r in caplog.records if "without CPU placement" in r.getMessage()]
    assert (
        len(said) == 1 and f"has {engine_cpus} CPUs and this machine {engine_cpus + 7}" in said[0]
    )
