"""The `idle` agent: connects and does nothing, a baseline that scores 0."""

from __future__ import annotations

import math

from sim_ctrl.agents.base import Agent


class IdleAgent(Agent):
    name = "idle"

    def sleep_until(self) -> float:
        """Nothing to do, ever: wake only for news (it ignores that too)."""
        return math.inf
