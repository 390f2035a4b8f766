"""The floor under a lockstep game over TCP: a game's turns with nothing but the wire.

What can a greedy-vs-greedy game over TCP cost at the very least, next to
the same game in process (issue 12's ratio)? This benchmark plays an
in-process game with agents that record, at every step, the lines the
refbox would write to them (the round's messages and the `step`) and the
lines they would answer (their requests and `sync`). Then it replays
exactly those messages between three processes over loopback TCP: a
"refbox" that encodes each round's lines, writes them to the teams due and
reads and decodes their answers (blocking sockets, `wire.decode_lines`),
and one "agent" per team that reads with the SDK's own
`Connection.receive_all` (which decodes) and encodes and writes the
recorded answers with `Connection.send_all`. No simulation and no thinking: what is left is
the transport, the wake-ups and the JSON of the game's real messages.

Each seed is replayed placed on one CPU (as run-sim-jobs places a lockstep
game) and unplaced, in turn, and a bare ping-pong of one-byte lines shows
the transport alone. The lowest ratio a TCP game could reach is
(in-process wall + replay wall) / in-process wall.

Run: `.venv/bin/python benchmarks/bench_floor.py [--seeds 3]`
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import time
from collections.abc import Collection
from dataclasses import dataclass, field

from sim_ctrl.agents import make_agent
from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol.agent import Agent, Message
from sim_ctrl.protocol.client import Connection, sync_params
from sim_ctrl.protocol.wire import decode_lines, encode
from sim_ctrl.sim.game import Game, TeamSetup

TEAMS = ("A", "B")


@dataclass
class Step:
    team: int
    now: float
    sent: list[Message]
    """What the refbox writes: the round's messages, then `step`."""
    answer: list[Message]
    """What the agent writes back: its requests, then `sync`."""


@dataclass
class Recording(Agent):
    """An agent that plays as `inner` and notes each step's lines in `steps`."""

    inner: Agent
    team: int
    steps: list[Step] = field(default_factory=list)

    def setup(self, hello: Message) -> None:
        self.inner.setup(hello)

    def step(self, now: float, messages: list[Message]) -> list[Message]:
        requests = self.inner.step(now, messages)
        sent = [*messages, msg.notification("step", {"game_time": round(now, 3)})]
        answer = [*requests, msg.request(msg.SYNC, sync_params(self.inner))]
        self.steps.append(Step(self.team, now, sent, answer))
        return requests

    def sleep_until(self) -> float:
        return self.inner.sleep_until()

    def not_news(self) -> Collection[str]:
        return self.inner.not_news()

    def news_machines(self) -> Collection[str] | None:
        return self.inner.news_machines()


def _lines(messages: list[Message]) -> bytes:
    """`messages` as one write of protocol lines."""
    return b"".join(encode(message) for message in messages)


def record(seed: int) -> tuple[list[list[Step]], float]:
    """The rounds of a greedy-vs-greedy game (steps at one instant, one per team
    at most) and the wall seconds of the same game played plainly in process."""
    cyan, magenta = (TeamSetup(t, make_agent("greedy"), agent_name=t) for t in TEAMS)
    plain = Game(seed, cyan, magenta)
    start = time.perf_counter()
    plain.play()
    wall = time.perf_counter() - start
    agents = [Recording(make_agent("greedy"), index) for index in range(len(TEAMS))]
    cyan, magenta = (TeamSetup(t, a, agent_name=t) for t, a in zip(TEAMS, agents, strict=True))
    Game(seed, cyan, magenta).play()
    steps = sorted((s for a in agents for s in a.steps), key=lambda s: s.now)
    rounds: list[list[Step]] = []
    for step in steps:
        last = rounds[-1] if rounds else None
        if last and last[0].now == step.now and all(s.team != step.team for s in last):
            last.append(step)
        else:
            rounds.append([step])
    return rounds, wall


def _agent(port: int, answers: list[list[Message]]) -> None:
    """A child process: the SDK's reading and decoding, the recorded answers
    encoded and written as the SDK does (one write)."""
    connection = Connection("127.0.0.1", port, 10.0)
    turn = 0
    while True:
        received = connection.receive_all()
        if not received:
            break
        for message in received:
            if message.get("method") == "step":
                connection.send_all(answers[turn])
                turn += 1
    os._exit(0)


def replay(rounds: list[list[Step]], cpus: set[int]) -> float:
    """Wall seconds of replaying `rounds` with every process on `cpus`."""
    os.sched_setaffinity(0, cpus)
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    port = listener.getsockname()[1]
    sockets: list[socket.socket] = []
    children = []
    for team in range(len(TEAMS)):
        answers = [s.answer for r in rounds for s in r if s.team == team]
        pid = os.fork()
        if pid == 0:
            listener.close()
            _agent(port, answers)
        children.append(pid)
        connection, _ = listener.accept()
        connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sockets.append(connection)
    buffers = [bytearray() for _ in sockets]
    start = time.perf_counter()
    for due in rounds:
        for step in due:
            sockets[step.team].sendall(_lines(step.sent))
        for step in due:
            buffer = buffers[step.team]
            while not (buffer.endswith(b"\n") and b'"sync"' in buffer):
                buffer += sockets[step.team].recv(65536)
            decode_lines(bytes(buffer))
            buffer.clear()
    wall = time.perf_counter() - start
    for connection in sockets:
        connection.close()
    for pid in children:
        os.waitpid(pid, 0)
    listener.close()
    return wall


def ping_pong(turns: int, cpus: set[int]) -> float:
    """Wall seconds of `turns` one-byte round trips between two processes on `cpus`."""
    os.sched_setaffinity(0, cpus)
    parent, child = socket.socketpair()
    pid = os.fork()
    if pid == 0:
        parent.close()
        for _ in range(turns):
            child.recv(1)
            child.sendall(b"s")
        os._exit(0)
    child.close()
    start = time.perf_counter()
    for _ in range(turns):
        parent.sendall(b"g")
        parent.recv(1)
    wall = time.perf_counter() - start
    os.waitpid(pid, 0)
    parent.close()
    return wall


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="games to record and replay")
    args = parser.parse_args()
    allowed = os.sched_getaffinity(0)
    one = {min(allowed)}
    in_process, placed, unplaced, pongs_placed, pongs_unplaced = [], [], [], [], []
    steps_per_game, bytes_per_step = [], []
    for seed in range(1, args.seeds + 1):
        rounds, wall = record(seed)
        in_process.append(wall)
        steps = sum(len(r) for r in rounds)
        steps_per_game.append(steps)
        written = sum(len(_lines(s.sent)) + len(_lines(s.answer)) for r in rounds for s in r)
        bytes_per_step.append(written / steps)
        for _ in range(2):  # in turn, twice: the VM's noise hits both alike
            placed.append(replay(rounds, one) / steps)
            unplaced.append(replay(rounds, allowed) / steps)
            pongs_placed.append(ping_pong(steps, one) / steps)
            pongs_unplaced.append(ping_pong(steps, allowed) / steps)
        os.sched_setaffinity(0, allowed)
    median_steps = statistics.median(steps_per_game)
    game = statistics.median(in_process)
    print(
        f"greedy vs greedy, {args.seeds} seeds: {median_steps:.0f} agent steps per game, "
        f"{statistics.median(bytes_per_step):.0f} bytes on the wire per step (both ways), "
        f"in process {game:.3f} s wall (median)"
    )
    print("                          µs per step    s per game   lowest TCP/in-process ratio")
    for label, figures in (
        ("replay, placed", placed),
        ("replay, unplaced", unplaced),
        ("ping-pong, placed", pongs_placed),
        ("ping-pong, unplaced", pongs_unplaced),
    ):
        per_step = statistics.median(figures)
        per_game = per_step * median_steps
        print(
            f"   {label:22} {per_step * 1e6:10.1f} {per_game:13.3f} "
            f"{(game + per_game) / game:16.2f}"
        )
    print(
        "(replay: the game's real messages encoded, sent, read and decoded as the refbox and "
        "the SDK do, no simulation "
        "and no thinking; ping-pong: one byte each way)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
