"""The refbox server over real sockets: every method, team isolation,
misbehaving clients, lost prepares, determinism, the controller and realtime.

Each test runs one `RefboxServer` in a background thread (see
`refbox_helpers`) on 127.0.0.1 with short timeouts and, where a test needs
only a little of a game, a short production phase. Clients are
`LineClient`s (real sockets, a reader thread, optional auto-sync) or the
SDK's `run_agent`. As in kaggle-environments, misbehaving clients are
defined here and every game must still end with a valid report that records
the team's status (STYLE: agent faults are game state).
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from typing import Any

import pytest
import typer
from refbox_helpers import (
    CONTROLLER,
    CYAN,
    MAGENTA,
    SHORT_GAME,
    WAIT,
    RefboxThread,
    running_refbox,
    wait_until,
)
from typer.testing import CliRunner, Result

from sim_ctrl.agents import make_agent
from sim_ctrl.cli import refbox as refbox_cli
from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.vocabulary import AgentStatus, Team
from sim_ctrl.refbox import client as refbox_client
from sim_ctrl.refbox.settings import RefboxSettings
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.report import validate_report

DRIVE_IN = 'drive_into_field{team="CYAN", wait=0.0}'


def finish(box: RefboxThread, timeout: float = WAIT) -> dict[str, Any]:
    """Wait for the game to end; check and return the report."""
    report = box.join(timeout)
    validate_report(report)
    return report


def status(report: dict[str, Any], team: str) -> str:
    return str(report["agents"][team]["status"])


def error_code(response: dict[str, Any]) -> int | None:
    error = response.get("error")
    return error["code"] if isinstance(error, dict) else None


def events(report: dict[str, Any], kind: str) -> list[dict[str, Any]]:
    return [event for event in report["events"] if event["type"] == kind]


# ---- hello -----------------------------------------------------------------------
def test_hello_describes_the_team_the_field_and_the_time_mode() -> None:
    with running_refbox(team_magenta="", rules=SHORT_GAME, step_timeout=0.7) as box:
        client = box.client()
        hello = client.hello(**CYAN)
        assert hello["protocol_version"] == msg.PROTOCOL_VERSION
        assert (hello["team"], hello["color"], hello["role"]) == ("A", "CYAN", "central")
        assert hello["robots"] == ["C-R1", "C-R2", "C-R3"]
        assert hello["machines"] == ["C-BS", "C-DS", "C-RS1", "C-RS2", "C-CS1", "C-CS2"]
        nodes = {node["name"] for node in hello["navgraph"]["nodes"]}
        assert {"C-BS-I", "M-DS-O", "C-ins-in"} <= nodes
        assert hello["navgraph"]["edges"]
        assert hello["time_mode"] == "lockstep"
        assert hello["step_timeout"] == 0.7
        assert hello["seed"] == 3
        assert hello["config"]["production_time"] == 60.0
        client.start_autosync()
        report = finish(box)
    assert status(report, "CYAN") == "OK"


def test_requests_before_hello_and_a_second_hello_are_refused() -> None:
    with running_refbox(team_magenta="", rules=SHORT_GAME) as box:
        client = box.client()
        before = client.call("search_path", {"from": "C-BS-I", "to": "C-DS-I"})
        assert error_code(before) == msg.INVALID_REQUEST
        assert "hello" in before["error"]["message"]
        client.hello(**CYAN)
        again = client.call("hello", CYAN)
        assert error_code(again) == msg.INVALID_REQUEST
        assert "already" in again["error"]["message"]
        # The connection is still the team's.
        assert client.result("search_path", {"from": "C-BS-I", "to": "C-DS-I"})["path"]
        client.start_autosync()
        report = finish(box)
    assert status(report, "CYAN") == "OK"


def test_protocol_errors_get_json_rpc_codes_and_the_connection_stays_open() -> None:
    with running_refbox(team_magenta="", rules=SHORT_GAME) as box:
        client = box.client(CYAN)
        client.send_raw(b"\x00\xff garbage \xfe\n")
        parse = client.wait_for(lambda m: error_code(m) == msg.PARSE_ERROR)
        assert parse["id"] is None
        client.send({"id": 5, "params": {}})
        no_method = client.response(5)
        assert error_code(no_method) == msg.INVALID_REQUEST
        assert "method" in no_method["error"]["message"]
        client.send_raw(b'{"jsonrpc": "1.0", "method": "sync", "id": 6}\n')
        assert error_code(client.response(6)) == msg.INVALID_REQUEST
        client.send_raw(b"[1, 2, 3]\n")
        client.wait_for(lambda m: error_code(m) == msg.INVALID_REQUEST and m["id"] is None)
        unknown = client.call("teleport", {"robot": "C-R1"})
        assert error_code(unknown) == msg.METHOD_NOT_FOUND
        assert "teleport" in unknown["error"]["message"]
        # A response from the client is ignored, not answered.
        client.send({"id": "x", "result": {}})
        result = client.result("get_pairwise_costs", {"nodes": ["C-BS-I", "C-DS-I"]})
        assert len(result["costs"]) == 2
        assert not [m for m in client.messages if m.get("id") == "x"]
        client.start_autosync()
        report = finish(box)
    assert status(report, "CYAN") == "OK"


# ---- the game-changing requests --------------------------------------------------
def test_prepare_exec_and_cancel_are_applied_after_the_step_and_answered_then() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        cyan.next_step()
        prepare_id = cyan.request(
            "prepare_machine", {"machine": "C-BS", "side": "OUTPUT", "color": "BASE_RED"}
        )
        execute_id = cyan.request("exec_skill", {"robot": "C-R1", "skill": DRIVE_IN})
        time.sleep(0.3)  # well inside the step timeout: the game waits for our sync
        assert not [m for m in cyan.messages if m.get("id") in (prepare_id, execute_id)]
        cyan.sync()
        prepare, execute = cyan.response(prepare_id), cyan.response(execute_id)
        assert prepare["result"] == {"sent": True}
        assert execute["result"]["robot"] == "C-R1"
        skill_id = execute["result"]["id"]
        # Answered at the end of that step, before the next one.
        wait_until(lambda: len(cyan.steps()) >= 2, what="the second step")
        steps = [i for i, m in enumerate(cyan.messages) if m.get("method") == "step"]
        assert steps[0] < cyan.messages.index(prepare) < steps[1]
        assert steps[0] < cyan.messages.index(execute) < steps[1]
        cyan.wait_for(
            lambda m: (
                m.get("method") == "machine_info"
                and any(
                    x["name"] == "C-BS" and x["state"] != "IDLE" for x in m["params"]["machines"]
                )
            )
        )
        cyan.wait_for(
            lambda m: (
                m.get("method") == "skill_status"
                and m["params"]["id"] == skill_id
                and m["params"]["status"] == "RUNNING"
            )
        )
        (cancel,) = cyan.play_step(("cancel_skill", {"robot": "C-R1"}))
        assert cancel["result"] == {"robot": "C-R1", "cancelled": True}
        cancelled = cyan.wait_for(
            lambda m: (
                m.get("method") == "skill_status"
                and m["params"]["id"] == skill_id
                and m["params"]["status"] == "FAILED"
            )
        )
        assert cancelled["params"]["message"] == "cancelled"
        (again,) = cyan.play_step(("cancel_skill", {"robot": "C-R1"}))
        assert again["result"] == {"robot": "C-R1", "cancelled": False}
        cyan.start_autosync()
        report = finish(box)
    prepares = events(report, "prepare")
    assert prepares[0]["machine"] == "C-BS"
    assert prepares[0]["outcome"] == "accepted"
    assert prepares[0]["t"] == 0.0
    assert report["agents"]["CYAN"]["skipped_steps"] == 0


def test_a_beacon_reaches_teammates_and_robot_clients_see_only_their_robot() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        robot = box.client(CYAN, autosync=True, role="robot", robot="C-R2")
        central = box.client(CYAN)
        other = box.client(MAGENTA, autosync=True)
        (beacon,) = central.play_step(
            ("send_beacon", {"robot": "C-R1", "pose": {"x": 1.5, "y": 2.0}})
        )
        assert beacon["result"] == {}
        heard = robot.wait_for(lambda m: m.get("method") == "beacon")["params"]
        assert heard["robot"] == "C-R1"
        assert heard["team_color"] == "CYAN"
        assert heard["pose"] == {"x": 1.5, "y": 2.0}
        (execute,) = central.play_step(("exec_skill", {"robot": "C-R1", "skill": DRIVE_IN}))
        assert "result" in execute
        # The game waits at central's next step while the robot client asks: with every
        # client on autosync, a lockstep game could end before its request arrives.
        central.next_step()
        own_id = robot.request("exec_skill", {"robot": "C-R2", "skill": DRIVE_IN})
        forbidden = robot.call("exec_skill", {"robot": "C-R1", "skill": DRIVE_IN})
        assert error_code(forbidden) == msg.FORBIDDEN  # answered at once: own_id is in
        assert "C-R2" in forbidden["error"]["message"]
        central.start_autosync()
        own = robot.response(own_id)
        assert own["result"]["robot"] == "C-R2", own
        robot.wait_for(lambda m: m.get("method") == "skill_status")
        central.wait_for(
            lambda m: m.get("method") == "skill_status" and m["params"]["robot"] == "C-R2"
        )
        report = finish(box)
    assert {s["robot"] for s in robot.notifications("skill_status")} == {"C-R2"}
    assert {s["robot"] for s in central.notifications("skill_status")} == {"C-R1", "C-R2"}
    assert robot.notifications("robot_info")  # team news still reaches a robot client
    assert central.notifications("beacon")
    assert other.notifications("beacon") == []
    assert status(report, "CYAN") == "OK"


# ---- the read-only requests -------------------------------------------------------
def test_search_path_costs_and_sync_are_answered_at_once_within_the_step() -> None:
    with running_refbox(rules=SHORT_GAME, step_timeout=10.0) as box:
        cyan = box.client()
        hello = cyan.hello(**CYAN)
        box.client(MAGENTA, autosync=True)
        now = cyan.next_step()
        # Answered well inside the step timeout, before this client synced.
        quick = 3.0
        path = cyan.call("search_path", {"from": "C-BS-O", "to": "C-DS-I"}, quick)["result"]
        assert path["path"][0] == "C-BS-O" and path["path"][-1] == "C-DS-I"
        assert path["cost"] > 0
        node = next(n for n in hello["navgraph"]["nodes"] if n["name"].startswith("WP-"))
        pose = {"x": node["x"] + 0.05, "y": node["y"] - 0.05}
        from_pose = cyan.call("search_path", {"from": pose, "to": "C-DS-I"}, quick)["result"]
        assert from_pose["path"][-1] == "C-DS-I"
        nodes = ["C-BS-O", "C-DS-I", "C-CS1-I"]
        costs = cyan.call("get_pairwise_costs", {"nodes": nodes}, quick)["result"]["costs"]
        assert len(costs) == len(nodes) * (len(nodes) - 1)
        pair = next(c for c in costs if (c["from"], c["to"]) == ("C-BS-O", "C-DS-I"))
        assert pair["cost"] == pytest.approx(path["cost"], abs=0.002)
        synced = cyan.call("sync", {}, quick)["result"]
        assert synced == {"game_time": now}
        later = cyan.next_step()
        assert later >= now
        cyan.start_autosync()
        report = finish(box)
    assert report["agents"]["CYAN"]["skipped_steps"] == 0


def test_sync_until_lets_the_game_run_without_the_client_until_then() -> None:
    step_timeout = 2.0
    with running_refbox(rules=SHORT_GAME, step_timeout=step_timeout) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        cyan.next_step()
        started = time.monotonic()
        cyan.sync(until=30.0)
        reached = cyan.wait_for(
            lambda m: m.get("method") == "step" and m["params"]["game_time"] >= 30.0
        )
        elapsed = time.monotonic() - started
        # 30 game seconds hold 30+ steps: waiting for this client would take 60 s
        # (the bound leaves room for a loaded machine).
        assert elapsed < 20.0, elapsed
        # From `until` on, the client is waited for again.
        index = cyan.messages.index(reached)
        count = len(cyan.steps())
        time.sleep(0.3)
        assert len(cyan.steps()) == count, "the game moved on without the client's sync"
        cyan.sync()
        cyan.wait_for(lambda m: m.get("method") == "step", start=index + 1)
        cyan.start_autosync()
        report = finish(box)
    assert report["agents"]["CYAN"]["skipped_steps"] == 0
    assert report["agents"]["MAGENTA"]["skipped_steps"] == 0


BAD_PARAMS = [
    ("prepare_machine", {"machine": "C-XX"}, "machine"),
    ("prepare_machine", {"machine": "C-DS", "gate": -1}, "gate"),
    ("prepare_machine", {"machine": "C-BS", "side": "UP", "color": "BASE_RED"}, "side"),
    ("prepare_machine", {"machine": "C-RS1", "ring_color": "PINK"}, "ring_color"),
    ("prepare_machine", {"machine": "C-CS1", "operation": "PAINT"}, "operation"),
    ("exec_skill", {"robot": "C-R9", "skill": DRIVE_IN}, "robot"),
    ("exec_skill", {"robot": "C-R1", "skill": 42}, "skill"),
    ("exec_skill", {"robot": "C-R1", "skill": 'fly{to="moon"}'}, "fly"),
    ("exec_skill", {"robot": "C-R1", "skill": "ppgoto{place=}"}, "place"),
    ("cancel_skill", {}, "robot"),
    ("send_beacon", {"robot": "C-R1", "pose": {"x": "left"}}, "pose"),
    ("search_path", {"from": 3, "to": "C-BS-I"}, "from"),
    ("search_path", {"from": "C-BS-I", "to": ["C-DS-I"]}, "to"),
    ("search_path", {"from": "C-BS-I", "to": "NOWHERE"}, "NOWHERE"),
    ("get_pairwise_costs", {"nodes": "C-BS-I"}, "nodes"),
    ("get_pairwise_costs", {"nodes": ["C-BS-I", "NOWHERE"]}, "NOWHERE"),
    ("sync", {"until": "later"}, "until"),
    ("exec_skill", ["C-R1", DRIVE_IN], "params"),
]


def test_bad_params_are_refused_with_a_message_naming_the_param() -> None:
    with running_refbox(team_magenta="", rules=SHORT_GAME) as box:
        cyan = box.client(CYAN)
        responses = cyan.play_step(*((method, params) for method, params, _ in BAD_PARAMS))
        cyan.start_autosync()
        report = finish(box)
    for (method, params, named), response in zip(BAD_PARAMS, responses, strict=True):
        assert error_code(response) == msg.INVALID_PARAMS, (method, params, response)
        assert named in response["error"]["message"], (method, params, response)
    assert report["agents"]["CYAN"]["errors"] >= len(BAD_PARAMS) - 1  # sync is the server's
    assert not events(report, "prepare")
    assert not events(report, "skill")


# ---- isolation -------------------------------------------------------------------
def test_a_team_cannot_command_the_other_teams_machines_or_robots() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        responses = cyan.play_step(
            ("prepare_machine", {"machine": "M-BS", "side": "OUTPUT", "color": "BASE_RED"}),
            ("exec_skill", {"robot": "M-R1", "skill": DRIVE_IN}),
            ("cancel_skill", {"robot": "M-R2"}),
            ("send_beacon", {"robot": "M-R3"}),
        )
        cyan.start_autosync()
        report = finish(box)
    assert [error_code(r) for r in responses] == [msg.FORBIDDEN] * 4
    assert "M-BS" in responses[0]["error"]["message"]
    assert "M-R1" in responses[1]["error"]["message"]
    assert not events(report, "prepare")
    assert not events(report, "skill")
    refused = events(report, "request_error")
    assert {e["code"] for e in refused} == {msg.FORBIDDEN}
    assert {e["team"] for e in refused} == {"CYAN"}


def test_a_team_hears_only_its_own_machines_robots_and_skills() -> None:
    with running_refbox(rules={"production_time": 150.0}) as box:
        cyan = box.client(CYAN, autosync=True)
        box.agent("greedy", MAGENTA)
        report = finish(box)
    # Magenta's greedy agent did move robots and machines meanwhile.
    assert any(e["robot"].startswith("M-") for e in events(report, "skill"))
    assert any(e["machine"].startswith("M-") for e in events(report, "machine_state"))
    machine_infos = cyan.notifications("machine_info")
    robot_infos = cyan.notifications("robot_info")
    assert machine_infos and robot_infos
    for info in machine_infos:
        assert info["team_color"] == "CYAN"
        assert all(m["name"].startswith("C-") for m in info["machines"]), info
    for info in robot_infos:
        assert info["team_color"] == "CYAN"
        assert all(r["name"].startswith("C-") for r in info["robots"]), info
    assert all(s["robot"].startswith("C-") for s in cyan.notifications("skill_status"))
    assert cyan.notifications("beacon") == []
    assert status(report, "MAGENTA") == "OK"


def test_a_wrong_key_is_refused_and_the_connection_closed() -> None:
    with running_refbox(rules=SHORT_GAME, start_timeout=0.3) as box:
        sock = box.raw_socket()
        sock.sendall(b'{"method": "hello", "params": ' + json.dumps({**CYAN, "key": "kb"}).encode())
        sock.sendall(b', "id": 1}\n')
        received = b""
        deadline = time.monotonic() + WAIT
        while time.monotonic() < deadline:
            chunk = sock.recv(65536)
            if not chunk:
                break
            received += chunk
        else:
            pytest.fail("the refbox kept the connection open after a wrong key")
        (line,) = received.splitlines()
        refusal = json.loads(line)
        assert refusal["id"] == 1
        assert refusal["error"]["code"] == msg.FORBIDDEN
        assert "crypto key" in refusal["error"]["message"]
        report = finish(box)
    assert status(report, "CYAN") == status(report, "MAGENTA") == "MISSING"


@pytest.mark.parametrize(
    "hello",
    [{**CYAN, "team": "Z"}, {**CYAN, "team": "B", "key": "kb"}],
    ids=["unknown-team", "other-colours-team"],
)
def test_a_wrong_team_name_for_the_colour_is_refused(hello: dict[str, str]) -> None:
    with running_refbox(rules=SHORT_GAME, start_timeout=0.5) as box:
        client = box.client()
        refusal = client.call("hello", hello)
        assert error_code(refusal) == msg.FORBIDDEN
        assert "'A'" in refusal["error"]["message"]
        assert client.wait_closed()
        report = finish(box)
    assert status(report, "CYAN") == "MISSING"


def test_auto_start_waits_for_a_central_client_or_every_robot() -> None:
    with running_refbox(rules=SHORT_GAME, start_timeout=WAIT) as box:
        magenta = box.client(MAGENTA, autosync=True)
        robots = [
            box.client(CYAN, autosync=True, role="robot", robot=name) for name in ("C-R1", "C-R2")
        ]
        time.sleep(0.4)
        assert magenta.steps() == [] and robots[0].steps() == []
        robots.append(box.client(CYAN, autosync=True, role="robot", robot="C-R3"))
        magenta.next_step()
        report = finish(box)
    assert status(report, "CYAN") == "OK"
    assert report["agents"]["CYAN"]["clients"] == 3


# ---- misbehaving clients ------------------------------------------------------------
def test_garbage_bytes_do_not_stop_the_game() -> None:
    # The game waits at its first step for cyan's sync while the garbage goes in: a
    # lockstep game runs as fast as its clients answer, so a test thread that races
    # it (a loaded machine can stall it for a second) may see the game end first.
    with running_refbox(rules=SHORT_GAME, step_timeout=WAIT) as box:
        cyan = box.client(CYAN)
        box.agent("greedy", MAGENTA)
        held_at = cyan.next_step()
        for garbage in (b"\x00\x01\x02\n", b"\xff" * 300 + b"\n", b"}{][\n", b"\r\n\r\n", b"42\n"):
            cyan.send_raw(garbage)
        wait_until(lambda: len(cyan.errors()) >= 4, what="four error responses")
        assert cyan.result("sync")["game_time"] == held_at
        cyan.start_autosync()
        report = finish(box)
    codes = [e["code"] for e in cyan.errors()]
    assert codes == [msg.PARSE_ERROR] * 3 + [msg.INVALID_REQUEST]
    assert status(report, "CYAN") == status(report, "MAGENTA") == "OK"


def test_a_one_mib_line_is_refused_and_the_lines_after_it_work() -> None:
    # The game waits at cyan's step meanwhile (as in the garbage test).
    with running_refbox(rules=SHORT_GAME, step_timeout=WAIT) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        cyan.next_step()
        huge = {"method": "search_path", "params": {"from": "x" * (1 << 20), "to": "C-DS-I"}}
        cyan.send_raw(json.dumps(huge).encode() + b"\n")
        assert cyan.result("search_path", {"from": "C-BS-I", "to": "C-DS-I"})["path"]
        cyan.start_autosync()
        report = finish(box)
    (refusal,) = cyan.errors()
    assert refusal["code"] == msg.INVALID_REQUEST
    assert "65536 bytes" in refusal["message"]
    assert status(report, "CYAN") == "OK"


def test_a_client_that_disconnects_mid_skill_is_recorded_as_disconnected() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        (execute,) = cyan.play_step(("exec_skill", {"robot": "C-R1", "skill": DRIVE_IN}))
        cyan.wait_for(
            lambda m: m.get("method") == "skill_status" and m["params"]["status"] == "RUNNING"
        )
        cyan.close()
        report = finish(box)
    assert "result" in execute
    cyan_record = report["agents"]["CYAN"]
    assert cyan_record["status"] == "DISCONNECTED"
    assert cyan_record["message"].startswith("disconnected at ")
    (gone,) = events(report, "agent_status")
    assert (gone["team"], gone["status"]) == ("CYAN", "DISCONNECTED")
    ended = [
        e for e in events(report, "skill") if e["robot"] == "C-R1" and e["status"] != "RUNNING"
    ]
    assert all(e["t"] > gone["t"] for e in ended), "the skill should still run at the disconnect"
    assert status(report, "MAGENTA") == "OK"


def test_a_client_that_never_syncs_is_skipped_and_does_not_block_the_other_team() -> None:
    # A step timeout far above the autosync client's reply time even on a loaded
    # machine (magenta must never be skipped); 12+ steps would take 12+ s if every
    # one waited for cyan, so the wait budget below still tells.
    step_timeout = 1.0
    rules = {"production_time": 12.0, "overtime": 0.0}
    with running_refbox(rules=rules, step_timeout=step_timeout) as box:
        lazy = box.client(CYAN)  # reads everything, never syncs
        box.client(MAGENTA, autosync=True)
        report = finish(box)
    skipped = report["agents"]["CYAN"]["skipped_steps"]
    # Every step it got counts, except the one after the game ended...
    assert skipped == len(lazy.steps()) - 1
    assert skipped >= 12
    assert report["agents"]["MAGENTA"]["skipped_steps"] == 0
    # ...but only the first max_skipped_steps (3) were waited for: each wait lasts a
    # whole step timeout, and the refbox's own count of them (the wait budget) is
    # all of the game's waiting for cyan, whatever else a loaded machine delays.
    assert report["agents"]["CYAN"]["wait_budget"]["used"] < 4 * step_timeout
    assert_timed_out(report, "CYAN", since=0.0)
    assert status(report, "MAGENTA") == "OK"


def assert_timed_out(report: dict[str, Any], team: str, since: float) -> None:
    """The team is TIMEOUT since game time `since`, with one agent_status event."""
    record = report["agents"][team]
    assert record["status"] == "TIMEOUT"
    assert record["message"].startswith(f"unresponsive since {since:.1f} s"), record
    (event,) = [e for e in events(report, "agent_status") if e["team"] == team]
    assert (event["status"], event["message"]) == ("TIMEOUT", record["message"])
    assert event["t"] >= since


def test_a_hung_agent_in_a_full_length_game_costs_seconds_and_is_a_timeout() -> None:
    step_timeout = 2.0  # the default: the runner's 300 s game timeout must hold
    with running_refbox(step_timeout=step_timeout) as box:
        hung = box.client(CYAN)  # says hello, reads, never syncs
        box.agent("greedy", MAGENTA)
        report = finish(box, timeout=60.0)
        (summary,) = [agent.join() for agent in box.agents]
    assert hung.steps()[-1] >= 900.0  # the whole game was played
    assert box.wall_time < 30.0, box.wall_time
    assert_timed_out(report, "CYAN", since=0.0)
    assert report["agents"]["CYAN"]["skipped_steps"] == len(hung.steps()) - 1 > 900
    assert summary.final_phase == "POST_GAME"
    assert status(report, "MAGENTA") == "OK"
    assert report["agents"]["MAGENTA"]["skipped_steps"] == 0
    cyan_points, magenta_points = report["total-points"]
    assert magenta_points > 0 and cyan_points == 0


def test_an_unresponsive_client_that_sends_again_is_waited_for_again() -> None:
    step_timeout = 2.0  # the default; the pauses below stay well inside it under load
    with running_refbox(step_timeout=step_timeout, max_skipped_steps=1) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        agents = box.server.game.agents  # filled in when the game starts
        wait_until(
            lambda: Team.CYAN in agents and agents[Team.CYAN].status is AgentStatus.TIMEOUT,
            what="cyan to time out",
        )
        # Unresponsive: the game runs on at magenta's pace (waiting for cyan, the
        # six steps would take six step timeouts).
        count = len(cyan.steps())
        wait_until(lambda: len(cyan.steps()) > count + 5, timeout=4 * step_timeout)
        cyan.send({"method": "search_path", "params": {"from": 1, "to": 2}, "id": "back"})
        answer = cyan.response("back")
        # Any message (even a bad one): from its next step on, the game waits for it again.
        cyan.wait_for(lambda m: m.get("method") == "step", start=cyan.messages.index(answer))
        count = len(cyan.steps())
        time.sleep(step_timeout / 3)
        assert len(cyan.steps()) == count, "the game moved on without cyan's sync"
        cyan.start_autosync()
        report = finish(box, timeout=30.0)
    # Back in the game, but it did time out: the report keeps TIMEOUT.
    assert_timed_out(report, "CYAN", since=0.0)
    assert report["agents"]["CYAN"]["skipped_steps"] >= 6
    assert report["agents"]["MAGENTA"]["skipped_steps"] == 0


def test_a_team_can_join_a_lockstep_game_in_which_nobody_is_waited_for(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    with running_refbox(team_magenta="", start="manual") as box:
        engine = box.server.game.engine
        run_instant = engine.run_instant

        def busy_instant() -> bool:
            time.sleep(0.002)  # simulator work that awaits nobody: ~3 s for the game
            return run_instant()

        monkeypatch.setattr(engine, "run_instant", busy_instant)
        controller = box.client()
        controller.hello(**CONTROLLER)
        late = box.client()  # connected before the start, says hello during the game
        controller.result("start_game")
        controller.wait_for(
            lambda m: m.get("method") == "game_state" and m["params"]["game_time"] >= 5.0
        )
        hello_at = len(late.messages)
        late.hello(**CYAN)
        joined = late.wait_for(lambda m: m.get("method") == "game_state", start=hello_at)
        assert joined["params"]["phase"] == "PRODUCTION"
        late.start_autosync()
        report = finish(box)
    assert status(report, "CYAN") == "OK"


def test_connections_without_a_team_are_forgotten_when_they_close() -> None:
    with running_refbox(rules=SHORT_GAME, start="manual") as box:
        controller = box.client()
        controller.hello(**CONTROLLER)
        refused = box.client()
        assert error_code(refused.call("hello", {**CYAN, "key": "kb"})) == msg.FORBIDDEN
        silent = box.raw_socket()
        cyan = box.client(CYAN, autosync=True)
        gone = box.client(MAGENTA, autosync=True)
        assert refused.wait_closed()
        wait_until(lambda: len(box.server.clients) == 4, what="four connections")
        silent.close()
        controller.close()
        gone.close()
        # Closed team clients are forgotten too; the report still counts them.
        wait_until(lambda: len(box.server.clients) == 1, what="only the open team client")
        assert {c.team for c in box.server.clients} == {Team.CYAN}
        starter = box.client()
        starter.hello(**CONTROLLER)
        starter.result("start_game")
        cyan.next_step()
        report = finish(box)
    assert report["agents"]["CYAN"]["clients"] == report["agents"]["MAGENTA"]["clients"] == 1
    assert status(report, "CYAN") == "OK"
    assert status(report, "MAGENTA") == "MISSING"


def test_a_connection_that_sends_nothing_does_not_hold_up_the_game() -> None:
    # One team, which never connects: the game starts at the start timeout (a second
    # team would have to say hello within it, which a loaded machine may delay).
    start_timeout = 0.5
    with running_refbox(team_magenta="", rules=SHORT_GAME, start_timeout=start_timeout) as box:
        silent = box.raw_socket()
        report = finish(box)
        silent.settimeout(WAIT)
        assert silent.recv(1) == b"", "the refbox should close idle connections at the end"
    assert start_timeout <= box.wall_time < start_timeout + 5.0
    assert status(report, "CYAN") == "MISSING"
    assert report["agents"]["CYAN"]["message"] == "no agent connected before the start"


def test_a_flood_of_requests_is_rate_limited() -> None:
    # 50 tokens and 50 more a second: 500 requests at once are limited unless the
    # refbox takes 9 s over them. The game waits at cyan's step meanwhile (racing a
    # lockstep game, a stalled test thread may see it end before the answers came).
    limits = {"rate_burst": 50.0, "rate_limit": 50.0}
    with running_refbox(rules=SHORT_GAME, step_timeout=WAIT, **limits) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        cyan.next_step()
        flood = b"".join(
            json.dumps(
                {"method": "search_path", "params": {"from": "C-BS-I", "to": "C-DS-I"}, "id": i}
            ).encode()
            + b"\n"
            for i in range(500)
        )
        cyan.send_raw(flood)
        wait_until(
            lambda: sum(1 for m in cyan.messages if isinstance(m.get("id"), int)) == 500,
            what="an answer to every request",
        )
        answers = [m for m in cyan.messages if isinstance(m.get("id"), int)]
        limited = [m for m in answers if error_code(m) == msg.RATE_LIMITED]
        assert limited and len(limited) < 500
        assert "rate limit" in limited[0]["error"]["message"]
        time.sleep(0.05)  # at least two tokens refill
        assert cyan.result("search_path", {"from": "C-BS-I", "to": "C-DS-I"})["path"]
        cyan.start_autosync()  # its syncs are free (next test): the game runs on
        report = finish(box)
    assert status(report, "CYAN") == "OK"
    assert report["agents"]["CYAN"]["skipped_steps"] == 0


def test_the_sync_a_step_waits_for_is_not_rate_limited_but_any_other_sync_is() -> None:
    # Three tokens, none refilled in the game's wall time: the hello and two requests
    # spend them. Charged, the syncs would be refused and every step skipped.
    limits = {"rate_burst": 3.0, "rate_limit": 1 / 600}
    with running_refbox(rules=SHORT_GAME, step_timeout=WAIT, **limits) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        held_at = cyan.next_step()
        for _ in range(2):
            assert cyan.result("search_path", {"from": "C-BS-I", "to": "C-DS-I"})["path"]
        assert error_code(cyan.call("get_pairwise_costs", {"nodes": ["C-BS-I"]})) == (
            msg.RATE_LIMITED
        )
        # The first sync answers the step; the second, in the same write, finds
        # nothing waiting for it and pays like any request: there is no token left.
        cyan.send_raw(
            json.dumps({"method": "sync", "id": "s1"}).encode()
            + b"\n"
            + json.dumps({"method": "sync", "id": "s2"}).encode()
            + b"\n"
        )
        assert cyan.response("s1")["result"]["game_time"] == held_at
        assert error_code(cyan.response("s2")) == msg.RATE_LIMITED
        cyan.start_autosync()
        report = finish(box)
    assert status(report, "CYAN") == "OK"
    assert report["agents"]["CYAN"]["skipped_steps"] == 0
    # Two refusals, and a third when start_autosync's sync came after the reader's.
    assert set(report["agents"]["CYAN"]["rejected"]["by_code"]) == {str(msg.RATE_LIMITED)}
    assert len(cyan.steps()) > 50  # every one of them synced for free


def test_a_client_that_never_reads_is_dropped_and_the_game_ends(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    # 1 MiB instead of 16 MiB: the same rule, reached with less CPU.
    monkeypatch.setattr(refbox_client, "MAX_WRITE_BUFFER", 1 << 20)
    caplog.set_level(logging.WARNING, logger="sim_ctrl.refbox")
    with running_refbox(rules=SHORT_GAME, step_timeout=1.0) as box:
        magenta = box.client(MAGENTA, autosync=True)
        deaf = box.raw_socket()  # neither reads nor syncs: each step waits for it until dropped
        deaf.sendall(json.dumps({"method": "hello", "params": CYAN, "id": 0}).encode() + b"\n")
        magenta.next_step()  # the game runs: dropping the client now is a disconnect
        # Each answer is ~450 kB: together far more than the kernel and the refbox buffer.
        all_nodes = box.server.game.navgraph.nodes
        request = {"method": "get_pairwise_costs", "params": {"nodes": list(all_nodes)}}
        flood = b"".join(json.dumps({**request, "id": i}).encode() + b"\n" for i in range(60))
        deaf.settimeout(WAIT)
        deaf.sendall(flood)
        report = finish(box, timeout=2 * WAIT)
        # The refbox closed its end for good: what the kernel held arrives, then EOF.
        deaf.settimeout(5.0)
        with contextlib.suppress(ConnectionResetError):
            while deaf.recv(1 << 20):
                pass
    assert status(report, "CYAN") == "DISCONNECTED"
    assert status(report, "MAGENTA") == "OK"
    assert "does not read its messages; dropping it" in caplog.text


def test_a_client_that_says_hello_and_then_nothing_is_skipped_each_step() -> None:
    # As above: magenta's autosync replies well within 1 s even under load, and
    # waiting for cyan at each of the 12+ steps would take 12+ s.
    step_timeout = 1.0
    rules = {"production_time": 12.0, "overtime": 0.0}
    with running_refbox(rules=rules, step_timeout=step_timeout) as box:
        mute = box.raw_socket()  # neither reads nor syncs
        mute.sendall(json.dumps({"method": "hello", "params": CYAN, "id": 0}).encode() + b"\n")
        box.client(MAGENTA, autosync=True)
        report = finish(box)
    skipped = report["agents"]["CYAN"]["skipped_steps"]
    assert skipped >= 12
    assert report["agents"]["CYAN"]["wait_budget"]["used"] < 4 * step_timeout  # 3 waits
    assert_timed_out(report, "CYAN", since=0.0)
    assert report["agents"]["MAGENTA"]["skipped_steps"] == 0


# ---- lost prepares, determinism ------------------------------------------------------
def test_lost_prepares_are_resent_until_the_machine_takes_them() -> None:
    with running_refbox(rules={"prepare_loss_probability": 0.5}) as box:
        box.agent("greedy", CYAN)
        box.agent("greedy", MAGENTA)
        report = finish(box, timeout=3 * WAIT)
        summaries = [agent.join() for agent in box.agents]
    assert all(summary.final_phase == "POST_GAME" for summary in summaries)
    lost = events(report, "prepare_lost")
    accepted = [e for e in events(report, "prepare") if e["outcome"] == "accepted"]
    assert lost and accepted
    recovered = {
        e["machine"]
        for e in lost
        if any(a["machine"] == e["machine"] and a["t"] >= e["t"] for a in accepted)
    }
    assert recovered, "no machine was prepared after a lost prepare"
    assert max(report["total-points"]) > 0
    assert status(report, "CYAN") == status(report, "MAGENTA") == "OK"


def _greedy_over_tcp(seed: int, rules: dict[str, Any]) -> dict[str, Any]:
    with running_refbox(seed=seed, rules=rules) as box:
        box.agent("greedy", CYAN)
        box.agent("greedy", MAGENTA)
        report = finish(box, timeout=3 * WAIT)
        for agent in box.agents:
            agent.join()
    return report


def test_lockstep_over_tcp_is_deterministic_and_equals_the_in_process_game() -> None:
    seed = 3
    # The in-process game plays with the default rules, lost prepares included.
    rules = {"prepare_loss_probability": RulesConfig().prepare_loss_probability}
    first = _greedy_over_tcp(seed, rules)
    second = _greedy_over_tcp(seed, rules)
    local = Game(
        seed,
        TeamSetup("A", make_agent("greedy"), agent_name="A"),
        TeamSetup("B", make_agent("greedy"), agent_name="B"),
    ).play()
    assert first["events"] == second["events"]
    assert first["total-points"] == second["total-points"]
    assert first["events"] == local["events"]
    assert first["total-points"] == local["total-points"]
    assert first["deliveries"] == local["deliveries"]
    assert max(first["total-points"]) > 0


# ---- controller -------------------------------------------------------------------------
def test_a_controller_sees_who_is_missing_starts_the_game_and_gets_the_report() -> None:
    with running_refbox(rules=SHORT_GAME, start="manual", start_timeout=0.2) as box:
        controller = box.client()
        first = controller.hello(**CONTROLLER)
        assert first["phase"] == "PRE_GAME"
        assert first["connected"] == []
        assert first["missing"] == ["A (CYAN)", "B (MAGENTA)"]
        assert first["teams"] == {"CYAN": "A", "MAGENTA": "B"}
        assert first["port"] == box.port
        cyan = box.client(CYAN, autosync=True)
        box.client(MAGENTA, autosync=True, role="robot", robot="M-R1")
        now = controller.result("status")
        assert now["connected"] == ["CYAN:central", "MAGENTA:robot:M-R1"]
        assert now["missing"] == ["B (MAGENTA)"]
        # Manual start ignores the start timeout; requests need a running game.
        time.sleep(0.5)
        assert cyan.steps() == []
        early = cyan.call("prepare_machine", {"machine": "C-BS", "side": "INPUT"})
        assert error_code(early) == msg.NOT_RUNNING
        assert error_code(controller.call("exec_skill", {})) == msg.METHOD_NOT_FOUND
        assert controller.result("start_game") == {"starting": True}
        cyan.next_step()
        over = controller.wait_for(lambda m: m.get("method") == "game_over")
        report = finish(box)
    assert over["params"]["report"] == json.loads(json.dumps(report))
    assert status(report, "CYAN") == status(report, "MAGENTA") == "OK"


# ---- realtime -----------------------------------------------------------------------------
def test_realtime_game_time_follows_the_wall_clock_times_the_scale() -> None:
    # Game time is scale x the wall seconds since the start (the server's loop clock,
    # time.monotonic, as LineClient's arrival times). A message arrives late by any
    # delay a loaded machine adds, never early: so no message may be ahead of the
    # wall clock, and the least delayed message of each half of the game shows
    # whether the clock keeps pace (a delay of every message in a half, 0.75 s of
    # wall time, would be a stall, not jitter).
    scale, length = 20.0, 30.0
    rules = {"production_time": length, "overtime": 0.0}
    with running_refbox(time_mode="realtime", time_scale=scale, rules=rules) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA)
        report = finish(box)
    started = box.server._t0
    states = cyan.timed("game_state")
    running = [(at, s["game_time"]) for at, s in states if s["phase"] == "PRODUCTION"]
    assert running[0][1] == 0.0
    assert running[-1][1] >= length - 2.0
    late = [(at - started) * scale - game_time for at, game_time in running]
    assert min(late) >= -1e-6, "a message was ahead of the wall clock"
    half = len(late) // 2
    assert min(late[:half]) < scale * 0.5 and min(late[half:]) < scale * 0.5, late
    ended = next(at for at, s in states if s["phase"] == "POST_GAME")
    assert ended - started >= length / scale  # never early
    assert report["rules"]["extra"]["refbox"] == {"time_mode": "realtime", "time_scale": scale}
    # Never a step waited for: nobody synced and nothing was skipped.
    assert report["agents"]["CYAN"]["skipped_steps"] == 0


# ---- the command ----------------------------------------------------------------------------
def _refbox_cli(*args: str) -> Result:
    app = typer.Typer()
    app.command()(refbox_cli.refbox)
    return CliRunner().invoke(app, list(args), env={"COLUMNS": "200"})


def test_rcll_refbox_help_lists_every_setting() -> None:
    result = _refbox_cli("--help")
    assert result.exit_code == 0, result.output
    for name in RefboxSettings.field_names():
        flag = "--rule" if name == "rules" else "--" + name.replace("_", "-")
        assert flag in result.output, flag


def test_rcll_refbox_flags_reach_the_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[RefboxSettings] = []

    class NoGame:
        control_key_drawn = False

        def __init__(self, settings: RefboxSettings):
            seen.append(settings)

        async def run(self) -> dict[str, Any]:
            return {}

    monkeypatch.setattr(refbox_cli, "RefboxServer", NoGame)
    flags = {
        "--control-key": "ck",
        "--rate-limit": "10.5",
        "--rate-burst": "20",
        "--max-line-bytes": "1024",
        "--max-skipped-steps": "5",
    }
    result = _refbox_cli("--team-cyan", "A", *(x for pair in flags.items() for x in pair))
    assert result.exit_code == 0, result.output
    (settings,) = seen
    assert (settings.control_key, settings.rate_limit, settings.rate_burst) == ("ck", 10.5, 20.0)
    assert (settings.max_line_bytes, settings.max_skipped_steps) == (1024, 5)
    refused = _refbox_cli("--team-cyan", "A", "--max-skipped-steps", "0")
    assert refused.exit_code == 2
    assert "max_skipped_steps must be at least 1" in refused.output


def test_a_sync_says_its_sleep_again_or_anew_and_a_bad_one_is_still_refused() -> None:
    # The refbox parses a sync's not_news and news_machines once while they stay
    # the same; a change takes effect, a bad value is refused whatever came before.
    with running_refbox(rules=SHORT_GAME) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        cyan.next_step()
        inbox = next(c for c in box.server.clients if c.team is Team.CYAN).inbox
        said = {"sleep_until": 1.0, "not_news": ["results"], "news_machines": ["C-RS1"]}
        for _ in range(2):
            assert "result" in cyan.call("sync", said)
            assert inbox.not_news == {"results"} and inbox.news_machines == {"C-RS1"}
        answer = cyan.call("sync", {**said, "not_news": ["results", "sleepy"]})
        assert answer["error"]["code"] == msg.INVALID_PARAMS
        answer = cyan.call("sync", {**said, "news_machines": ["M-RS1"]})
        assert answer["error"]["code"] == msg.INVALID_PARAMS
        assert inbox.not_news == {"results"} and inbox.news_machines == {"C-RS1"}
        assert "result" in cyan.call("sync", {**said, "not_news": ["robot_info"]})
        assert inbox.not_news == {"robot_info"} and inbox.news_machines == {"C-RS1"}
        assert "result" in cyan.call("sync", {"sleep_until": 1.0})
        assert inbox.not_news == frozenset() and inbox.news_machines is None
        cyan.start_autosync()
        box.join(WAIT)


@pytest.mark.parametrize("where", ["first instant", "after a sync"])
def test_a_failure_in_the_lockstep_loop_ends_the_refbox_run_with_it(
    where: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The game runs on from callbacks (a sync read, a timer): what one raises
    # still ends RefboxServer.run with it, as a bug in the game's task always did.
    with running_refbox(rules=SHORT_GAME) as box:
        engine = box.server.game.engine
        calls = {"n": 0}
        run_instant = engine.run_instant

        def failing() -> bool:
            calls["n"] += 1
            if where == "first instant" or calls["n"] > 3:
                raise RuntimeError("simulated bug")
            return run_instant()

        monkeypatch.setattr(engine, "run_instant", failing)
        box.client(CYAN, autosync=True)
        box.client(MAGENTA, autosync=True)
        with pytest.raises(RuntimeError, match="simulated bug"):
            box.join(WAIT)
