"""The discrete-event engine: one virtual clock, one event queue, seeded random streams.

Modelled on SimPy: the engine owns the clock and seeded random streams: `rng`
(seeded with the game seed: the field, the orders and the down times) and one
`stream(name)` per team, seeded from the game seed and the name, for
everything that team's robots and machines draw, so that one team's play
never shifts the other team's draws;
callbacks are scheduled at game times, and *processes* are generators that
yield either a delay in seconds or a `Wait` on a `Signal`. Nothing reads the
wall clock: `run_until(t)` advances as fast as possible, and a realtime
driver simply calls `run_until` with a time taken from the wall clock.

The Game creates one Engine; machines, robots, orders and the referee
schedule on it.
"""

from __future__ import annotations

import heapq
import itertools
import random
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any


class Timer:
    """A scheduled callback; `cancel()` makes it a no-op."""

    __slots__ = ("args", "callback", "cancelled", "time")

    def __init__(self, time: float, callback: Callable[..., Any], args: tuple[Any, ...]):
        self.time = time
        self.callback = callback
        self.args = args
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True


class Signal:
    """Something processes can wait for (a machine side becoming free, ...)."""

    def __init__(self, engine: Engine):
        self._engine = engine
        self._waiters: list[Process] = []

    def fire(self) -> None:
        """Wake every process waiting on this signal (at the current time)."""
        waiters, self._waiters = self._waiters, []
        for process in waiters:
            process._wake(self)

    def _add(self, process: Process) -> None:
        self._waiters.append(process)

    def _remove(self, process: Process) -> None:
        if process in self._waiters:
            self._waiters.remove(process)


@dataclass
class Wait:
    """Yielded by a process: resume when `signal` fires (value True) or after
    `timeout` seconds (value False)."""

    signal: Signal
    timeout: float | None = None


ProcessBody = Generator[float | Wait, Any, Any]


@dataclass
class Process:
    """A generator driven by the engine. `interrupt()` ends it where it is."""

    engine: Engine
    body: ProcessBody
    on_exit: Callable[[Process], None] | None = None
    alive: bool = True
    _timer: Timer | None = field(default=None, repr=False)
    _waiting_on: Signal | None = field(default=None, repr=False)

    def start(self) -> Process:
        self.engine.schedule(0.0, self._resume, None)
        return self

    def interrupt(self) -> None:
        """Stop the process; its generator gets GeneratorExit (finally blocks run)."""
        if not self.alive:
            return
        self._clear_wait()
        self.alive = False
        self.body.close()

    def _clear_wait(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._waiting_on is not None:
            self._waiting_on._remove(self)
            self._waiting_on = None

    def _wake(self, signal: Signal) -> None:
        if self._waiting_on is signal:
            self._clear_wait()
            self._resume(True)

    def _timeout(self) -> None:
        self._clear_wait()
        self._resume(False)

    def _resume(self, value: Any) -> None:
        if not self.alive:
            return
        try:
            request = self.body.send(value)
        except StopIteration:
            self.alive = False
            if self.on_exit is not None:
                self.on_exit(self)
            return
        if isinstance(request, Wait):
            self._waiting_on = request.signal
            request.signal._add(self)
            if request.timeout is not None:
                self._timer = self.engine.schedule(request.timeout, self._timeout)
        else:
            self._timer = self.engine.schedule(float(request), self._resume, None)


class Stream(random.Random):
    """A seeded random stream with the two draws the simulator makes."""

    def between(self, bounds: tuple[float, float]) -> float:
        """Uniform in [low, high]; draws nothing when low == high."""
        low, high = bounds
        return low if low == high else self.uniform(low, high)

    def chance(self, probability: float) -> bool:
        """True with the given probability; draws nothing when it is 0 or 1."""
        if probability <= 0.0:
            return False
        if probability >= 1.0:
            return True
        return self.random() < probability


class Engine:
    """The clock and event queue of one game."""

    def __init__(self, seed: int):
        self.now = 0.0
        self.seed = seed
        self.rng = Stream(seed)
        """The game's own stream: field, orders and down times (the same draws as
        `random.Random(seed)`)."""
        self._streams: dict[str, Stream] = {}
        self._queue: list[tuple[float, int, Timer]] = []
        self._sequence = itertools.count()

    def schedule(self, delay: float, callback: Callable[..., Any], *args: Any) -> Timer:
        """Call `callback(*args)` after `delay` game seconds (>= 0)."""
        if delay < 0:
            raise ValueError(f"cannot schedule into the past (delay {delay})")
        timer = Timer(self.now + delay, callback, args)
        heapq.heappush(self._queue, (timer.time, next(self._sequence), timer))
        return timer

    def schedule_at(self, time: float, callback: Callable[..., Any], *args: Any) -> Timer:
        return self.schedule(max(time - self.now, 0.0), callback, *args)

    def process(
        self, body: ProcessBody, on_exit: Callable[[Process], None] | None = None
    ) -> Process:
        """Start a generator process at the current time."""
        return Process(self, body, on_exit).start()

    def signal(self) -> Signal:
        return Signal(self)

    def stream(self, name: str) -> Stream:
        """The stream of `name` (a team colour), seeded with "<seed>/<name>":
        independent of the game stream and of every other name's."""
        stream = self._streams.get(name)
        if stream is None:
            stream = self._streams[name] = Stream(f"{self.seed}/{name}")
        return stream

    def uniform(self, bounds: tuple[float, float]) -> float:
        """A uniform draw from the game stream (see `Stream.between`)."""
        return self.rng.between(bounds)

    def chance(self, probability: float) -> bool:
        """A chance from the game stream (see `Stream.chance`)."""
        return self.rng.chance(probability)

    def next_time(self) -> float | None:
        """Game time of the next live event, or None when the queue is empty."""
        while self._queue and self._queue[0][2].cancelled:
            heapq.heappop(self._queue)
        return self._queue[0][0] if self._queue else None

    def run_instant(self) -> bool:
        """Advance to the next event time and run every event due then.

        Returns False when there is nothing left to run.
        """
        next_time = self.next_time()
        if next_time is None:
            return False
        self.now = max(self.now, next_time)
        self.run_due()
        return True

    def run_due(self) -> None:
        """Run the events due at the current time without advancing the clock."""
        while self._queue and self._queue[0][0] <= self.now:
            _, _, timer = heapq.heappop(self._queue)
            if not timer.cancelled:
                timer.callback(*timer.args)

    def run_until(self, time: float) -> None:
        """Run every event up to and including `time`; the clock ends at `time`."""
        while True:
            next_time = self.next_time()
            if next_time is None or next_time > time:
                break
            self.run_instant()
        self.now = max(self.now, time)
