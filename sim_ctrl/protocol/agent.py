"""The interface every agent implements, in process or behind the wire.

The simulator calls `setup(hello)` once before production starts, then
`step(now, messages)` at every game instant where the team has news (at
least once per game second, with the game_state notification). The messages
are notifications and responses as in `sim_ctrl.protocol.messages`; the
returned list holds requests. An agent that raises is marked CRASHED in the
report and is not called again; the game goes on.
"""

from __future__ import annotations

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
