"""The refbox's team channel: a message reaches the sender's teammates, and only them.

Real sockets against an in-process refbox (tests/refbox_helpers.py): three
robot clients of cyan, one central client of magenta. A team message is
delivered with the step to the other cyan clients, never to the sender, the
other team or a controller; too large or too many messages are refused with
an error and not delivered.
"""

from __future__ import annotations

import time

from refbox_helpers import CONTROLLER, CYAN, MAGENTA, SHORT_GAME, running_refbox

from sim_ctrl.protocol import messages as msg

TEAM = "team_message"


def robots(box, names):  # type: ignore[no-untyped-def]
    return {
        name: box.client(CYAN, autosync=name != "C-R1", role="robot", robot=name) for name in names
    }


def test_a_team_message_reaches_only_the_senders_teammates() -> None:
    with running_refbox(rules=SHORT_GAME) as box:
        cyan = robots(box, ["C-R1", "C-R2", "C-R3"])
        magenta = box.client(MAGENTA, autosync=True)
        watcher = box.client(CONTROLLER)
        claim = {"kind": "claim", "resource": "order-1-1", "at": 0.0}
        (answer,) = cyan["C-R1"].play_step((msg.SEND_TEAM_MESSAGE, {"message": claim}))
        assert answer["result"] == {"delivered": 2}
        for name in ("C-R2", "C-R3"):
            heard = cyan[name].wait_for(lambda m: m.get("method") == TEAM)["params"]
            assert heard == {"from": "C-R1", "message": claim}
        cyan["C-R1"].start_autosync()
        # Wait until the others certainly had their step after the delivery.
        for name in ("C-R2", "C-R3"):
            cyan[name].wait_for(lambda m: m.get("method") == "game_state")
        time.sleep(0.2)
        assert cyan["C-R1"].notifications(TEAM) == []
        assert magenta.notifications(TEAM) == []
        assert watcher.notifications(TEAM) == []


def test_too_large_or_too_many_messages_are_refused_and_not_sent() -> None:
    with running_refbox(rules=SHORT_GAME, robots_cyan=2) as box:
        cyan = robots(box, ["C-R1", "C-R2"])
        box.client(MAGENTA, autosync=True)
        big = {"blob": "x" * msg.TEAM_MESSAGE_MAX_BYTES}
        cyan["C-R1"].next_step()
        refused = cyan["C-R1"].call(msg.SEND_TEAM_MESSAGE, {"message": big})
        assert refused["error"]["code"] == msg.INVALID_PARAMS
        assert f"at most {msg.TEAM_MESSAGE_MAX_BYTES} bytes" in refused["error"]["message"]
        bad = cyan["C-R1"].call(msg.SEND_TEAM_MESSAGE, {"text": "hi"})
        assert bad["error"]["code"] == msg.INVALID_PARAMS
        ids = [
            cyan["C-R1"].request(msg.SEND_TEAM_MESSAGE, {"message": {"n": n}})
            for n in range(msg.TEAM_MESSAGES_PER_SECOND + 3)
        ]
        cyan["C-R1"].sync()
        answers = [cyan["C-R1"].response(request_id) for request_id in ids]
        limited = [a for a in answers if "error" in a]
        assert len(limited) == 3
        assert all(a["error"]["code"] == msg.RATE_LIMITED for a in limited)
        assert all(a["result"] == {"delivered": 1} for a in answers if "result" in a)
        cyan["C-R1"].start_autosync()
        got = cyan["C-R2"].wait_for(
            lambda m: (
                m.get("method") == TEAM
                and m["params"]["message"] == {"n": msg.TEAM_MESSAGES_PER_SECOND - 1}
            )
        )
        assert got["params"]["from"] == "C-R1"
        heard = [m["message"] for m in cyan["C-R2"].notifications(TEAM)]
        assert heard == [{"n": n} for n in range(msg.TEAM_MESSAGES_PER_SECOND)]
        assert big not in heard
