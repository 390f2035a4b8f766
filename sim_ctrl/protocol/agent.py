"""The interface every agent implements, in process or behind the wire.

The simulator calls `setup(hello)` once before production starts, then
`step(now, messages)` at every game instant where the team has news (at
least once per game second, with the game_state notification). The messages
are notifications and responses as in `sim_ctrl.protocol.messages`; the
returned list holds requests. An agent that raises is marked CRASHED in the
report and is not called again; the game goes on.

After each `step` the simulator asks `sleep_until()`: an agent with nothing
to do until something happens (every robot busy with a skill, say) answers
a game time, or `math.inf`, and is not called for rounds whose only news is
the periodic game_state before that time. While it sleeps, `not_news()`
names kinds of messages that do not wake it either (the answers to its own
requests, a skill's start, robot_info, order_info: `sim_ctrl.protocol.sleep`)
and `news_machines()` the machines whose changes do (a machine_info about
others does not); what it sleeps through is handed to its next step, in
order. Over TCP the client SDK sends the same answers with its `sync`, and
the refbox skips the same rounds, so a game is the same in process and over
the wire.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Any

Message = dict[str, Any]


class Agent:
    """Base class: does nothing. Subclasses override `setup` and `step`."""

    name = "agent"

    def setup(self, hello: Message) -> None:
        """Receive the team, robots, game configuration and navgraph."""

    def step(self, now: float, messages: list[Message]) -> list[Message]:
        """React to `messages` at game time `now`; return requests to send."""
        return []

    def sleep_until(self) -> float:
        """Game time before which a round that brings only the periodic
        game_state need not call `step` (asked after every step; `math.inf`:
        only other news wakes the agent). The default 0.0 means every round.

        Answer only what is safe: the skipped rounds' game_state is not lost
        (the next step gets the current one), but the agent does not see
        time pass in between.
        """
        return 0.0

    def not_news(self) -> Collection[str]:
        """Kinds of messages (`sim_ctrl.protocol.sleep.NOT_NEWS_KINDS`) that do
        not wake the agent while it sleeps (asked after every step, with
        `sleep_until`): "results" (successful answers to its requests),
        "skill_running" (a skill started), "robot_info". The default: none.

        Name only what the agent does nothing on while asleep: those messages
        come with its next step, after the ones of the rounds it slept through.
        """
        return ()

    def news_machines(self) -> Collection[str] | None:
        """While the agent sleeps, the machines (of its team) whose changes wake
        it: a machine_info in which none of them changed does not (asked after
        every step, with `sleep_until`). The default None: any change wakes it.

        The machine_info it sleeps through comes with its next step, each as it
        was, in order: an agent that names machines must not mind learning of
        the others' changes late (each state, but at the later step's time).
        """
        return None
