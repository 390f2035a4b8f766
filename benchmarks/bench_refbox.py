"""Refbox benchmark: games over TCP, realtime accuracy, reference agent scores.

Run with `.venv/bin/python benchmarks/bench_refbox.py` (after `scripts/setup`).

1. Lockstep: greedy vs greedy as three processes (rcll-refbox + two
   rcll-agent) over TCP, placed on one CPU as run-sim-jobs places a lockstep
   game (`sim_ctrl.runner.placement`); wall time per game from starting the
   refbox to its exit, median over --tcp-seeds seeds (goal <= 2 s).
2. Realtime at --scale (10): a client records the game time of every
   game_state against the wall clock; worst deviation from scale x wall time
   (goal within 1 %). --realtime-seconds sets the production time (game s).
3. Scores against idle over --score-seeds seeds, in process, for each
   reference agent: mean/min/max and scored deliveries by product type
   (goals: greedy >= 120 with a C1-C3 product in most games, pddl >= 60).
"""

from __future__ import annotations

import argparse
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

from sim_ctrl.agents import AGENTS, make_agent
from sim_ctrl.protocol.client import Connection
from sim_ctrl.refbox.server import RefboxServer
from sim_ctrl.refbox.settings import RefboxSettings
from sim_ctrl.runner import placement
from sim_ctrl.sim.game import Game, TeamSetup

BIN = Path(sys.executable).parent
GOAL_TCP_SECONDS = 2.0
GOAL_REALTIME_ERROR = 0.01
GOALS_MEAN = {"greedy": 120.0, "pddl": 60.0}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def tcp_game(seed: int) -> tuple[float, list[int]]:
    port = str(free_port())
    cpus = placement.place_game("auto", [([str(BIN / "rcll-refbox")], {})])
    pin = placement.affinity_hook(cpus)
    start = time.perf_counter()
    refbox = subprocess.Popen(
        [
            BIN / "rcll-refbox",
            "--team-cyan",
            "A",
            "--key-cyan",
            "ka",
            "--team-magenta",
            "B",
            "--key-magenta",
            "kb",
            "--seed",
            str(seed),
            "--port",
            port,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        preexec_fn=pin,
    )
    agents = [
        subprocess.Popen(
            [
                BIN / "rcll-agent",
                "greedy",
                "--team",
                team,
                "--color",
                color,
                "--key",
                key,
                "--port",
                port,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            preexec_fn=pin,
        )
        for team, color, key in (("A", "CYAN", "ka"), ("B", "MAGENTA", "kb"))
    ]
    out, _ = refbox.communicate(timeout=120)
    wall = time.perf_counter() - start
    for agent in agents:
        agent.wait(timeout=30)
    placement.placer().release(cpus)
    import json

    report = json.loads(out.strip().splitlines()[-1])
    return wall, report["total-points"]


def realtime_accuracy(scale: float, game_seconds: float) -> tuple[float, int, float]:
    """Worst relative deviation of game time from scale x wall time."""
    import asyncio

    settings = RefboxSettings(
        team_cyan="A",
        key_cyan="ka",
        robots_cyan=1,
        port=0,
        time_mode="realtime",
        time_scale=scale,
        rules={"production_time": game_seconds, "overtime": 0.0},
    )
    server = RefboxServer(settings)
    ready = threading.Event()

    def serve() -> None:
        async def main() -> None:
            started = asyncio.Event()
            task = asyncio.create_task(server.run(started))
            await started.wait()
            ready.set()
            await task

        asyncio.run(main())

    thread = threading.Thread(target=serve)
    thread.start()
    ready.wait(10)
    connection = Connection("127.0.0.1", server.port)
    connection.hello("A", "CYAN", "ka")
    samples: list[tuple[float, float]] = []
    t0: float | None = None
    while True:
        message = connection.receive()
        if message is None:
            break
        if message.get("method") == "game_state":
            now = time.perf_counter()
            game_time = float(message["params"]["game_time"])
            if t0 is None:
                t0 = now - game_time / scale
            samples.append((now - t0, game_time))
    thread.join(30)
    worst = 0.0
    for wall, game_time in samples:
        if game_time >= 10.0:
            worst = max(worst, abs(game_time - scale * wall) / (scale * wall))
    total_wall = samples[-1][0] if samples else 0.0
    return worst, len(samples), total_wall


def scores(agent: str, seeds: range) -> tuple[list[int], Counter[str], int]:
    totals: list[int] = []
    products: Counter[str] = Counter()
    games_with_rings = 0
    for seed in seeds:
        report = Game(
            seed,
            TeamSetup(agent, make_agent(agent), agent_name=agent),
            TeamSetup("idle", make_agent("idle"), agent_name="idle"),
        ).play()
        totals.append(report["total-points"][0])
        complexity = {order["id"]: order["complexity"] for order in report["orders"]}
        made = [
            complexity[d["order"]]
            for d in report["deliveries"]
            if d["team"] == "CYAN" and d["outcome"] in ("in-window", "late")
        ]
        products.update(made)
        games_with_rings += any(c != "C0" for c in made)
    return totals, products, games_with_rings


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tcp-seeds", type=int, default=10)
    parser.add_argument("--score-seeds", type=int, default=20)
    parser.add_argument("--scale", type=float, default=10.0)
    parser.add_argument("--realtime-seconds", type=float, default=300.0)
    parser.add_argument("--skip-realtime", action="store_true")
    args = parser.parse_args(argv)
    ok = True

    print(f"1. lockstep over TCP, greedy vs greedy, 3 processes ({args.tcp_seeds} seeds)")
    walls = []
    for seed in range(1, args.tcp_seeds + 1):
        wall, points = tcp_game(seed)
        walls.append(wall)
        print(f"   seed {seed:>3}: {wall:.2f} s wall, score {points[0]}:{points[1]}")
    median = statistics.median(walls)
    ok &= median <= GOAL_TCP_SECONDS
    print(
        f"   median {median:.2f} s per game (goal <= {GOAL_TCP_SECONDS} s, "
        f"ratio {GOAL_TCP_SECONDS / median:.1f}x)"
    )

    if not args.skip_realtime:
        print(f"\n2. realtime at scale {args.scale:g}: {args.realtime_seconds:.0f} game s")
        worst, count, wall = realtime_accuracy(args.scale, args.realtime_seconds)
        ok &= worst <= GOAL_REALTIME_ERROR
        print(
            f"   {count} game_state samples over {wall:.1f} s wall; worst deviation "
            f"{worst * 100:.3f} % (goal <= {GOAL_REALTIME_ERROR * 100:.0f} %)"
        )

    print(f"\n3. scores against idle, in process ({args.score_seeds} seeds)")
    print(
        f"   {'agent':<8} {'mean':>6} {'min':>4} {'max':>4}  {'C0':>3} {'C1':>3} {'C2':>3} "
        f"{'C3':>3}  games with C1-C3"
    )
    for agent in [a for a in ("greedy", "pddl") if a in AGENTS]:
        totals, products, with_rings = scores(agent, range(1, args.score_seeds + 1))
        mean = statistics.mean(totals)
        goal = GOALS_MEAN[agent]
        ok &= mean >= goal
        if agent == "greedy":
            ok &= with_rings * 2 > len(totals)  # a C1-C3 product in most games
        print(
            f"   {agent:<8} {mean:>6.1f} {min(totals):>4} {max(totals):>4}  "
            + " ".join(f"{products.get(c, 0):>3}" for c in ("C0", "C1", "C2", "C3"))
            + f"  {with_rings}/{len(totals)}   (goal mean >= {goal:.0f})"
        )
    print("\nRESULT:", "goals met" if ok else "goals NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
