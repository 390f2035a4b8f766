"""The `idle` agent: connects and does nothing, a baseline that scores 0."""

from __future__ import annotations

from sim_ctrl.agents.base import Agent


class IdleAgent(Agent):
    name = "idle"
