"""The replay page in headless Chromium (Debian's `chromium`, driven by playwright's
Python API with executable_path: playwright's own browser download does not work
offline; scripts/test installs chromium when it is missing).

One real 900 s game (greedy vs pddl) is rendered once; the tests check what the
page shows against the report: 12 machines and 6 robots, the robots' positions
and the score at chosen game times (the page mirrors its state in data
attributes), that the slider, play/pause and next-point work, that nothing is
logged to the console as an error, and that a screenshot is not blank.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import math
import os
import shutil
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from sim_ctrl.agents import make_agent
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.testing import CHROMIUM_ARGS
from sim_ctrl.viewer.replay import replay_html

CHROMIUM = shutil.which("chromium")

if CHROMIUM is None:
    if os.environ.get("CI"):
        pytest.fail("no chromium on this CI machine: scripts/test installs it", pytrace=False)
    pytest.skip("no chromium (scripts/test installs it with apt)", allow_module_level=True)


@pytest.fixture(scope="module")
def report() -> dict[str, Any]:
    greedy = TeamSetup("greedy", make_agent("greedy"), agent_name="greedy")
    pddl = TeamSetup("pddl", make_agent("pddl"), agent_name="pddl")
    return Game(7, greedy, pddl).play()


@pytest.fixture(scope="module")
def page_file(report: dict[str, Any], tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("viewer") / "game.html"
    path.write_text(replay_html(report), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True
        )
        yield browser
        browser.close()


@pytest.fixture
def page(browser: Any, page_file: Path) -> Iterator[Any]:
    page = browser.new_page(viewport={"width": 1400, "height": 850})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on(
        "request",
        lambda r: (
            errors.append(f"network: {r.url}") if not r.url.startswith(("file:", "data:")) else None
        ),
    )
    page.goto(page_file.as_uri())
    page.wait_for_selector("#app[data-ready=true]", timeout=10_000)
    page.errors = errors
    yield page
    assert errors == [], errors
    page.close()


# ---- what the page should show, computed from the report independently --------------
def expected_position(
    report: dict[str, Any], robot: dict[str, Any], t: float
) -> tuple[float, float]:
    nodes = {n["name"]: (n["x"], n["y"]) for n in report["navgraph"]["nodes"]}
    drives = [e for e in report["events"] if e["type"] == "drive" and e["robot"] == robot["name"]]
    started = [d for d in drives if d["t"] <= t]
    if not started:
        start = nodes.get(f"{robot['name'][0]}-ins-{robot['number']}")
        return start if start else nodes[drives[0]["path"][0]]
    drive = started[-1]
    points = [nodes[p] for p in drive["path"]]
    if t >= drive["t"] + drive["duration"] or len(points) == 1:
        return points[-1]
    lengths = [math.dist(a, b) for a, b in itertools.pairwise(points)]
    along = sum(lengths) * (t - drive["t"]) / drive["duration"]
    for (a, b), length in zip(itertools.pairwise(points), lengths, strict=True):
        if along <= length:
            f = along / length if length else 1.0
            return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]))
        along -= length
    return points[-1]


def expected_score(report: dict[str, Any], t: float) -> tuple[int, int]:
    cyan = sum(p["points"] for p in report["points"] if p["team"] == "CYAN" and p["game-time"] <= t)
    magenta = sum(
        p["points"] for p in report["points"] if p["team"] == "MAGENTA" and p["game-time"] <= t
    )
    return cyan, magenta


def seek(page: Any, t: float) -> None:
    page.eval_on_selector(
        "#slider", "(el, t) => { el.value = String(t); el.dispatchEvent(new Event('input')); }", t
    )


def shown_time(page: Any) -> float:
    return float(page.get_attribute("#app", "data-game-time"))


# ---- the tests -------------------------------------------------------------------------
def test_the_page_shows_12_machines_6_robots_and_every_order(
    page: Any, report: dict[str, Any]
) -> None:
    assert page.locator(".machine").count() == 12
    assert page.locator(".robot").count() == 6
    assert page.locator("#orders tr.order").count() == len(report["orders"])
    assert page.text_content("#team-cyan") == "greedy"
    names = sorted(page.eval_on_selector_all(".machine", "els => els.map(e => e.dataset.machine)"))
    assert names == sorted(m["name"] for m in report["machines"])


@pytest.mark.parametrize("t", [0.0, 95.5, 300.0, 612.25, 899.0])
def test_robots_and_score_at_a_game_time_are_the_reports(
    page: Any, report: dict[str, Any], t: float
) -> None:
    seek(page, t)
    assert shown_time(page) == pytest.approx(t, abs=0.051)  # the slider's step is 0.1 s
    t = shown_time(page)
    for robot in report["robots"]:
        handle = page.locator(f'.robot[data-robot="{robot["name"]}"]')
        x, y = float(handle.get_attribute("data-x")), float(handle.get_attribute("data-y"))
        ex, ey = expected_position(report, robot, t)
        assert (x, y) == (pytest.approx(ex, abs=2e-3), pytest.approx(ey, abs=2e-3)), robot["name"]
    cyan, magenta = expected_score(report, t)
    assert int(page.get_attribute("#score-cyan", "data-score")) == cyan
    assert int(page.get_attribute("#score-magenta", "data-score")) == magenta
    assert page.text_content("#score-cyan") == str(cyan)


def test_the_end_shows_the_final_score_and_machine_states(
    page: Any, report: dict[str, Any]
) -> None:
    seek(page, report["game-time-end"])
    assert int(page.get_attribute("#score-cyan", "data-score")) == report["total-points"][0]
    assert int(page.get_attribute("#score-magenta", "data-score")) == report["total-points"][1]
    for machine in report["machines"]:
        states = [
            e["state"]
            for e in report["events"]
            if e["type"] == "machine_state" and e["machine"] == machine["name"]
        ]
        shown = page.get_attribute(f'.machine[data-machine="{machine["name"]}"]', "data-state")
        assert shown == (states[-1] if states else "IDLE"), machine["name"]


def test_play_moves_the_clock_and_pause_stops_it(page: Any) -> None:
    seek(page, 100.0)
    page.select_option("#speed", "100")
    page.click("#play")
    page.wait_for_function("Number(document.getElementById('app').dataset.gameTime) > 110")
    page.click("#play")
    assert page.get_attribute("#app", "data-playing") == "false"
    paused = shown_time(page)
    page.wait_for_timeout(300)
    assert shown_time(page) == paused


def test_next_point_jumps_to_the_next_entry(page: Any, report: dict[str, Any]) -> None:
    seek(page, 200.0)
    page.click("#next-point")
    later = sorted(p["game-time"] for p in report["points"] if p["game-time"] > 200.0)
    assert shown_time(page) == pytest.approx(later[0], abs=1e-3)
    page.click("#next-point")
    assert shown_time(page) == pytest.approx(later[1], abs=1e-3)
    entries = page.locator("#points-log li").count()
    assert entries == min(60, sum(p["game-time"] <= later[1] for p in report["points"]))


def test_a_screenshot_is_not_blank(page: Any, tmp_path: Path) -> None:
    import numpy as np
    from matplotlib import image

    seek(page, 450.0)
    png = page.screenshot()
    pixels = image.imread(io.BytesIO(png), format="png")[..., :3]
    assert pixels.std() > 0.1
    colours = np.unique((pixels * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50


LIVE_STATE = """() => ({
  mode: document.getElementById('app').dataset.mode,
  t: Number(document.getElementById('app').dataset.gameTime),
  machines: document.querySelectorAll('.machine').length,
  states: [...document.querySelectorAll('.machine')].map(m => m.dataset.state),
  robots: [...document.querySelectorAll('.robot')].map(r => r.dataset.x + ',' + r.dataset.y),
  orders: document.querySelectorAll('tr.order').length,
})"""
"""What the live page shows now, as a JS function (the realtime test waits on it)."""


@dataclass
class Live:
    """A live viewer (`sim-ctrl view`'s relay and server) following a test refbox, and a
    page of it; `errors` collects what the page logs as an error."""

    relay: Any
    page: Any
    errors: list[str]

    def start_game(self, clients: int) -> None:
        """Start the game once `clients` team connections said hello (started before
        its hello, a team would miss the start), and let the relay follow it."""
        from refbox_helpers import wait_until

        connection = self.relay._connection
        assert connection is not None
        wait_until(lambda: len(connection.call("status")["connected"]) == clients)
        connection.call("start_game")
        threading.Thread(target=self.relay.run, daemon=True).start()


@contextlib.contextmanager
def live_viewer(browser: Any, port: int, viewport: dict[str, int]) -> Iterator[Live]:
    """A `Live` for the refbox at `port`, its page on the viewer's start page."""
    from refbox_helpers import CONTROL_KEY

    from sim_ctrl.viewer.live import LiveRelay, make_server

    relay = LiveRelay("127.0.0.1", port, CONTROL_KEY)
    relay.connect(10.0)
    server = make_server(relay, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    page = browser.new_page(viewport=viewport)
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(f"http://127.0.0.1:{server.server_address[1]}/")
        page.wait_for_selector("#app[data-ready=true]")
        yield Live(relay, page, errors)
    finally:
        page.close()
        server.shutdown()
        server.server_close()
        relay.close()


def test_the_live_page_follows_a_refbox_and_turns_into_the_replay(browser: Any) -> None:
    from refbox_helpers import CYAN, SHORT_GAME, WAIT, running_refbox

    with (
        running_refbox(team_magenta="", rules=SHORT_GAME, start="manual") as box,
        live_viewer(browser, box.port, {"width": 1200, "height": 800}) as live,
    ):
        page = live.page
        assert page.get_attribute("#app", "data-mode") == "live"
        page.wait_for_function("document.getElementById('live-status').textContent !== ''")
        assert page.text_content("#team-cyan") == "A"
        box.agent("greedy", CYAN)
        live.start_game(clients=1)
        box.join()  # fails on a stall, not on a game slowed by the load
        assert live.relay.done.wait(WAIT), "the relay did not hear the game end"
        page.wait_for_url("**/replay", timeout=10_000)
        page.wait_for_selector("#app[data-ready=true]")
        assert page.get_attribute("#app", "data-mode") == "replay"
        report = live.relay.report
        assert report is not None
        seek(page, report["game-time-end"])
        assert int(page.get_attribute("#score-cyan", "data-score")) == report["total-points"][0]
        assert page.locator(".machine").count() == 12
        assert live.errors == [], live.errors


def test_the_live_page_draws_machines_and_robots_while_a_realtime_game_runs(
    browser: Any, tmp_path: Path
) -> None:
    import numpy as np
    from matplotlib import image
    from refbox_helpers import CYAN, MAGENTA, WAIT, running_refbox

    # 60 game seconds at 10x: about 6 wall seconds of production. The page is asked
    # for each thing it must show while the game runs live (wait_for_function polls
    # in the page), not sampled every so often: a loaded machine slows the browser.
    rules = {"production_time": 60.0, "overtime": 10.0}
    with (
        running_refbox(rules=rules, start="manual", time_mode="realtime", time_scale=10.0) as box,
        live_viewer(browser, box.port, {"width": 1400, "height": 850}) as live,
    ):
        box.agent("greedy", CYAN)
        box.agent("greedy", MAGENTA)
        live.start_game(clients=2)

        def shown(condition: str, since: Any = None) -> dict[str, Any]:
            """What the page shows once `condition` holds (JS over `s`, the page now,
            and `first`) while the game runs live."""
            found = live.page.wait_for_function(
                f"(first) => {{ const s = ({LIVE_STATE})();"
                f" return s.mode === 'live' && s.t > 0 && s.t < 60 && ({condition}) && s; }}",
                arg=since,
                timeout=WAIT * 1000,
            )
            state: dict[str, Any] = found.json_value()
            return state

        first = shown("s.machines === 12 && s.robots.length === 6")
        moved = shown("s.t > first.t && s.robots.join() !== first.robots.join()", first)
        busy = shown("s.states.some(state => state !== 'IDLE')")
        ordered = shown("s.orders >= 1")
        live.page.screenshot(path=str(tmp_path / "live.png"))
        assert live.relay.done.wait(WAIT), "the game did not end"
        for state in (first, moved, busy, ordered):
            assert state["machines"] == 12 and len(state["robots"]) == 6, state
        pixels = image.imread(str(tmp_path / "live.png"))[..., :3]
        assert pixels.std() > 0.1
        assert len(np.unique((pixels * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 50
        assert live.errors == [], live.errors
