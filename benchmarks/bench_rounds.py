"""How many lockstep rounds an agent must answer: steps per team per game.

Run with `.venv/bin/python benchmarks/bench_rounds.py [--seeds N] [--kinds]`.

Plays the reference pairings in process (the same games over TCP take the
same steps: tests/test_sleep.py) three ways and prints each team's median
steps (`Agent.step` calls) per 900 s game:

- `awake`: called every round that brings the team anything;
- `ticks`: sleeping through the game_state tick only (`Agent.sleep_until`);
- `now`: as the agents play, also sleeping through what they already know
  (`Agent.not_news`: answers to their own requests, skill starts, robot_info;
  while their robots are busy order_info and teammates' messages) and the
  changes of machines they do not wait on (`Agent.news_machines`).

With `--kinds`, the rounds of the `now` games by what woke the agent (`clock`:
its sleep_until had passed; `awake`: it asked for every round; else the kinds
of news in the batch, a machine_info only if a machine it named changed) and
what the step did (`sent` requests; `actions`: no request, but a robot's task
moved on, told by the identity of its task and action, so a task ended and
one made anew at the same address counts as `nothing`; `nothing`): the next
candidates to cut. For clips the steps are the team's in process; over TCP
each robot connection sleeps on its own. Deterministic: only the seconds
depend on the machine.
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
from sim_ctrl.protocol.sleep import is_news, machines_changed
from sim_ctrl.sim.game import Game, TeamSetup

PAIRINGS = [("greedy", "greedy"), ("pddl", "idle"), ("greedy", "pddl"), ("clips", "clips")]


class Mode(Agent):
    """Wraps an agent: sleeps as it says (`now`), through ticks only, or never."""

    def __init__(self, inner: Agent, mode: str, kinds: Counter[str] | None = None):
        self.inner, self.mode, self.name, self.kinds = inner, mode, inner.name, kinds
        self.until, self.kinds_asked = 0.0, frozenset[str]()
        self.machines_asked: frozenset[str] | None = None
        self.last_info: dict[str, Any] | None = None

    def setup(self, hello: dict[str, Any]) -> None:
        self.inner.setup(hello)

    def step(self, now: float, messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
        if self.kinds is None:
            return self.inner.step(now, messages)
        before = self._actions()
        out = self.inner.step(now, messages)
        woke = set()
        for message in messages:  # what slept through was not news: what woke it was
            if message.get("method") == "machine_info":
                if machines_changed(self.last_info, message, self.machines_asked):
                    woke.add("machine_info")
                self.last_info = message
            elif is_news(message, self.kinds_asked):
                woke.add(kind(message))
        if now >= self.until:
            cause = "clock" if self.until > 0.0 else "awake"
        else:
            cause = " ".join(sorted(woke))
        effect = "sent" if out else "actions" if self._actions() != before else "nothing"
        self.kinds[f"{effect:<8} {cause}"] += 1
        return out

    def _actions(self) -> dict[str, tuple[int, int]]:
        """Each robot's task and action (a TaskAgent's), by identity."""
        tasks = getattr(self.inner, "_tasks", {})
        return {robot: (id(run.task), id(run.action)) for robot, run in tasks.items()}

    def sleep_until(self) -> float:
        self.until = 0.0 if self.mode == "awake" else self.inner.sleep_until()
        return self.until

    def not_news(self) -> Any:
        kinds = self.inner.not_news() if self.mode == "now" else ()
        self.kinds_asked = frozenset(kinds)
        return kinds

    def news_machines(self) -> Any:
        machines = self.inner.news_machines() if self.mode == "now" else None
        self.machines_asked = None if machines is None else frozenset(machines)
        return machines


def kind(message: dict[str, Any]) -> str:
    """A message's kind for `--kinds`: its method, an answer or error, a skill's status."""
    method = message.get("method")
    if method is None:
        return "error" if "error" in message else "answer"
    if method == "skill_status":
        return f"skill:{message['params']['status']}"
    return str(method)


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
    parser.add_argument("--kinds", action="store_true", help="rounds by what woke the agent")
    args = parser.parse_args()
    modes = ("awake", "ticks", "now")
    kinds: dict[str, Counter[str]] = {}
    games: Counter[str] = Counter()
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
            games.update((cyan, magenta))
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
        print(f"\n{name}: rounds of the `now` games, what they did and what woke them")
        print(f"   ({total} in all, {total / max(games[name], 1):.0f} per team-game)")
        for key, count in counter.most_common(16):
            print(f"   {count:6d}  {key}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
