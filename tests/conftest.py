"""Shared fixtures: a job store in a fresh SQLite file (`db`, its URL, and
`store`, opened on it), and the Docker engine of the Docker backend's tests.

`docker_engine` (session scope) gives the tests a running engine with the
project's images built from this tree's sources:

- `SIM_CTRL_TEST_DOCKER_HOST` set: that engine is used as it is (nothing is
  started or stopped), e.g. one an outer harness runs;
- otherwise `scripts/docker-engine up <pid>` starts sim_ctrl's own dockerd
  (installing docker.io when missing, as root) or joins the one running,
  and `down` at the end of the session lets go of it: the last suite to let
  go stops it and removes its firewall chains. One engine for every suite on
  the machine, because two dockerds with iptables fight over the DOCKER
  chains;
- then `scripts/build-images` builds what is missing and gives the content
  hash tag, which the tests pass to the backend (`image_tag`), so suites of
  different source trees on one engine never run each other's images.

Only a machine that cannot run an engine at all (not root, no dockerd and
no apt-get) skips these tests, and the run says so in its summary.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from sim_ctrl.store.base import JobStore, open_store

ROOT = Path(__file__).resolve().parent.parent
ENGINE_SCRIPT = ROOT / "scripts" / "docker-engine"
BUILD_SCRIPT = ROOT / "scripts" / "build-images"
ENGINE_START_SECONDS = 600
"""Wall seconds for installing docker.io and starting dockerd (the install takes ~40 s)."""
BUILD_SECONDS = 1200
"""Wall seconds for the base image and the images on a cold cache (about 5 minutes)."""

_skipped: list[str] = []


@dataclass(frozen=True)
class DockerEngine:
    host: str
    """DOCKER_HOST of the engine."""
    image_tag: str
    """The content hash tag of this tree's images (`DockerBackend(image_tag=...)`)."""

    def env(self) -> dict[str, str]:
        """This process's environment pointed at the engine and the images."""
        return {**os.environ, "DOCKER_HOST": self.host, "SIM_CTRL_IMAGE_TAG": self.image_tag}

    def docker(self, *args: str, check: bool = True, timeout: float = 120) -> str:
        """Run the docker command line against the engine; its stdout."""
        done = subprocess.run(
            ["docker", *args],
            env=self.env(),
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        if check and done.returncode != 0:
            raise AssertionError(f"docker {' '.join(args)}: {done.stderr.strip()}")
        return done.stdout


@pytest.fixture
def db(tmp_path: Path) -> str:
    """The URL of a job store in a fresh SQLite file (a test module may define its own)."""
    return f"sqlite:///{tmp_path / 'jobs.sqlite'}"


@pytest.fixture
def store(db: str) -> Iterator[JobStore]:
    """The job store at `db`, closed after the test."""
    opened = open_store(db)
    yield opened
    opened.close()


def _cannot_run_an_engine() -> str | None:
    if os.geteuid() != 0:
        return "not root: cannot start dockerd or install docker.io"
    if shutil.which("dockerd") is None and shutil.which("apt-get") is None:
        return "no dockerd and no apt-get to install docker.io"
    return None


@pytest.fixture(scope="session")
def docker_engine() -> Iterator[DockerEngine]:
    outer = os.environ.get("SIM_CTRL_TEST_DOCKER_HOST")
    holder = str(os.getpid())
    if outer:
        host = outer
    else:
        reason = _cannot_run_an_engine()
        if reason:
            _skipped.append(reason)
            pytest.skip(f"Docker backend tests SKIPPED: {reason}")
        started = subprocess.run(
            [str(ENGINE_SCRIPT), "up", holder],
            capture_output=True,
            text=True,
            timeout=ENGINE_START_SECONDS,
            check=False,
        )
        if started.returncode != 0:
            raise RuntimeError(f"scripts/docker-engine up failed: {started.stderr.strip()}")
        host = started.stdout.strip().rpartition("DOCKER_HOST=")[2]
    try:
        built = subprocess.run(
            [str(BUILD_SCRIPT)],
            env={**os.environ, "DOCKER_HOST": host},
            capture_output=True,
            text=True,
            timeout=BUILD_SECONDS,
            check=False,
        )
        if built.returncode != 0:
            raise RuntimeError(f"scripts/build-images failed: {built.stderr.strip()[-2000:]}")
        tag = built.stdout.strip().rpartition("SIM_CTRL_IMAGE_TAG=")[2]
        yield DockerEngine(host, tag)
    finally:
        if not outer:
            subprocess.run([str(ENGINE_SCRIPT), "down", holder], timeout=120, check=False)


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if _skipped:
        terminalreporter.write_sep("!", "DOCKER BACKEND TESTS WERE SKIPPED", red=True, bold=True)
        terminalreporter.write_line(f"reason: {_skipped[0]}", red=True, bold=True)
