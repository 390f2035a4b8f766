"""Agents that sleep through game_state ticks (`Agent.sleep_until`) play the same game.

An agent says after each step until when a round that brings only the
periodic game_state need not call it; the simulator (in process) and the
refbox (over TCP, `sync {"sleep_until": ...}`) then skip those rounds. The
reference agents answer from their tasks' state, so their games must be the
same, event for event, as when they are called every round.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from refbox_helpers import (
    CYAN,
    MAGENTA,
    SHORT_GAME,
    WAIT,
    LineClient,
    running_refbox,
    wait_until,
)
from scripted import Awake

from sim_ctrl.agents import make_agent
from sim_ctrl.agents.clips.robot import TEAM_MESSAGE, BoardWait, ClipsRobot
from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.agent import Agent
from sim_ctrl.protocol.client import sync_params
from sim_ctrl.protocol.sleep import ROUTINE_KINDS, Inbox, parse_news_machines, parse_not_news
from sim_ctrl.protocol.tasks import (
    Acquire,
    Prepare,
    Skill,
    Task,
    TaskAgent,
    WaitUntil,
    _Running,
)
from sim_ctrl.protocol.vocabulary import Team, machine_names
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup


def play(seed: int, cyan: Agent, magenta: Agent) -> dict[str, Any]:
    return Game(
        seed,
        TeamSetup("A", cyan, agent_name="A"),
        TeamSetup("B", magenta, agent_name="B"),
        RulesConfig.from_dict({"production_time": 300.0}),
    ).play()


GAMES = [(1, "greedy", "greedy"), (2, "pddl", "idle"), (3, "greedy", "pddl")]


@pytest.mark.parametrize(("seed", "cyan", "magenta"), GAMES)
def test_sleeping_agents_play_the_same_game(seed: int, cyan: str, magenta: str) -> None:
    asleep = play(seed, make_agent(cyan), make_agent(magenta))
    awake = play(seed, Awake(make_agent(cyan)), Awake(make_agent(magenta)))
    assert asleep["events"] == awake["events"]
    assert asleep["points"] == awake["points"]
    assert asleep["total-points"] == awake["total-points"]
    calls = [asleep["agents"][team]["calls"] for team in ("CYAN", "MAGENTA")]
    reference = [awake["agents"][team]["calls"] for team in ("CYAN", "MAGENTA")]
    assert all(c < r for c, r in zip(calls, reference, strict=True)), (calls, reference)


class Sleeper(Agent):
    """Sleeps until a fixed game time, recording when it is called."""

    def __init__(self, until: float):
        self.until = until
        self.calls: list[tuple[float, set[str]]] = []

    def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        self.calls.append((now, {m.get("method", "") for m in messages}))
        return []

    def sleep_until(self) -> float:
        return self.until


def test_a_sleeping_agent_gets_no_tick_before_its_time_and_then_the_current_state() -> None:
    sleeper = Sleeper(50.0)
    report = Game(4, TeamSetup("A", sleeper, agent_name="A"), None).play()
    before = [(t, kinds) for t, kinds in sleeper.calls if 0.0 < t < 50.0]
    assert before and all(kinds != {"game_state"} for _, kinds in before)  # news only
    ticks = [t for t, kinds in sleeper.calls if t >= 50.0 and "game_state" in kinds]
    assert ticks[0] == 50.0 and ticks[1] == 51.0  # awake again: every tick
    assert report["agents"]["CYAN"]["status"] == "OK"


def test_the_sdk_says_how_long_an_agent_sleeps() -> None:
    assert sync_params(Sleeper(0.0)) == {}
    assert sync_params(Sleeper(12.5)) == {"sleep_until": 12.5}
    assert sync_params(Sleeper(math.inf)) == {"sleep_until": "news"}
    greedy = make_agent("greedy")
    greedy.setup(Game(1, TeamSetup("A", None)).referee.hello(Team.CYAN))
    assert sync_params(greedy) == {}  # not yet running: awake
    idle = make_agent("idle")
    assert sync_params(idle) == {
        "sleep_until": "news",
        "not_news": ["order_info", "results", "robot_info", "skill_running", "team_message"],
        "news_machines": [],
    }


# ---- over TCP --------------------------------------------------------------------------
def batches(client: LineClient) -> list[set[str]]:
    """The methods of the messages before each step the client got."""
    out: list[set[str]] = []
    current: set[str] = set()
    for message in list(client.messages):
        method = message.get("method", "")
        if method == "step":
            out.append(current)
            current = set()
        else:
            current.add(method or "response")
    return out


def test_a_client_asleep_until_news_gets_no_tick_only_step_and_is_not_waited_for() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        sleeper = box.client(CYAN)
        sleeper.sync = lambda until=None: sleeper.send(  # type: ignore[method-assign]
            msg.request(msg.SYNC, {"sleep_until": "news"})
        )
        sleeper.start_autosync()
        awake = box.client(MAGENTA, autosync=True)
        report = box.join(WAIT)
    slept, woke = batches(sleeper), batches(awake)
    assert len(woke) > SHORT_GAME["production_time"]  # a step every game second at least
    # Only news wakes it: never a game_state alone, but for the end of the game.
    assert all(methods != {"game_state"} for methods in slept[1:-1])
    assert len(slept) < len(woke) / 2
    assert report["agents"]["CYAN"]["skipped_steps"] == 0


def test_sleep_until_must_be_a_game_time_or_news() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        cyan.next_step()
        answer = cyan.call("sync", {"sleep_until": "later"})
        assert answer["error"]["code"] == msg.INVALID_PARAMS
        assert "sleep_until" in answer["error"]["message"]
        cyan.start_autosync()
        box.join(WAIT)


def test_not_news_must_name_known_kinds() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        cyan.next_step()
        for bad in (["machine_info"], "results", [1]):
            answer = cyan.call("sync", {"sleep_until": "news", "not_news": bad})
            assert answer["error"]["code"] == msg.INVALID_PARAMS, bad
            assert "not_news" in answer["error"]["message"]
            assert "results" in answer["error"]["message"]  # says what is allowed
        cyan.start_autosync()
        box.join(WAIT)


# ---- sleeping through what one already knows (not_news) -----------------------------
def tick(t: float) -> dict[str, Any]:
    return msg.notification(msg.GAME_STATE, {"game_time": t})


def running(robot: str) -> dict[str, Any]:
    return msg.notification(msg.SKILL_STATUS, {"robot": robot, "id": 1, "status": "RUNNING"})


def test_an_inbox_holds_what_is_not_news_and_hands_it_on_in_order() -> None:
    inbox = Inbox()
    inbox.ask(math.inf, parse_not_news(["results", "skill_running", "robot_info"]))
    ack, info = msg.result(7, {"robot": "C-R1", "id": 1}), msg.notification("robot_info", {})
    current = tick(3.5)
    assert inbox.offer(1.0, [ack, running("C-R1"), info], lambda: current) is None
    assert inbox.offer(2.0, [tick(2.0)], lambda: current) is None  # the tick is dropped
    machines = msg.notification("machine_info", {})
    batch = inbox.offer(3.5, [machines], lambda: current)
    assert batch == [ack, running("C-R1"), info, current, machines]
    assert inbox.offer(4.0, [info], lambda: current) is None
    error = msg.error(8, msg.INVALID_PARAMS, "no")
    assert inbox.offer(4.0, [error], lambda: current) == [info, error]  # errors always wake
    assert inbox.offer(5.0, [info], lambda: current, final=True) == [info]  # the end wakes


def test_an_inbox_awake_or_without_not_news_gets_every_round() -> None:
    inbox = Inbox()
    assert inbox.offer(1.0, [tick(1.0)], lambda: tick(1.0)) == [tick(1.0)]
    inbox.ask(math.inf)
    ack = msg.result(7, {})
    assert inbox.offer(1.0, [ack], lambda: tick(1.0)) == [ack]  # an answer is news
    inbox.ask(5.0, frozenset({"results"}))
    assert inbox.offer(4.0, [ack], lambda: tick(4.0)) is None
    assert inbox.offer(5.0, [tick(5.0)], lambda: tick(5.0)) == [ack, tick(5.0)]
    # Awake, a listener gets every round of its team, with nothing of its own too
    # (a robot that waits for its teammates' answer to its claim); asleep, it does not.
    assert inbox.offer(6.0, [], lambda: tick(6.0)) == []
    inbox.ask(7.0)
    assert inbox.offer(6.0, [], lambda: tick(6.0)) is None


class Recorder(Agent):
    """Wraps an agent, passing on its sleep or not, and records what it hears."""

    def __init__(self, inner: Agent, sleeps: bool):
        self.inner, self.sleeps, self.name = inner, sleeps, inner.name
        self.heard: list[dict[str, Any]] = []

    def setup(self, hello: dict[str, Any]) -> None:
        self.inner.setup(hello)

    def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        self.heard += [m for m in messages if m.get("method") != msg.GAME_STATE]
        return self.inner.step(now, messages)

    def sleep_until(self) -> float:
        return self.inner.sleep_until() if self.sleeps else 0.0

    def not_news(self) -> Any:
        return self.inner.not_news() if self.sleeps else ()

    def news_machines(self) -> Any:
        return self.inner.news_machines() if self.sleeps else None


def test_what_an_agent_sleeps_through_reaches_it_later_in_order() -> None:
    asleep, awake = Recorder(make_agent("greedy"), True), Recorder(make_agent("greedy"), False)
    one = play(6, asleep, make_agent("idle"))
    other = play(6, awake, make_agent("idle"))
    assert one["events"] == other["events"]
    assert asleep.heard == awake.heard  # everything but the ticks, in the same order
    assert one["agents"]["CYAN"]["calls"] < 0.5 * other["agents"]["CYAN"]["calls"]


def test_sleeping_through_own_answers_saves_rounds() -> None:
    class Acks(Agent):
        """The reference agent, without not_news."""

        def __init__(self, inner: Agent):
            self.inner, self.name = inner, inner.name

        def setup(self, hello: dict[str, Any]) -> None:
            self.inner.setup(hello)

        def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
            return self.inner.step(now, messages)

        def sleep_until(self) -> float:
            return self.inner.sleep_until()

    for name in ("greedy", "pddl", "clips"):
        sleeping = play(7, make_agent(name), make_agent("idle"))
        woken = play(7, Acks(make_agent(name)), make_agent("idle"))
        assert sleeping["events"] == woken["events"], name
        calls = sleeping["agents"]["CYAN"]["calls"], woken["agents"]["CYAN"]["calls"]
        assert calls[0] < 0.85 * calls[1], (name, calls)


@pytest.mark.parametrize(
    ("seed", "cyan", "magenta"), [(5, "greedy", "pddl"), (6, "idle", "greedy")]
)
def test_a_tcp_game_takes_the_steps_of_the_game_in_process(
    seed: int, cyan: str, magenta: str
) -> None:
    """Also with the sleep of each kind of reference agent: until news, not_news,
    news_machines (greedy names the machines its robots wait on, idle none)."""
    rules = {"production_time": 240.0, "prepare_loss_probability": 0.1}
    in_process = Game(
        seed,
        TeamSetup("A", make_agent(cyan), agent_name="A"),
        TeamSetup("B", make_agent(magenta), agent_name="B"),
        RulesConfig.from_dict(rules),
    ).play()
    awake = Game(
        seed,
        TeamSetup("A", Awake(make_agent(cyan)), agent_name="A"),
        TeamSetup("B", Awake(make_agent(magenta)), agent_name="B"),
        RulesConfig.from_dict(rules),
    ).play()
    assert awake["events"] == in_process["events"]
    # Generous timeouts: a skipped step, or a team that says hello after the start,
    # on a busy machine would change the game.
    with running_refbox(seed=seed, rules=rules, step_timeout=30.0, start_timeout=30.0) as box:
        agents = [box.agent(cyan, CYAN), box.agent(magenta, MAGENTA)]
        report = box.join(6 * WAIT)
        for agent in agents:
            agent.join()
    assert report["events"] == in_process["events"]
    assert report["points"] == in_process["points"]
    for agent, team in zip(agents, ("CYAN", "MAGENTA"), strict=True):
        assert agent.summary is not None
        assert agent.summary.steps == in_process["agents"][team]["calls"], team
        assert agent.summary.steps < 0.6 * awake["agents"][team]["calls"], team


def test_a_robot_connection_sleeps_while_its_teammate_works() -> None:
    with running_refbox(rules=SHORT_GAME, robots_cyan=2) as box:
        worker = box.client(CYAN, role="robot", robot="C-R1")
        sleeper = box.client(CYAN, role="robot", robot="C-R2")
        sleeper.sync = lambda until=None: sleeper.send(  # type: ignore[method-assign]
            msg.request(
                msg.SYNC,
                {"sleep_until": "news", "not_news": ["results", "skill_running", "robot_info"]},
            )
        )
        sleeper.start_autosync()
        box.client(MAGENTA, autosync=True)
        worker.play_step(
            ("exec_skill", {"robot": "C-R1", "skill": 'drive_into_field{team="CYAN"}'})
        )
        worker.start_autosync()
        report = box.join(WAIT)
    worked, slept = batches(worker), batches(sleeper)
    assert len(worked) > SHORT_GAME["production_time"]  # awake: every game second
    assert len(slept) < len(worked) / 4
    # Woken only by news it would see: never by its teammate's skill or the robots'
    # moves alone (nor by the tick), but for the end of the game ...
    quiet = {"game_state", "robot_info", "skill_status", "response"}
    assert all(methods - quiet for methods in slept[1:-1]), slept
    # ... and what it slept through is not lost: the robots' moves reach it later.
    assert sleeper.notifications("robot_info")
    assert not [
        s for s in sleeper.notifications("skill_status") if s["robot"] != "C-R2"
    ]  # a robot hears only its own skills
    assert report["agents"]["CYAN"]["skipped_steps"] == 0


def test_clips_robots_in_process_sleep_each_on_its_own_and_play_the_same_game() -> None:
    def awake_clips() -> Agent:
        team = make_agent("clips")
        setup = team.setup

        def wake_all(hello: dict[str, Any]) -> None:
            setup(hello)
            for robot in team.robots.values():  # type: ignore[attr-defined]
                robot.sleep_until = lambda: 0.0
                robot.not_news = lambda: ()

        team.setup = wake_all  # type: ignore[method-assign]
        return Awake(team)

    sleeping = play(2, make_agent("clips"), make_agent("greedy"))
    woken = play(2, awake_clips(), make_agent("greedy"))
    assert sleeping["events"] == woken["events"]
    calls = sleeping["agents"]["CYAN"]["calls"], woken["agents"]["CYAN"]["calls"]
    assert calls[0] < 0.5 * calls[1], calls


def test_clips_robot_connections_play_the_game_of_clips_in_process() -> None:
    rules = {"production_time": 180.0, "prepare_loss_probability": 0.1}
    in_process = Game(
        3,
        TeamSetup("A", make_agent("clips"), agent_name="A"),
        TeamSetup("B", make_agent("greedy"), agent_name="B"),
        RulesConfig.from_dict(rules),
    ).play()
    with running_refbox(seed=3, rules=rules, step_timeout=30.0, start_timeout=30.0) as box:
        agents = []
        for n in (1, 2, 3):
            # One after the other: a step's requests are applied in connection order.
            agents.append(box.agent("clips", {**CYAN, "role": "robot", "robot": f"C-R{n}"}))
            wait_until(
                lambda n=n: any(c.robot == f"C-R{n}" for c in list(box.server.clients)),
                what=f"C-R{n} connected",
            )
        agents.append(box.agent("greedy", MAGENTA))
        report = box.join(6 * WAIT)
        steps = [agent.join().steps for agent in agents]
    assert report["events"] == in_process["events"]
    assert report["points"] == in_process["points"]
    # Each robot connection sleeps on its own: none takes every step of its team.
    assert max(steps[:3]) < in_process["agents"]["CYAN"]["calls"], steps


# ---- sleeping through other machines' changes (news_machines) -------------------------
def machine_info(states: dict[str, str]) -> dict[str, Any]:
    entries = [{"name": name, "state": state} for name, state in states.items()]
    return msg.notification(msg.MACHINE_INFO, {"team_color": "CYAN", "machines": entries})


def test_an_inbox_wakes_only_for_changes_of_the_machines_named() -> None:
    inbox = Inbox()
    current = tick(9.0)
    inbox.ask(math.inf, news_machines=frozenset({"C-DS"}))
    first = machine_info({"C-BS": "IDLE", "C-DS": "IDLE"})
    assert inbox.offer(1.0, [first], lambda: current) == [first]  # nothing to compare with
    bs = machine_info({"C-BS": "PROCESSING", "C-DS": "IDLE"})
    back = machine_info({"C-BS": "IDLE", "C-DS": "IDLE"})
    assert inbox.offer(2.0, [bs], lambda: current) is None  # another machine changed
    assert inbox.offer(3.0, [tick(3.0), back], lambda: current) is None
    ds = machine_info({"C-BS": "IDLE", "C-DS": "PREPARED"})
    # Each machine_info slept through comes later, as it was, in order.
    assert inbox.offer(4.0, [ds], lambda: current) == [bs, back, current, ds]
    # A change counts from the machine_info last offered, got or slept through ...
    inbox.ask(math.inf, news_machines=frozenset({"C-BS", "C-DS"}))
    assert inbox.offer(5.0, [ds], lambda: current) is None
    # ... also while awake, so that a listener falling asleep again compares right.
    inbox.ask(0.0)
    up = machine_info({"C-BS": "PROCESSING", "C-DS": "PREPARED"})
    assert inbox.offer(6.0, [up], lambda: current) == [ds, up]
    inbox.ask(math.inf, news_machines=frozenset({"C-BS"}))
    assert inbox.offer(7.0, [up], lambda: current) is None
    inbox.ask(math.inf)  # None: any machine_info is news, as without the filter
    assert inbox.offer(8.0, [up], lambda: current) == [up, up]
    inbox.ask(math.inf, frozenset({"order_info"}), frozenset())
    orders = msg.notification(msg.ORDER_INFO, {"orders": []})
    assert inbox.offer(9.0, [orders, bs], lambda: current) is None  # no machine is news


def test_news_machines_must_be_the_teams_own() -> None:
    cyan = machine_names(Team.CYAN)
    assert parse_news_machines(None, cyan) is None
    assert parse_news_machines([], cyan) == frozenset()
    assert parse_news_machines(["C-BS", "C-DS"], cyan) == {"C-BS", "C-DS"}
    for bad in ("C-BS", [1], ["M-BS"]):
        with pytest.raises(ValueError, match="news_machines") as error:
            parse_news_machines(bad, cyan)
        assert "C-BS, C-DS, C-RS1" in str(error.value)  # says which are allowed


def test_the_refbox_refuses_news_machines_that_are_not_the_teams() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        cyan = box.client(CYAN)
        box.client(MAGENTA, autosync=True)
        cyan.next_step()
        for bad in ("C-BS", ["M-RS1"], [None]):
            answer = cyan.call("sync", {"sleep_until": "news", "news_machines": bad})
            assert answer["error"]["code"] == msg.INVALID_PARAMS, bad
            assert "news_machines" in answer["error"]["message"]
            assert "C-RS1" in answer["error"]["message"]  # says what is allowed
        answer = cyan.call("sync", {"sleep_until": 1.0, "news_machines": ["C-RS1"]})
        assert "result" in answer
        cyan.start_autosync()
        box.join(WAIT)


def test_an_agent_naming_machines_not_its_own_is_refused_in_process_too() -> None:
    class Wrong(Sleeper):
        def news_machines(self) -> list[str]:
            return ["M-BS"]

    report = Game(4, TeamSetup("A", Wrong(math.inf), agent_name="A"), None).play()
    assert report["agents"]["CYAN"]["status"] == "CRASHED"
    assert "news_machines" in report["agents"]["CYAN"]["message"]


class Waiter(TaskAgent):
    NEWS_BY_ACTIONS = True
    NOT_NEWS = ROUTINE_KINDS


def nothing() -> Task:
    yield from ()


def test_a_task_agent_names_the_machines_its_robots_wait_on() -> None:
    agent = Waiter()
    agent.setup(Game(1, TeamSetup("A", None)).referee.hello(Team.CYAN))
    r1, r2, r3 = agent.robot_names

    def doing(**actions: Any) -> None:
        agent._tasks = {robot: _Running(nothing(), action) for robot, action in actions.items()}

    assert agent.news_machines() is None  # robots without a task choose from anything
    doing(**{r1: Skill(r1, "x"), r2: Skill(r2, "y"), r3: Acquire("lock")})
    assert agent.news_machines() == frozenset()
    assert agent.not_news() == ROUTINE_KINDS | {"order_info"}
    wait = WaitUntil(lambda w: False, wakes=math.inf, machines=("C-BS",))
    doing(**{r1: wait, r2: Prepare("C-DS", {"gate": 1}), r3: Skill(r3, "x")})
    assert agent.news_machines() == {"C-BS", "C-DS"}
    doing(**{r1: wait, r2: WaitUntil(lambda w: False, wakes=math.inf), r3: Skill(r3, "x")})
    assert agent.news_machines() is None  # a wait that may read anything
    assert agent.not_news() == ROUTINE_KINDS
    TaskAgent.setup(plain := TaskAgent(), Game(1, TeamSetup("A", None)).referee.hello(Team.CYAN))
    assert plain.news_machines() is None  # NEWS_BY_ACTIONS is the subclass's to say


def test_a_task_agent_sees_each_machine_info_it_slept_through_in_turn() -> None:
    game = Game(1, TeamSetup("A", None))
    agent = Waiter()
    agent.setup(game.referee.hello(Team.CYAN))
    game.start()
    agent.step(0.0, [game.game_state(Team.CYAN), machine_info_of(game, {"C-CS1": "PREPARED"})])
    agent.prepared["C-CS1"] = {"operation": "RETRIEVE_CAP"}
    # PREPARED, used, then DOWN: the prepare is forgotten although DOWN keeps it.
    used = machine_info_of(game, {"C-CS1": "PROCESSING"})
    down = machine_info_of(game, {"C-CS1": "DOWN"})
    agent.step(20.0, [used, down, game.game_state(Team.CYAN)])
    assert agent.prepared == {}


def test_greedy_takes_each_machine_info_it_slept_through_in_turn() -> None:
    game = Game(1, TeamSetup("A", None))
    greedy = make_agent("greedy")
    greedy.setup(game.referee.hello(Team.CYAN))
    game.start()
    start = [game.game_state(Team.CYAN), machine_info_of(game)]
    greedy.step(0.0, start)
    books = greedy.books  # type: ignore[attr-defined]
    books.slide["C-RS1"] = 2
    broke = machine_info_of(game, {"C-RS1": "BROKEN"})
    # Seen in one batch, the break and the repair still empty the slide (rules §3.8).
    greedy.step(40.0, [broke, machine_info_of(game), game.game_state(Team.CYAN)])
    assert books.slide["C-RS1"] == 0
    assert books.states["C-RS1"] == "IDLE"


def machine_info_of(game: Game, states: dict[str, str] | None = None) -> dict[str, Any]:
    """The team's machine_info now, with some states replaced."""
    info = game.referee.info(Team.CYAN, msg.MACHINE_INFO)
    for entry in info["machines"]:
        entry["state"] = (states or {}).get(entry["name"], entry["state"])
    return msg.notification(msg.MACHINE_INFO, info)


def test_a_clips_robot_hears_a_teammate_after_the_machine_states_it_slept_through() -> None:
    game = Game(1, TeamSetup("A", None))
    robot = ClipsRobot()
    robot.setup({**game.referee.hello(Team.CYAN), "role": "robot", "robot": "C-R1"})
    game.start()
    robot.step(0.0, [game.game_state(Team.CYAN), machine_info_of(game)])
    robot.board.slide["C-RS1"] = 2
    # RS1 broke (slept through: its slide is lost), then a teammate put a base on it.
    broke = machine_info_of(game, {"C-RS1": "BROKEN"})
    note = msg.notification(
        TEAM_MESSAGE, {"from": "C-R2", "message": {"kind": "slide", "rs": "C-RS1", "bases": 1}}
    )
    robot.step(40.0, [broke, game.game_state(Team.CYAN), note])
    assert robot.board.slide["C-RS1"] == 1  # in the order it happened


def test_the_clips_team_wakes_for_the_machines_any_robot_waits_on() -> None:
    team = make_agent("clips")
    team.setup(Game(1, TeamSetup("A", None)).referee.hello(Team.CYAN))
    robots = list(team.robots.values())  # type: ignore[attr-defined]
    answers: list[frozenset[str] | None] = [frozenset({"C-BS"}), frozenset(), frozenset({"C-DS"})]
    for robot, machines in zip(robots, answers, strict=True):
        robot.news_machines = lambda machines=machines: machines
    assert team.news_machines() == {"C-BS", "C-DS"}
    robots[1].news_machines = lambda: None
    assert team.news_machines() is None


def test_a_busy_clips_robot_sleeps_through_its_teammates_messages() -> None:
    game = Game(1, TeamSetup("A", None))
    robot = ClipsRobot()
    robot.setup({**game.referee.hello(Team.CYAN), "role": "robot", "robot": "C-R1"})
    assert "team_message" not in robot.not_news()  # choosing: the rules read the board
    robot._tasks = {"C-R1": _Running(nothing(), Skill("C-R1", "x"))}
    assert "team_message" in robot.not_news()
    robot._tasks = {"C-R1": _Running(nothing(), BoardWait(lambda w: False, wakes=math.inf))}
    assert "team_message" not in robot.not_news()  # waiting in line for a lock
    inbox = Inbox()
    inbox.ask(math.inf, parse_not_news(["team_message"]))
    note = msg.notification(TEAM_MESSAGE, {"from": "C-R2", "message": {"kind": "cap"}})
    assert inbox.offer(1.0, [note], lambda: tick(1.0)) is None
    assert inbox.offer(2.0, [running("C-R1")], lambda: tick(2.0)) == [note, running("C-R1")]
