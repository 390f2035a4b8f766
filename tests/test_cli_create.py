"""create-sim-job, create-tournament and update-jobs through typer's CliRunner.

Issue: "bad inputs (unknown team, template syntax error, undefined variable,
bad DB URL) → clear error, non-zero exit, nothing stored".
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from sim_ctrl.cli.create import create_sim_job_app, create_tournament_app, update_jobs_app
from sim_ctrl.config import default_templates_dir
from sim_ctrl.store.base import open_store

runner = CliRunner()


@pytest.fixture
def db(tmp_path: Path) -> str:
    return str(tmp_path / "jobs.sqlite")


@pytest.fixture
def templates(tmp_path: Path) -> Path:
    folder = tmp_path / "templates"
    shutil.copytree(default_templates_dir(), folder)
    return folder


@pytest.fixture(autouse=True)
def no_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SIM_CTRL_DB", raising=False)
    monkeypatch.delenv("SIM_CTRL_TEMPLATES", raising=False)


def job_names(db: str) -> list[str]:
    store = open_store(db)
    try:
        return [job.name for job in store.list_jobs()]
    finally:
        store.close()


# ---- create-sim-job ---------------------------------------------------------------------
def test_create_sim_job_prints_the_job_name(db: str) -> None:
    args = ["--db", db, "--team-cyan", "greedy", "--team-magenta", "pddl", "--seed", "3"]
    result = runner.invoke(create_sim_job_app, [*args, "--new", "TestGame"])
    assert result.exit_code == 0, result.output
    assert result.stdout.splitlines() == ["TestGame:000001:greedy-vs-pddl"]
    assert job_names(db) == ["TestGame:000001:greedy-vs-pddl"]
    single = runner.invoke(create_sim_job_app, ["--db", db, "--team-cyan", "idle", "TestGame"])
    assert single.exit_code == 0, single.output
    assert single.stdout.strip() == "TestGame:000002:idle"


def test_create_sim_job_debug_dry_run_prints_the_parameter_document(db: str) -> None:
    args = ["--db", db, "--team-cyan", "greedy", "--team-magenta", "idle"]
    result = runner.invoke(create_sim_job_app, [*args, "--debug", "--dry-run", "--new", "TestGame"])
    assert result.exit_code == 0, result.output
    *document, name = result.stdout.splitlines()
    assert name == "TestGame:000001:greedy-vs-idle"
    meta, body = yaml.safe_load_all("\n".join(document))
    assert meta == {"metadata": {"name": "TestGame"}}
    assert [p["template"] for p in body["parameters"]] == ["sim-refbox", "agent-pod", "agent-pod"]
    assert "nothing stored" in result.stderr
    assert job_names(db) == []


def test_template_given_as_a_path_in_the_templates_folder(db: str, templates: Path) -> None:
    """A path is fine when its folder is the templates folder in use; the job
    stores the file name, which run-sim-jobs finds in its --templates."""
    (templates / "team-extra.j2").write_text("{% set num_robots = 1 %}\n")
    args = ["--db", db, "--templates", str(templates), "--team-cyan", "extra"]
    result = runner.invoke(
        create_sim_job_app, [*args, "--template", str(templates / "game.yaml.j2"), "--new", "T"]
    )
    assert result.exit_code == 0, result.output
    assert job_names(db) == ["T:000001:extra"]
    store = open_store(db)
    try:
        job = store.get("T:000001:extra")
    finally:
        store.close()
    assert job is not None and job.template == "game.yaml.j2"
    shipped = default_templates_dir() / "game.yaml.j2"
    default = runner.invoke(
        create_sim_job_app, ["--db", db, "--team-cyan", "greedy", "--template", str(shipped), "T"]
    )
    assert default.exit_code == 0, default.output
    assert job_names(db) == ["T:000001:extra", "T:000002:greedy"]


@pytest.mark.parametrize("app", [create_sim_job_app, create_tournament_app])
@pytest.mark.parametrize("with_templates", [False, True], ids=["default-folder", "other-folder"])
def test_a_template_path_outside_the_templates_folder_is_refused(
    tmp_path: Path, templates: Path, app: object, with_templates: bool
) -> None:
    """The job would store only the file name, and run-sim-jobs renders from its
    own templates folder: refuse it up front, exit 2, store (and create) nothing."""
    db = str(tmp_path / "store" / "jobs.sqlite")
    elsewhere = tmp_path / "mine" / "game.yaml.j2"
    elsewhere.parent.mkdir()
    shutil.copy(templates / "game.yaml.j2", elsewhere)
    args = ["--db", db, "--template", str(elsewhere)]
    args += ["--templates", str(templates)] if with_templates else []
    if app is create_sim_job_app:
        args += ["--team-cyan", "greedy", "--new", "T"]
    else:
        args += ["--name", "T", "greedy", "idle"]
    result = runner.invoke(app, args)  # type: ignore[arg-type]
    assert result.exit_code == 2, result.output
    folder = templates if with_templates else default_templates_dir()
    command = "create-sim-job" if app is create_sim_job_app else "create-tournament"
    assert result.stderr.startswith(
        f"{command}: --template {elsewhere} is not in the templates folder {folder}"
    )
    assert (
        f"put game.yaml.j2 in the templates folder or pass --templates {elsewhere.parent}"
        in result.stderr
    )
    assert "Traceback" not in result.output
    assert not (tmp_path / "store").exists()


def test_a_missing_template_file_is_a_clear_error(db: str, templates: Path) -> None:
    args = ["--db", db, "--templates", str(templates), "--team-cyan", "greedy"]
    result = runner.invoke(
        create_sim_job_app, [*args, "--template", str(templates / "nope.yaml.j2"), "--new", "T"]
    )
    assert result.exit_code == 2
    assert "no such file" in result.output
    assert job_names(db) == []


@pytest.mark.parametrize(
    ("team", "fragment", "message"),
    [
        ("Carologistics", None, "unknown team 'Carologistics'"),
        ("broken", "{% set num_robots = 3 %}\n{% if %}\n", r"team-broken.j2:2: template syntax"),
        (
            "undef",
            "{% set num_robots = 3 %}\n{% macro pods(team_name, team_color) %}\n"
            "{{ missing_var }}\n{% endmacro %}\n",
            "undefined variable: 'missing_var'",
        ),
    ],
    ids=["unknown-team", "syntax-error", "undefined-variable"],
)
def test_bad_input_exits_2_and_stores_nothing(
    db: str, templates: Path, team: str, fragment: str | None, message: str
) -> None:
    if fragment is not None:
        (templates / f"team-{team}.j2").write_text(fragment)
    args = ["--db", db, "--templates", str(templates), "--team-cyan", team, "--new", "T"]
    result = runner.invoke(create_sim_job_app, args)
    assert result.exit_code == 2
    assert result.stderr.startswith("create-sim-job: ")
    assert message in result.stderr
    assert "Traceback" not in result.output
    assert job_names(db) == []


def test_a_bad_db_url_is_a_clear_error(tmp_path: Path) -> None:
    result = runner.invoke(
        create_sim_job_app, ["--db", "ftp://x", "--team-cyan", "greedy", "--new", "T"]
    )
    assert result.exit_code == 2
    assert "create-sim-job: unsupported store URL 'ftp://x'" in result.stderr
    result = runner.invoke(
        create_tournament_app, ["--db", "ftp://x", "--name", "T", "greedy", "idle"]
    )
    assert result.exit_code == 2
    assert result.stderr.startswith("create-tournament: unsupported store URL")
    assert list(tmp_path.iterdir()) == []


def test_an_unusable_store_exits_1(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = runner.invoke(
        create_sim_job_app,
        ["--db", str(blocker / "jobs.sqlite"), "--team-cyan", "greedy", "--new", "T"],
    )
    assert result.exit_code == 1
    assert result.stderr.startswith("create-sim-job: ")


def test_db_from_the_environment(db: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SIM_CTRL_DB", db)
    result = runner.invoke(create_sim_job_app, ["--team-cyan", "greedy", "--new", "T"])
    assert result.exit_code == 0, result.output
    assert job_names(db) == ["T:000001:greedy"]


# ---- create-tournament ----------------------------------------------------------------------
def test_create_tournament_prints_count_range_and_estimate(db: str) -> None:
    args = ["--db", db, "--name", "Cup", "--iterations", "3", "--seed", "1"]
    result = runner.invoke(
        create_tournament_app,
        [*args, "--time-per-game", "20", "--num-concurrent-games", "2", "greedy", "pddl"],
    )
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0] == (
        "created 6 jobs in tournament Cup: Cup:000001:greedy-vs-pddl … Cup:000006:pddl-vs-greedy"
    )
    assert lines[1].startswith("estimated duration: 1 h 0 min (6 games of 20 min, 2 at a time)")
    assert len(job_names(db)) == 6


def test_create_tournament_twice_is_refused(db: str) -> None:
    args = ["--db", db, "--name", "Cup", "greedy", "idle"]
    assert runner.invoke(create_tournament_app, args).exit_code == 0
    again = runner.invoke(create_tournament_app, args)
    assert again.exit_code == 2
    assert again.stderr.startswith("create-tournament: tournament 'Cup' exists already")
    assert len(job_names(db)) == 2


def test_create_tournament_debug_dry_run(db: str) -> None:
    result = runner.invoke(
        create_tournament_app,
        ["--db", db, "--name", "Cup", "--debug", "--dry-run", "greedy", "idle", "pddl"],
    )
    assert result.exit_code == 0, result.output
    headers = [line for line in result.stdout.splitlines() if line.startswith("# Cup:")]
    assert len(headers) == 6
    assert "would create 6 jobs" in result.stdout
    assert job_names(db) == []


def test_create_tournament_unknown_team(db: str) -> None:
    result = runner.invoke(create_tournament_app, ["--db", db, "--name", "Cup", "greedy", "x"])
    assert result.exit_code == 2
    assert "known teams: clips, greedy, idle, pddl, pddl1" in result.stderr
    assert job_names(db) == []


def test_create_tournament_needs_two_teams(db: str) -> None:
    result = runner.invoke(create_tournament_app, ["--db", db, "--name", "Cup", "greedy"])
    assert result.exit_code == 2
    assert "at least two teams" in result.stderr


# ---- update-jobs --------------------------------------------------------------------------
def test_update_jobs_shows_and_stores_the_diff(db: str, templates: Path) -> None:
    created = runner.invoke(
        create_tournament_app,
        ["--db", db, "--templates", str(templates), "--name", "Cup", "greedy", "idle"],
    )
    assert created.exit_code == 0, created.output
    unchanged = runner.invoke(update_jobs_app, ["--db", db, "--templates", str(templates), "Cup"])
    assert unchanged.exit_code == 0, unchanged.output
    assert unchanged.stdout.strip() == "no pending job of Cup changed"

    fragment = templates / "team-idle.j2"
    fragment.write_text(fragment.read_text().replace('"key-idle"', '"changed"'))
    args = ["--db", db, "--templates", str(templates), "--tournament", "Cup"]
    preview = runner.invoke(update_jobs_app, [*args, "--dry-run"])
    assert preview.exit_code == 0, preview.output
    assert '+      crypto_key: "changed"' in preview.stdout.splitlines()
    assert preview.stdout.splitlines()[-1] == "would update 2 pending job(s) of Cup"
    done = runner.invoke(update_jobs_app, args)
    assert done.exit_code == 0, done.output
    assert done.stdout.splitlines()[-1] == "updated 2 pending job(s) of Cup"
    again = runner.invoke(update_jobs_app, args)
    assert again.stdout.strip() == "no pending job of Cup changed"


def test_update_jobs_errors(db: str) -> None:
    missing = runner.invoke(update_jobs_app, ["--db", db])
    assert missing.exit_code == 2
    unknown = runner.invoke(update_jobs_app, ["--db", db, "Nope"])
    assert unknown.exit_code == 2
    assert unknown.stderr.startswith("update-jobs: no tournament 'Nope'")


def test_help_texts() -> None:
    for app, words in [
        (create_sim_job_app, ["--team-cyan", "--team-magenta", "--dry-run", "--debug"]),
        (create_tournament_app, ["--iterations", "--shuffle", "--time-per-game"]),
        (update_jobs_app, ["--tournament", "--dry-run"]),
    ]:
        result = runner.invoke(app, ["--help"])
        assert result.exit_code == 0
        for word in words:
            assert word in result.stdout
