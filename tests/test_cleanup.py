"""Which claims are live (`runner.cleanup`) and `sim-ctrl cleanup` on the local backend:
a game whose claim is gone is killed, a running one is not."""

from __future__ import annotations

import time
from pathlib import Path

from typer.testing import CliRunner

from sim_ctrl.cli.main import app
from sim_ctrl.config import default_templates_dir
from sim_ctrl.jobs.render import TemplateRenderer
from sim_ctrl.jobs.tournament import create_sim_job
from sim_ctrl.runner.backends.base import GameContext
from sim_ctrl.runner.backends.local import LocalBackend
from sim_ctrl.runner.cleanup import claim_digest, live_claims, store_digest
from sim_ctrl.store.base import open_store

cli = CliRunner()
SLEEPER = [
    {
        "kind": "Pod",
        "metadata": {"name": "p"},
        "spec": {
            "containers": [
                {
                    "name": "sleep",
                    "image": "sim-ctrl/agent",
                    "command": ["python", "-c", "import time; time.sleep(60)"],
                }
            ]
        },
    }
]


def test_a_claim_is_live_while_its_job_runs_under_it_with_a_lease(tmp_path: Path) -> None:
    store = open_store(str(tmp_path / "jobs.sqlite"))
    try:
        job = create_sim_job(
            store, TemplateRenderer(default_templates_dir()), "T", "greedy", "idle", seed=1
        )
        claim = store.claim("w", lease_seconds=30.0, retry_backoff_seconds=0.0)
        assert claim is not None
        is_live = live_claims(store)
        assert is_live(job.name, claim_digest(claim.token))
        assert not is_live(job.name, claim_digest("another token"))
        assert not is_live("T:999999:nobody", claim_digest(claim.token))
        assert store.fail(job.name, claim.token, "broken")
        assert not is_live(job.name, claim_digest(claim.token))  # pending again
        again = store.claim(
            "w", lease_seconds=0.01, retry_backoff_seconds=0.0, include_recently_failed=True
        )
        assert again is not None
        time.sleep(0.05)
        assert not is_live(job.name, claim_digest(again.token))  # the lease ran out
        assert store_digest(store) == store_digest(open_store(str(tmp_path / "jobs.sqlite")))
    finally:
        store.close()


def test_sim_ctrl_cleanup_kills_a_dead_claims_game_and_leaves_a_live_one(tmp_path: Path) -> None:
    db = str(tmp_path / "jobs.sqlite")
    store = open_store(db)
    backend = LocalBackend(teardown_timeout=2.0)
    job = create_sim_job(
        store, TemplateRenderer(default_templates_dir()), "T", "greedy", "idle", seed=1
    )
    claim = store.claim("w", lease_seconds=60.0, retry_backoff_seconds=0.0)
    assert claim is not None
    ours = store_digest(store)
    live = backend.launch(
        SLEEPER, GameContext(job.name, "sim-x-1", claim_digest(claim.token), "w", ours)
    )
    dead = backend.launch(SLEEPER, GameContext(job.name, "sim-x-0", claim_digest("old"), "w", ours))
    try:
        result = cli.invoke(app, ["cleanup", "--db", db, "--backend", "local"])
        assert result.exit_code == 0, result.output
        assert (
            result.output.strip() == f"cleanup: removed sim-x-0 ({job.name}): killed 1 process(es)"
        )
        assert dead.processes[0].popen.wait(timeout=10) is not None
        assert live.processes[0].popen.poll() is None
        again = cli.invoke(app, ["cleanup", "--db", db, "--backend", "local"])
        assert again.output.strip() == "cleanup: nothing left behind on the local backend"
    finally:
        backend.teardown(live)
        backend.teardown(dead)
        store.close()


def test_cleanup_without_a_store_is_a_clear_error(tmp_path: Path) -> None:
    result = cli.invoke(app, ["cleanup", "--db", str(tmp_path / "none.sqlite")])
    assert result.exit_code == 2
    assert "no job store at" in result.output
