"""Sleeping through rounds: what one listener of a team is woken by.

A listener is whatever hears a team's news and answers each round it gets:
an agent in process (`sim_ctrl.sim.game.Game`), one connection to the
refbox (`sim_ctrl.refbox.clock`), one robot of the in-process `clips` team
(`sim_ctrl.agents.clips.team`). Its `Inbox` holds what it asked with its
last step or `sync`: `sleep_until` (a game time, `math.inf` for "news"),
`not_news`, kinds of messages that do not wake it, and `news_machines`, the
machines whose changes are news (None: any machine's). `offer` decides, for
one round's messages, whether the listener is due (it gets them, after what
it slept through) or sleeps on (they are held back, in order; a periodic
game_state is dropped, and the next batch starts with the current one).
All three places use this class, so a game is the same in process and over
TCP, event for event (docs/protocol.md "Sleeping through the clock tick").
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, field
from typing import Any

from sim_ctrl.protocol import messages as msg

Message = dict[str, Any]

RESULTS = "results"
"""Successful answers to the listener's own requests (errors always wake)."""
SKILL_RUNNING = "skill_running"
"""`skill_status` with status RUNNING: a skill of the team started."""
ROBOT_INFO = msg.ROBOT_INFO
"""`robot_info`: a robot of the team moved, grabbed or dropped, a skill changed."""
ORDER_INFO = msg.ORDER_INFO
"""`order_info`: an order was activated, or one of ours was delivered."""
TEAM_MESSAGE = msg.TEAM_MESSAGE
"""`team_message`: what a teammate said on the team channel."""
NOT_NEWS_KINDS = (RESULTS, SKILL_RUNNING, ROBOT_INFO, ORDER_INFO, TEAM_MESSAGE)
"""The vocabulary of `sync`'s `not_news` (and of `Agent.not_news`)."""
ROUTINE_KINDS = frozenset({RESULTS, SKILL_RUNNING, ROBOT_INFO})
"""The kinds that follow from the team's own requests (answers, skills
starting, robots moving): what an agent that waits for their outcome skips."""


def parse_not_news(value: Any) -> frozenset[str]:
    """The kinds of a `not_news` value: a list of NOT_NEWS_KINDS (None: none).

    Raises:
        ValueError: not a list of those names (the message says what is allowed).
    """
    if value is None:
        return frozenset()
    allowed = ", ".join(f'"{kind}"' for kind in NOT_NEWS_KINDS)
    if not isinstance(value, list) or not all(isinstance(kind, str) for kind in value):
        raise ValueError(f"not_news must be a list of message kinds: {allowed}")
    unknown = sorted(set(value) - set(NOT_NEWS_KINDS))
    if unknown:
        raise ValueError(f"not_news: unknown kind {unknown[0]!r}; known kinds: {allowed}")
    return frozenset(value)


def parse_news_machines(value: Any, machines: Collection[str]) -> frozenset[str] | None:
    """The machines of a `news_machines` value: a list of names among `machines`
    (the team's own, the ones machine_info tells it about); None: any machine.

    Raises:
        ValueError: not such a list (the message says what is allowed).
    """
    if value is None:
        return None
    known = ", ".join(machines) or "none"
    if not isinstance(value, list) or not all(isinstance(name, str) for name in value):
        raise ValueError(f"news_machines must be a list of the team's machines: {known}")
    unknown = sorted(set(value) - set(machines))
    if unknown:
        raise ValueError(
            f"news_machines: {unknown[0]!r} is not one of the team's machines: {known}"
        )
    return frozenset(value)


def machines_changed(before: Message | None, after: Message, names: frozenset[str] | None) -> bool:
    """Whether one of `names` (None: any machine) differs in the machine_info
    `after` from the machine_info `before` (None: there was none: it did)."""
    if before is None:
        return True
    old = {entry.get("name"): entry for entry in before["params"]["machines"]}
    return any(
        (names is None or entry.get("name") in names) and old.get(entry.get("name")) != entry
        for entry in after["params"]["machines"]
    )


def is_news(message: Message, not_news: frozenset[str]) -> bool:
    """Whether `message` wakes a sleeping listener that declared `not_news`.
    The periodic game_state never does; an error always does."""
    method = message.get("method")
    if method is None:
        return "error" in message or RESULTS not in not_news
    if method == msg.GAME_STATE:
        return False
    if method == msg.SKILL_STATUS:
        params = message.get("params")
        running = isinstance(params, dict) and params.get("status") == "RUNNING"
        return not (running and SKILL_RUNNING in not_news)
    return method not in not_news


@dataclass(eq=False)
class Inbox:
    """One listener's sleep: what it asked for, and what it slept through."""

    sleep_until: float = 0.0
    """Game time before which only news wakes it (0.0: every round; inf: "news")."""
    not_news: frozenset[str] = frozenset()
    """Kinds (NOT_NEWS_KINDS) that do not wake it while it sleeps."""
    news_machines: frozenset[str] | None = None
    """While it sleeps, a machine_info wakes it only if one of these machines
    changed (None: any machine)."""
    machine_info: Message | None = None
    """The last machine_info it was offered (got or slept through): what a
    change is measured against."""
    held: list[Message] = field(default_factory=list)
    """Messages of rounds it slept through, for its next batch."""
    owed: bool = False
    """A game_state was dropped while it slept: its next batch starts with the current one."""

    def ask(
        self,
        sleep_until: float,
        not_news: Iterable[str] = (),
        news_machines: frozenset[str] | None = None,
    ) -> None:
        """What the listener said after its step (`sync`'s sleep_until, not_news
        and news_machines)."""
        self.sleep_until = sleep_until
        self.not_news = not_news if isinstance(not_news, frozenset) else frozenset(not_news)
        self.news_machines = news_machines

    def asleep(self, now: float) -> bool:
        return now < self.sleep_until

    def offer(
        self,
        now: float,
        messages: list[Message],
        game_state: Callable[[], Message],
        final: bool = False,
    ) -> list[Message] | None:
        """A round of the listener's team, with the `messages` it hears (maybe
        none): the batch it gets now (awake, it gets every round of its team,
        with nothing of its own too), or None when it sleeps through the round.

        Args:
            game_state: makes the current game_state notification (owed after a
                dropped one, unless the round brings one).
            final: the game is over: everything is delivered.
        """
        if not final and now < self.sleep_until:
            if not self._news(messages):
                for message in messages:
                    if message.get("method") == msg.GAME_STATE:
                        self.owed = True
                    else:
                        self.held.append(message)
                return None
        elif self.news_machines is not None or self.machine_info is not None:
            self._seen_machines(messages)
        batch = self.held
        self.held = []
        if self.owed:
            self.owed = False
            if not any(m.get("method") == msg.GAME_STATE for m in messages):
                batch.append(game_state())
        batch.extend(messages)
        return batch

    def _news(self, messages: list[Message]) -> bool:
        """Whether a round's messages wake the sleeping listener; notes their
        machine_info (a change is measured from the one it was last offered)."""
        not_news = self.not_news
        machines = self.news_machines
        news = False
        for message in messages:
            if message.get("method") == msg.MACHINE_INFO:
                if not news:
                    news = machines is None or machines_changed(
                        self.machine_info, message, machines
                    )
                self.machine_info = message
            elif not news:
                news = is_news(message, not_news)
        return news

    def _seen_machines(self, messages: list[Message]) -> None:
        """Note the machine_info of a round the listener gets (awake)."""
        for message in messages:
            if message.get("method") == msg.MACHINE_INFO:
                self.machine_info = message
