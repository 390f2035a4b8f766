"""run-game, the per-game controller of the sim pod (sim_ctrl/templates/README.md): waits for the
agents, starts the game, prints the report; exit codes scripts can trust."""

from __future__ import annotations

import json
import socket
import threading
import time

import pytest
from refbox_helpers import (
    CONTROL_KEY,
    CYAN,
    MAGENTA,
    SHORT_GAME,
    free_port,
    running_refbox,
    wait_until,
)
from typer.testing import CliRunner

from sim_ctrl.cli.main import app
from sim_ctrl.protocol.client import Connection
from sim_ctrl.protocol.vocabulary import Team
from sim_ctrl.sim.report import validate_report

runner = CliRunner()


def run_game(port: int, *extra: str, env: dict[str, str] | None = None) -> tuple[int, str, str]:
    env = {"RCLL_REFBOX_CONTROL_KEY": CONTROL_KEY} if env is None else env
    result = runner.invoke(
        app, ["run-game", "--host", "127.0.0.1", "--port", str(port), *extra], env=env
    )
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
        # The 1 s start timeout is for magenta only, however slowly cyan's thread starts.
        wait_until(lambda: any(c.team is Team.CYAN for c in box.server.clients), what="cyan")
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


# ---- the controller key ----------------------------------------------------------------
def test_the_controller_key_comes_from_the_environment_as_the_template_sets_it() -> None:
    # sim-refbox.yaml.j2 gives run-game RCLL_REFBOX_CONTROL_KEY from the Secret.
    with running_refbox(start="manual", rules=SHORT_GAME, control_key="k" * 32) as box:
        box.agent("greedy", CYAN)
        box.agent("idle", MAGENTA)
        code, out, err = run_game(
            box.port, "--start-timeout", "10", env={"RCLL_REFBOX_CONTROL_KEY": "k" * 32}
        )
        served = box.join()
    assert code == 0, err
    assert json.loads(out.strip().splitlines()[-1]) == served


def test_without_the_controller_key_run_game_cannot_start_the_game() -> None:
    # What a team's agent posing as a controller gets: refused, no game.
    with running_refbox(start="manual", rules=SHORT_GAME, control_key="k" * 32) as box:
        box.agent("greedy", CYAN)
        code, out, err = run_game(
            box.port, "--start-timeout", "0.5", env={"RCLL_REFBOX_CONTROL_KEY": ""}
        )
        assert box.running  # still waiting for its controller
    assert code == 1
    assert "wrong controller key" in err
    assert out == ""


# ---- the game timeout ------------------------------------------------------------------
def test_the_game_timeout_is_enforced_while_the_refbox_is_silent() -> None:
    # run-game hears nothing until game_over and must give up at --game-timeout,
    # not wait for it. The game runs in realtime (900 game s in 3 wall s): a
    # lockstep game of sleeping agents can end before run-game has even started.
    with running_refbox(start="manual", time_mode="realtime", time_scale=300.0) as box:
        box.agent("greedy", CYAN)
        box.agent("idle", MAGENTA)
        started = time.monotonic()
        code, out, err = run_game(box.port, "--start-timeout", "10", "--game-timeout", "0.3")
        elapsed = time.monotonic() - started
        assert box.running  # the game was still on
        box.join()  # and plays to its end without its controller
    assert code == 1
    assert "the game did not end within 0.3 s" in err
    assert out == ""
    assert elapsed < 5.0  # 0.3 s and the agents' start; the game (still on above) takes longer


def test_receive_with_a_timeout_raises_and_keeps_a_partial_message() -> None:
    with socket.create_server(("127.0.0.1", 0)) as server:
        port = server.getsockname()[1]
        accepted: list[socket.socket] = []
        thread = threading.Thread(target=lambda: accepted.append(server.accept()[0]))
        thread.start()
        connection = Connection("127.0.0.1", port, 5.0)
        thread.join(5.0)
        (peer,) = accepted
        try:
            started = time.monotonic()
            with pytest.raises(TimeoutError):
                connection.receive(timeout=0.2)
            assert 0.15 < time.monotonic() - started < 2.0
            peer.sendall(b'{"method": "a", "par')
            with pytest.raises(TimeoutError):
                connection.receive(timeout=0.2)
            with pytest.raises(TimeoutError):
                connection.receive(timeout=0)
            peer.sendall(b'ams": {}}\n{"method": "b", "params": {}}\n')
            assert connection.receive(timeout=1.0) == {"method": "a", "params": {}}
            assert connection.receive(timeout=0) == {"method": "b", "params": {}}
            peer.sendall(b'{"method": "c", "params": {}}\n')
            assert connection.receive() == {"method": "c", "params": {}}
            peer.close()
            assert connection.receive(timeout=1.0) is None
        finally:
            peer.close()
            connection.close()
