"""How many lockstep rounds an agent must answer: steps per team per game.

Run with `.venv/bin/python benchmarks/bench_rounds.py [--seeds N] [--kinds]`.

Plays the reference pairings in process (the same games over TCP take the
same steps: tests/test_sleep.py) three ways and prints each team's median
steps (`Agent.step` calls) per 900 s game:

- `awake`: called every round that brings the team anything;
- `ticks`: sleeping through the game_state tick only (`Agent.sleep_until`);
- `now`: as the agents play, also sleeping through what they already know
  (`Agent.not_news`: answers to their own requests, skill starts, robot_info).

With `--kinds`, the rounds of the `now` games by the kinds of messages they
bring (the next candidates to cut), and whether the agent sent anything.
Deterministic: only the seconds depend on the machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import Counter
from typing import Any

from sim_ctrl.agents import make_agent
from sim_ctrl.protocol.agent import Agent
from sim_ctrl.sim.game import Game, TeamSetup

PAIRINGS = [("greedy", "greedy"), ("pddl", "idle"), ("greedy", "pddl"), ("clips", "clips")]


class Mode(Agent):
    """Wraps an agent: sleeps as it says (`now`), through ticks only, or never."""

    def __init__(self, inner: Agent, mode: str, kinds: Counter[str] | None = None):
        self.inner, self.mode, self.name, self.kinds = inner, mode, inner.name, kinds
        self.asked: dict[Any, str] = {}

    def setup(self, hello: dict[str, Any]) -> None:
        self.inner.setup(hello)

    def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        out = self.inner.step(now, messages)
        if self.kinds is not None:
            seen = set()
            for message in messages:
                method = message.get("method")
                if method is None:
                    method = "answer:" + self.asked.get(message.get("id"), "?")
                    method += ":error" if "error" in message else ""
                elif method == "skill_status":
                    method += ":" + str(message["params"]["status"])
                seen.add(method)
            self.kinds[f"{'sent' if out else 'silent'}  {' '.join(sorted(seen))}"] += 1
            self.asked.update({r["id"]: r["method"] for r in out if "id" in r})
        return out

    def sleep_until(self) -> float:
        return 0.0 if self.mode == "awake" else self.inner.sleep_until()

    def not_news(self) -> Any:
        return self.inner.not_news() if self.mode == "now" else ()


def play(
    seed: int, cyan: str, magenta: str, mode: str, kinds: dict[str, Counter[str]] | None
) -> Any:
    teams = [
        Mode(make_agent(name), mode, None if kinds is None else kinds.setdefault(name, Counter()))
        for name in (cyan, magenta)
    ]
    report = Game(
        seed,
        TeamSetup("A", teams[0], agent_name=cyan),
        TeamSetup("B", teams[1], agent_name=magenta),
    ).play()
    return [report["agents"][team]["calls"] for team in ("CYAN", "MAGENTA")], report["events"]


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="seeds per pairing")
    parser.add_argument("--seed", type=int, default=1, help="first seed")
    parser.add_argument("--kinds", action="store_true", help="rounds by message kinds")
    args = parser.parse_args()
    modes = ("awake", "ticks", "now")
    kinds: dict[str, Counter[str]] = {}
    print(f"steps per team per 900 s game, median of {args.seeds} seeds, in process")
    print(f"   {'cyan vs magenta':<18}" + "".join(f"{m:>16}" for m in modes))
    same = True
    for cyan, magenta in PAIRINGS:
        calls: dict[str, list[list[int]]] = {mode: [] for mode in modes}
        started = time.perf_counter()
        for seed in range(args.seed, args.seed + args.seeds):
            events = []
            for mode in modes:
                counted, log = play(
                    seed, cyan, magenta, mode, kinds if args.kinds and mode == "now" else None
                )
                calls[mode].append(counted)
                events.append(log)
            same = same and all(e == events[0] for e in events)
        cells = []
        for mode in modes:
            medians = [statistics.median(c[i] for c in calls[mode]) for i in (0, 1)]
            cells.append(f"{medians[0]:>7.0f} /{medians[1]:>6.0f}")
        seconds = time.perf_counter() - started
        print(f"   {cyan + ' vs ' + magenta:<18}" + "".join(f"{c:>16}" for c in cells), end="")
        print(f"   ({seconds:.1f} s)")
    print(f"games the same event for event in all three ways: {'yes' if same else 'NO'}")
    for name, counter in kinds.items():
        total = counter.total()
        print(f"\n{name}: rounds of the `now` games by kinds ({total} in all)")
        for key, count in counter.most_common(12):
            print(f"   {count:6d}  {key}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
