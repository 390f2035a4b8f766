"""The game viewer without a browser: the page embeds the report safely and whole,
`sim-ctrl view` writes it from a file or a stored job, the live relay follows a
real refbox over TCP and serves the page, and print-results --html writes the
tournament site."""

from __future__ import annotations

import json
import re
import threading
import urllib.request
from pathlib import Path
from typing import Any

import pytest
from refbox_helpers import CONTROL_KEY, CYAN, SHORT_GAME, WAIT, running_refbox, wait_until
from typer.testing import CliRunner

import sim_ctrl.cli.results as results_cli
import sim_ctrl.cli.view as view_cli
from sim_ctrl.agents import make_agent
from sim_ctrl.jobs.model import Job, JobParams, job_name
from sim_ctrl.sim.config import RulesConfig
from sim_ctrl.sim.game import Game, TeamSetup
from sim_ctrl.store.sqlite import SqliteJobStore
from sim_ctrl.viewer.live import LiveRelay, make_server
from sim_ctrl.viewer.replay import embed_json, replay_html

runner = CliRunner()


@pytest.fixture(scope="module")
def report() -> dict[str, Any]:
    cyan = TeamSetup("ace", make_agent("greedy"), agent_name="greedy")
    magenta = TeamSetup("bee", make_agent("greedy"), agent_name="greedy")
    return Game(5, cyan, magenta, RulesConfig(production_time=200)).play()


def embedded(page: str, element: str = "report") -> Any:
    match = re.search(rf'<script type="application/json" id="{element}">(.*?)</script>', page, re.S)
    assert match is not None
    return json.loads(match.group(1))


def test_the_page_embeds_the_whole_report_and_needs_no_network(report: dict[str, Any]) -> None:
    page = replay_html(report)
    assert embedded(page) == json.loads(json.dumps(report))
    assert len(embedded(page, "field")["zones"]) == 24
    assert not re.search(r"(src|href)=\"?https?:", page)
    assert "<script src" not in page and "<link" not in page
    assert page.count("<script") == 3  # report, field, inlined renderer


def test_no_string_in_a_report_can_close_the_script(report: dict[str, Any]) -> None:
    evil = dict(report, teams=["</script><script>alert(1)</script>", "<!--"])
    page = replay_html(evil)
    assert embedded(page)["teams"] == evil["teams"]
    json_part = page.split('id="report">', 1)[1].split("</script>", 1)[0]
    assert "<" not in json_part and ">" not in json_part
    assert embed_json({"a": "&<>"}) == '{"a":"\\u0026\\u003c\\u003e"}'


def test_a_report_without_a_field_is_refused() -> None:
    with pytest.raises(ValueError, match="no navgraph"):
        replay_html({"teams": [], "seed": 1, "machines": [], "robots": [], "orders": [],
                     "points": [], "events": []})  # fmt: skip


def test_view_writes_the_page_of_a_report_file(report: dict[str, Any], tmp_path: Path) -> None:
    path = tmp_path / "game.json"
    path.write_text(json.dumps(report))
    out = runner.invoke(view_cli.view_app, [str(path)])
    assert out.exit_code == 0, out.output
    assert embedded((tmp_path / "game.html").read_text())["seed"] == 5
    target = tmp_path / "x.html"
    assert runner.invoke(view_cli.view_app, [str(path), "-o", str(target)]).exit_code == 0
    assert target.is_file()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "give a REPORT.json file or --job NAME"),
        (["missing.json"], "cannot read missing.json"),
        (["bad.json"], "bad.json is not JSON"),
        (["list.json"], "not a JSON object"),
        (["game.json", "-o", "x.txt"], "name the output x.txt .html"),
        (["game.json", "--live"], "--live follows a refbox"),
    ],
)
def test_view_bad_input_is_one_line(
    report: dict[str, Any],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    args: list[str],
    message: str,
) -> None:
    monkeypatch.chdir(tmp_path)
    Path("game.json").write_text(json.dumps(report))
    Path("bad.json").write_text("{")
    Path("list.json").write_text("[]")
    out = runner.invoke(view_cli.view_app, args)
    assert out.exit_code == 2, out.output
    assert message in out.output and len(out.output.strip().splitlines()) == 1


def stored(tmp_path: Path, report: dict[str, Any]) -> tuple[str, str]:
    path = tmp_path / "jobs.sqlite"
    store = SqliteJobStore(path)
    name = job_name("V", 1, "ace", "bee")
    store.add_jobs([Job(name, "V", "ace", "bee", 5, JobParams({}, "", []))])
    claim = store.claim("w", lease_seconds=60, retry_backoff_seconds=0)
    assert claim is not None
    store.complete(name, claim.token, report)
    store.close()
    return str(path), name


def test_view_a_stored_job(
    report: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    db, name = stored(tmp_path, report)
    monkeypatch.chdir(tmp_path)
    out = runner.invoke(view_cli.view_app, ["--db", db, "--job", name])
    assert out.exit_code == 0, out.output
    assert embedded(Path("V_000001_ace-vs-bee.html").read_text())["teams"] == ["ace", "bee"]
    out = runner.invoke(view_cli.view_app, ["--db", db, "--job", "V:9"])
    assert out.exit_code == 2 and "no job named 'V:9'" in out.output


def test_print_results_html_writes_the_site(report: dict[str, Any], tmp_path: Path) -> None:
    db, _name = stored(tmp_path, report)
    site = tmp_path / "site"
    out = runner.invoke(
        results_cli.print_results_app, ["--db", db, "--html", str(site), "--bootstrap", "10"]
    )
    assert out.exit_code == 0, out.output
    index = (site / "index.html").read_text()
    assert "Standings" in index and "Ratings" in index
    link = "games/V_000001_ace-vs-bee.html"
    assert f'href="{link}"' in index
    assert embedded((site / link).read_text())["seed"] == 5
    for plot in ("scores", "points", "orders", "ratings", "head-to-head"):
        assert (site / f"{plot}.svg").is_file() and f'src="{plot}.svg"' in index


def test_print_results_html_writes_at_most_replays_replays(
    report: dict[str, Any], tmp_path: Path
) -> None:
    path = tmp_path / "jobs.sqlite"
    store = SqliteJobStore(path)
    names = [job_name("V", k, "ace", "bee") for k in range(1, 4)]
    store.add_jobs([Job(n, "V", "ace", "bee", 5, JobParams({}, "", [])) for n in names])
    for _ in names:
        claim = store.claim("w", lease_seconds=60, retry_backoff_seconds=0)
        assert claim is not None
        store.complete(claim.job.name, claim.token, report)
    store.close()
    site = tmp_path / "site"
    args = ["--db", str(path), "--html", str(site), "--no-ratings"]
    out = runner.invoke(results_cli.print_results_app, [*args, "--replays", "1"])
    assert out.exit_code == 0, out.output
    index = (site / "index.html").read_text()
    assert sorted(p.name for p in (site / "games").iterdir()) == ["V_000001_ace-vs-bee.html"]
    assert index.count('href="games/') == 1
    assert "Replays of the first 1 of 3 counted games" in index
    for name in names:  # every game is listed, with or without its replay
        assert f">{name}<" in index
    # --replays 0: none; a cap that holds every game: no note
    out = runner.invoke(results_cli.print_results_app, [*args, "--replays", "0"])
    assert out.exit_code == 0 and 'href="games/' not in (site / "index.html").read_text()
    out = runner.invoke(results_cli.print_results_app, [*args, "--replays", "3"])
    assert out.exit_code == 0, out.output
    index = (site / "index.html").read_text()
    assert index.count('href="games/') == 3 and "Replays of the first" not in index
    out = runner.invoke(results_cli.print_results_app, [*args, "--replays", "-1"])
    assert out.exit_code == 2 and "--replays" in out.output


def get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=10) as response:
        return bytes(response.read())


def test_the_live_relay_follows_a_refbox_and_serves_the_replay() -> None:
    with running_refbox(team_magenta="", rules=SHORT_GAME, start="manual") as box:
        relay = LiveRelay("127.0.0.1", box.port, CONTROL_KEY)
        relay.connect(10.0)
        server = make_server(relay, 0)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        base = f"http://127.0.0.1:{server.server_address[1]}"
        try:
            page = get(base + "/").decode()
            assert 'data-mode="live"' in page and embedded(page)["teams"] == ["A", ""]
            box.agent("greedy", CYAN)
            connection = relay._connection
            assert connection is not None
            wait_until(lambda: "CYAN:central" in connection.call("status")["connected"])
            connection.call("start_game")
            runner_thread = threading.Thread(target=relay.run, daemon=True)
            runner_thread.start()
            # The game's wall time grows with the load: join() fails on a stall, not on
            # a slow game; the relay then has WAIT seconds for the game_over.
            final = box.join()
            assert relay.done.wait(WAIT), "the relay did not hear the game end"
            doc = json.loads(get(base + "/updates?since=0"))
            assert doc["over"] and not doc["error"]
            states = [u for u in doc["updates"] if u["kind"] == "state"]
            points = [u for u in doc["updates"] if u["kind"] == "points"]
            # what a spectator sees of the field came too (refbox/spectator.py)
            setups = [u for u in doc["updates"] if u["kind"] == "setup"]
            events = [e for u in doc["updates"] if u["kind"] == "events" for e in u["events"]]
            assert len(setups) == 1 and len(setups[0]["machines"]) == 12
            assert {"machine_state", "drive"} <= {e["type"] for e in events}
            assert states and states[-1]["game_time"] >= 59.0
            assert relay.report is not None
            assert relay.report["total-points"] == final["total-points"]
            assert len(points) == len(relay.report["points"])
            later = json.loads(get(base + f"/updates?since={doc['next']}"))
            assert later["updates"] == []
            replay = get(base + "/replay").decode()
            assert embedded(replay)["total-points"] == relay.report["total-points"]
        finally:
            server.shutdown()
            server.server_close()
            relay.close()
    wait_until(lambda: True)
