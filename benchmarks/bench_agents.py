"""Reference agents benchmark: scores, a round robin, the rule-variant matrix, robot pods.

Run with `.venv/bin/python benchmarks/bench_agents.py` (after `scripts/setup`);
`--help` lists the sizes. Agents: greedy, pddl and clips with three robots,
pddl1 (the pddl agent with one robot, templates/team-pddl1.j2).

1. Scores against idle, in process, over --seeds seeds (20): mean/min/max and
   the scored deliveries by product complexity (goal: clips mean >= 250).
2. Round robin of the four, every pairing with both colours on
   --robin-seeds seeds: wins/draws/losses, mean score and an Elo rating
   (K = 32 from 1500, games in order).
3. The rule-variant matrix (sim_ctrl/sim/variants.py) on --variant-seeds
   seeds: each agent's mean per variant and its ratio to the agent's
   default-rules mean (goal: no ratio below 0.5 x the variant's time share).
4. Lockstep over TCP with robot pods: clips vs clips as eight processes
   (rcll-refbox and one `rcll-agent clips --role robot` per robot), and
   greedy vs greedy as three for comparison; wall seconds per game in all
   (processes started to report) and after start-up (a controller starts the
   game once every client said hello), median over --tcp-seeds seeds (goal:
   clips <= 2 s in all on an idle 2-core machine).
"""

from __future__ import annotations

import argparse
import itertools
import json
import resource
import socket
import statistics
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

from sim_ctrl.agents import make_agent
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.sim.variants import RULE_VARIANTS, rules, time_share

BIN = Path(sys.executable).parent
AGENTS = ("greedy", "pddl", "clips", "pddl1")
ROBOTS = {"pddl1": 1}
AGENT_OF = {"pddl1": "pddl"}
GOAL_CLIPS_MEAN = 250.0
GOAL_TCP_SECONDS = 2.0
FLOOR = 0.5


def team(name: str) -> TeamSetup:
    agent = AGENT_OF.get(name, name)
    return TeamSetup(name, make_agent(agent), robots=ROBOTS.get(name, 3), agent_name=agent)


def play(seed: int, cyan: str, magenta: str, config: RulesConfig | None = None) -> dict[str, Any]:
    return Game(seed, team(cyan), team(magenta), config).play()


def products(report: dict[str, Any]) -> list[str]:
    complexity = {order["id"]: order["complexity"] for order in report["orders"]}
    return [
        complexity[d["order"]]
        for d in report["deliveries"]
        if d["team"] == "CYAN" and d["outcome"] in ("in-window", "late")
    ]


def scores_against_idle(seeds: int) -> bool:
    print(f"1. scores against idle, in process ({seeds} seeds)")
    print(f"   {'agent':<7} {'mean':>6} {'min':>4} {'max':>4}  C0  C1  C2  C3  s/game")
    ok = True
    for name in AGENTS:
        totals: list[int] = []
        made: Counter[str] = Counter()
        start = time.perf_counter()
        for seed in range(seeds):
            report = play(seed, name, "idle")
            totals.append(report["total-points"][0])
            made.update(products(report))
        per_game = (time.perf_counter() - start) / seeds
        mean = statistics.mean(totals)
        goal = ""
        if name == "clips":
            ok &= mean >= GOAL_CLIPS_MEAN
            goal = f"  (goal mean >= {GOAL_CLIPS_MEAN:.0f})"
        print(
            f"   {name:<7} {mean:>6.1f} {min(totals):>4} {max(totals):>4}  "
            + " ".join(f"{made.get(c, 0):>3}" for c in ("C0", "C1", "C2", "C3"))
            + f"  {per_game:6.2f}{goal}"
        )
    return ok


def round_robin(seeds: int) -> None:
    print(f"\n2. round robin, both colours, {seeds} seed(s) per pairing")
    rating = dict.fromkeys(AGENTS, 1500.0)
    record = {name: Counter[str]() for name in AGENTS}
    points: dict[str, list[int]] = {name: [] for name in AGENTS}
    for seed, (cyan, magenta) in itertools.product(range(seeds), itertools.permutations(AGENTS, 2)):
        report = play(seed, cyan, magenta)
        a, b = report["total-points"]
        points[cyan].append(a)
        points[magenta].append(b)
        result = 1.0 if a > b else 0.5 if a == b else 0.0
        for name, outcome in ((cyan, result), (magenta, 1.0 - result)):
            record[name]["wins" if outcome == 1 else "draws" if outcome == 0.5 else "losses"] += 1
        expected = 1 / (1 + 10 ** ((rating[magenta] - rating[cyan]) / 400))
        rating[cyan] += 32 * (result - expected)
        rating[magenta] -= 32 * (result - expected)
    print(f"   {'team':<7} {'games':>5} {'W':>3} {'D':>3} {'L':>3} {'mean':>6} {'Elo':>6}")
    for name in sorted(AGENTS, key=lambda n: -rating[n]):
        r = record[name]
        print(
            f"   {name:<7} {len(points[name]):>5} {r['wins']:>3} {r['draws']:>3} "
            f"{r['losses']:>3} {statistics.mean(points[name]):>6.1f} {rating[name]:>6.0f}"
        )


def variant_matrix(seeds: int) -> bool:
    print(f"\n3. rule variants against idle, mean over {seeds} seeds (ratio to default)")
    names = list(RULE_VARIANTS)
    print("   " + f"{'agent':<7}" + "".join(f"{v:>20}" for v in names))
    ok = True
    for name in AGENTS:
        means = {}
        for variant in names:
            config = rules(variant)
            means[variant] = statistics.mean(
                play(seed, name, "idle", config)["total-points"][0] for seed in range(seeds)
            )
        default = means["default"] or 1.0
        cells = []
        for variant in names:
            ratio = means[variant] / default
            low = ratio < FLOOR * time_share(variant)
            ok &= not low
            cells.append(f"{means[variant]:>11.1f} ({ratio:4.2f}){'!' if low else ' '}")
        print("   " + f"{name:<7}" + "".join(f"{c:>20}" for c in cells))
    print(f"   ! = below {FLOOR} x the variant's time share of the default mean")
    return ok


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Controller:
    """A controller connection (socket + JSON lines): status, start_game, game_over."""

    def __init__(self, port: str, key: str, timeout: float = 30.0):
        deadline = time.perf_counter() + timeout
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", int(port)), timeout=timeout)
                break
            except OSError:
                if time.perf_counter() > deadline:
                    raise
                time.sleep(0.02)
        self.file = self.sock.makefile("rwb")
        self.ids = itertools.count(1)
        self.call("hello", {"role": "controller", "key": key, "follow": False})

    def send(self, method: str, params: dict[str, Any]) -> int:
        request_id = next(self.ids)
        line = {"jsonrpc": "2.0", "id": request_id, "method": method, "params": params}
        self.file.write(json.dumps(line).encode() + b"\n")
        self.file.flush()
        return request_id

    def call(self, method: str, params: dict[str, Any]) -> Any:
        request_id = self.send(method, params)
        while True:
            message = self.read()
            if message.get("id") == request_id and "method" not in message:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message["result"]

    def read(self) -> dict[str, Any]:
        line = self.file.readline()
        if not line:
            raise RuntimeError("the refbox closed the controller connection")
        message: dict[str, Any] = json.loads(line)
        return message

    def game_over(self) -> dict[str, Any]:
        while True:
            message = self.read()
            if message.get("method") == "game_over":
                report: dict[str, Any] = message["params"]["report"]
                return report

    def close(self) -> None:
        self.file.close()
        self.sock.close()


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def tcp_game(seed: int, agent: str) -> tuple[float, float, float, list[int]]:
    """One lockstep game over TCP; clips as one process per robot.

    Returns the wall seconds from starting the processes to the report, the
    wall seconds of the game itself (from `start_game`, sent by a controller as
    soon as every client said hello, to `game_over`), the CPU seconds of all
    the game's processes and the points.
    """
    port = str(free_port())
    teams = (("A", "CYAN", "ka"), ("B", "MAGENTA", "kb"))
    control_key = "bench-control"
    cpu = children_cpu()
    start = time.perf_counter()
    refbox = subprocess.Popen(
        [BIN / "rcll-refbox", "--seed", str(seed), "--port", port, "--start", "manual"]
        + ["--control-key", control_key]
        + [arg for name, color, key in teams for arg in (f"--team-{color.lower()}", name)]
        + [arg for _, color, key in teams for arg in (f"--key-{color.lower()}", key)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    commands = []
    for name, color, key in teams:
        base = [BIN / "rcll-agent", agent, "--team", name, "--color", color, "--key", key]
        base += ["--port", port]
        if agent == "clips":
            robots = [f"{color[0]}-R{n}" for n in (1, 2, 3)]
            commands += [[*base, "--role", "robot", "--robot", robot] for robot in robots]
        else:
            commands.append(base)
    clients = [
        subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for c in commands
    ]
    controller = Controller(port, control_key)
    while controller.call("status", {})["missing"]:
        time.sleep(0.005)
    game_start = time.perf_counter()
    controller.call("start_game", {})
    report = controller.game_over()
    game_wall = time.perf_counter() - game_start
    controller.close()
    refbox.communicate(timeout=300)
    wall = time.perf_counter() - start
    for client in clients:
        client.wait(timeout=30)
    return wall, game_wall, children_cpu() - cpu, report["total-points"]


def robot_pods(seeds: int) -> bool:
    print(f"\n4. lockstep over TCP ({seeds} seeds): wall seconds per game")
    medians = {}
    for agent, processes in (("greedy", 3), ("clips", 8)):
        walls, games, cpus = [], [], []
        for seed in range(1, seeds + 1):
            wall, game, cpu, points = tcp_game(seed, agent)
            walls.append(wall)
            games.append(game)
            cpus.append(cpu)
            print(
                f"   {agent:<6} seed {seed}: {wall:5.2f} s in all, {game:5.2f} s after start-up, "
                f"CPU {cpu:5.2f} s, score {points[0]}:{points[1]}"
            )
        medians[agent] = statistics.median(walls)
        print(
            f"   {agent:<6} median {medians[agent]:.2f} s in all, "
            f"{statistics.median(games):.2f} s after start-up, CPU "
            f"{statistics.median(cpus):.2f} s ({processes} processes)"
        )
    ratio = medians["clips"] / medians["greedy"]
    print(
        f"   clips / greedy wall ratio {ratio:.2f}; clips median {medians['clips']:.2f} s "
        f"(goal <= {GOAL_TCP_SECONDS} s on an idle machine)"
    )
    return medians["clips"] <= GOAL_TCP_SECONDS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds for section 1")
    parser.add_argument("--robin-seeds", type=int, default=2, help="seeds per pairing")
    parser.add_argument("--variant-seeds", type=int, default=5, help="seeds per variant")
    parser.add_argument("--tcp-seeds", type=int, default=3, help="seeds over TCP")
    parser.add_argument("--only", type=int, choices=(1, 2, 3, 4), help="run one section")
    args = parser.parse_args(argv)
    ok = True
    if args.only in (None, 1):
        ok &= scores_against_idle(args.seeds)
    if args.only in (None, 2):
        round_robin(args.robin_seeds)
    if args.only in (None, 3):
        ok &= variant_matrix(args.variant_seeds)
    if args.only in (None, 4):
        ok &= robot_pods(args.tcp_seeds)
    print("\nRESULT:", "goals met" if ok else "goals NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
