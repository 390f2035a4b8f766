"""Fuzz run over TCP: one team sends ≥ 100,000 hostile messages during a game.

Run with `.venv/bin/python benchmarks/fuzz_refbox.py` (after `scripts/setup`);
`--messages N` (default 100,000), `--seed S` (default 7).

An `rcll-refbox` process (lockstep) plays `rcll-agent greedy` as MAGENTA
against this script as CYAN. CYAN says hello, then at every step sends its
share of the messages before it syncs: undecodable bytes, numbers of 5000
digits, nesting 970 and 30,000 deep, NaN and array ids, over-long lines,
every method with random parameters, skills and prepares aimed at MAGENTA's
machines and robots, and its own skills with 400-digit numbers. Before the
game it opens `--held` (8) more CYAN connections at once (beyond the team's
limit of 6 open connections the hellos are refused) and closes them; during
the game a second thread reconnects `--reconnects` (2,000) times (connect,
hello, close), which must not grow the refbox. The refbox's rate limits are
raised for the run so that the handlers, not the token buckets, see the
messages. A second game with the same seed and an idle CYAN
gives MAGENTA's points without the fuzzing. Prints the messages sent, whether
the refbox lived to write its report, whether MAGENTA's points are unchanged,
the refbox's resident memory before and after, and the report's size.
"""

from __future__ import annotations

import argparse
import json
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

BIN = Path(sys.executable).parent
CYAN = {"team": "A", "color": "CYAN", "key": "ka"}
ROBOTS = ["C-R1", "C-R2", "C-R3", "M-R1", "M-R2", "M-R3"]
MACHINES = [f"{p}-{m}" for p in "CM" for m in ("BS", "DS", "RS1", "RS2", "CS1", "CS2")]
METHODS = [
    "prepare_machine",
    "exec_skill",
    "cancel_skill",
    "send_beacon",
    "search_path",
    "get_pairwise_costs",
    "sync",
    "hello",
    "status",
    "start_game",
    "teleport",
]
FIXED_LINES = [
    b'{"method":"sync","id":' + b"[" * 970 + b"]" * 970 + b"}",
    b'{"method":"sync","params":{"until":' + b"9" * 5000 + b"}}",
    b"[" * 30000,
    b'{"method":"sync","id":NaN}',
    b'{"method":"sync","id":{"a":[1]}}',
    b'{"method":"search_path","id":1e400}',
    b"\x00\xff\xfe not json",
    b'{"method":"exec_skill","id":2,"params":{"robot":"C-R1","skill":"drive_into_field'
    b'{team=\\"CYAN\\", wait=' + b"9" * 400 + b'}"}}',
    b"x" * 70000,
]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def rss_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def random_value(rng: random.Random, depth: int = 0) -> Any:
    kind = rng.randrange(9 if depth < 2 else 6)
    if kind == 0:
        return None
    if kind == 1:
        return rng.random() < 0.5
    if kind == 2:
        return rng.randint(-(10**20), 10**20)
    if kind == 3:
        return rng.uniform(-1e6, 1e6)
    if kind == 4:
        return rng.choice(ROBOTS + MACHINES + ["C-BS-I", "M-CS1-I", "WP-3", ""])
    if kind == 5:
        return "".join(chr(rng.randrange(32, 0x2FF)) for _ in range(rng.randrange(20)))
    if kind in (6, 7):
        return [random_value(rng, depth + 1) for _ in range(rng.randrange(4))]
    return {str(rng.randrange(9)): random_value(rng, depth + 1) for _ in range(rng.randrange(4))}


def hostile_skill(rng: random.Random) -> str:
    machine = rng.choice(MACHINES)
    return rng.choice(
        [
            f'get_product_from{{place="{machine}", shelf="LEFT"}}',
            f'get_product_from{{place="{machine}", side="output"}}',
            f'bring_product_to{{place="{machine}", side="input", slide=true}}',
            f'ppgoto{{place="{machine}-{rng.choice("IO")}"}}',
            'ppgoto{place="M-ins-in"}',
            'drive_into_field{team="CYAN", wait=' + "9" * rng.randrange(1, 500) + "}",
            "ax12gripper{command=" + json.dumps(random_value(rng)) + "}",
            "".join(chr(rng.randrange(32, 127)) for _ in range(rng.randrange(80))),
        ]
    )


def fuzz_line(rng: random.Random, number: int) -> bytes:
    roll = rng.random()
    if roll < 0.02:
        return rng.choice(FIXED_LINES)
    if roll < 0.05:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 120))).replace(b"\n", b"")
    method = rng.choice(METHODS)
    params: Any = {
        "robot": rng.choice(ROBOTS),
        "machine": rng.choice(MACHINES),
        "skill": hostile_skill(rng),
        "side": rng.choice(["INPUT", "OUTPUT", random_value(rng)]),
        "color": rng.choice(["BASE_RED", random_value(rng)]),
        "operation": rng.choice(["RETRIEVE_CAP", "MOUNT_CAP", random_value(rng)]),
        "gate": rng.choice([1, 2, 3, random_value(rng)]),
        "from": rng.choice(["C-BS-I", random_value(rng)]),
        "to": rng.choice(["M-DS-O", random_value(rng)]),
        "nodes": rng.choice([["C-BS-I", "M-CS2-O"], random_value(rng)]),
        "pose": {"x": random_value(rng), "y": random_value(rng)},
    }
    params = {k: v for k, v in params.items() if rng.random() < 0.6}
    if rng.random() < 0.05:
        params = random_value(rng)
    message: dict[str, Any] = {"jsonrpc": "2.0", "method": method, "params": params}
    if method == "sync":
        message["method"] = "search_path"  # the real syncs are the fuzzer's own
    if rng.random() < 0.8:
        message["id"] = rng.choice([number, f"f{number}", random_value(rng)])
    return json.dumps(message, allow_nan=True).encode()


class Fuzzer:
    """CYAN over one socket: at each step, its share of fuzz lines, then sync."""

    def __init__(self, port: int, total: int, per_step: int, seed: int):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=30)
        self.sock.settimeout(None)
        self.total = total
        self.per_step = per_step
        self.rng = random.Random(seed)
        self.sent = 0
        self.received = 0
        self.errors: dict[int, int] = {}
        self._steps = 0
        self._lock = threading.Condition()
        self._closed = False

    def hello(self) -> None:
        line = {"jsonrpc": "2.0", "id": 0, "method": "hello"}
        line["params"] = {"team": "A", "color": "CYAN", "key": "ka"}  # type: ignore[assignment]
        self.sock.sendall(json.dumps(line).encode() + b"\n")

    def read(self) -> None:
        buffer = b""
        while True:
            try:
                data = self.sock.recv(1 << 16)
            except OSError:
                data = b""
            if not data:
                break
            buffer += data
            *lines, buffer = buffer.split(b"\n")
            for line in lines:
                self.received += 1
                message = json.loads(line)
                if message.get("method") == "step":
                    with self._lock:
                        self._steps += 1
                        self._lock.notify_all()
                elif isinstance(message.get("error"), dict):
                    code = message["error"]["code"]
                    self.errors[code] = self.errors.get(code, 0) + 1
        with self._lock:
            self._closed = True
            self._lock.notify_all()

    def _news(self, seen: int) -> bool:
        return self._steps > seen or self._closed

    def play(self) -> None:
        done = 0
        while True:
            with self._lock:
                self._lock.wait_for(partial(self._news, done))
                if self._closed:
                    return
                done = self._steps
            batch = min(self.per_step, self.total - self.sent)
            lines = [fuzz_line(self.rng, self.sent + i) for i in range(batch)]
            payload = b"".join(line + b"\n" for line in lines) + b'{"method":"sync"}\n'
            try:
                self.sock.sendall(payload)
            except OSError:
                return
            self.sent += batch


def say_hello(port: int) -> tuple[socket.socket, dict[str, Any]]:
    """A CYAN connection that said hello, and the hello's answer."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=30)
    hello = {"jsonrpc": "2.0", "id": "h", "method": "hello", "params": CYAN}
    sock.sendall(json.dumps(hello).encode() + b"\n")
    with sock.makefile("rb") as lines:
        for line in lines:
            answer: dict[str, Any] = json.loads(line)
            if answer.get("id") == "h":
                return sock, answer
    return sock, {}


class Reconnector:
    """Connect, hello, close, as often as asked while the game runs."""

    def __init__(self, port: int, cycles: int):
        self.port = port
        self.cycles = cycles
        self.accepted = 0
        self.refused: dict[int, int] = {}

    def run(self) -> None:
        for _ in range(self.cycles):
            try:
                sock, answer = say_hello(self.port)
            except OSError:
                return  # the game is over
            sock.close()
            if "result" in answer:
                self.accepted += 1
            elif isinstance(answer.get("error"), dict):
                code = answer["error"]["code"]
                self.refused[code] = self.refused.get(code, 0) + 1
            else:
                return


def refbox_command(port: int, seed: int, rate: bool) -> list[str]:
    command = [str(BIN / "rcll-refbox"), "--team-cyan", "A", "--key-cyan", "ka"]
    command += ["--team-magenta", "B", "--key-magenta", "kb", "--seed", str(seed)]
    command += ["--port", str(port), "--control-key", "kc", "--start-timeout", "30"]
    command += ["--step-timeout", "10"]
    if rate:
        command += ["--rate-limit", "1e6", "--rate-burst", "1e6"]
        command += ["--team-rate-limit", "1e6", "--team-rate-burst", "1e6"]
    return command


def magenta_agent(port: int) -> subprocess.Popen[bytes]:
    command = [str(BIN / "rcll-agent"), "greedy", "--team", "B", "--color", "MAGENTA"]
    command += ["--key", "kb", "--port", str(port), "--connect-timeout", "30"]
    return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def magenta_points(report: dict[str, Any]) -> list[tuple[float, int, str]]:
    production = report["rules"]["production_time"]
    return [
        (p["game-time"], p["points"], p["reason"])
        for p in report["points"]
        if p["team"] == "MAGENTA" and p["game-time"] <= production
    ]


def baseline(seed: int) -> dict[str, Any]:
    port = free_port()
    refbox = subprocess.Popen(
        refbox_command(port, seed, False), stdout=subprocess.PIPE, stderr=subprocess.DEVNULL
    )
    idle = [str(BIN / "rcll-agent"), "idle", "--team", "A", "--color", "CYAN", "--key", "ka"]
    cyan = subprocess.Popen(
        [*idle, "--port", str(port), "--connect-timeout", "30"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    magenta = magenta_agent(port)
    out, _ = refbox.communicate(timeout=300)
    cyan.wait(30)
    magenta.wait(30)
    report: dict[str, Any] = json.loads(out.decode().strip().splitlines()[-1])
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--held", type=int, default=8)
    parser.add_argument("--reconnects", type=int, default=2000)
    args = parser.parse_args()

    clean = baseline(args.seed)
    port = free_port()
    folder = Path(tempfile.mkdtemp(prefix="fuzz-refbox-"))
    report_file, log_file = folder / "report.json", folder / "refbox.log"
    with log_file.open("w") as log:
        refbox = subprocess.Popen(
            [*refbox_command(port, args.seed, True), "--report", str(report_file)],
            stdout=subprocess.DEVNULL,
            stderr=log,
        )
    deadline = time.monotonic() + 30
    while True:
        try:
            fuzzer = Fuzzer(port, args.messages, 0, args.seed)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    fuzzer.hello()
    held = [say_hello(port) for _ in range(args.held)]
    held_ok = sum(1 for _, answer in held if "result" in answer)
    held_refused = [answer["error"]["code"] for _, answer in held if "error" in answer]
    for sock, _ in held:
        sock.close()
    time.sleep(0.3)
    rss_before = rss_mib(refbox.pid)
    # Spread the messages over the first of the game's steps (a greedy game has over 1,000).
    fuzzer.per_step = max(1, args.messages // 500 + 1)
    reader = threading.Thread(target=fuzzer.read, daemon=True)
    reader.start()
    magenta = magenta_agent(port)
    started = time.monotonic()
    peak = rss_before
    rss_after = rss_before
    player = threading.Thread(target=fuzzer.play, daemon=True)
    player.start()
    reconnector = Reconnector(port, args.reconnects)
    cycler = threading.Thread(target=reconnector.run, daemon=True)
    cycler.start()
    while refbox.poll() is None:
        rss_after = rss_mib(refbox.pid)
        if rss_after == rss_after:  # not NaN
            peak = max(peak, rss_after)
        time.sleep(0.05)
    wall = time.monotonic() - started
    magenta.wait(30)
    reader.join(10)
    cycler.join(10)
    text = report_file.read_text() if report_file.exists() else ""
    alive = refbox.returncode == 0 and bool(text)
    report: dict[str, Any] = json.loads(text) if alive else {}
    err = log_file.read_bytes()
    unchanged = alive and magenta_points(report) == magenta_points(clean)
    print(f"fuzz_refbox: seed {args.seed}, game wall time {wall:.1f} s")
    print(f"messages sent by CYAN: {fuzzer.sent:,} (lines received: {fuzzer.received:,})")
    print(f"refbox alive to the end, report written: {'yes' if alive else 'NO'}")
    if alive:
        cyan = report["agents"]["CYAN"]
        print(f"CYAN status {cyan['status']}, rejected: {cyan.get('rejected')}")
        print(f"CYAN events kept / dropped (cap): {cyan.get('team_events')}")
        print(
            f"held connections: {held_ok} of {args.held} accepted (the fuzzer's own is one "
            f"more), refused with {held_refused}; reconnects during the game: "
            f"{reconnector.accepted} accepted, refused {reconnector.refused}; "
            f"CYAN connections in the report: {cyan.get('clients')}"
        )
        print(
            f"MAGENTA points: {sum(p for _, p, _ in magenta_points(clean))} against idle, "
            f"{sum(p for _, p, _ in magenta_points(report))} against the fuzzer: "
            f"{'unchanged' if unchanged else 'CHANGED'}"
        )
        print(f"report size: {len(text) / 1024:.0f} KiB, {len(report['events'])} events")
    print(f"refbox RSS: {rss_before:.1f} MiB before, {rss_after:.1f} MiB last, {peak:.1f} MiB peak")
    print(f"refbox stderr: {len(err):,} bytes")
    if not (alive and unchanged):
        sys.exit(1)


if __name__ == "__main__":
    main()
