"""The sim-ctrl command line, through typer's CliRunner (STYLE rule 7)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from sim_ctrl.cli.main import app
from sim_ctrl.sim.report import validate_report

runner = CliRunner()


def test_play_prints_score_and_summary_and_writes_a_valid_report(tmp_path: Path) -> None:
    report_path = tmp_path / "game.json"
    result = runner.invoke(
        app,
        [
            "play",
            "--seed",
            "7",
            "--cyan",
            "greedy",
            "--magenta",
            "idle",
            "--report",
            str(report_path),
        ],
    )
    assert result.exit_code == 0, result.output
    first = result.output.splitlines()[0]
    assert first.startswith("seed 7: greedy (CYAN) ")
    assert "idle (MAGENTA)" in first
    assert "CYAN: agent greedy [OK]" in result.output
    report = json.loads(report_path.read_text())
    validate_report(report)
    assert report["seed"] == 7
    assert report["teams"] == ["greedy", "idle"]
    assert report["total-points"][0] > 0 and report["total-points"][1] == 0
    assert f"{report['total-points'][0]} : 0" in first
    assert report["start-time"] is not None and report["end-time"] is not None


def test_play_report_to_stdout_is_one_json_document() -> None:
    result = runner.invoke(app, ["play", "--seed", "2", "--magenta", "none", "--report", "-"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    validate_report(report)
    assert report["teams"] == ["greedy", ""]
    assert "MAGENTA" not in report["agents"]


def test_rule_overrides_are_recorded_in_the_report() -> None:
    result = runner.invoke(
        app, ["play", "--seed", "1", "--rule", "prepare_loss_probability=0", "--report", "-"]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["rules"]["prepare_loss_probability"] == 0
    assert not [e for e in report["events"] if e["type"] == "prepare_lost"]


def test_unknown_agent_is_a_clear_usage_error() -> None:
    result = runner.invoke(app, ["play", "--cyan", "nosuch"])
    assert result.exit_code == 2
    assert "unknown agent 'nosuch'" in result.output
    assert "greedy" in result.output


def test_unknown_rule_is_a_clear_usage_error() -> None:
    result = runner.invoke(app, ["play", "--rule", "no_such_rule=1"])
    assert result.exit_code == 2
    assert "no_such_rule" in result.output
    result = runner.invoke(app, ["play", "--rule", "justaword"])
    assert result.exit_code == 2
    assert "KEY=VALUE" in result.output


def test_help_lists_play_and_its_options() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "play" in result.output
    result = runner.invoke(app, ["play", "--help"])
    assert result.exit_code == 0
    for option in ("--seed", "--cyan", "--magenta", "--report", "--rule", "--robots"):
        assert option in result.output
