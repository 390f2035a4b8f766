"""Viewer benchmark: HTML size and load time to first frame of a 900 s game's replay.

Run with `.venv/bin/python benchmarks/bench_viewer.py` (options: --seed N,
--runs N, --screenshot PNG). Plays one real greedy-vs-pddl game, writes its
replay with `sim-ctrl view`'s `replay_html`, opens it --runs times in
headless Chromium (Debian's `chromium` through playwright) and prints the
page size and, per run, the time from navigation start to the first frame
drawn (the page's own `performance.now()` when it has drawn the field, the
machines, robots, orders and score once; goal < 1 s) and the wall time of
`page.goto` until then.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from sim_ctrl.agents import make_agent
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.testing import CHROMIUM_ARGS
from sim_ctrl.viewer.replay import replay_html

GOAL_MS = 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--screenshot", type=Path, help="also save a screenshot at 7:30")
    args = parser.parse_args()
    chromium = shutil.which("chromium")
    if chromium is None:
        sys.exit("bench_viewer: no chromium (apt-get install chromium)")
    report = Game(
        args.seed,
        TeamSetup("greedy", make_agent("greedy"), agent_name="greedy"),
        TeamSetup("pddl", make_agent("pddl"), agent_name="pddl"),
    ).play()
    page_text = replay_html(report)
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as folder, sync_playwright() as playwright:
        path = Path(folder) / "game.html"
        path.write_text(page_text, encoding="utf-8")
        size = path.stat().st_size
        print(
            f"replay of a {report['game-time-end']:.0f} s game: {size / 1024:.0f} KiB "
            f"({len(report['events'])} events)"
        )
        browser = playwright.chromium.launch(
            executable_path=chromium, args=CHROMIUM_ARGS, headless=True
        )
        first, walls = [], []
        for run in range(args.runs):
            page = browser.new_page(viewport={"width": 1400, "height": 850})
            start = time.perf_counter()
            page.goto(path.as_uri())
            page.wait_for_selector("#app[data-ready=true]")
            walls.append(1000 * (time.perf_counter() - start))
            first.append(float(page.get_attribute("#app", "data-first-frame-ms") or "nan"))
            if run == 0 and args.screenshot:
                page.eval_on_selector(
                    "#slider", "el => { el.value = '450'; el.dispatchEvent(new Event('input')); }"
                )
                page.screenshot(path=str(args.screenshot))
                print(f"screenshot: {args.screenshot}")
            page.close()
        browser.close()
    median = statistics.median(first)
    verdict = "ok" if median < GOAL_MS else "over"
    print("first frame ms: " + " ".join(f"{v:.0f}" for v in first))
    print("goto..ready wall ms: " + " ".join(f"{v:.0f}" for v in walls))
    print(f"median first frame {median:.0f} ms (goal < {GOAL_MS:.0f} ms): {verdict}")


if __name__ == "__main__":
    main()
