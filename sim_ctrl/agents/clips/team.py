"""The `clips` agent as the registry hands it out: one CLIPS robot per robot.

Over the wire each robot pod runs `rcll-agent clips --role robot --robot
C-R1 ...`: the refbox's hello says `role: robot`, and `ClipsAgent` is a thin
shell around that robot's `ClipsRobot`. Given the whole team (in process,
or `--role central`), it runs one `ClipsRobot` per robot and plays the
refbox's part between them: each hears only its own robot's skill_status
and the answers to its own requests, and a team message one of them sends
reaches the others with the next step, as `team_message` from that robot —
what the refbox's team channel does (docs/protocol.md). Each robot sleeps on
its own, as a robot connection does (`sim_ctrl.protocol.sleep.Inbox`): it is
stepped only when what it hears wakes it. So the in-process games of the
tests and benchmarks play the same distributed agent.
"""

from __future__ import annotations

from typing import Any

from sim_ctrl.agents.clips.robot import TEAM_MESSAGE, TEAM_SEND, ClipsRobot
from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.agent import Agent
from sim_ctrl.protocol.sleep import Inbox

SYNC_ID = "clips-team-sync"
"""Id of the sync request that makes the game call us again at the same instant
when a team message waits for delivery."""


class ClipsAgent(Agent):
    """One `ClipsRobot` per robot this connection drives."""

    name = "clips"

    def __init__(self) -> None:
        self.robots: dict[str, ClipsRobot] = {}
        self._mail: dict[str, list[dict[str, Any]]] = {}
        self._inboxes: dict[str, Inbox] = {}
        self._game_state: dict[str, Any] = msg.notification(msg.GAME_STATE, {})
        """The latest game_state heard: the current one for a robot that slept through one."""

    def setup(self, hello: dict[str, Any]) -> None:
        own = [hello["robot"]] if hello.get("role") == "robot" else list(hello["robots"])
        for robot in own:
            agent = ClipsRobot()
            agent.setup({**hello, "role": "robot", "robot": robot})
            self.robots[robot] = agent
            self._mail[robot] = []
            self._inboxes[robot] = Inbox()

    def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        if len(self.robots) == 1:
            [agent] = self.robots.values()
            return agent.step(now, messages)
        inboxes = {robot: self._mail[robot] for robot in self.robots}
        self._mail = {robot: [] for robot in self.robots}
        final = False
        for message in messages:
            if message.get("method") == msg.GAME_STATE:
                self._game_state = message
                final = message.get("params", {}).get("phase") != "PRODUCTION"
            if message.get("method") is None:
                request_id = message.get("id")
                if request_id == SYNC_ID:
                    continue
                robot, _, original = str(request_id).partition(":")
                if robot in inboxes:
                    inboxes[robot].append({**message, "id": int(original)})
                continue
            if message.get("method") == msg.SKILL_STATUS:
                robot = message.get("params", {}).get("robot")
                if robot in inboxes:
                    inboxes[robot].append(message)
                continue
            for inbox in inboxes.values():
                inbox.append(message)
        out: list[dict[str, Any]] = []
        for robot, agent in self.robots.items():
            sleep = self._inboxes[robot]
            batch = sleep.offer(now, inboxes[robot], lambda: self._game_state, final=final)
            if batch is None:
                continue  # it sleeps through this round, as its robot connection would
            requests = agent.step(now, batch)
            machines = agent.news_machines()
            sleep.ask(
                float(agent.sleep_until()),
                agent.not_news(),
                None if machines is None else frozenset(machines),
            )
            for request in requests:
                if request.get("method") == TEAM_SEND:
                    note = msg.notification(
                        TEAM_MESSAGE, {"from": robot, "message": request["params"]["message"]}
                    )
                    for other in self.robots:
                        if other != robot:
                            self._mail[other].append(note)
                    continue
                if "id" in request:
                    request = {**request, "id": f"{robot}:{request['id']}"}
                out.append(request)
        if any(self._mail.values()):
            out.append(msg.request(msg.SYNC, {}, SYNC_ID))
        return out

    def not_news(self) -> frozenset[str]:
        """What wakes none of the robots."""
        kinds = [frozenset(robot.not_news()) for robot in self.robots.values()]
        return frozenset.intersection(*kinds) if kinds else frozenset()

    def news_machines(self) -> frozenset[str] | None:
        """The machines whose changes wake any of the robots (None: any machine)."""
        machines: set[str] = set()
        for robot in self.robots.values():
            theirs = robot.news_machines()
            if theirs is None:
                return None
            machines.update(theirs)
        return frozenset(machines)

    def sleep_until(self) -> float:
        """The earliest of the robots' answers; 0.0 while a team message waits."""
        if any(self._mail.values()):
            return 0.0
        return min((robot.sleep_until() for robot in self.robots.values()), default=0.0)
