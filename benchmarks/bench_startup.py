"""Start-up benchmark: CPU milliseconds a game's processes spend before they play.

Run with `.venv/bin/python benchmarks/bench_startup.py [--runs N]`.

Every tournament game starts four Python processes (rcll-refbox, run-game,
an rcll-agent per team), a clips-vs-clips game with robot pods eight. This
starts fresh interpreters that do what each of them does before the game:
import the console script's module and parse a plain command line on the
fast path (sim_ctrl.cli.fastpath), or import an agent's modules. It prints
the CPU (user + system, from the child's resource usage) as the minimum
and median over --runs runs (the minimum is the figure that holds on a busy
machine), against the bare interpreter, and says which of typer, yaml,
jinja2 and jsonschema each process imported (a game's processes import
none of them). It also measures what the editable install's import hook
and `site` cost: the same import with `python -S` and the folders on
sys.path by hand.

Then fork against exec (`--no-fork` skips it): the local backend forks
sim_ctrl's own processes from a pre-imported fork server
(sim_ctrl/runner/backends/forkserver.py). For each game process a console
script with that process's first lines and start-up code runs exec'd (as
above) and forked from the fork server; a forked child's CPU is what the
server reaps it with, and the server's own CPU per fork (the fork itself,
from /proc in 10 ms ticks, so a mean over the runs) is printed beside it.

The whole game's CPU by process is benchmarks/bench_cpu.py.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WATCHED = ("typer", "yaml", "jinja2", "jsonschema")

PARSE = (
    "from sim_ctrl.cli import fastpath, {module}\n"
    "import logging, sys\n"
    "logging.basicConfig()\n"
    "params = fastpath._params({module}.{function})\n"
    "assert params is not None and fastpath._parse(params, {argv!r}) is not None\n"
)
CASES = [
    ("python -c pass", "pass"),
    (
        "rcll-refbox",
        PARSE.format(
            module="refbox",
            function="refbox",
            argv=["--team-cyan", "A", "--key-cyan", "k", "--seed", "1", "--port", "4444"],
        ),
    ),
    ("run-game", PARSE.format(module="rungame", function="run_game", argv=["--port", "4444"])),
    (
        "rcll-agent (module)",
        PARSE.format(module="agent", function="agent", argv=["idle", "--team-cyan", "A"]),
    ),
    ("+ greedy agent", "import sim_ctrl.cli.agent, sim_ctrl.agents.greedy"),
    ("+ pddl agent", "import sim_ctrl.cli.agent, sim_ctrl.agents.pddl.agent"),
    ("+ clips agent", "import sim_ctrl.cli.agent, sim_ctrl.agents.clips.team"),
    ("sim-ctrl (play)", "import sim_ctrl.cli.main"),
]


def cpu_ms(argv: list[str], runs: int) -> list[float]:
    """CPU milliseconds of each of `runs` runs of argv (output discarded)."""
    samples = []
    for _ in range(runs):
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.execv(argv[0], argv)
        _, status, usage = os.wait4(pid, 0)
        if os.waitstatus_to_exitcode(status) != 0:
            raise SystemExit(f"bench_startup: {' '.join(argv)[:200]} failed")
        samples.append((usage.ru_utime + usage.ru_stime) * 1000)
    return samples


def imported(code: str) -> list[str]:
    """Which of WATCHED a fresh interpreter has imported after `code`."""
    check = f"{code}\nimport sys\nprint(' '.join(m for m in {WATCHED!r} if m in sys.modules))"
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        os.close(read)
        os.dup2(write, 1)
        os.execv(sys.executable, [sys.executable, "-c", check])
    os.close(write)
    with os.fdopen(read) as output:
        text = output.read()
    os.waitpid(pid, 0)
    return text.split()


FORK_CASES = [
    ("rcll-refbox", "sim_ctrl.cli.refbox", CASES[1][1]),
    ("run-game", "sim_ctrl.cli.rungame", CASES[2][1]),
    ("rcll-agent (module)", "sim_ctrl.cli.agent", CASES[3][1]),
    ("+ greedy agent", "sim_ctrl.cli.agent", CASES[4][1]),
    ("+ pddl agent", "sim_ctrl.cli.agent", CASES[5][1]),
    ("+ clips agent", "sim_ctrl.cli.agent", CASES[6][1]),
]


def fork_against_exec(runs: int) -> None:
    """Print exec'd and forked start-up CPU ms of each game process's console script."""
    import tempfile

    from sim_ctrl.runner.backends import forkserver
    from sim_ctrl.runner.backends.local import default_environment

    server = forkserver.shared(default_environment())
    if server is None:
        print("\n   no fork server (see the log): nothing to compare")
        return
    print(f"\n   fork against exec (CPU ms per process; fork server pid {server.pid}):")
    print(
        f"   {'process':<22} {'exec min':>8} {'median':>7} {'fork min':>8} {'median':>7}"
        f" {'server/fork':>11}"
    )
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as folder:
        for label, module, code in FORK_CASES:
            script = Path(folder) / label.replace(" ", "_").replace("+", "plus")
            script.write_text(f"#!{sys.executable}\nimport sys\nfrom {module} import main\n{code}")
            script.chmod(0o755)
            assert forkserver.forkable([str(script)])
            exec_samples = cpu_ms([str(script)], runs)
            fork_samples = []
            before = server.cpu_seconds()
            for _ in range(runs):
                with open(os.devnull, "wb") as null:
                    child = server.spawn(
                        [str(script)], default_environment(), Path(folder), null.fileno()
                    )
                if child.wait(timeout=60) != 0 or child.cpu is None:
                    raise SystemExit(f"bench_startup: the forked {label} failed")
                fork_samples.append(sum(child.cpu) * 1000)
            per_fork = (server.cpu_seconds() - before) * 1000 / runs
            print(
                f"   {label:<22} {min(exec_samples):8.1f} {statistics.median(exec_samples):7.1f}"
                f" {min(fork_samples):8.1f} {statistics.median(fork_samples):7.1f}"
                f" {per_fork:11.1f}"
            )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="runs per case (default 20)")
    parser.add_argument("--no-fork", action="store_true", help="skip fork against exec")
    args = parser.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f}; {args.runs} runs per case; CPU ms per process")
    print(f"   {'process':<22} {'min':>7} {'median':>7}   imports")
    for label, code in CASES:
        samples = cpu_ms([sys.executable, "-c", code], args.runs)
        loaded = ", ".join(imported(code)) or "-"
        print(f"   {label:<22} {min(samples):7.1f} {statistics.median(samples):7.1f}   {loaded}")
    site_packages = sysconfig.get_paths()["purelib"]
    by_hand = f"import sys; sys.path[:0] = [{str(ROOT)!r}, {site_packages!r}]; "
    print("\n   site and the editable install's import hook (rcll-agent's module):")
    for label, command in (
        ("with site", [sys.executable, "-c", "import sim_ctrl.cli.agent"]),
        ("python -S, by hand", [sys.executable, "-S", "-c", by_hand + "import sim_ctrl.cli.agent"]),
    ):
        samples = cpu_ms(command, args.runs)
        print(f"   {label:<22} {min(samples):7.1f} {statistics.median(samples):7.1f}")
    if not args.no_fork:
        fork_against_exec(args.runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
