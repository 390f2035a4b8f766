"""Rules decisions played over real TCP: the refbox scores as the simulator does.

The decision of 2026-12-14 (docs/rules.md, "Scoring"): a late delivery keeps
its ring, pre-cap and cap points; only the delivery part follows the delayed
formula (18 … 6 within 10 s of the window's end, then 5). Each test plays a
whole lockstep game against an in-process refbox (`refbox_helpers`): a
scripted CYAN robot, driven through the SDK's `run_agent` over a socket,
builds order 5 of seed 3 (C1, window 593–689) and delivers it `lateness`
seconds after the window's end, with the fixed durations of
tests/test_productions.py, so the delivery lands at an exact game time; the
test checks every point entry of the report.
"""

from __future__ import annotations

import pytest
from refbox_helpers import CYAN, AgentThread, running_refbox
from scripted import ScriptedAgent
from test_productions import (
    TIMED,
    TIMED_DELAY,
    base,
    cap,
    delivered,
    delivered_counts,
    only_delivery,
    parameters,
    points_of,
    precap,
    production,
    ring,
)

from sim_ctrl.sim.report import validate_report

SEED = 3
ORDER = 5


@pytest.mark.parametrize(
    ("lateness", "points", "outcome", "suffix"),
    [
        (0, 20, "in-window", ""),
        (3, 15, "late", " (late delivery grace time)"),
        (25, 5, "late", " (too late delivery)"),
    ],
)
def test_a_late_delivery_over_tcp_keeps_its_step_points(
    lateness: int, points: int, outcome: str, suffix: str
) -> None:
    end = parameters(SEED).order(ORDER).end
    script = production(SEED, ORDER, not_before=end + lateness - TIMED_DELAY)
    with running_refbox(
        rules=TIMED.to_dict(), seed=SEED, team_magenta="", robots_cyan=1, step_timeout=5.0
    ) as box:
        agent = ScriptedAgent({1: script})
        player = AgentThread("idle", box.port, CYAN)
        player.agent = agent
        box.agents.append(player.start())
        report = box.join(60.0)
        player.join()
    validate_report(report)
    assert report["agents"]["CYAN"]["status"] == "OK"
    assert agent.failures == []
    delivery = only_delivery(report)
    assert delivery["game-time"] == end + lateness
    assert delivery["outcome"] == outcome
    assert points_of(report) == [
        base("C-RS1"),
        ring(1, ORDER),
        precap("C1", ORDER),
        cap(ORDER),
        delivered(ORDER, points, suffix),
    ]
    assert delivered_counts(report, ORDER) == [1, 0]
