"""What a following controller hears of the field (refbox/spectator.py), over real
sockets: one game_setup as the report lists the field, game_events that are
entries of the report's event log (nothing the report does not hold), orders only
once activated, at most one entry per machine / robot drive / robot load per game
second and each the latest of its kind when sent; a controller with
`"follow": false` hears none of it.
"""

from __future__ import annotations

import itertools
import json
from collections import defaultdict
from typing import Any

from refbox_helpers import CONTROLLER, CYAN, MAGENTA, SHORT_GAME, running_refbox, wait_until

from sim_ctrl.refbox.spectator import SpectatorFeed, _key, _public

SETUP_MACHINE_FIELDS = {"name", "team", "type", "zone", "pose"}


Heard = list[dict[str, Any]]


def play_followed(seed: int = 3) -> tuple[Heard, Heard, dict[str, Any]]:
    """A lockstep greedy vs greedy game with a following and a non-following
    controller: (what the follower heard, what the other heard, the report)."""
    with running_refbox(rules=SHORT_GAME, start="manual", seed=seed) as box:
        follower = box.client()
        follower.hello(**CONTROLLER)
        quiet = box.client()
        quiet.result("hello", {**CONTROLLER, "follow": False})
        box.agent("greedy", CYAN)
        box.agent("greedy", MAGENTA)
        # Started before both agents said hello, a team would miss the start (and
        # the game's events would depend on how fast the agents came up).
        wait_until(lambda: not quiet.result("status")["missing"], what="both agents' hello")
        follower.result("start_game")
        follower.wait_for(lambda m: m.get("method") == "game_over")
        quiet.wait_for(lambda m: m.get("method") == "game_over")
        report = json.loads(json.dumps(box.join()))
        return list(follower.messages), list(quiet.messages), report


def test_a_follower_hears_the_field_as_the_report_has_it() -> None:
    heard, quiet, report = play_followed()
    methods = [m.get("method") for m in heard]
    assert methods.count("game_setup") == 1
    assert methods.index("game_setup") < methods.index("game_events")
    setup = next(m["params"] for m in heard if m.get("method") == "game_setup")
    assert setup["teams"] == report["teams"]
    assert setup["navgraph"] == report["navgraph"]
    assert setup["robots"] == report["robots"]
    # the field as the report lists it, without productions, down periods, ring colours
    assert setup["machines"] == [
        {k: m[k] for k in SETUP_MACHINE_FIELDS} for m in report["machines"]
    ]
    assert len(setup["machines"]) == 12 and len(setup["robots"]) == 6
    assert not {"game_setup", "game_events"} & {m.get("method") for m in quiet}


def test_game_events_are_report_entries_bounded_in_rate_and_the_latest() -> None:
    heard, _, report = play_followed()
    batches = [m["params"] for m in heard if m.get("method") == "game_events"]
    assert batches
    log = report["events"]
    public = [_public(e) for e in log]
    sent_at: dict[tuple[str, str], list[float]] = defaultdict(list)
    kinds = set()
    for batch in batches:
        when = batch["game_time"]
        for event in batch["events"]:
            assert event in public, event  # nothing the report does not hold
            assert event["t"] <= when
            kinds.add(event["type"])
            key = _key(event)
            if key is None:
                assert event["type"] in ("delivery", "order_activated")
                continue
            sent_at[key].append(when)
            # the latest of its kind: no later entry of the same subject by then
            later = [e for e in log if _key(e) == key and event["t"] < e["t"] <= when]
            assert later == [], (event, later)
        for order in batch["orders"]:
            recorded = next(o for o in report["orders"] if o["id"] == order["id"])
            assert order["activate-at"] <= when
            assert {**order, "quantity-delivered": None} == {
                **recorded,
                "quantity-delivered": None,
            }
    assert {"machine_state", "drive", "skill", "order_activated"} <= kinds
    for key, times in sent_at.items():
        gaps = [b - a for a, b in itertools.pairwise(times)]
        assert all(gap >= 1.0 - 1e-9 for gap in gaps), (key, gaps)  # once per game second
    # every order activated by the last batch was told, each once
    last = batches[-1]["game_time"]
    told = [o["id"] for b in batches for o in b["orders"]]
    assert sorted(told) == sorted(o["id"] for o in report["orders"] if o["activate-at"] <= last)
    # every delivery made by then was told
    deliveries = [e for b in batches for e in b["events"] if e["type"] == "delivery"]
    assert len(deliveries) == len([d for d in report["deliveries"] if d["game-time"] <= last])


def test_a_skill_entry_is_sent_without_its_id_and_message() -> None:
    event = {
        "t": 1.0,
        "type": "skill",
        "robot": "C-R1",
        "id": 4,
        "skill": 'get_product_from{place="C-BS", side="OUTPUT"}',
        "status": "FINAL",
        "message": "done",
    }
    assert _public(event) == {k: event[k] for k in ("t", "type", "robot", "skill", "status")}
    assert _key(event) == ("load", "C-R1")
    assert _key({**event, "status": "RUNNING"}) is None
    assert _key({**event, "skill": 'move{place="C-BS", side="INPUT"}'}) is None
    lost = {"t": 2, "type": "workpiece_lost", "workpiece": 3}
    assert _key({**lost, "reason": "dropped by M-R2"}) == ("load", "M-R2")
    assert _key({**lost, "reason": "C-RS1 broke: timeout"}) is None
    assert SpectatorFeed().seen == 0


def test_a_controller_that_follows_late_gets_the_field_and_every_point_entry() -> None:
    # A lockstep game, held at the step after its first points by a robot client of
    # cyan (its team's clients are all waited for) while the late controller joins.
    rules = {"production_time": 150.0, "overtime": 10.0}
    with running_refbox(rules=rules, start="manual") as box:
        early = box.client()
        early.hello(**CONTROLLER)
        box.agent("greedy", CYAN)
        box.agent("greedy", MAGENTA)
        holder = box.client(CYAN, role="robot", robot="C-R3")
        wait_until(lambda: len(early.result("status")["connected"]) == 3)
        early.result("start_game")
        holder.run_until(
            lambda m: (
                m.get("method") == "game_state"
                and m["params"]["points_cyan"] + m["params"]["points_magenta"] > 0
            )
        )
        late = box.client()
        late.hello(**CONTROLLER)
        holder.start_autosync()
        for client in (early, late):
            client.wait_for(lambda m: m.get("method") == "game_over")
        report = json.loads(json.dumps(box.join()))
    assert report["points"]
    for client in (early, late):
        points = [m["params"] for m in client.messages if m.get("method") == "points"]
        assert points == report["points"]
        setups = [m for m in client.messages if m.get("method") == "game_setup"]
        assert len(setups) == 1
    # the late one got the latest state of every machine and robot at once
    first = next(m["params"] for m in late.messages if m.get("method") == "game_events")
    for kind, subject in (("machine_state", "machine"), ("drive", "robot")):
        told = {e[subject] for e in first["events"] if e["type"] == kind}
        logged = [e for e in report["events"] if e["type"] == kind]
        before = {e[subject] for e in logged if e["t"] < first["game_time"]}
        by_then = {e[subject] for e in logged if e["t"] <= first["game_time"]}
        assert before and before <= told <= by_then, (kind, told, before)
