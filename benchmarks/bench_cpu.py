"""CPU benchmark: CPU seconds per tournament game by process, and games per hour.

Run with `.venv/bin/python benchmarks/bench_cpu.py [--games N] [--mixed-games M]`.

Two tournaments on the local backend, each in a temporary SQLite store,
played with `run_sim_jobs` exactly as run-sim-jobs plays them (lockstep
games as game.yaml.j2 renders them):

1. greedy vs greedy, `--parallel 1`: CPU seconds (user + system) per game
   by process — rcll-refbox, run-game, each agent (by agent name), and the
   controller (this process's own CPU while the tournament runs) — with the
   total against the goal (<= 1.0 s per game);
2. a mixed tournament of the reference agents (greedy, pddl, idle), every
   pairing with both colours, with `--parallel 2`: games per wall hour (goal
   >= 5,000 on a 2-core machine) and the same CPU table;
3. lockstep over TCP against in process, greedy vs greedy, the same seeds
   interleaved: the wall time of the game itself (a controller connection
   starts it once both agents are connected and waits for game_over; process
   start-up is not counted) against `Game.play()`, and their ratio (goal
   <= 1.5), with the in-process CPU seconds per game (goal <= 0.1), and
   what one lockstep round costs: the CPU seconds the refbox and the agents
   spent from start_game to game_over (/proc/PID/schedstat, without their
   start-up) per step the agents answered.

CPU is measured, not wall time, because the machine may be shared: each
container's command runs under a small wrapper (this file, run with
`--wrap`) that waits for it with `os.wait4` and appends its resource usage
to a file; the controller's share is `getrusage(RUSAGE_SELF)` of this
process over the run (its worker threads, rendering, store, collecting the
reports). The wrappers' own start-up is measured too and left out of the
per-game total (it is not part of a game). With the local backend's fork
server (the default; `SIM_CTRL_FORK_SERVER=0` exec's every process) sim_ctrl's
own processes are forked, not wrapped: their CPU is the resource usage the
fork server reaps them with, and the fork server's own CPU while the games
run (the forks) is a row of the table; its one start-up (the imports) is
printed, not counted. Medians over games are printed
with the means, since a shared machine adds outliers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import resource
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

GOAL_CPU_PER_GAME = 1.0
GOAL_GAMES_PER_HOUR = 5000.0
GOAL_TCP_RATIO = 1.5
GOAL_IN_PROCESS_CPU = 0.1
USAGE_ENV = "SIM_CTRL_BENCH_USAGE"


# ---- the wrapper (runs as `python -S bench_cpu.py --wrap ARGV...`) ----------
def wrap(argv: list[str]) -> int:
    """Run argv as a child, record its CPU seconds, exit as it did.

    The wrapper ignores SIGTERM/SIGINT (the backend signals the whole process
    group at teardown), so it outlives the child and still records it; the
    child gets the default handlers back before exec.
    """
    started = time.perf_counter()
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    pid = os.fork()
    if pid == 0:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        try:
            os.execv(argv[0], argv)
        finally:
            os._exit(127)
    _, status, usage = os.wait4(pid, 0)
    record = {
        "argv": argv,
        "user": usage.ru_utime,
        "sys": usage.ru_stime,
        "wall": time.perf_counter() - started,
        "namespace": os.environ.get("SIM_CTRL_NAMESPACE", ""),
    }
    with open(os.environ[USAGE_ENV], "a", encoding="utf-8") as out:
        out.write(json.dumps(record) + "\n")  # one short write: atomic with O_APPEND
    if os.WIFSIGNALED(status):
        signal.signal(os.WTERMSIG(status), signal.SIG_DFL)
        os.kill(os.getpid(), os.WTERMSIG(status))
    return os.waitstatus_to_exitcode(status)


# ---- the benchmark ------------------------------------------------------------
def process_name(argv: list[str]) -> str:
    """refbox, run-game, agent <name>, or the command's name."""
    command = Path(argv[0]).name
    if command == "rcll-refbox":
        return "refbox"
    if command == "rcll-agent" and len(argv) > 1:
        return f"agent {argv[1]}"
    return command


def make_backend(usage_file: Path) -> Any:
    from sim_ctrl.runner.backends.local import LocalBackend

    class MeasuredBackend(LocalBackend):
        """The local backend with each exec'd container's command under the wrapper;
        a forked one's CPU is recorded when teardown has reaped it."""

        def _start(self, handle: Any, plan: Any) -> Any:
            if self.forks(plan):
                return super()._start(handle, plan)
            env = dict(plan.env)
            env[USAGE_ENV] = str(usage_file)
            argv = [sys.executable, "-S", "-E", str(Path(__file__).resolve()), "--wrap", *plan.argv]
            return super()._start(handle, dataclasses.replace(plan, argv=argv, env=env))

        def teardown(self, handle: Any) -> None:
            first = not handle.torn_down
            super().teardown(handle)
            forked = [p.popen for p in handle.processes if getattr(p.popen, "cpu", None)]
            if first and forked:
                with open(usage_file, "a", encoding="utf-8") as out:
                    for child in forked:
                        user, system = child.cpu
                        record = {"argv": child.args, "user": user, "sys": system}
                        record |= {"namespace": handle.context.namespace, "forked": True}
                        out.write(json.dumps(record) + "\n")

    return MeasuredBackend


def fork_server() -> Any:
    """The local backend's fork server (started now, so its start-up is not a game's),
    or None when it is off."""
    from sim_ctrl.runner.backends import forkserver
    from sim_ctrl.runner.backends.local import default_environment

    if not forkserver.fork_server_enabled():
        return None
    return forkserver.shared(default_environment())


def cpu_self() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def cpu_children() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


@dataclasses.dataclass
class Run:
    label: str
    games: int
    wall: float
    controller_cpu: float
    children_cpu: float
    records: list[dict[str, Any]]
    failures: list[str]
    fork_server_cpu: float = 0.0


def play(label: str, teams: list[str], games: int, parallel: int, seed: int) -> Run:
    from sim_ctrl.config import default_templates_dir
    from sim_ctrl.jobs.render import TemplateRenderer
    from sim_ctrl.jobs.tournament import create_tournament
    from sim_ctrl.runner.controller import RunOptions, run_sim_jobs
    from sim_ctrl.store.base import open_store

    renderer = TemplateRenderer(default_templates_dir())
    with tempfile.TemporaryDirectory(prefix="bench-cpu-") as folder:
        url = f"sqlite:///{Path(folder) / 'jobs.sqlite'}"
        usage_file = Path(folder) / "usage.jsonl"
        usage_file.touch()
        store = open_store(url)
        if len(set(teams)) == 1:  # create_tournament needs two distinct teams
            from sim_ctrl.jobs.tournament import create_sim_job

            for number in range(games):
                create_sim_job(store, renderer, label, teams[0], teams[0], seed=seed + number)
        else:
            per_iteration = len(teams) * (len(teams) - 1)
            iterations = max(1, math.ceil(games / per_iteration))
            create_tournament(store, renderer, label, teams, iterations, seed=seed)
        store.close()
        options = RunOptions(tournament=label, parallel=parallel, worker="bench")
        backend = make_backend(usage_file)
        server = fork_server()
        server_before = server.cpu_seconds() if server else 0.0
        self_before, children_before = cpu_self(), cpu_children()
        summary = run_sim_jobs(url, renderer, backend, options)
        controller_cpu = cpu_self() - self_before
        children_cpu = cpu_children() - children_before
        server_cpu = server.cpu_seconds() - server_before if server else 0.0
        records = [json.loads(line) for line in usage_file.read_text().splitlines() if line]
    completed = [o for o in summary.outcomes if o.result == "completed"]
    failures = [
        f"{o.job_name} try {o.attempt}: {o.result}: {o.reason}"
        for o in summary.outcomes
        if o.result != "completed"
    ]
    return Run(
        label,
        len(completed),
        summary.wall_seconds,
        controller_cpu,
        children_cpu,
        records,
        failures,
        server_cpu,
    )


def cpu_table(run: Run) -> float:
    """Print CPU seconds per game by process; return the mean total per game."""
    per_game: dict[str, dict[str, float]] = {}
    for record in run.records:
        game = per_game.setdefault(record["namespace"], {})
        name = process_name(record["argv"])
        game[name] = game.get(name, 0.0) + record["user"] + record["sys"]
    games = max(1, run.games)
    wrapped = sum(r["user"] + r["sys"] for r in run.records)
    exec_wrapped = sum(r["user"] + r["sys"] for r in run.records if not r.get("forked"))
    wrappers = max(0.0, run.children_cpu - exec_wrapped)
    forked = sum(1 for r in run.records if r.get("forked"))
    processes: dict[str, list[float]] = {}
    for record in run.records:
        processes.setdefault(process_name(record["argv"]), []).append(
            record["user"] + record["sys"]
        )
    print(f"   {'process':<16} {'s/game':>8} {'median s/process':>17}")
    for name in sorted(processes):
        values = processes[name]
        print(
            f"   {name:<16} {sum(values) / games:8.3f} {statistics.median(values):17.3f}"
            f"   ({len(values)} processes)"
        )
    controller = run.controller_cpu / games + run.fork_server_cpu / games
    print(f"   {'controller':<16} {run.controller_cpu / games:8.3f}")
    if forked:
        print(
            f"   {'fork server':<16} {run.fork_server_cpu / games:8.3f}"
            f"   ({forked} of {len(run.records)} processes forked)"
        )
    totals = [sum(game.values()) for game in per_game.values()]
    total = wrapped / games + controller
    print(
        f"   {'total':<16} {total:8.3f}   median game {statistics.median(totals) + controller:.3f}"
        f"   (wrappers, not counted: {wrappers / games:.3f} s/game)"
    )
    return total


@dataclasses.dataclass
class TcpGame:
    """One lockstep game over TCP: its wall time and what each round cost."""

    wall: float
    steps: int
    """Steps the two agents answered (each a lockstep round the refbox waited for)."""
    refbox_cpu: float
    agent_cpu: float
    """CPU seconds of the refbox and of both agents from start_game to game_over."""


def on_cpu(pid: int) -> float:
    """Seconds process `pid` (its main thread) has run on a CPU, in nanoseconds'
    resolution (/proc/PID/schedstat); 0.0 where the kernel does not say."""
    try:
        with open(f"/proc/{pid}/schedstat", encoding="ascii") as stat:
            return int(stat.read().split()[0]) / 1e9
    except (OSError, ValueError, IndexError):
        return 0.0


def tcp_game(seed: int, placed: bool) -> TcpGame:
    """One lockstep greedy-vs-greedy game over TCP, start to game_over; `placed`: its
    processes on one CPU as the local backend places a lockstep game
    (`sim_ctrl.runner.placement`), else where the OS puts them."""
    import re
    import socket
    import subprocess

    from sim_ctrl.protocol.client import Connection
    from sim_ctrl.runner import placement

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    bin_dir = Path(sys.executable).parent
    refbox = [str(bin_dir / "rcll-refbox"), "--team-cyan", "A", "--key-cyan", "ka"]
    refbox += ["--team-magenta", "B", "--key-magenta", "kb", "--seed", str(seed)]
    refbox += ["--port", str(port), "--start", "manual", "--control-key", "bench"]
    agent = [str(bin_dir / "rcll-agent"), "greedy", "--port", str(port)]
    agents = [
        [*agent, "--team", team, "--color", color, "--key", key]
        for team, color, key in (("A", "CYAN", "ka"), ("B", "MAGENTA", "kb"))
    ]
    mode = "auto" if placed else "off"
    cpus = placement.place_game(mode, [(argv, {}) for argv in (refbox, *agents)])
    pin = placement.affinity_hook(cpus)
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "preexec_fn": pin}
    processes: list[subprocess.Popen[str]] = []
    try:
        processes.append(subprocess.Popen(refbox, **quiet))  # type: ignore[call-overload]
        connection = Connection("127.0.0.1", port, 30.0)
        status = connection.call("hello", {"role": "controller", "key": "bench", "follow": False})
        processes += [
            subprocess.Popen(
                a, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, preexec_fn=pin
            )
            for a in agents
        ]
        while status["missing"]:
            time.sleep(0.01)
            status = connection.call("status")
        before = [on_cpu(p.pid) for p in processes]
        start = time.perf_counter()
        connection.call("start_game")
        while True:
            message = connection.receive(timeout=120.0)
            if message is None or message.get("method") == "game_over":
                break
        wall = time.perf_counter() - start
        spent = [on_cpu(p.pid) - cpu for p, cpu in zip(processes, before, strict=True)]
        connection.close()
    except BaseException:
        for process in processes:
            process.kill()
        raise
    finally:
        for process in processes:
            process.wait(timeout=30)
        placement.placer().release(cpus)
    said = " ".join(p.stdout.read() for p in processes[1:] if p.stdout is not None)
    steps = sum(int(n) for n in re.findall(r"(\d+) steps", said))
    return TcpGame(wall, steps, spent[0], spent[1] + spent[2])


def in_process_game(seed: int) -> tuple[float, float]:
    """Wall and CPU seconds of `Game.play()` for greedy vs greedy."""
    from sim_ctrl.agents import make_agent
    from sim_ctrl.sim.game import Game, TeamSetup

    game = Game(
        seed,
        TeamSetup("A", make_agent("greedy"), agent_name="A"),
        TeamSetup("B", make_agent("greedy"), agent_name="B"),
    )
    wall, cpu = time.perf_counter(), cpu_self()
    game.play()
    return time.perf_counter() - wall, cpu_self() - cpu


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--wrap":
        return wrap(sys.argv[2:])
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--games", type=int, default=12, help="greedy vs greedy games (1.)")
    parser.add_argument(
        "--mixed-games", type=int, default=24, help="games of the mixed tournament (2.)"
    )
    parser.add_argument("--parallel", type=int, default=2, help="--parallel of 2.")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--tcp-seeds", type=int, default=5, help="seeds of 3.")
    args = parser.parse_args()

    met = True
    server = fork_server()
    if server is not None:
        print(
            f"fork server pid {server.pid}: start-up {server.cpu_seconds():.3f} CPU s "
            "(once per runner, not counted); SIM_CTRL_FORK_SERVER=0 exec's every process\n"
        )
    else:
        print("fork server off: every process is exec'd\n")
    if args.games > 0:
        run = play("CpuGreedy", ["greedy"], args.games, 1, args.seed)
        print(f"1. greedy vs greedy, --parallel 1, {run.games} games, {run.wall:.1f} s wall")
        for failure in run.failures:
            print(f"   {failure}")
        total = cpu_table(run)
        print(f"   CPU per game {total:.3f} s (goal <= {GOAL_CPU_PER_GAME:.1f} s)")
        met = met and total <= GOAL_CPU_PER_GAME and not run.failures
    if args.mixed_games > 0:
        teams = ["greedy", "pddl", "idle"]
        run = play("CpuMixed", teams, args.mixed_games, args.parallel, args.seed)
        rate = run.games / run.wall * 3600
        print(
            f"\n2. {', '.join(teams)}, every pairing, --parallel {args.parallel}: "
            f"{run.games} games in {run.wall:.1f} s = {rate:.0f} games/h "
            f"(goal >= {GOAL_GAMES_PER_HOUR:.0f})"
        )
        for failure in run.failures:
            print(f"   {failure}")
        total = cpu_table(run)
        print(f"   CPU per game {total:.3f} s; {3600 / total:.0f} games per CPU hour")
        met = met and rate >= GOAL_GAMES_PER_HOUR and not run.failures
    if args.tcp_seeds > 0:
        from sim_ctrl.runner.placement import placer

        in_process_game(args.seed)  # warm up: imports, caches
        local, cpu = [], []
        tcp: dict[bool, list[TcpGame]] = {True: [], False: []}
        tcp_cpu: dict[bool, list[float]] = {True: [], False: []}
        for number, seed in enumerate(range(args.seed, args.seed + args.tcp_seeds)):
            wall, seconds = in_process_game(seed)
            local.append(wall)
            cpu.append(seconds)
            for placed in (True, False) if number % 2 == 0 else (False, True):
                children = cpu_children()
                tcp[placed].append(tcp_game(seed, placed))
                tcp_cpu[placed].append(cpu_children() - children)
        walls = {placed: statistics.median(g.wall for g in tcp[placed]) for placed in tcp}
        ratio = walls[True] / statistics.median(local)
        print(
            f"\n3. greedy vs greedy, {args.tcp_seeds} seeds: lockstep over TCP "
            f"{walls[True]:.3f} s placed on one CPU as run-sim-jobs places it, "
            f"{walls[False]:.3f} s unplaced; in process {statistics.median(local):.3f} s "
            f"(medians of the game's wall time): ratio {ratio:.2f} placed, "
            f"{walls[False] / statistics.median(local):.2f} unplaced (goal <= {GOAL_TCP_RATIO})"
        )
        pairs = [a.wall / b.wall for a, b in zip(tcp[True], tcp[False], strict=True)]
        print(
            f"   placed / unplaced wall time, seed by seed (each played both ways, in turn): "
            f"median {statistics.median(pairs):.2f} (min {min(pairs):.2f}, max {max(pairs):.2f})"
        )
        if len(placer().cpus) < 2:
            print("   (this process may use one CPU only: placed and unplaced are the same)")
        print(
            f"   in process: {statistics.median(cpu):.3f} CPU s per game "
            f"(goal <= {GOAL_IN_PROCESS_CPU}); over TCP {statistics.median(tcp_cpu[True]):.3f} "
            f"CPU s placed, {statistics.median(tcp_cpu[False]):.3f} unplaced "
            "(refbox + 2 agents, with their start-up)"
        )
        for placed, games in tcp.items():
            if all(g.steps and g.refbox_cpu for g in games):
                per_step = [1e3 * g.refbox_cpu / g.steps for g in games]
                agent_step = [1e3 * g.agent_cpu / g.steps for g in games]
                print(
                    f"   per lockstep round, {'placed' if placed else 'unplaced'} "
                    f"(start_game to game_over, "
                    f"{statistics.median(g.steps for g in games):.0f} agent steps per game): "
                    f"refbox {statistics.median(per_step):.3f} ms, agent "
                    f"{statistics.median(agent_step):.3f} ms of CPU per step; "
                    f"game CPU refbox {statistics.median(g.refbox_cpu for g in games):.3f} s, "
                    f"agents {statistics.median(g.agent_cpu for g in games):.3f} s"
                )
        if statistics.median(local) > 2 * statistics.median(cpu):
            print("   (the in-process wall time is over twice its CPU time: a busy machine)")
        met = met and ratio <= GOAL_TCP_RATIO and statistics.median(cpu) <= GOAL_IN_PROCESS_CPU
    print(f"\nRESULT: goals {'met' if met else 'NOT met'}")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
