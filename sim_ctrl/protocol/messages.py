"""Message shapes shared by the referee and agents (JSON-RPC 2.0 style).

Agents receive *notifications* (`{"method": "game_state", "params": {...}}`)
and *responses* to their requests (`{"id": 3, "result": {...}}` or
`{"id": 3, "error": {"code": -32602, "message": "..."}}`); they send
*requests* (`{"method": "exec_skill", "params": {...}, "id": 3}`; without an
id, nothing is answered). The same dicts travel in process (the simulator
calls an agent's `step`) and on the wire (one JSON object per line).
"""

from __future__ import annotations

import math
import reprlib
import sys
from typing import Any

PROTOCOL_VERSION = "1.0"

# Notifications from the referee.
GAME_STATE = "game_state"
MACHINE_INFO = "machine_info"
ORDER_INFO = "order_info"
RING_INFO = "ring_info"
ROBOT_INFO = "robot_info"
SKILL_STATUS = "skill_status"
BEACON = "beacon"
TEAM_MESSAGE = "team_message"
"""A teammate's message on the team channel (refbox clients only; not in NOTIFICATIONS:
the referee has no infos of that kind)."""
NOTIFICATIONS = (GAME_STATE, MACHINE_INFO, ORDER_INFO, RING_INFO, ROBOT_INFO, SKILL_STATUS, BEACON)

# Requests from agents.
PREPARE_MACHINE = "prepare_machine"
EXEC_SKILL = "exec_skill"
CANCEL_SKILL = "cancel_skill"
SEND_BEACON = "send_beacon"
SEARCH_PATH = "search_path"
GET_PAIRWISE_COSTS = "get_pairwise_costs"
SYNC = "sync"
SEND_TEAM_MESSAGE = "send_team_message"
"""The team channel (refbox only): a small JSON message to the team's other clients."""
TEAM_MESSAGE_MAX_BYTES = 1024
"""Largest team message, as compact UTF-8 JSON (bytes)."""
TEAM_MESSAGES_PER_SECOND = 20
"""Team messages one client may send per game second."""
REQUESTS = (
    PREPARE_MACHINE,
    EXEC_SKILL,
    CANCEL_SKILL,
    SEND_BEACON,
    SEARCH_PATH,
    GET_PAIRWISE_COSTS,
    SYNC,
)

# JSON-RPC 2.0 error codes, plus two of ours in the implementation range.
PARSE_ERROR = -32700
INVALID_REQUEST = -32600
METHOD_NOT_FOUND = -32601
INVALID_PARAMS = -32602
INTERNAL_ERROR = -32603
"""The referee failed while handling this request: the request had no effect
(or only part of it), the game goes on."""
FORBIDDEN = -32001
"""The request names a robot or machine of the other team."""
NOT_RUNNING = -32002
"""The request needs the production phase to be running."""
RATE_LIMITED = -32003
"""Too many requests: this one was not applied."""

MAX_ID_NUMBER = 2**53
"""Largest magnitude of a numeric request id (the integers a JSON double holds exactly)."""
MAX_ID_LENGTH = 256
"""Longest string request id, characters."""


def notification(method: str, params: dict[str, Any]) -> dict[str, Any]:
    return {"method": method, "params": params}


def request(method: str, params: dict[str, Any], request_id: int | str | None = None) -> dict:
    message: dict[str, Any] = {"method": method, "params": params}
    if request_id is not None:
        message["id"] = request_id
    return message


def result(request_id: Any, value: Any) -> dict[str, Any]:
    return {"id": request_id, "result": value}


def error(request_id: Any, code: int, message: str) -> dict[str, Any]:
    return {"id": request_id, "error": {"code": code, "message": message}}


class RequestError(Exception):
    """Raised by a request handler; becomes an error response."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code
        self.message = message


def valid_id(value: Any) -> bool:
    """A request id the referee echoes: null, a string of at most MAX_ID_LENGTH
    characters or a finite number of magnitude at most MAX_ID_NUMBER."""
    if value is None:
        return True
    if isinstance(value, str):
        return len(value) <= MAX_ID_LENGTH
    return is_number(value) and abs(value) <= MAX_ID_NUMBER


_SHORT = reprlib.Repr()
_SHORT.maxlevel = 2
_SHORT.maxstring = 60
_SHORT.maxother = 60
_SHORT.maxlong = 40
_SHORT.maxlist = _SHORT.maxdict = _SHORT.maxtuple = 4


def short_repr(value: Any) -> str:
    """A bounded repr of a value a client sent, for error messages: long
    strings and numbers are cut and deep nesting is not followed."""
    return _SHORT.repr(value)


def is_number(value: Any) -> bool:
    """A finite JSON number (not a bool, NaN or infinity; an integer too large
    for a float, which JSON allows, is not one either)."""
    if type(value) is int:
        return -_FLOAT_MAX <= value <= _FLOAT_MAX
    return isinstance(value, NUMBER_TYPES) and not isinstance(value, bool) and math.isfinite(value)


NUMBER_TYPES = (int, float)
"""For isinstance: a tuple, not `int | float`, which makes a union object per call."""
_FLOAT_MAX = sys.float_info.max
