"""Sleeping through rounds: what one listener of a team is woken by.

A listener is whatever hears a team's news and answers each round it gets:
an agent in process (`sim_ctrl.sim.game.Game`), one connection to the
refbox (`sim_ctrl.refbox.clock`), one robot of the in-process `clips` team
(`sim_ctrl.agents.clips.team`). Its `Inbox` holds what it asked with its
last step or `sync`: `sleep_until` (a game time, `math.inf` for "news")
and `not_news`, kinds of messages that do not wake it. `offer` decides, for
one round's messages, whether the listener is due (it gets them, after what
it slept through) or sleeps on (they are held back, in order; a periodic
game_state is dropped, and the next batch starts with the current one).
All three places use this class, so a game is the same in process and over
TCP, event for event (docs/protocol.md "Sleeping through the clock tick").
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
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
NOT_NEWS_KINDS = (RESULTS, SKILL_RUNNING, ROBOT_INFO)
"""The vocabulary of `sync`'s `not_news` (and of `Agent.not_news`)."""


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
    held: list[Message] = field(default_factory=list)
    """Messages of rounds it slept through, for its next batch."""
    owed: bool = False
    """A game_state was dropped while it slept: its next batch starts with the current one."""

    def ask(self, sleep_until: float, not_news: Iterable[str] = ()) -> None:
        """What the listener said after its step (`sync`'s sleep_until and not_news)."""
        self.sleep_until = sleep_until
        self.not_news = not_news if isinstance(not_news, frozenset) else frozenset(not_news)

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
            not_news = self.not_news
            if not any(is_news(m, not_news) for m in messages):
                for message in messages:
                    if message.get("method") == msg.GAME_STATE:
                        self.owed = True
                    else:
                        self.held.append(message)
                return None
        batch = self.held
        self.held = []
        if self.owed:
            self.owed = False
            if not any(m.get("method") == msg.GAME_STATE for m in messages):
                batch.append(game_state())
        batch.extend(messages)
        return batch
