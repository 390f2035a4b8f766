"""The discrete-event engine: exact event times, processes, signals, cancellation."""

from __future__ import annotations

from sim_ctrl.sim.engine import Engine, Wait


def test_callbacks_run_in_time_then_schedule_order() -> None:
    engine = Engine(1)
    seen: list[tuple[float, str]] = []
    engine.schedule(2.0, lambda: seen.append((engine.now, "b")))
    engine.schedule(1.0, lambda: seen.append((engine.now, "a")))
    engine.schedule(2.0, lambda: seen.append((engine.now, "c")))
    engine.run_until(10.0)
    assert seen == [(1.0, "a"), (2.0, "b"), (2.0, "c")]
    assert engine.now == 10.0


def test_cancelled_timer_does_not_fire() -> None:
    engine = Engine(1)
    seen: list[str] = []
    timer = engine.schedule(1.0, seen.append, "x")
    timer.cancel()
    engine.run_until(5.0)
    assert seen == []
    assert engine.next_time() is None


def test_process_sleeps_and_waits_for_signal_with_timeout() -> None:
    engine = Engine(1)
    signal = engine.signal()
    log: list[tuple[float, object]] = []

    def body():  # type: ignore[no-untyped-def]
        yield 1.5
        log.append((engine.now, "slept"))
        fired = yield Wait(signal, timeout=10.0)
        log.append((engine.now, fired))
        fired = yield Wait(signal, timeout=2.0)
        log.append((engine.now, fired))

    engine.process(body())
    engine.schedule(4.0, signal.fire)
    engine.run_until(100.0)
    assert log == [(1.5, "slept"), (4.0, True), (6.0, False)]


def test_interrupted_process_runs_its_finally_and_stops() -> None:
    engine = Engine(1)
    log: list[str] = []

    def body():  # type: ignore[no-untyped-def]
        try:
            yield 5.0
            log.append("not reached")
        finally:
            log.append("cleanup")

    process = engine.process(body())
    engine.run_until(1.0)
    process.interrupt()
    engine.run_until(10.0)
    assert log == ["cleanup"]
    assert not process.alive


def test_same_seed_same_draws() -> None:
    assert [Engine(3).rng.random() for _ in range(3)] == [Engine(3).rng.random() for _ in range(3)]
    assert Engine(3).rng.random() != Engine(4).rng.random()


def test_chance_draws_nothing_at_zero_and_one() -> None:
    engine = Engine(5)
    state = engine.rng.getstate()
    assert engine.chance(0.0) is False
    assert engine.chance(1.0) is True
    assert engine.rng.getstate() == state
