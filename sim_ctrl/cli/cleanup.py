"""`sim-ctrl cleanup`: remove what games of dead claims left behind on a backend.

A runner killed with SIGKILL cannot tear its games down. run-sim-jobs
cleans up at start-up; this command does the same on demand: it asks the
store (`--db`) which claims are still live and removes the processes,
containers and networks of the others (`sim_ctrl.runner.cleanup`). Games
of other stores, and running games, are left alone. Exit codes: 0 done
(also when nothing was left), 1 the backend or store failed, 2 bad input.
"""

from __future__ import annotations

import typer

from sim_ctrl.cli.app import documented, say
from sim_ctrl.cli.options import BackendOption, DbOption, resolve_db
from sim_ctrl.errors import PermanentError, SimCtrlError


@documented(
    exit_codes={
        0: "done (also when nothing was left behind)",
        1: "the backend or the store failed",
        2: "bad input: no store at --db, an unknown --backend",
    },
    examples=[
        "sim-ctrl cleanup --backend docker",
        "sim-ctrl cleanup --db sqlite:///jobs.sqlite --backend local",
    ],
)
def cleanup(
    backend: BackendOption = "local",
    db: DbOption = None,
) -> None:
    """Remove the leftovers of games whose runner died (their claims are no longer live)."""
    from sim_ctrl.cli.run import make_backend_factory
    from sim_ctrl.runner.cleanup import cleanup_leftovers
    from sim_ctrl.store.base import open_store

    factory = make_backend_factory(backend, None, cpu_placement="off")  # it starts no game
    try:
        store = open_store(resolve_db(db), create=False)
    except PermanentError as error:
        typer.echo(f"cleanup: {error}", err=True)
        raise typer.Exit(2) from error
    try:
        removed = cleanup_leftovers(store, factory())
    except SimCtrlError as error:
        typer.echo(f"cleanup: {error}", err=True)
        raise typer.Exit(1) from error
    finally:
        store.close()
    for line in removed:
        say(f"cleanup: removed {line}")
    if not removed:
        say(f"cleanup: nothing left behind on the {backend} backend")
