"""The refbox's team channel: teammates' clients talk to each other, and only them.

A robot pod (or any client of a team) sends
`{"method": "send_team_message", "params": {"message": <JSON value>}, "id": n}`;
every *other* client of the same team receives
`{"method": "team_message", "params": {"from": "C-R1", "message": ...}}`
("from" is the sender's robot, or "central"). The other team and controllers
never see it. A message is at most `TEAM_MESSAGE_MAX_BYTES` as compact JSON,
and a client may send `TEAM_MESSAGES_PER_SECOND` per game second; beyond
either the request gets an error and nothing is sent. In lockstep the
message is delivered when the step ends (with the game-changing requests),
so the teammates hear it in their next step at the same game instant; the
answer is `{"delivered": <number of teammates' clients>}`.

`RefboxServer` (server.py) calls `check` when the request arrives and
`deliver` when it is applied; this module knows nothing of sockets.
"""

from __future__ import annotations

import json
from typing import Any

from sim_ctrl.protocol import messages as msg


class TeamChannelError(Exception):
    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code
        self.message = message


class TeamChannel:
    """Limits and addressing of team messages for one game."""

    def __init__(
        self,
        max_bytes: int = msg.TEAM_MESSAGE_MAX_BYTES,
        per_second: int = msg.TEAM_MESSAGES_PER_SECOND,
    ):
        self.max_bytes = max_bytes
        self.per_second = per_second
        self._sent: dict[int, tuple[int, int]] = {}
        """id(client) -> (game second, messages sent in it)."""

    def check(self, client_key: int, params: Any, game_time: float) -> None:
        """Validate a send at `game_time` and count it against the client's rate.

        Raises:
            TeamChannelError: bad params, too large, or over the rate.
        """
        if not isinstance(params, dict) or "message" not in params:
            raise TeamChannelError(msg.INVALID_PARAMS, 'params must be {"message": <JSON value>}')
        size = len(json.dumps(params["message"], separators=(",", ":")).encode())
        if size > self.max_bytes:
            raise TeamChannelError(
                msg.INVALID_PARAMS,
                f"team message is {size} bytes; at most {self.max_bytes} bytes are sent",
            )
        second = int(game_time)
        last, count = self._sent.get(client_key, (second, 0))
        if last != second:
            count = 0
        if count >= self.per_second:
            raise TeamChannelError(
                msg.RATE_LIMITED,
                f"at most {self.per_second} team messages per game second; this one was not sent",
            )
        self._sent[client_key] = (second, count + 1)

    @staticmethod
    def note(sender: str, params: dict[str, Any]) -> dict[str, Any]:
        """The notification the teammates get."""
        return msg.notification(msg.TEAM_MESSAGE, {"from": sender, "message": params["message"]})
