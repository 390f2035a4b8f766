"""The shipped reference teams beyond the central three, played end to end.

`pddl1` is the single-robot planner team (templates/team-pddl1.j2: one
robot, one planner pod running the pddl agent); `clips` runs one robot pod
per robot (templates/team-clips.j2), the three coordinating over the
refbox's team channel only. Their game is created with `create_sim_job` and
played by `run-sim-jobs` on the local backend, with the refbox, run-game and
every agent and robot pod as real processes over TCP; the production phase
is shortened with a `--rule` in a copy of the shipped templates.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from typer.testing import CliRunner

from sim_ctrl.agents import make_agent
from sim_ctrl.cli.run import run_sim_jobs
from sim_ctrl.config import default_templates_dir
from sim_ctrl.jobs.model import JobState
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_sim_job
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.report import validate_report
from sim_ctrl.store.base import open_store
from sim_ctrl.testing import templates_copy

app = typer.Typer()
app.command()(run_sim_jobs)
cli = CliRunner()


def test_pddl_plans_for_a_single_robot() -> None:
    report = Game(
        1, TeamSetup("pddl1", make_agent("pddl"), robots=1), TeamSetup("idle", make_agent("idle"))
    ).play()
    validate_report(report)
    assert report["agents"]["CYAN"]["status"] == "OK"
    assert [r["name"] for r in report["robots"] if r["name"].startswith("C-")] == ["C-R1"]
    assert report["total-points"][0] >= 100


def play_one(tmp_path: Path, cyan: str, magenta: str) -> dict[str, Any]:
    """Create the game with create_sim_job, play it with run-sim-jobs, return its report."""
    db = f"sqlite:///{tmp_path / 'jobs.sqlite'}"
    templates = templates_copy(tmp_path, ["--rule", "production_time=300"])
    store = open_store(db)
    try:
        job = create_sim_job(store, TemplateRenderer(templates), "Match", cyan, magenta, seed=5)
        assert job.name == f"Match:000001:{cyan}-vs-{magenta}"

        result = cli.invoke(
            app, ["--db", db, "--templates", str(templates), "--tournament", "Match"]
        )

        assert result.exit_code == 0, result.output
        [stored] = store.list_jobs("Match")
        assert stored.status is JobState.COMPLETED
        report = store.reports("Match")[job.name]
    finally:
        store.close()
    validate_report(report)
    return report


def test_pddl1_is_one_create_sim_job_away(tmp_path: Path) -> None:
    report = play_one(tmp_path, "pddl1", "greedy")
    assert report["teams"] == ["pddl1", "greedy"]
    robots = sorted(r["name"] for r in report["robots"])
    assert robots == ["C-R1", "M-R1", "M-R2", "M-R3"]
    assert report["agents"]["CYAN"]["status"] == "OK"
    assert report["total-points"][0] > 0


def test_clips_vs_pddl1_robot_pods_and_a_planner_pod(tmp_path: Path) -> None:
    """The original reference match: clips in three robot pods against pddl1."""
    params = TemplateRenderer(default_templates_dir()).render_parameters("M", "clips", "pddl1")
    pods = [(p.template, p.vars.get("pod_name")) for p in params.template_parameters]
    assert pods == [
        ("sim-refbox", None),
        ("robot-pod", "robot-c1"),
        ("robot-pod", "robot-c2"),
        ("robot-pod", "robot-c3"),
        ("agent-pod", "agent-magenta"),
    ]
    command = params.template_parameters[1].vars["command"]
    assert command[:5] == ["rcll-agent", "clips", "--role", "robot", "--robot"]
    report = play_one(tmp_path, "clips", "pddl1")
    assert report["teams"] == ["clips", "pddl1"]
    assert report["agents"]["CYAN"]["status"] == "OK"
    assert report["agents"]["MAGENTA"]["status"] == "OK"
    assert report["total-points"][0] > 0
    assert sorted(r["name"] for r in report["robots"]) == ["C-R1", "C-R2", "C-R3", "M-R1"]
