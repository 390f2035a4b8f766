"""Reference agents, and the registry that finds them by name.

An agent is a class with `setup(hello)` and `step(now, messages) -> commands`
(`sim_ctrl.agents.base.Agent`). Agents depend only on `sim_ctrl.protocol`.
"""

from __future__ import annotations

from collections.abc import Callable

from sim_ctrl.agents.base import Agent

AgentFactory = Callable[[], Agent]


def _idle() -> Agent:
    from sim_ctrl.agents.idle import IdleAgent

    return IdleAgent()


def _greedy() -> Agent:
    from sim_ctrl.agents.greedy import GreedyAgent

    return GreedyAgent()


def _pddl() -> Agent:
    from sim_ctrl.agents.pddl.agent import PddlAgent

    return PddlAgent()


def _clips() -> Agent:
    from sim_ctrl.agents.clips.team import ClipsAgent

    return ClipsAgent()


AGENTS: dict[str, AgentFactory] = {
    "idle": _idle,
    "greedy": _greedy,
    "pddl": _pddl,
    "clips": _clips,
}


def make_agent(name: str) -> Agent:
    """Instantiate the reference agent `name`.

    Raises:
        KeyError: no such agent; the message lists the known ones.
    """
    try:
        factory = AGENTS[name]
    except KeyError:
        raise KeyError(
            f"unknown agent {name!r}; known agents: {', '.join(sorted(AGENTS))}"
        ) from None
    return factory()
