"""run-game, the per-game controller of the sim pod (seed §13.1): waits for the
agents, starts the game, prints the report; exit codes scripts can trust."""

from __future__ import annotations

import json

from refbox_helpers import CYAN, MAGENTA, SHORT_GAME, free_port, running_refbox
from typer.testing import CliRunner

from sim_ctrl.cli.main import app
from sim_ctrl.sim.report import validate_report

runner = CliRunner()


def run_game(port: int, *extra: str) -> tuple[int, str, str]:
    result = runner.invoke(app, ["run-game", "--host", "127.0.0.1", "--port", str(port), *extra])
    return result.exit_code, result.stdout, result.stderr


def test_starts_the_game_when_both_agents_are_there_and_prints_the_report() -> None:
    with running_refbox(start="manual", rules=SHORT_GAME) as box:
        box.agent("greedy", CYAN)
        box.agent("idle", MAGENTA)
        code, out, err = run_game(box.port, "--start-timeout", "10")
        served = box.join()
    assert code == 0, err
    report = json.loads(out.strip().splitlines()[-1])
    validate_report(report)
    assert report == served
    assert {team: agent["status"] for team, agent in report["agents"].items()} == {
        "CYAN": "OK",
        "MAGENTA": "OK",
    }


def test_starts_without_a_missing_team_and_the_report_says_so() -> None:
    with running_refbox(start="manual", rules=SHORT_GAME) as box:
        box.agent("greedy", CYAN)
        code, out, err = run_game(box.port, "--start-timeout", "1")
        box.join()
    assert code == 0, err
    assert "starting without B (MAGENTA)" in err
    report = json.loads(out.strip().splitlines()[-1])
    assert report["agents"]["MAGENTA"]["status"] == "MISSING"


def test_no_agent_at_all_is_an_infrastructure_failure() -> None:
    with running_refbox(start="manual", rules=SHORT_GAME) as box:
        code, out, err = run_game(box.port, "--start-timeout", "0.5")
    assert code == 2
    assert "no agent connected" in err
    assert out == ""


def test_an_unreachable_refbox_exits_1() -> None:
    code, _out, err = run_game(free_port(), "--connect-timeout", "0.3")
    assert code == 1
    assert "cannot reach the refbox" in err
