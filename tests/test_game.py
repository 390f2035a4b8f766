"""Whole games and game flow: agents, the referee's answers, the end of the game.

Games are played in full, as kaggle-environments does: reference agents
against each other, recording agents that keep every message they get and
send planned requests, and misbehaving agents defined here (STYLE: agent
faults are game state, the game goes on). Rules sections refer to
`docs/rules.md`; skills are docs/protocol.md.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from scripted import ScriptedAgent

from sim_ctrl.agents import make_agent
from sim_ctrl.agents.base import Agent, Message
from sim_ctrl.agents.greedy import GreedyAgent
from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.tasks import ActionFailed, Skill, Task, WaitUntil
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.report import validate_report

DETERMINISTIC = RulesConfig().deterministic()


# ---- agents defined for these tests -------------------------------------------
class Recorder(Agent):
    """Keeps every message; sends the planned requests at the first step at or
    after their game time."""

    name = "recorder"

    def __init__(self, plan: dict[float, list[Any]] | None = None):
        self.plan = sorted((plan or {}).items())
        self.hello: Message | None = None
        self.received: list[tuple[float, Message]] = []

    def setup(self, hello: Message) -> None:
        self.hello = hello

    def step(self, now: float, messages: list[Message]) -> list[Any]:
        self.received.extend((now, message) for message in messages)
        out: list[Any] = []
        while self.plan and self.plan[0][0] <= now:
            out.extend(self.plan.pop(0)[1])
        return out

    def notifications(self, method: str) -> list[tuple[float, dict[str, Any]]]:
        return [(t, m["params"]) for t, m in self.received if m.get("method") == method]

    def responses(self) -> list[Message]:
        return [m for _, m in self.received if "method" not in m]

    def response(self, request_id: int) -> Message:
        (found,) = (m for m in self.responses() if m.get("id") == request_id)
        return found


class Crasher(Agent):
    """Raises from `step` once the game clock reaches `at`."""

    name = "crasher"

    def __init__(self, at: float = 0.0):
        self.at = at
        self.calls = 0

    def step(self, now: float, messages: list[Message]) -> list[Message]:
        self.calls += 1
        if now >= self.at:
            raise RuntimeError(f"agent bug at {now:.0f} s")
        return []


class CrashInSetup(Agent):
    name = "crash-in-setup"

    def setup(self, hello: Message) -> None:
        raise KeyError("no such robot")


class Garbage(Agent):
    """Returns, in turn: not a list, a list of ints, dicts without a method."""

    name = "garbage"
    VARIANTS = ("hello", [1, 2, 3], [{"params": {}}, {"id": 7}], {"id": 1})

    def __init__(self) -> None:
        self.sent = 0
        self.responses: list[Message] = []
        self._next = 0

    def step(self, now: float, messages: list[Message]) -> Any:
        self.responses.extend(m for m in messages if "method" not in m)
        value = self.VARIANTS[self._next % len(self.VARIANTS)]
        self._next += 1
        self.sent += len(value) if isinstance(value, list) else 1
        return value


class Spammer(Agent):
    """Thousands of requests with ids per step for the first seconds."""

    name = "spammer"
    PER_STEP = 2000
    UNTIL = 3.0

    def __init__(self) -> None:
        self.calls_at: dict[float, int] = {}
        self.sent = 0

    def step(self, now: float, messages: list[Message]) -> list[Message]:
        self.calls_at[now] = self.calls_at.get(now, 0) + 1
        if now >= self.UNTIL:
            return []
        self.sent += self.PER_STEP
        return [msg.request(msg.SYNC, {}, i) for i in range(self.PER_STEP)]


class BeaconingGreedy(GreedyAgent):
    """The greedy agent, plus a beacon of its first robot at every step."""

    def setup(self, hello: Message) -> None:
        super().setup(hello)
        self.beacon_robot = hello["robots"][0]

    def step(self, now: float, messages: list[Message]) -> list[Message]:
        out = super().step(now, messages)
        return [*out, msg.request(msg.SEND_BEACON, {"robot": self.beacon_robot})]


def play(
    seed: int,
    cyan: Agent | None,
    magenta: Agent | None,
    config: RulesConfig | None = None,
    robots: int = 3,
) -> dict[str, Any]:
    game = Game(
        seed,
        TeamSetup("cyan-team", cyan, robots=robots) if cyan is not None else None,
        TeamSetup("magenta-team", magenta, robots=robots) if magenta is not None else None,
        config,
    )
    report = game.play()
    validate_report(report)
    return report


def events(report: dict[str, Any], kind: str) -> list[dict[str, Any]]:
    return [e for e in report["events"] if e["type"] == kind]


# ---- whole games with the reference agents ---------------------------------------
@pytest.mark.parametrize(("seed", "greedy_side"), [(0, "CYAN"), (1, "CYAN"), (2, "MAGENTA")])
def test_greedy_beats_idle(seed: int, greedy_side: str) -> None:
    greedy, idle = make_agent("greedy"), make_agent("idle")
    cyan, magenta = (greedy, idle) if greedy_side == "CYAN" else (idle, greedy)
    report = play(seed, cyan, magenta)
    slot = 0 if greedy_side == "CYAN" else 1
    assert report["total-points"][slot] > 0
    assert report["total-points"][1 - slot] == 0
    assert report["winner"] == greedy_side
    assert report["agents"]["CYAN"]["status"] == "OK"
    assert report["agents"]["MAGENTA"]["status"] == "OK"
    idle_side = "MAGENTA" if greedy_side == "CYAN" else "CYAN"
    assert report["agents"][idle_side]["requests"] == 0
    assert report["agents"][greedy_side]["agent"] == "greedy"


def test_same_seed_and_agents_give_the_same_report() -> None:
    """Decisions: one seeded generator per game, so a game replays exactly."""

    def game(seed: int) -> str:
        report = play(seed, make_agent("greedy"), make_agent("greedy"))
        return json.dumps(report, sort_keys=True)

    first = game(5)
    assert game(5) == first
    other = json.loads(game(6))
    assert other["seed"] == 6
    # Not just the seed field: the game itself differs.
    assert other["events"] != json.loads(first)["events"]
    assert other["machines"] != json.loads(first)["machines"]


# ---- game flow (rules §1.5) ---------------------------------------------------------
def test_game_ends_at_900_when_the_scores_differ() -> None:
    cyan = Recorder()
    report = play(1, cyan, make_agent("greedy"))
    assert report["total-points"][0] != report["total-points"][1]
    assert report["overtime"] is False
    assert report["game-time-end"] == 900.0
    assert not events(report, "overtime")
    assert max(e["t"] for e in report["events"]) <= 900.0
    last = events(report, "game_state")[-1]
    assert (last["t"], last["phase"], last["state"]) == (900.0, "POST_GAME", "PAUSED")
    # The agents hear the end, and then nothing more.
    t, state = cyan.notifications(msg.GAME_STATE)[-1]
    assert (t, state["phase"], state["state"], state["overtime"]) == (
        900.0,
        "POST_GAME",
        "PAUSED",
        False,
    )
    assert max(t for t, _ in cyan.received) == 900.0


def test_a_tie_at_900_plays_300_s_of_overtime() -> None:
    """0 : 0 is a tie too (§1.5, §12: no 0 : 0 exception)."""
    cyan, magenta = Recorder(), Recorder()
    report = play(2, cyan, magenta)
    assert report["total-points"] == [0, 0]
    assert report["overtime"] is True
    assert report["game-time-end"] == 1200.0
    assert report["winner"] == "DRAW"
    (overtime,) = events(report, "overtime")
    assert (overtime["t"], overtime["points"]) == (900.0, [0, 0])
    states = cyan.notifications(msg.GAME_STATE)
    in_overtime = [s for t, s in states if 900 < t < 1200]
    assert in_overtime
    assert all(s["phase"] == "PRODUCTION" and s["overtime"] for s in in_overtime)
    t, last = states[-1]
    assert (t, last["phase"]) == (1200.0, "POST_GAME")
    assert magenta.notifications(msg.GAME_STATE)[-1][1]["phase"] == "POST_GAME"


def test_single_team_game() -> None:
    report = play(1, make_agent("greedy"), None)
    assert report["teams"] == ["cyan-team", ""]
    assert list(report["agents"]) == ["CYAN"]
    assert report["agents"]["CYAN"]["status"] == "OK"
    assert {r["team"] for r in report["robots"]} == {"CYAN"}
    assert report["total-points"][0] > 0
    assert report["total-points"][1] == 0
    assert report["winner"] == "CYAN"
    assert report["game-time-end"] == 900.0
    assert {d["team"] for d in report["deliveries"]} == {"CYAN"}


def test_single_team_game_is_won_by_its_team_whatever_its_colour() -> None:
    """Report schema: "a single-team game is won by its team" (an idle one here)."""
    cyan_only = play(2, make_agent("idle"), None)
    magenta_only = play(2, None, make_agent("idle"))
    assert cyan_only["winner"] == "CYAN"
    assert magenta_only["winner"] == "MAGENTA"


# ---- orders (rules §6.4, §9.3) ------------------------------------------------------
def test_orders_activate_on_time_and_order_info_lists_only_active_ones() -> None:
    cyan = Recorder()
    game = Game(4, TeamSetup("rec", cyan), TeamSetup("idle", make_agent("idle")))
    report = game.play()
    orders = {o.id: o.activate_at for o in game.parameters.orders}
    assert report["overtime"] is True  # 0 : 0, so even order 8 (at 900 s) activates
    assert {e["order"]: e["t"] for e in events(report, "order_activated")} == orders

    infos = cyan.notifications(msg.ORDER_INFO)
    assert infos
    for t, info in infos:
        listed = [o["id"] for o in info["orders"]]
        assert listed == sorted(i for i, at in orders.items() if at <= t), t
    first_seen: dict[int, float] = {}
    for t, info in infos:
        for order in info["orders"]:
            first_seen.setdefault(order["id"], t)
    assert first_seen == orders  # announced at the very instant it activates


# ---- isolation and referee errors (rules §3.2.2–§3.2.3, JSON-RPC) ----------------------
def test_a_team_never_hears_about_the_other_teams_machines_or_robots() -> None:
    cyan = Recorder()
    report = play(1, cyan, BeaconingGreedy())
    assert report["total-points"][1] > 0  # magenta really played
    assert cyan.hello is not None
    assert cyan.hello["robots"] == ["C-R1", "C-R2", "C-R3"]
    assert all(name.startswith("C-") for name in cyan.hello["machines"])

    machine_infos = cyan.notifications(msg.MACHINE_INFO)
    robot_infos = cyan.notifications(msg.ROBOT_INFO)
    assert machine_infos and robot_infos
    for _, info in machine_infos:
        assert info["team_color"] == "CYAN"
        assert {m["name"][:2] for m in info["machines"]} == {"C-"}
        assert {m["team_color"] for m in info["machines"]} == {"CYAN"}
    for _, info in robot_infos:
        assert info["team_color"] == "CYAN"
        assert {r["name"][:2] for r in info["robots"]} == {"C-"}
    assert cyan.notifications(msg.SKILL_STATUS) == []
    assert cyan.notifications(msg.BEACON) == []
    assert any(e["type"] == "skill" and e["robot"].startswith("M-") for e in report["events"])


def test_referee_answers_bad_requests_with_errors() -> None:
    bad_skill = 'ppgoto{place="C-BS-I" speed=3}'
    plan = {
        0.0: [
            msg.request(msg.EXEC_SKILL, {"robot": "M-R1", "skill": 'ppgoto{place="C-BS-I"}'}, 1),
            msg.request("fly_to_the_moon", {}, 2),
            msg.request(msg.EXEC_SKILL, {"robot": "C-R1", "skill": bad_skill}, 3),
            42,
            {"params": {}, "id": 5},
            msg.request(
                msg.PREPARE_MACHINE, {"machine": "M-BS", "side": "OUTPUT", "color": "BASE_RED"}, 6
            ),
            msg.request(msg.EXEC_SKILL, {"robot": "C-R1", "skill": 'ppgoto{plaec="C-BS-I"}'}, 7),
            {"method": msg.SYNC, "params": [1], "id": 8},
            msg.request(msg.EXEC_SKILL, {"robot": "C-R9", "skill": 'ppgoto{place="C-BS-I"}'}, 9),
            msg.request(msg.SYNC, {}, 10),
            msg.request(msg.SYNC, {}),  # no id: nothing is answered
        ]
    }
    cyan = Recorder(plan)
    report = play(1, cyan, make_agent("idle"), DETERMINISTIC)

    def error(request_id: int) -> tuple[int, str]:
        response = cyan.response(request_id)
        return response["error"]["code"], response["error"]["message"]

    assert error(1) == (-32001, "M-R1 belongs to the other team")
    assert error(2) == (-32601, "unknown method 'fly_to_the_moon'")
    code, message = error(3)
    assert code == -32602
    # The message shows the string with a caret under the bad token.
    _, line, caret = message.split("\n")
    assert line.strip() == bad_skill
    assert caret.index("^") == line.index("speed")
    assert "column 23" in message
    (invalid,) = (m for m in cyan.responses() if m.get("id") is None)
    assert invalid["error"]["code"] == -32600
    assert error(5)[0] == -32600
    assert error(6) == (-32001, "Prepare received for invalid machine M-BS")
    code, message = error(7)
    assert code == -32602
    assert "'plaec'" in message and "did you mean 'place'" in message
    assert error(8) == (-32602, "params must be an object")
    assert error(9)[0] == -32602 and "C-R9" in error(9)[1]
    assert cyan.response(10)["result"] == {"game_time": 0.0}
    assert len(cyan.responses()) == 10

    agent = report["agents"]["CYAN"]
    assert (agent["status"], agent["requests"], agent["errors"]) == ("OK", 11, 9)
    # Nothing happened on the field: M-R1 never moved, M-BS was never prepared.
    assert not any(e["type"] == "skill" for e in report["events"])
    assert not [e for e in events(report, "machine_state") if e["machine"] == "M-BS"]


# ---- misbehaving agents (STYLE: agent faults are game state) ----------------------------
def test_an_agent_that_raises_is_crashed_and_the_game_goes_on() -> None:
    crasher = Crasher(at=30.0)
    report = play(1, crasher, make_agent("greedy"))
    agent = report["agents"]["CYAN"]
    assert agent["status"] == "CRASHED"
    assert agent["message"] == "RuntimeError: agent bug at 30 s"
    assert agent["calls"] == crasher.calls  # never called again after the crash
    (status,) = events(report, "agent_status")
    assert (status["t"], status["team"], status["status"]) == (30.0, "CYAN", "CRASHED")
    assert report["game-time-end"] == 900.0
    assert report["agents"]["MAGENTA"]["status"] == "OK"
    assert report["total-points"][1] > 0
    assert report["winner"] == "MAGENTA"


def test_an_agent_that_raises_in_setup_is_never_called() -> None:
    report = play(1, make_agent("greedy"), CrashInSetup())
    agent = report["agents"]["MAGENTA"]
    assert (agent["status"], agent["calls"]) == ("CRASHED", 0)
    assert agent["message"] == "KeyError: 'no such robot'"
    assert report["total-points"][0] > 0


def test_garbage_from_an_agent_is_answered_with_errors() -> None:
    garbage = Garbage()
    report = play(1, garbage, make_agent("greedy"))
    agent = report["agents"]["CYAN"]
    assert agent["status"] == "OK"
    assert agent["requests"] == agent["errors"] == garbage.sent > 0
    assert {r["error"]["code"] for r in garbage.responses} == {-32600}
    assert {r["id"] for r in garbage.responses} == {None, 1, 7}
    assert report["game-time-end"] == 900.0
    assert report["total-points"][1] > 0


def test_a_spamming_agent_does_not_stop_the_game() -> None:
    spammer = Spammer()
    config = RulesConfig()
    report = play(1, spammer, make_agent("greedy"), config)
    agent = report["agents"]["CYAN"]
    assert agent["status"] == "OK"
    assert spammer.sent >= 10 * Spammer.PER_STEP
    # Only max_requests_per_step requests of a call are applied; the rest are
    # dropped with one error per call.
    calls_that_spammed = spammer.sent // Spammer.PER_STEP
    assert agent["requests"] == calls_that_spammed * config.max_requests_per_step
    assert agent["dropped_requests"] == spammer.sent - agent["requests"]
    assert agent["errors"] == calls_that_spammed
    # Answers wake the agent again at the same instant, but only so often.
    assert max(spammer.calls_at.values()) <= config.max_rounds_per_instant
    assert report["game-time-end"] == 900.0
    assert report["total-points"][1] > 0


# ---- skills (docs/protocol.md) ------------------------------------------------------------------
def failing(agent: ScriptedAgent, robot: str, text: str) -> Task:
    """Run a skill that should fail; record its message in agent.failures."""
    try:
        yield Skill(robot, text)
    except ActionFailed as failure:
        agent.failures.append(str(failure))
    else:
        agent.failures.append(f"{text}: succeeded")


def scripted_game(
    cyan: ScriptedAgent, magenta: ScriptedAgent | None = None, seed: int = 3, robots: int = 1
) -> dict[str, Any]:
    game = Game(
        seed,
        TeamSetup("cyan", cyan, robots=robots),
        TeamSetup("magenta", magenta, robots=1) if magenta is not None else None,
        DETERMINISTIC,
    )
    report = game.play()
    validate_report(report)
    return report


def skill_events(report: dict[str, Any], robot: str, status: str) -> list[dict[str, Any]]:
    return [e for e in events(report, "skill") if e["robot"] == robot and e["status"] == status]


def test_skills_fail_with_clear_messages() -> None:
    def script(agent: ScriptedAgent) -> Task:
        yield from failing(agent, "C-R1", 'ppgoto{place="C-BS-I"}')
        yield from agent.enter("C-R1")
        yield from failing(agent, "C-R1", 'get_product_from{place="C-BS", side="output"}')
        yield from failing(agent, "C-R1", 'ppgoto{place="C-XX-I"}')
        yield from failing(agent, "C-R1", 'ppgoto{place="C-BS"}')
        yield from failing(agent, "C-R1", 'get_product_from{place="C-XX", side="output"}')
        yield from failing(agent, "C-R1", 'bring_product_to{place="C-CS1", side="input"}')
        yield from failing(agent, "C-R1", 'drive_into_field{team="CYAN"}')

    agent = ScriptedAgent({1: script})
    scripted_game(agent)
    assert agent.failures == [
        'ppgoto{place="C-BS-I"}: C-R1 has not entered the field (drive_into_field first)',
        'get_product_from{place="C-BS", side="output"}: no workpiece at C-BS output',
        "ppgoto{place=\"C-XX-I\"}: unknown place 'C-XX-I'",
        "ppgoto{place=\"C-BS\"}: unknown place 'C-BS': use C-BS-I or C-BS-O",
        'get_product_from{place="C-XX", side="output"}: unknown machine \'C-XX\'',
        'bring_product_to{place="C-CS1", side="input"}: C-R1 holds no workpiece',
        'drive_into_field{team="CYAN"}: C-R1 is already in the field',
    ]


def test_cancel_skill() -> None:
    drive = msg.request(
        msg.EXEC_SKILL, {"robot": "C-R1", "skill": 'drive_into_field{team="CYAN", wait=5}'}, 1
    )
    cancel = {"robot": "C-R1"}
    cyan = Recorder(
        {
            0.0: [drive],
            2.0: [msg.request(msg.CANCEL_SKILL, cancel, 2)],
            3.0: [msg.request(msg.CANCEL_SKILL, cancel, 3)],
        }
    )
    scripted_report = play(3, cyan, None, DETERMINISTIC, robots=1)
    statuses = [(t, s["status"], s["message"]) for t, s in cyan.notifications(msg.SKILL_STATUS)]
    assert statuses == [(0.0, "RUNNING", ""), (2.0, "FAILED", "cancelled")]
    assert cyan.response(1)["result"] == {"robot": "C-R1", "id": 1}
    assert cyan.response(2)["result"] == {"robot": "C-R1", "cancelled": True}
    assert cyan.response(3)["result"] == {"robot": "C-R1", "cancelled": False}
    robots = cyan.notifications(msg.ROBOT_INFO)[-1][1]["robots"]
    assert robots[0]["in_field"] is False
    assert not events(scripted_report, "drive")


def occupying_game(cyan_leaves_at: float | None) -> tuple[dict[str, Any], ScriptedAgent]:
    """C-R1 takes C-BS-O; C-R2 (entering 15 s later) is sent to the same side.
    (A robot of the other team cannot be sent there: its machines are off limits.)"""

    def first(agent: ScriptedAgent) -> Task:
        yield from agent.enter("C-R1")
        yield from agent.goto("C-R1", "C-BS-O")
        if cyan_leaves_at is not None:
            yield WaitUntil(lambda w: w.time >= cyan_leaves_at)
            yield from agent.goto("C-R1", "C-BS-I")

    def second(agent: ScriptedAgent) -> Task:
        yield from agent.enter("C-R2", wait=15)
        yield from agent.goto("C-R2", "C-BS-O")

    cyan_agent = ScriptedAgent({1: first, 2: second})
    report = scripted_game(cyan_agent, ScriptedAgent({}), robots=2)
    return report, cyan_agent


def _waiting_since(report: dict[str, Any]) -> float:
    """When C-R2 reached the node before C-BS-O and began to wait."""
    drive = next(
        e for e in events(report, "drive") if e["robot"] == "C-R2" and e["path"][0] == "C-ins-in"
    )
    assert drive["path"][-1] != "C-BS-O"  # it stopped short of the occupied side
    return drive["t"] + drive["duration"]


def test_occupied_side_fails_after_the_wait_timeout() -> None:
    report, cyan = occupying_game(cyan_leaves_at=None)
    # A teammate is named; a robot of the other team never is.
    assert cyan.failures == [
        'C-R2: ppgoto{place="C-BS-O"}: C-BS-O stayed occupied by C-R1 for 15 s'
    ]
    (failed,) = skill_events(report, "C-R2", "FAILED")
    waited = failed["t"] - _waiting_since(report)
    assert waited == pytest.approx(DETERMINISTIC.place_wait_timeout, abs=1e-3)


def test_occupied_side_is_taken_when_the_first_robot_leaves_in_time() -> None:
    report, cyan = occupying_game(cyan_leaves_at=40.0)
    waiting_since = _waiting_since(report)
    assert waiting_since < 40.0 < waiting_since + DETERMINISTIC.place_wait_timeout
    assert cyan.failures == []
    goto = [e for e in skill_events(report, "C-R2", "FINAL") if e["skill"].startswith("ppgoto")]
    assert len(goto) == 1
    last_leg = [
        e for e in events(report, "drive") if e["robot"] == "C-R2" and e["path"][-1] == "C-BS-O"
    ]
    assert [e["t"] for e in last_leg] == [40.0]  # it moved on as soon as C-R1 left
    assert goto[0]["t"] > 40.0


def test_a_single_team_game_at_zero_ends_at_900_without_overtime() -> None:
    """Rules §1.5: overtime decides a tie between two teams; a lone team has none."""
    report = Game(2, TeamSetup("solo", make_agent("idle"), agent_name="solo"), None).play()
    assert report["game-time-end"] == 900.0
    assert report["overtime"] is False
    assert report["winner"] == "CYAN"
