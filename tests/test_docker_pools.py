"""The Docker backend on an engine whose address pools are used up: the launch fails
with one line that says what to do (`--default-address-pool`, as scripts/docker-engine
starts dockerd).

The shared engine's pool holds 256 networks, too many to use up cheaply, so the
test starts a private dockerd of its own with a pool of a single /24 network
(its own data, exec root and socket in a temporary folder; no iptables, no IP
forwarding, so it touches none of the host's firewall). A network created by
hand takes the one pool; the backend's launch then cannot create its game's
networks. The images the launch checks for are empty placeholders imported into
the private engine (no container is ever created).
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import signal
import subprocess
import tarfile
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import DockerEngine
from test_backend_docker import context, ns, served_game

from sim_ctrl.errors import TemporaryError
from sim_ctrl.runner.backends import pods
from sim_ctrl.runner.backends.docker import DockerBackend

ONE_NETWORK_POOL = "base=10.211.254.0/24,size=24"
"""Room for one network (outside scripts/docker-engine's 10.210.0.0/16)."""
START_SECONDS = 60.0
"""Wall seconds the private dockerd may take to answer (it takes ~1 s)."""


@contextlib.contextmanager
def private_engine() -> Iterator[DockerEngine]:
    """A dockerd of this test's own with ONE_NETWORK_POOL; stopped and removed after."""
    if shutil.which("dockerd") is None:
        pytest.skip("no dockerd on this machine (the shared engine is an outer one)")
    folder = Path(tempfile.mkdtemp(prefix="sim-ctrl-pools-"))  # short: a socket path
    host = f"unix://{folder}/docker.sock"
    engine = DockerEngine(host, "")
    with open(folder / "dockerd.log", "wb") as log:
        dockerd = subprocess.Popen(
            [
                "dockerd",
                f"--data-root={folder}/data",
                f"--exec-root={folder}/exec",
                f"--pidfile={folder}/dockerd.pid",
                f"--host={host}",
                "--bridge=none",
                "--iptables=false",
                "--ip-forward=false",
                "--ip-masq=false",
                "--storage-driver=vfs",
                f"--default-address-pool={ONE_NETWORK_POOL}",
            ],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        deadline = time.monotonic() + START_SECONDS
        version = ("version", "--format", "{{.Server.Version}}")
        while not engine.docker(*version, check=False, timeout=START_SECONDS).strip():
            assert dockerd.poll() is None, (folder / "dockerd.log").read_text()[-2000:]
            assert time.monotonic() < deadline, "the private dockerd did not answer"
            time.sleep(0.1)
        yield engine
    finally:
        # Its networks' bridges would outlive it on the host: remove them first.
        with contextlib.suppress(subprocess.TimeoutExpired):
            engine.docker("network", "prune", "--force", check=False)
        dockerd.send_signal(signal.SIGTERM)
        try:
            dockerd.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(dockerd.pid, signal.SIGKILL)
            dockerd.wait()
        shutil.rmtree(folder, ignore_errors=True)


def placeholder_image(engine: DockerEngine, tag: str) -> None:
    """An image called `tag` holding one empty file (`docker import`)."""
    archive = io.BytesIO()
    with tarfile.open(fileobj=archive, mode="w") as tar:
        tar.addfile(tarfile.TarInfo("empty"))
    done = subprocess.run(
        ["docker", "import", "-", tag],
        input=archive.getvalue(),
        env=engine.env(),
        capture_output=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr.decode()


def test_no_address_pool_left_is_one_line_saying_what_to_do(docker_engine: DockerEngine) -> None:
    with private_engine() as engine:
        engine.docker("network", "create", "--internal", "takes-the-one-pool")
        backend = DockerBackend(engine.host)
        game = served_game("A")
        images = {c.image for c in pods.plan_game(game, context(ns("pools"))).containers}
        for image in {*images, backend.infra_image}:
            placeholder_image(engine, image)
        with pytest.raises(TemporaryError) as raised:
            backend.launch(game, context(ns("pools")))
    message = str(raised.value)
    assert "\n" not in message
    assert "has no address pool left for network" in message
    assert "--default-address-pool" in message and "scripts/docker-engine" in message
