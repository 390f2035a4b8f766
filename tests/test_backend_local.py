"""The local backend with hand-written manifests: planning (env, ConfigMaps,
service names) as data, and real processes for launch, wait, logs and teardown.

Containers use the image sim-ctrl/agent with `python -c ...` commands
(`python` resolves to the venv's interpreter). Every test tears its games
down, also when it fails.
"""

from __future__ import annotations

import os
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from processes import alive

from sim_ctrl.errors import PermanentError
from sim_ctrl.runner.backends.base import GameContext
from sim_ctrl.runner.backends.local import (
    LocalBackend,
    LocalHandle,
    image_repository,
    plan_game,
    resolve_command,
)

IMAGE = "sim-ctrl/agent:latest"
CONTEXT = GameContext(job_name="T:000001:A-vs-B", namespace="sim-t-000001-a-vs-b-1")

SERVER = textwrap.dedent(
    """
    import os, socket
    server = socket.create_server((os.environ["HOST"], int(os.environ["PORT"])))
    print("listening on", server.getsockname()[0], flush=True)
    conn, _ = server.accept()
    conn.sendall(os.environ["ANSWER"].encode() + b"\\n")
    conn.close()
    """
)
CLIENT = textwrap.dedent(
    """
    import socket, sys, time
    host, port = sys.argv[1], int(sys.argv[2])
    for _ in range(200):
        try:
            conn = socket.create_connection((host, port), timeout=5)
            break
        except OSError:
            time.sleep(0.02)
    print("got", conn.makefile().readline().strip(), "from", host, flush=True)
    """
)


def container(name: str, code: str, *args: str, **env: str) -> dict[str, Any]:
    return {
        "name": name,
        "image": IMAGE,
        "command": ["python", "-c", code],
        "args": list(args),
        "env": [{"name": k, "value": v} for k, v in env.items()],
    }


def pod(name: str, *containers: dict[str, Any]) -> dict[str, Any]:
    return {
        "apiVersion": "v1",
        "kind": "Pod",
        "metadata": {"name": name, "namespace": CONTEXT.namespace},
        "spec": {"restartPolicy": "Never", "containers": list(containers)},
    }


def service(name: str, port: int) -> dict[str, Any]:
    return {
        "apiVersion": "v1",
        "kind": "Service",
        "metadata": {"name": name},
        "spec": {"ports": [{"port": port, "targetPort": port}]},
    }


def config_map(name: str, **data: str) -> dict[str, Any]:
    return {"apiVersion": "v1", "kind": "ConfigMap", "metadata": {"name": name}, "data": data}


def echo_game(answer: str, port: int = 5555) -> list[dict[str, Any]]:
    """A server pod behind Service `echo` and a client pod that asks it once."""
    return [
        service("echo", port),
        pod("server", container("serve", SERVER, HOST="0.0.0.0", PORT=str(port), ANSWER=answer)),
        pod("client", container("ask", CLIENT, "echo", str(port))),
    ]


@pytest.fixture
def backend(tmp_path: Path) -> Iterator[LocalBackend]:
    """A backend whose games are all torn down at the end of the test."""
    local = LocalBackend(teardown_timeout=2.0)
    handles: list[LocalHandle] = []
    launch = local.launch

    def tracked(objects: list[dict[str, Any]], context: GameContext) -> LocalHandle:
        handle = launch(objects, context)
        handles.append(handle)
        return handle

    local.launch = tracked  # type: ignore[method-assign]
    yield local
    for handle in handles:
        local.teardown(handle)


# ---- planning -----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("image", "repository"),
    [
        ("sim-ctrl/agent:latest", "sim-ctrl/agent"),
        ("sim-ctrl/rcll-sim", "sim-ctrl/rcll-sim"),
        ("localhost:5000/sim-ctrl/rcll-sim:v2", "sim-ctrl/rcll-sim"),
        ("registry.example.org/sim-ctrl/agent@sha256:abc", "sim-ctrl/agent"),
        ("python:3.11-slim", "python"),
        ("carologistics/fawkes-robot:2018", "carologistics/fawkes-robot"),
    ],
)
def test_image_repository_drops_registry_tag_and_digest(image: str, repository: str) -> None:
    assert image_repository(image) == repository


def test_env_comes_from_values_config_maps_and_fields_on_a_minimal_base(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("SIM_CTRL_DB", "sqlite:///secret.sqlite")
    monkeypatch.setenv("RCLL_REFBOX_PORT", "9999")
    refbox = container("refbox", "pass")
    refbox["env"] = [
        {"name": "RCLL_REFBOX_HOST", "value": "0.0.0.0"},
        {
            "name": "RCLL_REFBOX_SEED",
            "valueFrom": {"configMapKeyRef": {"name": "cfg", "key": "seed"}},
        },
        {"name": "POD", "valueFrom": {"fieldRef": {"fieldPath": "metadata.name"}}},
        {"name": "GREETING", "value": "seed $(RCLL_REFBOX_SEED) in $(POD), $$(POD) literally"},
    ]
    refbox["envFrom"] = [{"configMapRef": {"name": "cfg"}, "prefix": "CFG_"}]
    plan = plan_game([config_map("cfg", seed="42"), pod("rcll-sim", refbox)], CONTEXT, "127.9.8.7")

    env = plan.containers[0].env
    assert env["RCLL_REFBOX_HOST"] == "127.9.8.7"
    assert env["RCLL_REFBOX_SEED"] == "42"
    assert env["CFG_seed"] == "42"
    assert env["POD"] == "rcll-sim"
    assert env["GREETING"] == "seed 42 in rcll-sim, $(POD) literally"
    assert env["HOSTNAME"] == "rcll-sim"
    assert env["SIM_CTRL_NAMESPACE"] == CONTEXT.namespace
    assert "SIM_CTRL_DB" not in env and "RCLL_REFBOX_PORT" not in env
    assert env["PATH"].split(os.pathsep)[0] == str(Path(resolve_command("python") or "").parent)


def test_service_names_in_every_dns_form_become_the_game_address() -> None:
    ns = CONTEXT.namespace
    client = container(
        "ask",
        "pass",
        "refbox",
        f"refbox.{ns}",
        f"refbox.{ns}.svc.cluster.local:4444",
        "refboxes",
        "--host=refbox",
        A="refbox",
        B=f"refbox.{ns}.svc",
        C="localhost",
        D="not refbox",
    )
    plan = plan_game([service("refbox", 4444), pod("agent", client)], CONTEXT, "127.1.2.3")

    argv = plan.containers[0].argv
    assert argv[3:] == ["127.1.2.3", "127.1.2.3", "127.1.2.3:4444", "refboxes", "--host=refbox"]
    env = plan.containers[0].env
    assert [env[k] for k in "ABCD"] == ["127.1.2.3", "127.1.2.3", "127.1.2.3", "not refbox"]


def test_a_missing_config_map_key_is_a_permanent_error_naming_it() -> None:
    refbox = container("refbox", "pass")
    refbox["env"] = [
        {"name": "X", "valueFrom": {"configMapKeyRef": {"name": "cfg", "key": "nope"}}}
    ]
    with pytest.raises(PermanentError, match="key 'nope' of ConfigMap cfg"):
        plan_game([config_map("cfg", seed="1"), pod("rcll-sim", refbox)], CONTEXT, "127.1.1.1")
    refbox["env"][0]["valueFrom"]["configMapKeyRef"]["optional"] = True
    plan = plan_game([config_map("cfg", seed="1"), pod("rcll-sim", refbox)], CONTEXT, "127.1.1.1")
    assert "X" not in plan.containers[0].env


def test_an_image_without_local_command_says_use_the_docker_backend(
    backend: LocalBackend,
) -> None:
    robot = container("fawkes", "pass")
    robot["image"] = "carologistics/fawkes-robot:2018"
    with pytest.raises(PermanentError, match="use the docker backend") as error:
        backend.launch([pod("robot-c1", robot)], CONTEXT)
    assert "container fawkes of pod robot-c1" in str(error.value)
    assert "carologistics/fawkes-robot:2018" in str(error.value)


def test_a_command_that_is_not_installed_is_a_permanent_error() -> None:
    missing = container("x", "pass")
    missing["command"] = ["no-such-command-here"]
    with pytest.raises(PermanentError, match=r"no-such-command-here.*not installed"):
        plan_game([pod("p", missing)], CONTEXT, "127.1.1.1")


def test_unknown_kinds_are_ignored_and_init_containers_refused() -> None:
    policy = {"apiVersion": "networking.k8s.io/v1", "kind": "NetworkPolicy", "metadata": {}}
    plan = plan_game([policy, pod("p", container("c", "pass"))], CONTEXT, "127.1.1.1")
    assert [c.container for c in plan.containers] == ["c"]
    with_init = pod("p", container("c", "pass"))
    with_init["spec"]["initContainers"] = [container("i", "pass")]
    with pytest.raises(PermanentError, match="initContainers"):
        plan_game([with_init], CONTEXT, "127.1.1.1")


# ---- running ------------------------------------------------------------------------
def test_two_games_run_side_by_side_on_their_own_addresses(backend: LocalBackend) -> None:
    first = backend.launch(echo_game("one"), CONTEXT)
    second = backend.launch(echo_game("two"), GameContext("T:000002:B-vs-A", "sim-t-2-1"))
    assert first.address != second.address
    for handle in (first, second):
        assert handle.address.startswith("127.") and not handle.address.startswith("127.0.0.")

    for handle, answer in ((first, "one"), (second, "two")):
        outcome = backend.wait(handle, ["ask", "server/serve"], timeout=20)
        assert outcome.finished and not outcome.timed_out
        assert {c.key: c.exit_code for c in outcome.containers} == {
            "server/serve": 0,
            "client/ask": 0,
        }
        assert backend.logs(handle, "server", "serve").strip() == f"listening on {handle.address}"
        assert backend.logs(handle, "client", "ask").strip() == (
            f"got {answer} from {handle.address}"
        )


def test_wait_returns_when_the_sufficient_containers_ended(backend: LocalBackend) -> None:
    game = [
        pod(
            "sim",
            container("run-game", "print('report')"),
            container("refbox", "import time; time.sleep(60)"),
        ),
        pod("agent", container("agent", "import time; time.sleep(60)")),
    ]
    handle = backend.launch(game, CONTEXT)
    started = time.monotonic()
    outcome = backend.wait(handle, ["sim/run-game"], timeout=20)
    assert time.monotonic() - started < 10
    assert outcome.finished
    states = {c.key: (c.state, c.exit_code, c.reason) for c in outcome.containers}
    assert states == {
        "sim/run-game": ("terminated", 0, "Completed"),
        "sim/refbox": ("running", None, ""),
        "agent/agent": ("running", None, ""),
    }
    assert outcome.container("run-game") is not None


def test_wait_times_out_and_names_no_unknown_container(backend: LocalBackend) -> None:
    handle = backend.launch([pod("p", container("slow", "import time; time.sleep(60)"))], CONTEXT)
    started = time.monotonic()
    outcome = backend.wait(handle, ["slow"], timeout=0.3)
    assert 0.3 <= time.monotonic() - started < 2
    assert outcome.timed_out and not outcome.finished
    with pytest.raises(PermanentError, match="sufficient container 'run-game'"):
        backend.wait(handle, ["run-game"], timeout=0.1)


def test_logs_hold_stdout_and_stderr_and_exit_codes_are_kubernetes_like(
    backend: LocalBackend,
) -> None:
    code = "import sys; print('out', flush=True); print('err', file=sys.stderr); sys.exit(3)"
    game = [
        pod(
            "p", container("fails", code), container("killed", "import os; os.kill(os.getpid(), 9)")
        )
    ]
    handle = backend.launch(game, CONTEXT)
    outcome = backend.wait(handle, [], timeout=20)
    assert outcome.finished
    assert backend.logs(handle, "p", "fails").split() == ["out", "err"]
    fails, killed = outcome.containers
    assert (fails.exit_code, fails.reason) == (3, "Error")
    assert (killed.exit_code, killed.reason) == (137, "killed by SIGKILL")


def test_teardown_kills_everything_even_what_ignores_sigterm(tmp_path: Path) -> None:
    stubborn = textwrap.dedent(
        """
        import signal, subprocess, sys, time
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        print(child.pid, flush=True)
        time.sleep(60)
        """
    )
    backend = LocalBackend(teardown_timeout=0.5)
    handle = backend.launch([pod("p", container("stubborn", stubborn))], CONTEXT)
    try:
        deadline = time.monotonic() + 20
        while not backend.logs(handle, "p", "stubborn").strip() and time.monotonic() < deadline:
            time.sleep(0.02)
        grandchild = int(backend.logs(handle, "p", "stubborn").split()[0])
        leader = handle.processes[0].popen.pid
        assert alive(leader) and alive(grandchild)
        workdir = handle.workdir
    finally:
        backend.teardown(handle)
    deadline = time.monotonic() + 5
    while (alive(leader) or alive(grandchild)) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not alive(leader) and not alive(grandchild)
    assert not workdir.exists()
    backend.teardown(handle)  # twice is fine


def test_retained_logs_stay_in_the_logs_folder(tmp_path: Path) -> None:
    backend = LocalBackend(tmp_path / "logs")
    handle = backend.launch([pod("p", container("hello", "print('hello')"))], CONTEXT)
    try:
        assert backend.wait(handle, ["hello"], timeout=20).finished
    finally:
        backend.teardown(handle)
    log_file = tmp_path / "logs" / CONTEXT.namespace / "p" / "hello.log"
    assert log_file.read_text() == "hello\n"
    again = backend.launch([pod("p", container("hello", "print('again')"))], CONTEXT)
    backend.teardown(again)
    assert again.workdir != log_file.parent.parent and again.workdir.exists()


# ---- secrets and cleanup -------------------------------------------------------------
SHOW_KEY = textwrap.dedent(
    """
    import os, stat, sys
    path = sys.argv[1]
    print("mode", oct(stat.S_IMODE(os.stat(path).st_mode)), "key", open(path).read(), flush=True)
    """
)


def secret_game() -> list[dict[str, Any]]:
    reader = container("show", SHOW_KEY, "/run/secrets/team/crypto_key")
    reader["volumeMounts"] = [{"name": "key", "mountPath": "/run/secrets/team"}]
    reading = pod("agent", reader)
    reading["spec"]["volumes"] = [{"name": "key", "secret": {"secretName": "team"}}]
    secret = {"kind": "Secret", "metadata": {"name": "team"}, "stringData": {"crypto_key": "s3"}}
    return [secret, reading]


def test_secret_volumes_are_owner_only_files_removed_at_teardown(tmp_path: Path) -> None:
    local = LocalBackend(tmp_path / "logs", teardown_timeout=2.0)
    handle = local.launch(secret_game(), CONTEXT)
    try:
        assert local.wait(handle, ["show"], 30).finished
        (argv,) = [p.popen.args for p in handle.processes]
        key_file = Path(argv[-1])  # type: ignore[index]
        assert key_file.is_relative_to(handle.workdir) and "s3" not in argv  # type: ignore[operator]
        assert local.logs(handle, "agent", "show").strip() == "mode 0o600 key s3"
    finally:
        local.teardown(handle)
    assert handle.workdir.exists() and not key_file.exists()  # logs kept, the key not


def test_cleanup_kills_only_the_games_of_dead_claims_of_its_store(backend: LocalBackend) -> None:
    sleeper = [pod("p", container("sleep", "import time; time.sleep(60)"))]
    dead = backend.launch(sleeper, GameContext("T:1:a", "sim-t-1-1", "c1", "w", "store-a"))
    live = backend.launch(sleeper, GameContext("T:2:a", "sim-t-2-1", "c2", "w", "store-a"))
    other = backend.launch(sleeper, GameContext("T:1:a", "sim-t-1-1", "c1", "w", "store-b"))
    asked: list[tuple[str, str]] = []

    def is_live(job: str, claim: str) -> bool:
        asked.append((job, claim))
        return claim == "c2"

    removed = backend.cleanup("store-a", is_live)
    assert removed == ["sim-t-1-1 (T:1:a): killed 1 process(es)"]
    assert sorted(asked) == [("T:1:a", "c1"), ("T:2:a", "c2")]
    assert not alive(dead.processes[0].popen.pid)
    assert alive(live.processes[0].popen.pid) and alive(other.processes[0].popen.pid)
