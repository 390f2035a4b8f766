"""Property-based fuzzing of the request path in process (hypothesis).

Whatever one team sends — any line of bytes, any JSON, any method with any
parameters, well-formed skill strings aimed anywhere — the line decoder raises
nothing but `WireError`, the referee answers with a result or a JSON-RPC
error that encodes as strict JSON, and the game keeps running: its clock
moves on and the other team's robots and machines are untouched. A few
thousand cases run in CI in some seconds; `benchmarks/fuzz_refbox.py` does the
same over TCP with 100,000 messages.
"""

from __future__ import annotations

import json
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.vocabulary import Team
from sim_ctrl.protocol.wire import WireError, decode, encode
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup

CASES = 2000
"""Examples per property in CI (a few thousand, in seconds)."""

ROBOTS = ["C-R1", "C-R2", "C-R3", "M-R1", "M-R2", "M-R3"]
MACHINES = [f"{p}-{m}" for p in "CM" for m in ("BS", "DS", "RS1", "RS2", "CS1", "CS2")]
NODES = [f"{m}-{side}" for m in MACHINES for side in "IO"] + ["C-ins-in", "M-ins-in", "WP-1"]

json_scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=40)
)
json_values = st.recursive(
    json_scalars,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)
names = st.sampled_from(ROBOTS + MACHINES + NODES) | st.text(max_size=12)
skill_values = (
    st.sampled_from(NODES + MACHINES).map(json.dumps)
    | st.sampled_from(["LEFT", "MIDDLE", "RIGHT", "input", "output", "CYAN", "MAGENTA"]).map(
        json.dumps
    )
    | st.sampled_from(["true", "false", "0", "-1", "1e308", "9" * 400, "3.5"])
)
skill_strings = st.builds(
    lambda name, args: name + "{" + ", ".join(f"{key}={value}" for key, value in args) + "}",
    st.sampled_from(
        ["drive_into_field", "ppgoto", "get_product_from", "bring_product_to", "ax12gripper", "x"]
    ),
    st.lists(
        st.tuples(
            st.sampled_from(["team", "wait", "place", "shelf", "side", "slide", "command", "q"]),
            skill_values,
        ),
        max_size=4,
    ),
) | st.text(max_size=60)
param_values = {
    "robot": names,
    "machine": names,
    "skill": skill_strings,
    "side": st.sampled_from(["INPUT", "OUTPUT", "input", "x"]) | json_values,
    "color": st.sampled_from(["BASE_RED", "BASE_BLACK", "BASE_SILVER"]) | json_values,
    "ring_color": st.sampled_from(["RING_BLUE", "RING_GREEN"]) | json_values,
    "operation": st.sampled_from(["RETRIEVE_CAP", "MOUNT_CAP"]) | json_values,
    "gate": st.integers(min_value=-5, max_value=10**20) | json_values,
    "pose": st.fixed_dictionaries({"x": json_scalars, "y": json_scalars}) | json_values,
    "from": names | json_values,
    "to": names | json_values,
    "nodes": st.lists(names, max_size=6) | json_values,
    "until": json_scalars,
}
params = (
    st.fixed_dictionaries({}, optional={key: strategy for key, strategy in param_values.items()})
    | json_values
)
requests = st.fixed_dictionaries(
    {"method": st.sampled_from([*msg.REQUESTS, "hello", "status", "teleport"]) | json_values},
    optional={"params": params, "id": json_values, "jsonrpc": st.sampled_from(["2.0", "1.0"])},
)


def new_game() -> Game:
    rules = RulesConfig(production_time=10**7)  # thousands of cases, never over
    game = Game(5, TeamSetup("A", remote=True), TeamSetup("B", remote=True), rules)
    game.start()
    return game


def magenta_state(game: Game) -> Any:
    """MAGENTA's robots, and its machines' states (planned DOWN periods aside)."""
    robots = [r.info() for r in game.robots.values() if r.team is Team.MAGENTA]
    states = {str(m.state) for m in game.machines_of(Team.MAGENTA)} - {"DOWN"}
    return robots, states


GAME = new_game()
MAGENTA_AT_START = magenta_state(GAME)


@settings(max_examples=CASES, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.binary(max_size=200) | requests.map(lambda r: json.dumps(r).encode()))
def test_any_line_is_decoded_or_refused_with_a_wire_error(line: bytes) -> None:
    try:
        message = decode(line)
    except WireError as error:
        assert error.code in (msg.PARSE_ERROR, msg.INVALID_REQUEST)
        encode(msg.error(error.request_id, error.code, error.message))
        return
    assert isinstance(message, dict)
    assert msg.valid_id(message.get("id"))


@settings(max_examples=CASES, deadline=None, suppress_health_check=list(HealthCheck))
@given(requests)
def test_any_request_of_one_team_is_answered_and_the_game_goes_on(request: dict[str, Any]) -> None:
    game = GAME
    before = game.now
    response = game.handle_request(Team.CYAN, request)
    if response is not None:
        line = encode(response)  # strict JSON: no NaN, no unencodable id
        assert len(line) < 16 * 1024
        if "error" in response:
            assert response["error"]["code"] != msg.INTERNAL_ERROR, response
    game.engine.run_until(game.now + 0.25)
    assert game.now > before
    assert game.running
    # CYAN's requests never move a MAGENTA robot nor change a MAGENTA machine.
    assert magenta_state(game) == MAGENTA_AT_START
