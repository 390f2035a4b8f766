"""Game benchmark: wall time of whole in-process games and reference scores.

Run with `.venv/bin/python benchmarks/bench_game.py` (after `scripts/setup`).
Prints, per seed, the wall time of a greedy-vs-greedy game played as fast as
possible on one core, their median against the goal (a 900 s game in at most
0.5 s), and greedy's mean score against idle over the same seeds (goal: at
least 60). Options: --seeds N (default 20), --first-seed S (default 1).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import Counter

from sim_ctrl.agents import make_agent
from sim_ctrl.sim.game import Game, TeamSetup

GOAL_SECONDS_PER_GAME = 0.5
GOAL_GREEDY_MEAN_VS_IDLE = 60.0


def play(seed: int, cyan: str, magenta: str) -> tuple[float, dict]:
    game = Game(
        seed,
        TeamSetup(cyan, make_agent(cyan), agent_name=cyan),
        TeamSetup(magenta, make_agent(magenta), agent_name=magenta),
    )
    start = time.perf_counter()
    report = game.play()
    return time.perf_counter() - start, report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=1)
    args = parser.parse_args(argv)
    seeds = range(args.first_seed, args.first_seed + args.seeds)

    print(f"greedy vs greedy, in process, as fast as possible ({len(seeds)} seeds)")
    print(f"{'seed':>6} {'wall s':>8} {'game s':>7} {'events':>7}  score")
    walls = []
    game_seconds = 0.0
    for seed in seeds:
        wall, report = play(seed, "greedy", "greedy")
        walls.append(wall)
        game_seconds += report["game-time-end"]
        cyan, magenta = report["total-points"]
        print(
            f"{seed:>6} {wall:>8.3f} {report['game-time-end']:>7.0f} "
            f"{len(report['events']):>7}  {cyan}:{magenta}"
        )
    median = statistics.median(walls)
    print(
        f"median wall time per game: {median:.3f} s (goal <= {GOAL_SECONDS_PER_GAME} s, "
        f"ratio goal/median = {GOAL_SECONDS_PER_GAME / median:.1f}x); "
        f"game seconds per wall second: {game_seconds / sum(walls):.0f}"
    )

    print(f"\ngreedy (CYAN) vs idle (MAGENTA) ({len(seeds)} seeds)")
    scores = []
    products: Counter[str] = Counter()
    for seed in seeds:
        _, report = play(seed, "greedy", "idle")
        scores.append(report["total-points"][0])
        orders = {order["id"]: order["complexity"] for order in report["orders"]}
        for delivery in report["deliveries"]:
            if delivery["team"] == "CYAN" and delivery["outcome"] in ("in-window", "late"):
                products[orders[delivery["order"]]] += 1
        assert report["total-points"][1] == 0, "idle must not score"
    mean = statistics.mean(scores)
    print("scores:", " ".join(str(score) for score in scores))
    print(
        f"greedy mean {mean:.1f} (min {min(scores)}, max {max(scores)}; goal >= "
        f"{GOAL_GREEDY_MEAN_VS_IDLE:.0f}, ratio {mean / GOAL_GREEDY_MEAN_VS_IDLE:.2f}x)"
    )
    print("scored deliveries by product:", dict(sorted(products.items())))
    ok = median <= GOAL_SECONDS_PER_GAME and mean >= GOAL_GREEDY_MEAN_VS_IDLE
    print("\nRESULT:", "goals met" if ok else "goals NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
