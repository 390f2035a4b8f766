"""What a new user trips over (issue 8): each bug found by trying the project
from a fresh clone, as a test of the fixed behaviour.

Commands run in process through typer's CliRunner where that is enough, and
as their console scripts where the process boundary matters (stdout/stderr
of the refbox, tracebacks).
"""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

import sim_ctrl.cli.results as results_cli
from sim_ctrl.agents import make_agent
from sim_ctrl.cli.create import create_sim_job_app
from sim_ctrl.cli.main import app as sim_ctrl_app
from sim_ctrl.cli.run import run_sim_jobs, summary_text
from sim_ctrl.config import default_templates_dir
from sim_ctrl.errors import StoreError
from sim_ctrl.jobs.model import JobParams, JobState, TemplateParameter
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_sim_job, create_tournament
from sim_ctrl.runner.controller import RunSummary
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.store.base import open_store
from sim_ctrl.store.mongo import MongoJobStore

runner = CliRunner()
BIN = Path(sys.executable).parent
SHORT = ["--rule", "production_time=60"]


def script(name: str, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / name), *args], capture_output=True, text=True, timeout=timeout, check=False
    )


# ---- reports that cannot be written ---------------------------------------------
def test_play_checks_the_report_folder_before_the_game(tmp_path: Path) -> None:
    missing = tmp_path / "missing-dir" / "g.json"
    result = runner.invoke(sim_ctrl_app, ["play", *SHORT, "--report", str(missing)])
    assert result.exit_code == 2
    assert "no folder" in result.output and "missing-dir" in result.output
    assert "seed 1:" not in result.output, "refused before the game was played"
    assert not isinstance(result.exception, OSError)


def test_play_prints_the_report_when_the_file_cannot_be_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "g.json"

    def refuse(self: Path, *args: object, **kwargs: object) -> int:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "write_text", refuse)
    result = runner.invoke(sim_ctrl_app, ["play", *SHORT, "--report", str(target)])
    assert result.exit_code == 1
    assert "play: cannot write the report to" in result.stderr
    assert json.loads(result.stdout.splitlines()[-1])["seed"] == 1, "the report is not lost"


def test_refbox_checks_the_report_folder_before_listening(tmp_path: Path) -> None:
    missing = tmp_path / "missing-dir" / "g.json"
    result = script(
        "rcll-refbox", "--team-cyan", "A", "--port", "0", "--report", str(missing), timeout=20
    )
    assert result.returncode == 2
    assert "no folder" in result.stderr and "Traceback" not in result.stderr


def test_refbox_yaml_syntax_error_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("team_cyan: A\nseed: [1, 2\nport: 0\n")
    result = script("rcll-refbox", "--config", str(bad), timeout=20)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"rcll-refbox: {bad}:") and "YAML syntax error" in lines[0]


# ---- a stored report that is not JSON ---------------------------------------------
@pytest.fixture
def cup_with_a_broken_report(tmp_path: Path) -> tuple[str, str]:
    """A played two-game tournament whose first report was damaged in the file."""
    db = f"sqlite:///{tmp_path / 'jobs.sqlite'}"
    store = open_store(db)
    try:
        created = create_tournament(
            store, TemplateRenderer(default_templates_dir()), "Cup", ["greedy", "idle"], 1, seed=3
        )
        for _ in created:
            claim = store.claim("w", lease_seconds=60.0, retry_backoff_seconds=0.0)
            assert claim is not None
            teams = [
                TeamSetup(t, make_agent(t), agent_name=t)
                for t in (claim.job.team_cyan, claim.job.team_magenta)
            ]
            report = Game(claim.job.seed, *teams, RulesConfig(production_time=60)).play()
            assert store.complete(claim.job.name, claim.token, report)
    finally:
        store.close()
    broken = created[0].name
    with sqlite3.connect(tmp_path / "jobs.sqlite") as conn:
        conn.execute("UPDATE reports SET report = '{\"unterminated' WHERE name = ?", (broken,))
    return db, broken


def test_a_report_that_is_not_json_is_that_jobs_problem(
    cup_with_a_broken_report: tuple[str, str],
) -> None:
    db, broken = cup_with_a_broken_report
    for args in ([], ["--individual-games"], ["--format", "json"], ["--teams"]):
        result = runner.invoke(results_cli.print_results_app, ["-t", "Cup", "--db", db, *args])
        assert result.exit_code == 0, (args, result.output)
    table = runner.invoke(results_cli.print_results_app, ["-t", "Cup", "--db", db])
    assert f"{broken}  completed" in table.output and "not JSON" in table.output
    doc = json.loads(
        runner.invoke(
            results_cli.print_results_app, ["-t", "Cup", "--db", db, "--format", "json"]
        ).stdout
    )
    assert broken in doc["invalid_reports"]
    assert sum(line["games"] for line in doc["standings"]) == 2, "one game counted, two teams"

    info = runner.invoke(results_cli.print_job_info_app, [broken, "--db", db])
    assert info.exit_code == 0, info.output
    assert "not counted: the stored report is not JSON" in info.output
    info_json = runner.invoke(
        results_cli.print_job_info_app, [broken, "--db", db, "--format", "json"]
    )
    assert info_json.exit_code == 0 and json.loads(info_json.stdout)["report"] is None

    requeued = runner.invoke(
        results_cli.print_results_app, ["-t", "Cup", "--db", db, "--requeue-invalid"]
    )
    assert requeued.exit_code == 0, requeued.output
    assert f"requeued {broken}: the stored report is not JSON" in requeued.output
    store = open_store(db)
    try:
        job = store.get(broken)
        assert job is not None and job.status is JobState.PENDING
    finally:
        store.close()


def test_a_mongo_report_that_is_not_an_object_is_named() -> None:
    store = MongoJobStore.from_url("mongomock://")
    assert store._reports is not None
    from sim_ctrl.store.records import UNREADABLE_REPORT, read_report

    assert UNREADABLE_REPORT in read_report("just text")
    assert read_report({"a": 1}) == {"a": 1}
    store.close()


# ---- teams whose agent does not exist ------------------------------------------------
@pytest.fixture
def templates(tmp_path: Path) -> Path:
    folder = tmp_path / "templates"
    shutil.copytree(default_templates_dir(), folder)
    return folder


def test_a_team_fragment_naming_an_unknown_agent_is_refused_at_create_time(
    tmp_path: Path, templates: Path
) -> None:
    fragment = (templates / "team-greedy.j2").read_text().replace("agent: greedy", "agent: greedyy")
    (templates / "team-typo.j2").write_text(fragment)
    db = str(tmp_path / "jobs.sqlite")
    args = ["--db", db, "--templates", str(templates), "--team-cyan", "typo", "--new", "T"]
    result = runner.invoke(create_sim_job_app, args)
    assert result.exit_code == 2
    assert "rcll-agent 'greedyy' (set in team-typo.j2)" in result.stderr
    assert "choose one of: clips, greedy, idle, pddl" in result.stderr


def test_a_team_that_never_connects_is_explained_in_the_job_record(
    tmp_path: Path, templates: Path
) -> None:
    """An agent that exits at once (here: a name its image lacks, slipped past the
    create-time check) leaves its team MISSING; the job's record says why."""
    sim = templates / "sim-refbox.yaml.j2"
    text = sim.read_text()
    marker = 'args: ["--host", "refbox", "--port",'
    assert marker in text
    sim.write_text(
        text.replace(marker, 'args: ["--start-timeout", "1", "--host", "refbox", "--port",')
    )
    db = f"sqlite:///{tmp_path / 'jobs.sqlite'}"
    store = open_store(db)
    try:
        job = create_sim_job(store, TemplateRenderer(templates), "T", "greedy", "idle", seed=5)
        entries = [
            TemplateParameter(
                p.template,
                {**p.vars, "agent": "greedyy"} if p.vars.get("agent") == "greedy" else p.vars,
                p.sufficient_containers,
            )
            for p in job.params.template_parameters
        ]
        params = JobParams(job.params.parameter_vars, job.params.parameter_doc_yaml, entries)
        assert store.update_params(job.name, params)
    finally:
        store.close()
    app = typer.Typer()
    app.command()(run_sim_jobs)
    ran = runner.invoke(app, ["--db", db, "--templates", str(templates), "--no-progress"])
    assert ran.exit_code == 0, ran.output
    info = runner.invoke(results_cli.print_job_info_app, [job.name, "--db", db, "--no-params"])
    assert info.exit_code == 0, info.output
    line = next(x for x in info.output.splitlines() if x.strip().startswith("CYAN agent"))
    assert "MISSING" in line and "agent-cyan/agent terminated with code 2" in line
    assert "greedyy" in line, "the agent's last log lines"


# ---- create-sim-job with a tournament that does not exist ----------------------------
def test_create_sim_job_asks_for_new_for_an_unknown_tournament(tmp_path: Path) -> None:
    db = str(tmp_path / "jobs.sqlite")
    first = runner.invoke(create_sim_job_app, ["--db", db, "--team-cyan", "greedy", "--new", "Cup"])
    assert first.exit_code == 0, first.output
    typo = runner.invoke(create_sim_job_app, ["--db", db, "--team-cyan", "greedy", "Cpu"])
    assert typo.exit_code == 2
    assert "no tournament 'Cpu' (tournaments: Cup); pass --new to start it" in typo.stderr
    more = runner.invoke(create_sim_job_app, ["--db", db, "--team-cyan", "idle", "Cup"])
    assert more.exit_code == 0 and more.stdout.strip() == "Cup:000002:idle"


# ---- cancelled jobs, nothing to requeue ---------------------------------------------------
def test_a_cancelled_job_can_be_requeued_and_nothing_to_do_exits_0(tmp_path: Path) -> None:
    db = str(tmp_path / "jobs.sqlite")
    store = open_store(db)
    try:
        created = create_tournament(
            store, TemplateRenderer(default_templates_dir()), "Cup", ["greedy", "idle"], 1, seed=1
        )
        store.cancel(tournament="Cup")
    finally:
        store.close()
    nothing = runner.invoke(results_cli.requeue_jobs_app, ["-t", "Cup", "--failed", "--db", db])
    assert nothing.exit_code == 0, nothing.output
    assert "nothing to requeue" in nothing.output
    named = runner.invoke(results_cli.requeue_jobs_app, ["-t", "Cup", created[0].name, "--db", db])
    assert named.exit_code == 0, named.output
    assert f"requeued {created[0].name} (was cancelled" in named.output
    rest = runner.invoke(results_cli.requeue_jobs_app, ["-t", "Cup", "--cancelled", "--db", db])
    assert rest.exit_code == 0 and f"requeued {created[1].name}" in rest.output
    cancel_nothing = runner.invoke(results_cli.cancel_jobs_app, ["-t", "Cup", "--db", db])
    assert cancel_nothing.exit_code == 0


def test_a_tournament_with_no_games_ranks_nobody(tmp_path: Path) -> None:
    db = str(tmp_path / "jobs.sqlite")
    store = open_store(db)
    try:
        create_tournament(
            store, TemplateRenderer(default_templates_dir()), "Cup", ["greedy", "idle"], 1, seed=1
        )
    finally:
        store.close()
    result = runner.invoke(results_cli.print_results_app, ["-t", "Cup", "--db", db])
    assert result.exit_code == 0, result.output
    rows = [line.split() for line in result.output.splitlines() if line.split()[:1] == ["-"]]
    assert [row[1] for row in rows] == ["greedy", "idle"], result.output
    doc = json.loads(
        runner.invoke(
            results_cli.print_results_app, ["-t", "Cup", "--db", db, "--format", "json"]
        ).stdout
    )
    assert [line["rank"] for line in doc["standings"]] == [None, None]


def test_the_summary_of_a_run_with_no_games_has_no_rate() -> None:
    aborted = RunSummary(wall_seconds=2.0, interrupted=True)
    assert "games/h" not in summary_text(aborted)
    assert "interrupted" in summary_text(aborted)


# ---- the MongoDB error message --------------------------------------------------------
def test_the_unreachable_mongodb_message_closes_its_parentheses() -> None:
    with pytest.raises(StoreError) as caught:
        MongoJobStore.from_url("mongodb://127.0.0.1:9/sim", server_selection_timeout_ms=200)
    message = str(caught.value)
    assert message.count("(") == message.count(")"), message
    assert "Connection refused" in message and "Topology" not in message


# ---- template errors point at the mistake ---------------------------------------------
@pytest.mark.parametrize(
    ("fragment", "where", "words"),
    [
        ("{% set num_robots = 3 %}\n{% set x = 1\n\n\n{% set y = 2 %}\n", 2, "'{% set x = 1'"),
        ("{% set num_robots = 3 %}\n{% set k = 'a' %\n\n{% set b = 1 %}\n", 2, "is not closed"),
        ("{% set num_robots = 3 %}\n{% set k = 'a' | nofilter %}\n\n", 2, "nofilter"),
    ],
    ids=["unclosed-tag", "half-closed-tag", "unknown-filter"],
)
def test_a_jinja_syntax_error_names_the_line_of_the_mistake(
    tmp_path: Path, templates: Path, fragment: str, where: int, words: str
) -> None:
    (templates / "team-bad.j2").write_text(fragment)
    args = ["--db", str(tmp_path / "j.sqlite"), "--templates", str(templates)]
    result = runner.invoke(create_sim_job_app, [*args, "--team-cyan", "bad", "--new", "T"])
    assert result.exit_code == 2
    assert f"team-bad.j2:{where}: template syntax error" in result.stderr
    assert words in result.stderr


# ---- commands that wait for a refbox say so ---------------------------------------------
@pytest.mark.parametrize(
    "command",
    [
        ["rcll-agent", "idle", "--team", "A", "--color", "CYAN"],
        ["sim-ctrl", "watch"],
    ],
    ids=["rcll-agent", "watch"],
)
def test_waiting_for_a_refbox_is_announced(command: list[str]) -> None:
    import socket

    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    result = script(*command, "--port", str(port), "--connect-timeout", "0.3", timeout=30)
    assert result.returncode == 1
    assert f"waiting for a refbox at 127.0.0.1:{port} (up to 0.3 s" in result.stderr
    assert "cannot reach the refbox" in result.stderr


# ---- the README's commands work when pasted -----------------------------------------------
def test_the_readme_shows_no_placeholder_brackets_in_commands() -> None:
    readme = (Path(__file__).parent.parent / "README.md").read_text()
    blocks = readme.split("```")[1::2]
    commands = [line for block in blocks for line in block.splitlines() if "bin/" in line]
    assert commands
    for line in commands:
        code = line.split("#")[0]
        assert "[" not in code, f"a placeholder in a command to paste: {line}"


# ---- JSON output -------------------------------------------------------------------------
def test_json_output_of_create_play_and_run(tmp_path: Path) -> None:
    from sim_ctrl.cli.create import create_tournament_app
    from sim_ctrl.cli.run import run_sim_jobs_app

    db = f"sqlite:///{tmp_path / 'jobs.sqlite'}"
    made = runner.invoke(
        create_tournament_app,
        ["-t", "Cup", "--seed", "1", "--db", db, "--format", "json", "greedy", "idle"],
    )
    assert made.exit_code == 0, made.output
    doc = json.loads(made.stdout)
    assert doc["tournament"] == "Cup" and len(doc["jobs"]) == 2 and not doc["dry_run"]
    one = runner.invoke(
        create_sim_job_app,
        ["--team-cyan", "idle", "-t", "Cup", "--db", db, "--format", "json", "--dry-run"],
    )
    assert one.exit_code == 0, one.output
    assert json.loads(one.stdout)["jobs"][0]["name"] == "Cup:000003:idle"
    runner.invoke(results_cli.cancel_jobs_app, ["-t", "Cup", "--db", db])
    ran = runner.invoke(run_sim_jobs_app, ["--db", db, "--format", "json", "--no-progress"])
    assert ran.exit_code == 0, ran.output
    summary = json.loads(ran.stdout)
    assert summary["completed"] == 0 and summary["games_per_hour"] is None
    played = runner.invoke(sim_ctrl_app, ["play", *SHORT, "--format", "json"])
    assert played.exit_code == 0, played.output
    game = json.loads(played.stdout)
    assert game["teams"] == ["greedy", "idle"] and set(game["agents"]) == {"CYAN", "MAGENTA"}
