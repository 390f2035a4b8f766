"""The Docker backend against a real engine (`docker_engine` in conftest.py):
isolation between teams, games and the outside; what a team container can
see of the keys; resource limits and OOMKilled; a missing image; cleanup of
a dead claim. The containers run the project's images; probes run inside
them with `docker exec`. No traffic leaves the machine: the only addresses
tried are the games' own containers and this machine's own address.
"""

from __future__ import annotations

import json
import secrets
import shutil
import socket
import subprocess
import textwrap
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest
from conftest import DockerEngine

from sim_ctrl.config import default_templates_dir
from sim_ctrl.errors import PermanentError, TemporaryError
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.runner.backends.base import GameContext
from sim_ctrl.runner.backends.docker import LABEL_NAMESPACE, DockerBackend, DockerHandle

AGENT = "sim-ctrl/agent:latest"
SERVE = textwrap.dedent(
    """
    import socket, sys, threading
    port, answer = int(sys.argv[1]), sys.argv[2]

    def udp():  # names each source the first time a datagram of it arrives
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("0.0.0.0", port))
        seen = set()
        while True:
            _, (source, _) = sock.recvfrom(64)
            if source not in seen:
                seen.add(source)
                print("udp from", source, flush=True)

    threading.Thread(target=udp, daemon=True).start()
    server = socket.create_server(("0.0.0.0", port))
    while True:
        conn, _ = server.accept()
        conn.sendall(answer.encode() + b"\\n")
        conn.close()
    """
)
PROBE = textwrap.dedent(
    """
    import json, socket, sys, threading, time
    results = {}

    def one(target):
        host, port = target.rsplit(":", 1)
        try:
            with socket.create_connection((host, int(port)), timeout=2) as conn:
                results[target] = conn.makefile().readline().strip() or "connected"
        except OSError as error:
            results[target] = "failed: " + type(error).__name__

    threads = [threading.Thread(target=one, args=(t,), daemon=True) for t in sys.argv[1:]]
    for thread in threads:
        thread.start()
    end = time.monotonic() + 3  # a name nobody answers for takes 10 s to fail
    for thread in threads:
        thread.join(max(0, end - time.monotonic()))
    print(json.dumps({t: results.get(t, "failed: no answer in 3 s") for t in sys.argv[1:]}))
    """
)
FLOOD = textwrap.dedent(
    """
    import socket, sys, time
    end = time.monotonic() + float(sys.argv[1])
    targets = [(t.rsplit(":", 1)[0], int(t.rsplit(":", 1)[1])) for t in sys.argv[2:]]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sent = 0
    while time.monotonic() < end:  # a datagram to each target every millisecond
        for target in targets:
            try:
                sock.sendto(b"x", target)
                sent += 1
            except OSError:
                pass
        time.sleep(0.001)
    print(sent)
    """
)
"""Sends a datagram to every target every millisecond for argv[1] seconds: a gap in
the isolation of a few milliseconds (e.g. while the engine creates a network) lets some
through, and SERVE names their source."""


def pod(name: str, labels: dict[str, str], *containers: dict[str, Any]) -> dict[str, Any]:
    return {
        "apiVersion": "v1",
        "kind": "Pod",
        "metadata": {"name": name, "labels": labels},
        "spec": {"restartPolicy": "Never", "containers": list(containers)},
    }


def python(name: str, code: str, *args: str, **extra: Any) -> dict[str, Any]:
    return {
        "name": name,
        "image": AGENT,
        "command": ["python3", "-c", code],
        "args": list(args),
        **extra,
    }


SIM = {"app": "rcll-sim", "sim-ctrl/component": "sim"}


def team(color: str) -> dict[str, str]:
    return {"app": "agent", "sim-ctrl/component": "team", "sim-ctrl/team-color": color}


REFBOX_SERVICE = {
    "apiVersion": "v1",
    "kind": "Service",
    "metadata": {"name": "refbox"},
    "spec": {"selector": {"app": "rcll-sim"}, "ports": [{"port": 4444, "targetPort": 4444}]},
}


POD_IP = [{"name": "POD_IP", "valueFrom": {"fieldRef": {"fieldPath": "status.podIP"}}}]
"""The cyan pod reads its IP (so it gets an infra container, the magenta pod does not)."""


def served_game(answer: str) -> list[dict[str, Any]]:
    """A refbox stand-in behind Service refbox, a cyan and a magenta pod serving too."""
    return [
        REFBOX_SERVICE,
        pod("rcll-sim", SIM, python("refbox", SERVE, "4444", f"refbox of {answer}")),
        pod(
            "agent-cyan",
            team("cyan"),
            python("agent", SERVE, "5000", f"cyan of {answer}", env=POD_IP),
        ),
        pod(
            "agent-magenta", team("magenta"), python("agent", SERVE, "5000", f"magenta of {answer}")
        ),
    ]


RUN = secrets.token_hex(3)
"""This session's suffix of namespaces and stores: suites of other trees share the engine."""
STORE_X = f"{RUN}aa00000000"
STORE_Y = f"{RUN}bb00000000"
"""Store digests (GameContext.store): their first 8 characters go into the object names."""


def ns(name: str) -> str:
    """A namespace of this session (`RUN`): never one of another suite on the engine."""
    return f"{name}-{RUN}"


def context(namespace: str, claim: str = "", store: str = "") -> GameContext:
    return GameContext(f"T:{namespace}", namespace, claim, "test-runner", store)


@pytest.fixture
def backend(docker_engine: DockerEngine) -> Iterator[DockerBackend]:
    """A backend whose games are torn down at the end of the test, also when it fails."""
    docker_backend = DockerBackend(
        docker_engine.host, image_tag=docker_engine.image_tag, teardown_timeout=5
    )
    handles: list[DockerHandle] = []
    launch = docker_backend.launch

    def tracked(objects: list[dict[str, Any]], game: GameContext) -> DockerHandle:
        handle = launch(objects, game)
        handles.append(handle)
        return handle

    docker_backend.launch = tracked  # type: ignore[method-assign]
    yield docker_backend
    for handle in handles:
        docker_backend.teardown(handle)


def container_id(handle: DockerHandle, pod_name: str) -> str:
    (found,) = [c.id for c in handle.containers if c.pod == pod_name]
    return found


def pod_ip(engine: DockerEngine, handle: DockerHandle, pod_name: str) -> str:
    networks = json.loads(
        engine.docker(
            "inspect", "--format", "{{json .NetworkSettings.Networks}}", handle.holder(pod_name)
        )
    )
    return str(next(iter(networks.values()))["IPAddress"])


def probe(
    engine: DockerEngine, handle: DockerHandle, pod_name: str, *targets: str
) -> dict[str, str]:
    output = engine.docker("exec", container_id(handle, pod_name), "python3", "-c", PROBE, *targets)
    return dict(json.loads(output))


def own_address() -> str:
    """This machine's own address (never anything outside it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.connect(("10.255.255.255", 1))  # no packet is sent: this only picks a route
        return str(udp.getsockname()[0])


# ---- isolation -----------------------------------------------------------------------
FLOOD_SECONDS = 3.0
"""Wall seconds every team pod floods every pod of both games in the isolation test."""
PORTS = {"rcll-sim": 4444, "agent-cyan": 5000, "agent-magenta": 5000}
"""Where each pod of `served_game` serves (TCP and UDP)."""


def addresses(engine: DockerEngine, handle: DockerHandle, pod_name: str) -> list[str]:
    """The pod's IPs, one per network it joined."""
    networks = json.loads(
        engine.docker(
            "inspect", "--format", "{{json .NetworkSettings.Networks}}", handle.holder(pod_name)
        )
    )
    return sorted(str(n["IPAddress"]) for n in networks.values())


def heard_from(engine: DockerEngine, handle: DockerHandle, pod_name: str) -> set[str]:
    """The source addresses of the datagrams the pod's server got (SERVE logs each)."""
    logs = engine.docker("logs", container_id(handle, pod_name))
    return {line.split()[-1] for line in logs.splitlines() if line.startswith("udp from")}


def churn_networks(engine: DockerEngine, stop: threading.Event) -> int:
    """Create and remove networks until `stop`, as other games on the engine do."""
    made = 0
    while not stop.is_set():
        name = ns(f"sim-iso-churn-{made}")
        engine.docker("network", "create", "--internal", name)
        engine.docker("network", "rm", name)
        made += 1
    return made


def test_no_team_reaches_the_other_team_or_game_while_networks_come_and_go(
    docker_engine: DockerEngine, backend: DockerBackend
) -> None:
    # Two games launched side by side; then every team pod sends datagrams to every pod
    # of both games, every millisecond, while networks are created and removed on the
    # engine (dockerd takes its FORWARD jump to the isolation rules out and puts it back
    # for every network it creates: a team must not get through in that gap).
    with ThreadPoolExecutor(2) as pool:
        first, second = pool.map(
            lambda game: backend.launch(game[0], context(ns(game[1]))),
            [(served_game("A"), "sim-iso-a-1"), (served_game("B"), "sim-iso-b-1")],
        )
    assert list(first.infra) == ["agent-cyan"]  # the other pods: their one container holds it
    games = {"A": first, "B": second}
    owner = {
        address: (label, pod_name)
        for label, handle in games.items()
        for pod_name in PORTS
        for address in addresses(docker_engine, handle, pod_name)
    }
    targets = [f"{address}:{PORTS[pod_name]}" for address, (_, pod_name) in owner.items()]
    senders = [(label, pod_name) for label in games for pod_name in ("agent-cyan", "agent-magenta")]
    stop = threading.Event()
    with ThreadPoolExecutor(1) as side:
        churned = side.submit(churn_networks, docker_engine, stop)
        floods = [
            subprocess.Popen(
                [
                    "docker",
                    "exec",
                    container_id(games[label], pod_name),
                    "python3",
                    "-c",
                    FLOOD,
                    str(FLOOD_SECONDS),
                    *targets,
                ],
                env=docker_engine.env(),
                stdout=subprocess.PIPE,
                text=True,
            )
            for label, pod_name in senders
        ]
        sent = [flood.communicate(timeout=60)[0] for flood in floods]
        stop.set()
        assert churned.result() >= 1
    assert all(int(count) > 0 for count in sent), sent
    reached = {
        (owner[source], (label, pod_name))
        for label, handle in games.items()
        for pod_name in PORTS
        for source in heard_from(docker_engine, handle, pod_name)
        if owner[source] != (label, pod_name)  # a pod's own datagrams to itself
    }
    assert reached == {((label, pod_name), (label, "rcll-sim")) for label, pod_name in senders}

    # By name and by address over TCP: the own refbox only.
    cyan = pod_ip(docker_engine, first, "agent-cyan")
    cyan_env = docker_engine.docker(
        "inspect", "--format", "{{json .Config.Env}}", container_id(first, "agent-cyan")
    )
    assert f"POD_IP={cyan}" in json.loads(cyan_env)
    other_refbox = pod_ip(docker_engine, second, "rcll-sim")
    host = own_address()
    results = probe(
        docker_engine,
        first,
        "agent-magenta",
        "refbox:4444",
        f"refbox.{first.context.namespace}.svc.cluster.local:4444",
        f"{cyan}:5000",
        "agent-cyan:5000",
        f"{other_refbox}:4444",
        f"{host}:22",
    )
    assert results["refbox:4444"] == "refbox of A"
    assert results[f"refbox.{first.context.namespace}.svc.cluster.local:4444"] == "refbox of A"
    for blocked in (f"{cyan}:5000", "agent-cyan:5000", f"{other_refbox}:4444", f"{host}:22"):
        assert results[blocked].startswith("failed"), (blocked, results[blocked])
    # The sim pod reaches both teams (it is on every network of its game).
    assert probe(docker_engine, first, "rcll-sim", f"{cyan}:5000")[f"{cyan}:5000"] == "cyan of A"


# ---- what a team container sees ------------------------------------------------------
CYAN_KEY, MAGENTA_KEY, CONTROL_KEY = (secrets.token_hex(12) for _ in range(3))


def rendered_game(namespace: str, folder: Path) -> list[dict[str, Any]]:
    """The shipped greedy-vs-idle game with fresh keys (in no image), the magenta
    agent waiting instead of playing."""
    shutil.copytree(default_templates_dir(), folder)
    for team_name, key in (("greedy", CYAN_KEY), ("idle", MAGENTA_KEY)):
        fragment = folder / f"team-{team_name}.j2"
        fragment.write_text(fragment.read_text().replace(f'"key-{team_name}"', f'"{key}"'))
    renderer = TemplateRenderer(folder)
    objects = renderer.render_game(
        renderer.render_parameters("T", "greedy", "idle"),
        namespace=namespace,
        job_name="T:000001:greedy-vs-idle",
        game_seed=1,
        control_key=CONTROL_KEY,
    )
    for obj in objects:
        if obj["kind"] == "Pod" and obj["metadata"]["name"] == "agent-magenta":
            (agent,) = obj["spec"]["containers"]
            agent["command"], agent["args"] = ["sleep", "300"], []
    return objects


SCAN = textwrap.dedent(
    """
    import os, sys
    secrets = [s.encode() for s in sys.stdin.read().split()]  # not in this process's argv
    found = []
    for pid in [p for p in os.listdir("/proc") if p.isdigit() and int(p) != os.getpid()]:
        for part in ("environ", "cmdline"):
            try:
                data = open(f"/proc/{pid}/{part}", "rb").read()
            except OSError:
                continue
            found += [f"/proc/{pid}/{part}" for s in secrets if s in data]
    for top in [d for d in os.listdir("/") if d not in ("proc", "sys", "dev")]:
        for folder, _, files in os.walk("/" + top):
            for name in files:
                path = os.path.join(folder, name)
                try:
                    with open(path, "rb") as f:
                        data = f.read()
                except OSError:
                    continue
                found += [path for s in secrets if s in data]
    print("\\n".join(found) or "nothing")
    """
)


def test_a_team_container_holds_its_own_key_and_nothing_else(
    docker_engine: DockerEngine, backend: DockerBackend, tmp_path: Path
) -> None:
    handle = backend.launch(
        rendered_game(ns("sim-keys-1"), tmp_path / "templates"), context(ns("sim-keys-1"))
    )
    magenta = container_id(handle, "agent-magenta")
    run = ["exec", magenta]
    assert docker_engine.docker(*run, "cat", "/run/secrets/sim-ctrl/crypto_key") == MAGENTA_KEY
    assert docker_engine.docker(*run, "id", "-u").strip() == "10001"
    status = docker_engine.docker(*run, "cat", "/proc/self/status")
    assert "CapEff:\t0000000000000000" in status
    # The root filesystem is read-only.
    refused = docker_engine.docker(*run, "sh", "-c", "touch /opt/x 2>&1 || echo refused")
    assert refused.strip().endswith("refused")
    # The other team's key and the controller key: in no process and no file.
    found = subprocess.run(
        ["docker", "exec", "-i", magenta, "python3", "-c", SCAN],
        input=f"{CYAN_KEY} {CONTROL_KEY}",
        env=docker_engine.env(),
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    ).stdout
    assert found.strip() == "nothing"
    # ... while the refbox has both team keys (from the Secrets, in its environment only).
    env = json.loads(
        docker_engine.docker("inspect", "--format", "{{json .Config.Env}}", _refbox(handle))
    )
    assert f"RCLL_REFBOX_KEY_CYAN={CYAN_KEY}" in env
    assert f"RCLL_REFBOX_KEY_MAGENTA={MAGENTA_KEY}" in env
    magenta_env = json.loads(
        docker_engine.docker("inspect", "--format", "{{json .Config.Env}}", magenta)
    )
    assert not [e for e in magenta_env if MAGENTA_KEY in e or CYAN_KEY in e]


def _refbox(handle: DockerHandle) -> str:
    (found,) = [c.id for c in handle.containers if c.key == "rcll-sim/refbox"]
    return found


# ---- resources -----------------------------------------------------------------------
def test_limits_from_the_manifest_and_oom_killed(
    docker_engine: DockerEngine, backend: DockerBackend
) -> None:
    hog = python(
        "hog",
        "x = bytearray(400 * 2**20); print(len(x))",
        resources={"limits": {"cpu": "500m", "memory": "64Mi"}},
    )
    calm = python("calm", "print('fine')", resources={"limits": {"cpu": "1", "memory": "1536Mi"}})
    handle = backend.launch(
        [pod("robot-c1", team("cyan"), hog), pod("robot-c2", team("cyan"), calm)],
        context(ns("sim-limits-1")),
    )
    outcome = backend.wait(handle, [], 60)
    assert outcome.finished
    states = {c.key: (c.exit_code, c.reason) for c in outcome.containers}
    assert states == {"robot-c1/hog": (137, "OOMKilled"), "robot-c2/calm": (0, "Completed")}
    limits = {
        c.key: docker_engine.docker(
            "inspect", "--format", "{{.HostConfig.NanoCpus}} {{.HostConfig.Memory}}", c.id
        ).split()
        for c in handle.containers
    }
    assert limits == {
        "robot-c1/hog": [str(500_000_000), str(64 * 2**20)],
        "robot-c2/calm": [str(1_000_000_000), str(1536 * 2**20)],
    }


# ---- errors and cleanup -----------------------------------------------------------------
def test_a_missing_image_is_a_permanent_error_naming_it(backend: DockerBackend) -> None:
    game = served_game("A")
    game[2]["spec"]["containers"][0]["image"] = "myteam/robot:does-not-exist"
    with pytest.raises(
        PermanentError,
        match=r"image myteam/robot:does-not-exist \(container "
        r"agent-cyan/agent\) is not in the Docker engine",
    ):
        backend.launch(game, context(ns("sim-missing-1")))
    tagless = DockerBackend(backend.base_url, image_tag="no-such-build")
    with pytest.raises(
        PermanentError, match=r"sim-ctrl/agent:no-such-build .*scripts/build-images"
    ):
        tagless.launch(served_game("A"), context(ns("sim-missing-2")))


def test_an_engine_older_than_20_10_is_refused_saying_so() -> None:
    # An engine of API 1.40 (before Docker 20.10) does not know the networks'
    # inhibit_ipv4 option, on which isolation rests: refused, saying what to do.
    class OldEngine(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = json.dumps({"ApiVersion": "1.40", "Version": "19.03.15"}).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: Any) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), OldEngine)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        old = DockerBackend(f"tcp://127.0.0.1:{server.server_port}")
        with pytest.raises(TemporaryError, match=r"speaks API 1\.40; .* needs 1\.41 \(Docker"):
            old.cleanup(STORE_X, lambda job, claim: False)
    finally:
        server.shutdown()
        server.server_close()


def test_cleanup_removes_only_dead_claims_of_its_store(
    docker_engine: DockerEngine, backend: DockerBackend
) -> None:
    dead = backend.launch(served_game("A"), context(ns("sim-dead-1"), "claim-1", STORE_X))
    live = backend.launch(served_game("B"), context(ns("sim-live-1"), "claim-2", STORE_X))
    other = backend.launch(served_game("C"), context(ns("sim-other-1"), "claim-1", STORE_Y))
    removed = backend.cleanup(STORE_X, lambda job, claim: claim == "claim-2")
    assert removed == [
        f"{dead.context.namespace} (T:{dead.context.namespace}): 4 container(s), 2 network(s)"
    ]

    def remaining(handle: DockerHandle) -> tuple[int, int]:
        label = f"label={LABEL_NAMESPACE}={handle.context.namespace}"
        containers = docker_engine.docker("ps", "-aq", "--filter", label).split()
        networks = docker_engine.docker("network", "ls", "-q", "--filter", label).split()
        return len(containers), len(networks)

    assert remaining(dead) == (0, 0)
    assert remaining(live) == (4, 2) and remaining(other) == (4, 2)
    backend.teardown(live)
    assert remaining(live) == (0, 0)


def test_a_leftover_of_a_dead_claim_is_replaced_and_another_stores_game_left_alone(
    docker_engine: DockerEngine, backend: DockerBackend
) -> None:
    # A runner of STORE_X killed mid-game: its game stays (teardown never ran).
    namespace = ns("sim-left-1")
    killed = DockerBackend(docker_engine.host, image_tag=docker_engine.image_tag)
    leftover = killed.launch(served_game("A"), context(namespace, "claim-1", STORE_X))
    label = f"label={LABEL_NAMESPACE}={namespace}"

    def claims() -> list[str]:
        return sorted(
            docker_engine.docker(
                "ps", "-a", "--filter", label, "--format", '{{.Label "sim-ctrl/claim"}}'
            ).split()
        )

    try:
        # The job's next claim in the same store takes the names over.
        again = backend.launch(served_game("B"), context(namespace, "claim-2", STORE_X))
        assert not set(again.networks) & set(leftover.networks)
        assert claims() == ["claim-2"] * 4
        # Another store with the same job (the same tournament names) on the same engine:
        # its own names (the store digest in them), both games run side by side.
        other = backend.launch(served_game("C"), context(namespace, "claim-1", STORE_Y))
        assert claims() == ["claim-1"] * 4 + ["claim-2"] * 4
        names = docker_engine.docker("ps", "-a", "--filter", label, "--format", "{{.Names}}")
        assert {n.rpartition(f"{namespace}-")[2].split("-")[0] for n in names.split()} == {
            STORE_X[:8],
            STORE_Y[:8],
        }
        assert probe(docker_engine, other, "agent-magenta", "refbox:4444") == {
            "refbox:4444": "refbox of C"
        }
        backend.teardown(other)
        assert claims() == ["claim-2"] * 4  # the other store's teardown took only its own
        # A name taken by something sim-ctrl did not make is refused, saying so.
        squatter = f"{namespace}-{STORE_Y[:8]}-cyan"
        docker_engine.docker("network", "create", "--internal", squatter)
        try:
            with pytest.raises(TemporaryError, match=rf"network {squatter} .*not made by sim-ctrl"):
                backend.launch(served_game("D"), context(namespace, "claim-3", STORE_Y))
        finally:
            docker_engine.docker("network", "rm", squatter)
        assert claims() == ["claim-2"] * 4
    finally:
        killed.teardown(leftover)
