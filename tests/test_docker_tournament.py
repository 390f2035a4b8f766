"""run-sim-jobs --backend docker end to end against a real engine (`docker_engine`):
a 6-game tournament with the standings of the local backend on the same seeds,
a crashing refbox retried and failed, a runner SIGKILLed mid-game whose job
another runner completes with nothing of the dead claim left, and a team
fragment's own image and command."""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import typer
from conftest import DockerEngine
from typer.testing import CliRunner

from sim_ctrl.cli.run import run_sim_jobs
from sim_ctrl.jobs.model import JobState
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_sim_job, create_tournament
from sim_ctrl.results.standings import standings
from sim_ctrl.runner.cleanup import store_digest
from sim_ctrl.store.base import JobStore, open_store
from sim_ctrl.testing import templates_copy

RUN_SIM_JOBS = Path(sys.executable).parent / "run-sim-jobs"
WAIT = 120.0
"""Wall seconds any wait of a test may take (a loaded engine on two cores is slow)."""
GAME_CONTAINERS = 5
"""A game's containers on the engine: the sim pod's infra, refbox and run-game, one agent
per team (a pod of one container holds its own network)."""

RUN = secrets.token_hex(3)
T = f"T{RUN}"
CUP = f"Cup{RUN}"
"""This session's tournaments: their jobs' namespaces (the games' container and network
names) are never those of another suite on the shared engine, nor of a killed earlier run."""

app = typer.Typer()
app.command()(run_sim_jobs)
cli = CliRunner()


@pytest.fixture
def on_engine(docker_engine: DockerEngine, monkeypatch: pytest.MonkeyPatch) -> DockerEngine:
    """run-sim-jobs in this process talks to the test engine and runs this tree's images."""
    monkeypatch.setenv("DOCKER_HOST", docker_engine.host)
    monkeypatch.setenv("SIM_CTRL_IMAGE_TAG", docker_engine.image_tag)
    return docker_engine


@pytest.fixture
def store(tmp_path: Path) -> Iterator[JobStore]:
    opened = open_store(str(tmp_path / "docker.sqlite"))
    yield opened
    opened.close()


def run(db: Path, templates: Path, *args: str) -> str:
    result = cli.invoke(
        app, ["--db", str(db), "--templates", str(templates), "--no-progress", *args]
    )
    return f"{result.exit_code}\n{result.output}"


def test_a_tournament_on_docker_has_the_standings_of_the_local_backend(
    on_engine: DockerEngine, tmp_path: Path, store: JobStore
) -> None:
    templates = templates_copy(tmp_path, ["--rule", "production_time=300", "--rule", "overtime=0"])
    renderer = TemplateRenderer(templates)
    local_db = tmp_path / "local.sqlite"
    local = open_store(str(local_db))
    try:
        for target in (store, local):
            assert (
                len(
                    create_tournament(target, renderer, CUP, ["greedy", "pddl", "idle"], 1, seed=11)
                )
                == 6
            )
        out = run(tmp_path / "docker.sqlite", templates, "--backend", "docker", "--parallel", "2")
        assert out.startswith("0\n"), out
        out = run(local_db, templates, "--backend", "local", "--parallel", "2")
        assert out.startswith("0\n"), out
        tables = []
        for target in (store, local):
            jobs = target.list_jobs(tournament=CUP)
            assert all(job.status is JobState.COMPLETED for job in jobs)
            reports = target.reports(CUP)
            tables.append(
                (
                    {name: report["total-points"] for name, report in reports.items()},
                    [(s.team, s.games, s.wins, s.points_for) for s in standings(jobs, reports)],
                )
            )
        assert tables[0] == tables[1]
        assert any(points != [0, 0] for points in tables[0][0].values())
    finally:
        local.close()


def test_a_crashing_refbox_container_is_retried_and_failed_with_the_reasons(
    on_engine: DockerEngine, tmp_path: Path, store: JobStore
) -> None:
    templates = templates_copy(tmp_path, ["--time-mode", "bogus"])
    job = create_sim_job(store, TemplateRenderer(templates), T, "greedy", "idle", seed=2)
    out = run(
        tmp_path / "docker.sqlite", templates, "--backend", "docker", "--include-recently-failed"
    )
    assert out.startswith("1\n"), out
    failed = store.get(job.name)
    assert failed is not None and failed.status is JobState.FAILED and failed.tries == 3
    for failure in failed.failures:
        assert "rcll-sim/refbox exited with code 2" in failure.reason
        assert "time_mode must be lockstep or realtime" in failure.reason
    assert game_objects(on_engine, store, job.name) == []


def game_objects(
    engine: DockerEngine, store: JobStore, job_name: str, *, running: bool = False
) -> list[str]:
    """The containers of this store's job (other suites on the engine play the same names)."""
    return engine.docker(
        "ps",
        "-q" if running else "-aq",
        "--filter",
        f"label=sim-ctrl/job-name={job_name}",
        "--filter",
        f"label=sim-ctrl/store={store_digest(store)}",
    ).split()


def test_a_runner_killed_mid_game_leaves_nothing_once_another_completes_the_job(
    on_engine: DockerEngine, tmp_path: Path, store: JobStore
) -> None:
    # The first try is a realtime game of 15 s, so that the runner dies while it is
    # played; the second plays the job in lockstep (the runner renders the templates
    # it is given), a second or so instead of another 15.
    templates = templates_copy(
        tmp_path,
        [
            "--time-mode",
            "realtime",
            "--time-scale",
            "20",
            "--rule",
            "production_time=300",
            "--rule",
            "overtime=0",
        ],
    )
    lockstep = templates_copy(tmp_path, [], name="lockstep")
    job = create_sim_job(store, TemplateRenderer(templates), T, "greedy", "idle", seed=4)
    lease = ["--lease-seconds", "2", "--heartbeat-seconds", "0.3", "--include-recently-failed"]
    command = [
        str(RUN_SIM_JOBS),
        "--db",
        str(tmp_path / "docker.sqlite"),
        "--backend",
        "docker",
        "--no-progress",
        *lease,
    ]
    env = on_engine.env()
    first = subprocess.Popen(
        [*command, "--templates", str(templates), "--worker", "first"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + WAIT
        while len(game_objects(on_engine, store, job.name, running=True)) < GAME_CONTAINERS:
            assert time.monotonic() < deadline, "the first try's game never ran"
            time.sleep(0.2)
        (claim,) = {
            on_engine.docker(
                "inspect", "--format", '{{index .Config.Labels "sim-ctrl/claim"}}', container
            ).strip()
            for container in game_objects(on_engine, store, job.name)
        }
        first.send_signal(signal.SIGKILL)
        first.communicate(timeout=WAIT)
        assert (
            len(game_objects(on_engine, store, job.name)) == GAME_CONTAINERS
        )  # a dead runner tears nothing down
        time.sleep(2.5)  # the lease runs out
        second = subprocess.run(
            [*command, "--templates", str(lockstep), "--worker", "second"],
            env=env,
            capture_output=True,
            text=True,
            timeout=WAIT,
        )
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 0, second.stdout + second.stderr
    done = store.get(job.name)
    assert done is not None and done.status is JobState.COMPLETED
    # Only the killed try failed; a second failure (e.g. a name of another suite's game
    # on the engine) would show here.
    assert done.tries == 2, [failure.reason for failure in done.failures]
    assert done.failures[0].reason.startswith("lease expired (runner first")
    label = f"label=sim-ctrl/claim={claim}"
    assert on_engine.docker("ps", "-aq", "--filter", label).split() == []
    assert on_engine.docker("network", "ls", "-q", "--filter", label).split() == []
    assert game_objects(on_engine, store, job.name) == []  # the second try's are gone too


ROBOT_IMAGE = "sim-ctrl-test/robot:1"
ROBOT_DOCKERFILE = """\
FROM sim-ctrl/agent:{tag}
RUN printf '#!/bin/sh\\necho "my robot $RCLL_ROBOT of $RCLL_TEAM"\\nexec rcll-agent greedy \
--role robot --robot "$RCLL_ROBOT" --team "$RCLL_TEAM" --color "$RCLL_TEAM_COLOR" \
--key-file /run/secrets/sim-ctrl/crypto_key\\n' > /usr/local/bin/my-robot \
 && chmod 755 /usr/local/bin/my-robot
"""


def test_a_team_fragment_brings_its_own_image_and_command(
    on_engine: DockerEngine, tmp_path: Path, store: JobStore
) -> None:
    subprocess.run(
        ["docker", "build", "--network", "none", "-q", "-t", ROBOT_IMAGE, "-"],
        input=ROBOT_DOCKERFILE.format(tag=on_engine.image_tag),
        env={**on_engine.env(), "DOCKER_BUILDKIT": "0"},
        capture_output=True,
        text=True,
        timeout=WAIT,
        check=True,
    )
    templates = templates_copy(tmp_path, ["--rule", "production_time=120", "--rule", "overtime=0"])
    (templates / "team-robots.j2").write_text(
        "{% set num_robots = 2 %}\n"
        f'{{% set robot_pod_image = "{ROBOT_IMAGE}" %}}\n'
        '{% set robot_pod_command = ["my-robot"] %}\n'
        '{% set crypto_key = "robokey" %}\n'
    )
    job = create_sim_job(store, TemplateRenderer(templates), T, "robots", "idle", seed=5)
    logs = tmp_path / "logs"
    out = run(
        tmp_path / "docker.sqlite",
        templates,
        "--backend",
        "docker",
        "--retain-logs",
        "--logs-basedir",
        str(logs),
    )
    assert out.startswith("0\n"), out
    done = store.get(job.name)
    assert done is not None and done.status is JobState.COMPLETED
    (game,) = logs.iterdir()
    robot_log = (game / "robot-c1" / "robot.log").read_text()
    assert robot_log.startswith("my robot C-R1 of robots"), robot_log
    report = store.report(job.name)
    assert report is not None and report["teams"] == ["robots", "idle"]
    assert json.dumps(report)  # a complete, stored report
    assert os.environ.get("SIM_CTRL_IMAGE_TAG") == on_engine.image_tag


def test_two_job_stores_with_the_same_tournament_play_side_by_side_on_one_engine(
    on_engine: DockerEngine, tmp_path: Path
) -> None:
    # Two stores, the same tournament (the same job names, so the same namespaces), two
    # run-sim-jobs at once on one engine: the store digest in every object name keeps
    # their games apart. Realtime games of ~3 s, so that the same job plays in both.
    realtime = ["--time-mode", "realtime", "--time-scale", "20"]
    templates = templates_copy(
        tmp_path, [*realtime, "--rule", "production_time=60", "--rule", "overtime=0"]
    )
    renderer = TemplateRenderer(templates)
    paths = [tmp_path / "one.sqlite", tmp_path / "two.sqlite"]
    stores = [open_store(str(path)) for path in paths]
    try:
        for target in stores:
            assert len(create_tournament(target, renderer, T, ["greedy", "idle"], 1, seed=8)) == 2
        digests = {store_digest(target) for target in stores}
        assert len(digests) == 2
        options = ["--templates", str(templates), "--backend", "docker", "--parallel", "2"]
        runners = [
            subprocess.Popen(
                [str(RUN_SIM_JOBS), "--db", str(path), *options, "--no-progress"],
                env=on_engine.env(),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            for path in paths
        ]
        both: set[str] = set()
        deadline = time.monotonic() + WAIT
        while any(runner.poll() is None for runner in runners) and both != digests:
            assert time.monotonic() < deadline, "the runners did not end"
            seen = on_engine.docker(
                "ps",
                "--filter",
                f"label=sim-ctrl/job-name={T}:000001:greedy-vs-idle",
                "--format",
                '{{.Label "sim-ctrl/store"}}',
            ).split()
            if set(seen) >= digests:
                both = digests
            time.sleep(0.1)
        outputs = [runner.communicate(timeout=WAIT)[0] for runner in runners]
        assert [runner.returncode for runner in runners] == [0, 0], outputs
        assert both == digests  # the same job's game ran in both stores at once
        for target in stores:
            jobs = target.list_jobs(tournament=T)
            assert [(job.status, job.tries) for job in jobs] == [(JobState.COMPLETED, 1)] * 2
            reports = target.reports(T)
            assert [reports[job.name]["teams"] for job in jobs] == [
                ["greedy", "idle"],
                ["idle", "greedy"],
            ]
        for digest in digests:
            label = f"label=sim-ctrl/store={digest}"
            assert on_engine.docker("ps", "-aq", "--filter", label).split() == []
            assert on_engine.docker("network", "ls", "-q", "--filter", label).split() == []
    finally:
        for target in stores:
            target.close()
