"""Game integrity over real TCP: nothing one team sends can end the game,
reach into the other team's machines, read the other team's state or take the
controller role (issue: game integrity, items 1, 2, 3, 7, 8).

Each test plays a whole (short) game against an in-process refbox
(`refbox_helpers`) or the console scripts, with a reference agent for the
other team, and checks the report at the end. The adversary is a
`LineClient` scripted in the test, as kaggle-environments defines its
misbehaving agents next to the tests.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import resource
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from refbox_helpers import (
    CYAN,
    HOST,
    MAGENTA,
    SHORT_GAME,
    WAIT,
    AgentThread,
    LineClient,
    RefboxThread,
    free_port,
    running_refbox,
    wait_until,
)

from sim_ctrl.agents import make_agent
from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.agent import Agent
from sim_ctrl.protocol.vocabulary import Team
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.report import validate_report

BIN = Path(sys.executable).parent
DRIVE_IN = 'drive_into_field{team="CYAN", wait=0.0}'


def finish(box: RefboxThread, timeout: float = WAIT) -> dict[str, Any]:
    report = box.join(timeout)
    validate_report(report)
    return report


def code_of(message: dict[str, Any]) -> int | None:
    error = message.get("error")
    return error["code"] if isinstance(error, dict) else None


def run_skill(client: LineClient, robot: str, skill: str) -> dict[str, Any]:
    """Execute a skill, the game running until it ends; return its final status.

    The request goes in while the game waits at the client's step, so it is
    applied at that step however long the test thread took to send it; the game
    waits again at the step after the skill's end (`LineClient.run_until`)."""
    start = len(client.messages)
    request_id = client.request("exec_skill", {"robot": robot, "skill": skill})
    skill_id: list[int] = []

    def ended(message: dict[str, Any]) -> bool:
        if message.get("id") == request_id and "method" not in message:
            if "error" in message:
                return True
            skill_id.append(message["result"]["id"])
            return False
        params = message.get("params") or {}
        return bool(
            skill_id
            and message.get("method") == "skill_status"
            and params.get("robot") == robot
            and params.get("id") == skill_id[0]
            and params.get("status") in ("FINAL", "FAILED")
        )

    end = client.run_until(ended, start)
    assert "error" not in end, end
    params: dict[str, Any] = end["params"]
    return params


# ---- item 1: one line voids a game --------------------------------------------------
POISON_LINES: list[tuple[bytes, int]] = [
    # (line, expected error code); every answer has id null
    (b'{"method": "sync", "id": ' + b"[" * 970 + b"]" * 970 + b"}", msg.INVALID_REQUEST),
    (b'{"method": "sync", "params": {"until": ' + b"9" * 5000 + b"}}", msg.PARSE_ERROR),
    (b"[" * 30000, msg.PARSE_ERROR),
    (b'{"method": "sync", "id": NaN}', msg.INVALID_REQUEST),
    (b'{"method": "sync", "id": Infinity}', msg.INVALID_REQUEST),
    (b'{"method": "sync", "id": {"a": 1}}', msg.INVALID_REQUEST),
    (b'{"method": "sync", "id": 1e300}', msg.INVALID_REQUEST),
    (b'{"method": "sync", "id": true}', msg.INVALID_REQUEST),
    (b'{"method": "search_path", "params": ' + b"[" * 40 + b"]" * 40 + b"}", msg.INVALID_REQUEST),
]


def test_an_integer_too_large_for_a_float_is_refused_as_no_number() -> None:
    """JSON allows integers of any size (the wire reads up to 4,300 digits): as a
    pose or a path's start they are INVALID_PARAMS like any other non-number,
    not a referee failure (float() of one overflows)."""
    huge = int("9" * 400)
    assert msg.is_number(10**308) and msg.is_number(-(10**308)) and msg.is_number(2.5)
    assert not msg.is_number(huge) and not msg.is_number(-huge) and not msg.is_number(True)
    game = Game(1, TeamSetup("A", Agent()))
    for method, params in (
        ("send_beacon", {"robot": "C-R1", "pose": {"x": huge, "y": 0}}),
        ("search_path", {"from": {"x": 0, "y": -huge}, "to": "C-BS-I"}),
    ):
        answer = game.referee.handle(Team.CYAN, {"method": method, "params": params, "id": 1})
        assert answer is not None and answer["error"]["code"] == msg.INVALID_PARAMS, answer


def test_no_line_a_team_sends_ends_the_game_or_the_refbox(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # Cyan syncs by hand: the game waits at its step while the lines go in (racing
    # a lockstep game, a stalled test thread could see it end first).
    with running_refbox(rules=SHORT_GAME, step_timeout=WAIT) as box:
        cyan = box.client(CYAN)
        box.agent("greedy", MAGENTA)
        huge = 'drive_into_field{team="CYAN", wait=' + "9" * 400 + "}"
        (overflow,) = cyan.play_step(("exec_skill", {"robot": "C-R1", "skill": huge}))
        assert code_of(overflow) == msg.INVALID_PARAMS
        assert "'wait' must be a number of seconds" in overflow["error"]["message"]
        held_at = cyan.next_step()
        for line, code in POISON_LINES:
            seen = len(cyan.messages)
            cyan.send_raw(line + b"\n")
            answer = cyan.wait_for(lambda m: code_of(m) is not None, start=seen)
            assert (code_of(answer), answer["id"]) == (code, None), (line[:60], answer)
        # A failure inside the referee is that request's error, logged once.
        referee = box.server.game.referee

        def broken(team: Any, params: Any) -> Any:
            raise ZeroDivisionError("a bug")

        referee._search_path = broken  # type: ignore[method-assign]
        caplog.set_level(logging.WARNING)
        for _ in range(3):
            failed = cyan.call("search_path", {"from": "C-BS-I", "to": "C-DS-I"})
            assert code_of(failed) == msg.INTERNAL_ERROR
        # The connection still works, and so does the rest of the game.
        assert cyan.result("get_pairwise_costs", {"nodes": ["C-BS-I", "C-DS-I"]})["costs"]
        assert cyan.steps()[-1] == held_at, "the game went on without cyan's sync"
        cyan.start_autosync()
        report = finish(box)
    tracebacks = [r for r in caplog.records if r.exc_info and "search_path" in r.getMessage()]
    assert len(tracebacks) == 1
    assert report["game-time-end"] >= SHORT_GAME["production_time"]
    assert {t: a["status"] for t, a in report["agents"].items()} == {"CYAN": "OK", "MAGENTA": "OK"}
    rejected = report["agents"]["CYAN"]["rejected"]
    assert rejected["by_code"][str(msg.INTERNAL_ERROR)] == 3
    assert rejected["total"] == 1 + len(POISON_LINES) + 3
    assert "rejected" not in report["agents"]["MAGENTA"]


# ---- items 2 and 3: the other team's machines are off limits, and say nothing -----
OFF_LIMITS = [
    ('get_product_from{place="M-CS2", shelf="MIDDLE"}', True),
    ('get_product_from{place="M-BS", side="output"}', True),
    ('bring_product_to{place="M-RS1", side="input", slide=true}', True),
    ('bring_product_to{place="M-DS", side="input"}', True),
    ('ppgoto{place="M-BS-O"}', False),
    ('ppgoto{place="M-CS1-I"}', False),
    ('ppgoto{place="M-DS-I"}', False),
    ('ppgoto{place="M-ins-in"}', False),
]


def test_the_other_teams_machines_are_off_limits_and_refusals_reveal_nothing() -> None:
    # The game runs only while a skill does (run_skill): between two, it waits for
    # cyan, so a stalled test thread cannot see it end before the last skill.
    with running_refbox(rules=SHORT_GAME, step_timeout=WAIT) as box:
        cyan = box.client(CYAN)
        box.agent("greedy", MAGENTA)
        cyan.next_step()
        assert run_skill(cyan, "C-R1", DRIVE_IN)["status"] == "FINAL"
        refusals = [run_skill(cyan, "C-R1", skill) for skill, _ in OFF_LIMITS]
        # Its own machines still work: a base from its own base station side.
        own = run_skill(cyan, "C-R1", 'ppgoto{place="C-BS-O"}')
        cyan.start_autosync()
        report = finish(box)
    assert own["status"] == "FINAL"
    for (skill, _), refusal in zip(OFF_LIMITS, refusals, strict=True):
        assert refusal["status"] == "FAILED", skill
        assert "other team" in refusal["message"], refusal
    penalties = [p for p in report["points"] if p["reason"].startswith("Obstruction: tried to")]
    assert [p["team"] for p in penalties] == ["CYAN"] * sum(paid for _, paid in OFF_LIMITS)
    assert {p["points"] for p in penalties} == {-20}
    refused = [e for e in report["events"] if e["type"] == "off_limits"]
    assert [e["place"] for e in refused] == [
        "M-CS2",
        "M-BS",
        "M-RS1",
        "M-DS",
        "M-BS-O",
        "M-CS1-I",
        "M-DS-I",
        "M-ins-in",
    ]
    assert {e["team"] for e in refused} == {"CYAN"}
    drives = [e for e in report["events"] if e["type"] == "drive" and e["robot"].startswith("C-")]
    assert not [e for e in drives if e["path"][-1].startswith("M-")]
    # Nothing CYAN heard names a MAGENTA robot or tells the state of a MAGENTA machine.
    heard = json.dumps(cyan.messages)
    for secret in ("M-R1", "M-R2", "M-R3", "is empty", "occupied by M"):
        assert secret not in heard, secret
    assert report["agents"]["MAGENTA"]["status"] == "OK"


# ---- item 7: the controller role needs a key -------------------------------------------
def test_a_refbox_without_a_key_draws_one_and_refuses_a_controller_without_it() -> None:
    with running_refbox(control_key="", rules=SHORT_GAME, start_timeout=WAIT) as box:
        key = box.server.control_key
        assert len(key) == 32 and int(key, 16) >= 0
        for attempt in ({"role": "controller"}, {"role": "controller", "key": ""}):
            intruder = box.client()
            refused = intruder.call("hello", attempt)
            assert code_of(refused) == msg.FORBIDDEN
            assert intruder.wait_closed()
        assert box.running and box.server.game.phase == "PRE_GAME"
        watcher = box.client()
        assert watcher.hello(role="controller", key=key)["phase"] == "PRE_GAME"
        box.agent("greedy", CYAN)
        box.agent("idle", MAGENTA)
        over = watcher.wait_for(lambda m: m.get("method") == "game_over")
        report = finish(box)
    assert over["params"]["report"] == report
    assert {t: a["status"] for t, a in report["agents"].items()} == {"CYAN": "OK", "MAGENTA": "OK"}


def test_rcll_refbox_writes_its_drawn_key_to_a_file_that_run_game_uses(tmp_path: Path) -> None:
    port = str(free_port())
    key_file = tmp_path / "control.key"
    refbox = [BIN / "rcll-refbox", "--team-cyan", "A", "--key-cyan", "ka", "--port", port]
    refbox += ["--start", "manual", "--rule", "production_time=20", "--control-key-file", key_file]
    agent = [BIN / "rcll-agent", "greedy", "--team", "A", "--color", "CYAN", "--key", "ka"]
    agent += ["--port", port, "--connect-timeout", "20"]
    with subprocess.Popen(
        [str(a) for a in refbox], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    ) as box:
        try:
            wait_until(lambda: key_file.exists() and key_file.read_text().strip(), what="the key")
            assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
            key = key_file.read_text().strip()
            with subprocess.Popen(
                [str(a) for a in agent], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
            ) as cyan:
                wrong = _run_game(port, "not-the-key")
                assert wrong.returncode == 1 and "wrong controller key" in wrong.stderr
                played = _run_game(port, key)
                cyan.wait(timeout=WAIT)
            out, err = box.communicate(timeout=WAIT)
        finally:
            box.kill()
    assert played.returncode == 0, played.stderr
    assert box.returncode == 0, err
    assert key not in err  # written to the file, not to the log
    assert json.loads(played.stdout.strip().splitlines()[-1]) == json.loads(out.splitlines()[-1])


def _run_game(port: str, key: str) -> subprocess.CompletedProcess[str]:
    command = [str(BIN / "run-game"), "--port", port, "--start-timeout", "10"]
    env = {**os.environ, "RCLL_REFBOX_CONTROL_KEY": key}
    return subprocess.run(command, capture_output=True, text=True, timeout=30, env=env, check=False)


# ---- item 8: connections before hello ----------------------------------------------------
def test_a_connection_that_never_says_hello_is_closed_after_the_hello_timeout() -> None:
    with running_refbox(rules=SHORT_GAME, hello_timeout=0.3, start_timeout=WAIT) as box:
        silent = LineClient(box.port)
        box.clients.append(silent)
        assert silent.wait_closed()
        (notice,) = silent.errors()
        assert "no hello within 0.3 s" in notice["message"]
        box.agent("greedy", CYAN)
        box.agent("idle", MAGENTA)
        report = finish(box)
    assert {t: a["status"] for t, a in report["agents"].items()} == {"CYAN": "OK", "MAGENTA": "OK"}


def test_failed_hellos_from_one_address_are_throttled_but_the_right_key_gets_in() -> None:
    with running_refbox(
        rules=SHORT_GAME, failed_hellos_per_minute=2, hello_throttle_delay=0.2, start_timeout=WAIT
    ) as box:
        for _ in range(4):
            guess = box.client()
            assert code_of(guess.call("hello", {**MAGENTA, "key": "guess"})) == msg.FORBIDDEN
        assert box.server.hello_throttle.delayed >= 1
        box.agent("greedy", CYAN)
        box.agent("idle", MAGENTA)  # the right key: delayed, not refused
        report = finish(box)
    assert {t: a["status"] for t, a in report["agents"].items()} == {"CYAN": "OK", "MAGENTA": "OK"}


def _limit_files(limit: int) -> None:
    resource.setrlimit(resource.RLIMIT_NOFILE, (limit, limit))


@pytest.mark.parametrize("pending", [16, 1000])
def test_hundreds_of_silent_connections_under_a_low_file_limit_cannot_stop_a_game(
    tmp_path: Path, pending: int
) -> None:
    # 16: the cap closes the oldest silent connection; 1000 (more than the 64
    # descriptors allowed): accept fails with EMFILE until hello timeouts free some.
    port = str(free_port())
    refbox = [BIN / "rcll-refbox", "--team-cyan", "A", "--key-cyan", "ka", "--team-magenta", "B"]
    refbox += ["--key-magenta", "kb", "--port", port, "--control-key", "kc"]
    refbox += ["--rule", "production_time=30", "--start-timeout", "40", "--hello-timeout", "1"]
    refbox += ["--max-pending-connections", str(pending)]
    stderr_file = tmp_path / "refbox.err"
    with (
        stderr_file.open("w") as stderr,
        subprocess.Popen(
            [str(a) for a in refbox],
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
            preexec_fn=lambda: _limit_files(64),
        ) as box,
    ):
        silent: list[socket.socket] = []
        try:
            wait_until(lambda: _listening(int(port)), what="the refbox")
            for _ in range(300):
                sock = socket.socket()
                sock.setblocking(False)
                sock.connect_ex((HOST, int(port)))
                silent.append(sock)
            agents = [
                subprocess.Popen(
                    [
                        str(BIN / "rcll-agent"),
                        name,
                        "--team",
                        team,
                        "--color",
                        color,
                        "--key",
                        key,
                        "--port",
                        port,
                        "--connect-timeout",
                        "30",
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
                for name, team, color, key in (
                    ("greedy", "A", "CYAN", "ka"),
                    ("idle", "B", "MAGENTA", "kb"),
                )
            ]
            out, _ = box.communicate(timeout=60)
            for agent in agents:
                agent.wait(timeout=WAIT)
        finally:
            for sock in silent:
                sock.close()
            box.kill()
    assert box.returncode == 0, stderr_file.read_text()[-2000:]
    report = json.loads(out.strip().splitlines()[-1])
    assert {t: a["status"] for t, a in report["agents"].items()} == {"CYAN": "OK", "MAGENTA": "OK"}
    assert stderr_file.stat().st_size < 64 * 1024


def _listening(port: int) -> bool:
    try:
        with socket.create_connection((HOST, port), timeout=0.2):
            return True
    except OSError:
        time.sleep(0.05)
        return False


# ---- item 4: a team's game does not depend on what the other team does -----------------
class Adversary(Agent):
    """CYAN playing against MAGENTA, not for itself: every step it prepares its own
    machines at random, sends its robots at MAGENTA's machines and sends nonsense."""

    name = "adversary"

    def setup(self, hello: dict[str, Any]) -> None:
        self.robots = hello["robots"]
        self.steps = 0
        self.last = -1.0

    def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        if now < self.last + 1.0:
            return []  # once per game second, to keep the test quick
        self.last = now
        self.steps += 1
        if self.steps == 1:
            skill = 'drive_into_field{team="CYAN"}'
            return [msg.request("exec_skill", {"robot": r, "skill": skill}) for r in self.robots]
        attacks = [
            'get_product_from{place="M-CS1", shelf="LEFT"}',
            'ppgoto{place="M-BS-O"}',
            'bring_product_to{place="M-RS2", side="input", slide=true}',
            'ppgoto{place="M-DS-I"}',
        ]
        robot = self.robots[self.steps % len(self.robots)]
        sides = ("INPUT", "OUTPUT")
        return [
            msg.request(
                "exec_skill", {"robot": robot, "skill": attacks[self.steps % len(attacks)]}
            ),
            msg.request(
                "prepare_machine",
                {"machine": "C-BS", "side": sides[self.steps % 2], "color": "BASE_RED"},
                self.steps,
            ),
            msg.request("prepare_machine", {"machine": "C-CS1", "operation": "RETRIEVE_CAP"}),
            msg.request("send_beacon", {"robot": robot}),
            msg.request("teleport", {"robot": robot}, "x"),
        ]


PRODUCTION = 300.0


def magenta_points_against(cyan: str) -> tuple[list[Any], dict[str, Any]]:
    with running_refbox(rules={"production_time": PRODUCTION}, seed=7, step_timeout=5.0) as box:
        box.agent("greedy", MAGENTA)
        opponent = AgentThread("idle", box.port, CYAN)
        if cyan == "adversary":
            opponent.agent = Adversary()
        elif cyan != "idle":
            opponent.agent = make_agent(cyan)
        box.agents.append(opponent.start())
        report = finish(box, timeout=60.0)
    # Overtime is the one way the other team shapes a game: a tie at the end of
    # production gives both teams 300 s more. Compare the production phase.
    points = [
        p for p in report["points"] if p["team"] == "MAGENTA" and p["game-time"] <= PRODUCTION
    ]
    return points, report


def test_magentas_game_is_the_same_whatever_cyan_does() -> None:
    idle, _ = magenta_points_against("idle")
    greedy, _ = magenta_points_against("greedy")
    adversary, attacked = magenta_points_against("adversary")
    assert sum(p["points"] for p in idle) > 0
    assert greedy == idle
    assert adversary == idle
    cyan_penalties = [p for p in attacked["points"] if p["reason"].startswith("Obstruction")]
    assert len(cyan_penalties) > 10


# ---- item 6: a slow but legal team cannot stretch the game without end -----------------
def test_a_team_that_syncs_slowly_spends_its_wait_budget_and_then_is_not_waited_for() -> None:
    budget = 1.0
    with running_refbox(rules=SHORT_GAME, step_timeout=2.0, wait_budget=budget) as box:
        slow = box.client(CYAN)
        box.agent("greedy", MAGENTA)

        def sync_late() -> None:
            # Each step answered after 0.3 s: under the step timeout, so never skipped.
            with contextlib.suppress(AssertionError, OSError):
                while not slow.closed_by_peer:
                    slow.next_step(timeout=WAIT)
                    time.sleep(0.3)
                    slow.sync()

        syncer = threading.Thread(target=sync_late, daemon=True)
        syncer.start()
        report = finish(box, timeout=30.0)
        syncer.join(WAIT)
    clock = report["agents"]["CYAN"]["wait_budget"]
    assert clock["budget"] == budget
    assert clock["used"] == pytest.approx(budget, abs=0.05)
    assert 0 < clock["spent_at"] < SHORT_GAME["production_time"]
    (spent,) = [e for e in report["events"] if e["type"] == "wait_budget_spent"]
    assert spent["team"] == "CYAN"
    assert report["agents"]["CYAN"]["status"] == "OK"  # it played on
    assert report["agents"]["MAGENTA"]["wait_budget"]["spent_at"] is None
    assert report["game-time-end"] >= SHORT_GAME["production_time"]
