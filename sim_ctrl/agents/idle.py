"""The `idle` agent: connects and does nothing, a baseline that scores 0."""

from __future__ import annotations

import math

from sim_ctrl.agents.base import Agent
from sim_ctrl.protocol.sleep import NOT_NEWS_KINDS


class IdleAgent(Agent):
    name = "idle"

    def sleep_until(self) -> float:
        """Nothing to do, ever: wake only for news (it ignores that too)."""
        return math.inf

    def not_news(self) -> tuple[str, ...]:
        return NOT_NEWS_KINDS

    def news_machines(self) -> frozenset[str]:
        return frozenset()  # no machine's change either
