"""Golden games: the same seeds and agents give the same points as before.

Performance work on the simulator, the refbox and the agents' plumbing must
not change a game's result (issue: "game results must not change beyond
what an agent's own choices change"). `tests/golden/games.json` holds, per
game (seed, cyan agent, magenta agent, default rules, 900 s), the total
points and a SHA-256 digest of the report's point list; each is played in
process and one also over TCP (refbox + SDK agents), and must match.

When a change is *meant* to change games (new rules, an agent that plays
differently, other random streams), regenerate the file and say why in the
commit message:

    .venv/bin/python tests/test_golden.py --regenerate
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import pytest

from sim_ctrl.agents import make_agent
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup

GOLDEN = Path(__file__).parent / "golden" / "games.json"
GAMES = [
    (11, "greedy", "greedy"),
    (12, "greedy", "pddl"),
    (13, "pddl", "idle"),
    (14, "idle", "greedy"),
    (15, "pddl", "greedy"),
]
OVER_TCP = (12, "greedy", "pddl")
REGENERATE = "regenerate: `.venv/bin/python tests/test_golden.py --regenerate` (see its docstring)"


def fingerprint(report: dict[str, Any]) -> dict[str, Any]:
    points = json.dumps(report["points"], sort_keys=True, separators=(",", ":"))
    return {
        "total_points": report["total-points"],
        "points_sha256": hashlib.sha256(points.encode()).hexdigest(),
        "entries": len(report["points"]),
    }


def play_in_process(seed: int, cyan: str, magenta: str) -> dict[str, Any]:
    return Game(
        seed,
        TeamSetup("A", make_agent(cyan), agent_name="A"),
        TeamSetup("B", make_agent(magenta), agent_name="B"),
    ).play()


def key(seed: int, cyan: str, magenta: str) -> str:
    return f"{seed}:{cyan}-vs-{magenta}"


def golden() -> dict[str, Any]:
    games: dict[str, Any] = json.loads(GOLDEN.read_text())["games"]
    return games


@pytest.mark.parametrize(("seed", "cyan", "magenta"), GAMES)
def test_in_process_games_score_as_before(seed: int, cyan: str, magenta: str) -> None:
    want = golden()[key(seed, cyan, magenta)]
    got = fingerprint(play_in_process(seed, cyan, magenta))
    assert got == want, f"game {key(seed, cyan, magenta)} changed; if on purpose, {REGENERATE}"


def test_a_game_over_tcp_scores_as_before() -> None:
    from refbox_helpers import CYAN, MAGENTA, WAIT, running_refbox

    seed, cyan, magenta = OVER_TCP
    rules = {"prepare_loss_probability": RulesConfig().prepare_loss_probability}
    # A generous step timeout: a skipped step on a busy machine would change the game.
    with running_refbox(seed=seed, rules=rules, step_timeout=30.0) as box:
        agents = [box.agent(cyan, CYAN), box.agent(magenta, MAGENTA)]
        report = box.join(6 * WAIT)
        for agent in agents:
            agent.join()
    want = golden()[key(seed, cyan, magenta)]
    assert fingerprint(report) == want, f"the game over TCP changed; if on purpose, {REGENERATE}"


def regenerate() -> None:
    games = {key(*game): fingerprint(play_in_process(*game)) for game in GAMES}
    GOLDEN.write_text(
        json.dumps({"rules": "defaults, 900 s", "games": games}, indent=2, sort_keys=True) + "\n"
    )
    print(f"wrote {GOLDEN}: {len(games)} games")


if __name__ == "__main__":
    if sys.argv[1:] != ["--regenerate"]:
        sys.exit(__doc__)
    regenerate()
