"""Game integrity over real TCP, item 5 (report and memory inflation): what one
team can add to the report, how many connections it may hold open, and that a
team reconnecting again and again does not grow the refbox.

Each test plays a whole lockstep game against an in-process refbox
(`refbox_helpers`) with the greedy reference agent as MAGENTA and a hostile
CYAN scripted here, and compares MAGENTA's points with a game against an idle
CYAN: whatever CYAN does within the limits, MAGENTA's game is the same.
"""

from __future__ import annotations

import json
import socket
import threading
from typing import Any

from refbox_helpers import CYAN, HOST, MAGENTA, WAIT, RefboxThread, running_refbox

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.wire import decode, encode
from sim_ctrl.refbox.settings import RefboxSettings
from sim_ctrl.sim.report import validate_report
from sim_ctrl.sim.scoring import OBSTRUCTION_OVER_CAP_REASON

PRODUCTION = 200.0
"""Game seconds of production: enough for greedy MAGENTA to score."""
RULES = {"production_time": PRODUCTION, "overtime": 10.0}
SEED = 7
FOREVER = 1e9
"""A game time after every game: `sync until` it, and the refbox stops waiting."""
TEAM_EVENT_KINDS = ("skill", "drive", "prepare", "prepare_lost", "off_limits")
"""The events a team's requests cause: what RefboxSettings.max_team_events caps."""


def finish(box: RefboxThread, timeout: float = 60.0) -> dict[str, Any]:
    report = box.join(timeout)
    validate_report(report)
    return report


def magenta_points(report: dict[str, Any]) -> list[dict[str, Any]]:
    return [p for p in report["points"] if p["team"] == "MAGENTA"]


def game_against_idle(rules: dict[str, Any] = RULES) -> dict[str, Any]:
    with running_refbox(rules=rules, seed=SEED, step_timeout=5.0) as box:
        box.agent("greedy", MAGENTA)
        box.agent("idle", CYAN)
        return finish(box)


class Spammer(threading.Thread):
    """CYAN over a raw socket: at every step it sends `batch` (valid, cheap requests
    without ids, so nothing is answered) and then syncs, for the whole game."""

    def __init__(self, port: int, batch: list[dict[str, Any]]):
        super().__init__(name="spammer", daemon=True)
        self.sock = socket.create_connection((HOST, port), timeout=WAIT)
        self.data = b"".join(encode(m) for m in batch) + encode(msg.request(msg.SYNC, {}))
        self.steps = 0
        self.sent = 0
        self.batch = len(batch)

    def run(self) -> None:
        hello = {"jsonrpc": "2.0", "id": 1, "method": "hello", "params": CYAN}
        self.sock.sendall(encode(hello))
        with self.sock, self.sock.makefile("rb") as lines:
            for line in lines:
                if decode(line).get("method") == "step":
                    self.steps += 1
                    self.sent += self.batch
                    try:
                        self.sock.sendall(self.data)
                    except OSError:
                        return


ATTACKS = ('ppgoto{place="M-BS-O"}', 'get_product_from{place="M-CS1", shelf="LEFT"}')


def spam_batch(per_robot: int) -> list[dict[str, Any]]:
    """Skills refused at once (a ppgoto to MAGENTA's side: FAILED, no penalty; a take
    from MAGENTA's cap station: FAILED and -20; each a RUNNING and a FAILED skill
    event, an off_limits event, a point entry for the take) and prepares of its own
    base station (recorded, rejected once it is no longer IDLE)."""
    batch = []
    for attempt in range(per_robot):
        for robot in ("C-R1", "C-R2", "C-R3"):
            skill = ATTACKS[attempt % 2]
            batch.append(msg.request("exec_skill", {"robot": robot, "skill": skill}))
        batch.append(
            msg.request(
                "prepare_machine", {"machine": "C-BS", "side": "INPUT", "color": "BASE_RED"}
            )
        )
    return batch


def test_a_team_spamming_cheap_requests_cannot_grow_the_report_past_its_cap() -> None:
    cap = RefboxSettings.__dataclass_fields__["max_team_events"].default
    idle = game_against_idle()
    # Rate limits off: they would refuse most of the flood (and its syncs) first.
    unlimited = {
        name: 1e9 for name in ("rate_limit", "rate_burst", "team_rate_limit", "team_rate_burst")
    }
    with running_refbox(rules=RULES, seed=SEED, step_timeout=5.0, **unlimited) as box:
        box.agent("greedy", MAGENTA)
        spammer = Spammer(box.port, spam_batch(per_robot=4))
        spammer.start()
        report = finish(box)
        spammer.join(WAIT)
    cyan_events = [
        e
        for e in report["events"]
        if e["type"] in TEAM_EVENT_KINDS
        and (e.get("robot", "") + e.get("machine", "")).startswith("C-")
    ]
    counted = report["agents"]["CYAN"]["team_events"]
    assert spammer.sent > 3 * cap, spammer.sent  # it did try to flood the report
    assert counted["cap"] == cap
    assert len(cyan_events) == counted["kept"] == cap
    assert counted["dropped"] > cap
    assert report["agents"]["MAGENTA"]["team_events"]["dropped"] == 0
    # Its obstruction penalties all count; past the cap they are summed in one entry.
    cyan_points = [p for p in report["points"] if p["team"] == "CYAN"]
    penalties = [e for e in cyan_events if e["type"] == "off_limits" and e["skill"] != "ppgoto"]
    (folded,) = [p for p in cyan_points if p["reason"] == OBSTRUCTION_OVER_CAP_REASON]
    assert folded["points"] < 0 and folded["points"] % 20 == 0
    assert len(cyan_points) == len(penalties) + 1
    assert report["total-points"][0] == -20 * len(penalties) + folded["points"]
    # Bounded: the cap's events plus a normal game (a 200 s game is ~100 KiB).
    assert len(json.dumps(report)) < 2 * 1024 * 1024
    assert magenta_points(report) == magenta_points(idle)
    assert sum(p["points"] for p in magenta_points(idle)) > 0


def _hello(port: int, identity: dict[str, str]) -> tuple[socket.socket, dict[str, Any]]:
    """Connect, say hello, return the socket and the hello's answer."""
    sock = socket.create_connection((HOST, port), timeout=WAIT)
    try:
        sock.sendall(encode({"jsonrpc": "2.0", "id": "h", "method": "hello", "params": identity}))
        with sock.makefile("rb") as lines:
            for line in lines:
                message = decode(line)
                if message.get("id") == "h":
                    return sock, message
        raise ConnectionError("the connection closed before the hello was answered")
    except BaseException:
        sock.close()
        raise


def _closed_by_peer(sock: socket.socket) -> bool:
    sock.settimeout(WAIT)
    try:
        while data := sock.recv(65536):
            del data
    except OSError:
        pass
    return True


def test_a_hello_beyond_the_teams_connection_limit_is_refused() -> None:
    limit = 3
    with running_refbox(
        rules=RULES, seed=SEED, step_timeout=5.0, start="manual", max_team_connections=limit
    ) as box:
        held = [_hello(box.port, CYAN) for _ in range(limit)]
        assert all("result" in answer for _, answer in held)
        extra, refused = _hello(box.port, CYAN)
        assert refused["error"]["code"] == msg.RATE_LIMITED
        assert "already has 3 open connections" in refused["error"]["message"]
        assert _closed_by_peer(extra)
        # The other team is not affected, and a closed connection frees its place.
        magenta, answer = _hello(box.port, MAGENTA)
        assert "result" in answer
        held.pop()[0].close()
        again, answer = _hello(box.port, CYAN)
        assert "result" in answer, answer
        for sock, _ in held:
            sock.close()
        again.close()
        magenta.close()
        extra.close()
        box.stop()


def test_reconnecting_again_and_again_does_not_grow_the_client_list() -> None:
    steps, per_step = 10, 10
    cycles = steps * per_step
    rules = {"production_time": 900.0}
    idle = game_against_idle(rules)
    # CYAN's own connection paces the game: at each of its first steps it reconnects
    # a few times, then syncs. The game waits for it, so every cycle happens while the
    # game runs whatever the load (racing a free-running game, a slow test thread
    # got fewer in, or saw the game end during a hello).
    with running_refbox(rules=rules, seed=SEED, step_timeout=WAIT) as box:
        box.agent("greedy", MAGENTA)
        cyan = box.client(CYAN)
        largest = 0
        for _ in range(steps):
            cyan.next_step()
            for _ in range(per_step):
                sock, answer = _hello(box.port, CYAN)
                sock.close()
                assert "result" in answer, answer
                largest = max(largest, len(box.server.clients))
            cyan.sync()
        cyan.sync(until=FOREVER)  # like the idle agent: nobody waits for CYAN from now on
        report = finish(box)
    # MAGENTA's agent, CYAN's two, and at most the one connection being closed.
    assert largest <= 4, largest
    assert report["agents"]["CYAN"]["clients"] == cycles + 1
    assert report["agents"]["CYAN"]["status"] == "OK"
    assert report["agents"]["CYAN"]["skipped_steps"] == 0
    assert magenta_points(report) == magenta_points(idle)


def test_folded_penalties_keep_the_running_totals_exact() -> None:
    from sim_ctrl.protocol.vocabulary import Team
    from sim_ctrl.sim.scoring import Scoreboard

    board = Scoreboard()
    board.add(1.0, Team.CYAN, 5, "Mounted cap for order 1")
    assert board.phase_totals(Team.CYAN) == {"PRODUCTION": 5}  # summed so far
    for t in (2.0, 3.0, 4.0):
        board.fold(t, Team.CYAN, -20, OBSTRUCTION_OVER_CAP_REASON)
        assert board.game_state_points(Team.CYAN) == 0
    board.add(5.0, Team.CYAN, 100, "Delivered item for order 1")
    assert (
        board.phase_totals(Team.CYAN)
        == {"PRODUCTION": 45}
        == {"PRODUCTION": board.total(Team.CYAN)}
    )
    assert [(e.game_time, e.points) for e in board.entries] == [(1.0, 5), (2.0, -60), (5.0, 100)]
