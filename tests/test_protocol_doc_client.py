"""A client written from docs/protocol.md alone plays a whole game.

The client below uses only the `socket` and `json` modules — no sim_ctrl
import, nothing but what the protocol page says: the hello, the step/sync
loop, `machine_info` and `skill_status`, prepares that may be lost, and skill
strings. It drives one robot into the field, fetches bases from its base
station and feeds them onto its ring stations' slides (+2 each, docs/rules.md),
until the game is over. The refbox is the real `rcll-refbox` process.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REFBOX = Path(sys.executable).parent / "rcll-refbox"
WAIT = 60.0
"""Wall seconds the whole game may take (it takes a few)."""


class DocClient:
    """One central client for team CYAN, as docs/protocol.md describes."""

    def __init__(self, port: int, team: str, key: str):
        deadline = time.monotonic() + WAIT
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=WAIT)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.lines = self.sock.makefile("rb")
        self.next_id = 1
        self.machines: dict[str, str] = {}
        self.skills: dict[int, str] = {}  # skill id -> RUNNING / FINAL / FAILED
        self.points = 0
        self.phase = ""
        self.errors: list[dict[str, Any]] = []
        hello = self.call("hello", {"team": team, "color": "CYAN", "key": key})
        self.config = hello
        self.robot = hello["robots"][0]
        self.ring_stations = [m for m in hello["machines"] if "-RS" in m]

    # -- framing: one JSON object per line ------------------------------------
    def send(self, method: str, params: dict[str, Any] | None = None, with_id: bool = True) -> int:
        message: dict[str, Any] = {"jsonrpc": "2.0", "method": method}
        if params is not None:
            message["params"] = params
        request_id = 0
        if with_id:
            request_id = self.next_id
            self.next_id += 1
            message["id"] = request_id
        self.sock.sendall((json.dumps(message) + "\n").encode("utf-8"))
        return request_id

    def receive(self) -> dict[str, Any] | None:
        line = self.lines.readline()
        return json.loads(line) if line else None

    def call(self, method: str, params: dict[str, Any]) -> Any:
        """Send a request and read until its answer (used for hello only)."""
        request_id = self.send(method, params)
        while True:
            message = self.receive()
            assert message is not None, "the refbox closed the connection"
            if message.get("id") == request_id:
                assert "error" not in message, message
                return message["result"]
            self.fold(message)

    def close(self) -> None:
        self.lines.close()
        self.sock.close()

    # -- the world model ---------------------------------------------------------
    def fold(self, message: dict[str, Any]) -> None:
        method, params = message.get("method"), message.get("params", {})
        if "error" in message:
            self.errors.append(message)
        elif method == "machine_info":
            for machine in params["machines"]:
                self.machines[machine["name"]] = machine["state"]
        elif method == "skill_status":
            self.skills[params["id"]] = params["status"]
        elif method == "game_state":
            self.points = params["points_cyan"]
            self.phase = params["phase"]
        elif "id" in message and isinstance(message.get("result"), dict):
            result = message["result"]
            if "robot" in result and "id" in result:  # exec_skill's answer: the skill id
                self.skills.setdefault(result["id"], "RUNNING")
                self.pending_skill = result["id"]

    # -- the plan: drive in, then base after base onto the slides ---------------
    def play(self) -> int:
        plan = self.steps()
        steps = 0
        while True:
            message = self.receive()
            if message is None:  # the game is over: the refbox closed the connection
                return steps
            self.fold(message)
            if message.get("method") == "step":
                steps += 1
                next(plan, None)
                self.send("sync", with_id=False)

    def steps(self) -> Any:
        """A generator advanced once per step: the robot's work, in order."""
        yield from self.skill('drive_into_field{team="CYAN", wait=0.0}')
        fed = 0
        while fed < 3 * len(self.ring_stations):
            station = self.ring_stations[fed // 3]  # three bases fill a slide
            bs = "C-BS"
            while self.machines.get(bs) != "READY-AT-OUTPUT":
                if self.machines.get(bs) == "IDLE":  # lost or not sent yet: (re)send
                    self.send(
                        "prepare_machine", {"machine": bs, "side": "OUTPUT", "color": "BASE_RED"}
                    )
                yield
            if not (yield from self.skill(f'get_product_from{{place="{bs}", side="output"}}')):
                continue
            if (
                yield from self.skill(
                    f'bring_product_to{{place="{station}", side="input", slide=true}}'
                )
            ):
                fed += 1
        while True:
            yield

    def skill(self, text: str) -> Any:
        """Send a skill, wait for its end; True when FINAL."""
        self.pending_skill = 0
        self.send("exec_skill", {"robot": self.robot, "skill": text})
        while not self.pending_skill or self.skills.get(self.pending_skill) == "RUNNING":
            yield
        return self.skills[self.pending_skill] == "FINAL"


def test_a_client_written_from_the_protocol_doc_scores_points(tmp_path: Path) -> None:
    report = tmp_path / "game.json"
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    refbox = subprocess.Popen(
        [
            str(REFBOX),
            "--team-cyan",
            "Doc",
            "--key-cyan",
            "secret",
            "--robots-cyan",
            "1",
            "--seed",
            "11",
            "--port",
            str(port),
            "--report",
            str(report),
            "--step-timeout",  # a loaded machine may deschedule this test's client for seconds
            "10",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        client = DocClient(port, "Doc", "secret")
        try:
            steps = client.play()
        finally:
            client.close()
        out, err = refbox.communicate(timeout=WAIT)
    finally:
        refbox.kill()
        refbox.wait()
    assert refbox.returncode == 0, err
    assert steps > 900, "at least one step per game second of a whole game"
    assert client.phase == "POST_GAME"
    assert client.errors == []
    result = json.loads(out.splitlines()[-1])
    bases = [p for p in result["points"] if p["reason"].startswith("Added additional base")]
    assert len(bases) == 3 * len(client.ring_stations), result["points"]
    assert result["total-points"][0] == client.points == 2 * len(bases)
    assert json.loads(report.read_text())["seed"] == 11
