"""scripts/build-images --prune against a real engine (`docker_engine`): which hash tags
go and which stay. The images are this session's own (a repository of its own, named by
`SIM_CTRL_IMAGE_REPOSITORIES`) built FROM the agent image in a second each, and the
records of use live in a cache folder of the test, so the prune never touches the
images of other suites on the engine.
"""

from __future__ import annotations

import os
import secrets
import subprocess
import time
from pathlib import Path

from conftest import BUILD_SCRIPT, DockerEngine

RUN = secrets.token_hex(3)
REPO = f"sim-ctrl-prune-{RUN}/agent"
DAY = 24 * 3600


def build(engine: DockerEngine, tag: str, parent: str, label: str) -> None:
    subprocess.run(
        ["docker", "build", "--network", "none", "-q", "-t", f"{REPO}:{tag}", "-"],
        input=f"FROM {parent}\nLABEL sim-ctrl.source-hash={label}\n",
        env={**engine.env(), "DOCKER_BUILDKIT": "0"},
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )


def test_prune_removes_our_stale_hash_tags_only(
    docker_engine: DockerEngine, tmp_path: Path
) -> None:
    agent = f"sim-ctrl/agent:{docker_engine.image_tag}"
    for tag in ("old", "used", "recent"):
        build(docker_engine, tag, agent, tag)
    build(docker_engine, "team", f"{REPO}:old", "old")  # a team's image FROM ours: its label
    used = tmp_path / "sim_ctrl" / "build-images" / "used"
    used.mkdir(parents=True)
    two_days_ago = time.time() - 2 * DAY
    for tag in ("old", "used", "team", "recent"):
        (used / tag).touch()
    for tag in ("old", "used", "team"):
        os.utime(used / tag, (two_days_ago, two_days_ago))
    container = f"sim-ctrl-prune-{RUN}"
    docker_engine.docker("create", "--name", container, f"{REPO}:used", "true")
    try:
        done = subprocess.run(
            [str(BUILD_SCRIPT), "--prune"],
            env={
                **docker_engine.env(),
                "XDG_CACHE_HOME": str(tmp_path),
                "SIM_CTRL_IMAGE_REPOSITORIES": REPO,
            },
            capture_output=True,
            text=True,
            timeout=300,
            check=True,
        )
        left = docker_engine.docker("image", "ls", REPO, "--format", "{{.Tag}}").split()
        # Stale and unused: gone. In use by a (stopped) container, asked for within the
        # day, or a tag that is not its own hash label (the team's): kept.
        assert sorted(left) == ["recent", "team", "used"], done.stderr
        assert f"pruned {REPO}:old" in done.stderr
        assert docker_engine.docker("image", "inspect", "--format", "{{.Id}}", agent).strip()
    finally:
        docker_engine.docker("rm", "-f", container, check=False)
        for tag in ("old", "used", "recent", "team"):
            docker_engine.docker("rmi", f"{REPO}:{tag}", check=False)
