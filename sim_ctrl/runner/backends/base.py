"""The backend interface the controller drives, written once for all backends.

A backend gets the rendered Kubernetes objects of one game (Pods, Services,
ConfigMaps as plain dicts) and runs them: `launch` starts everything and
returns a handle, `wait` blocks until the `sufficient_containers`
(sim_ctrl/templates/README.md: the game is over when those have terminated) have ended or a timeout
passes, `logs` returns a container's output, `teardown` stops and removes
whatever is left and always runs. `cleanup` removes what games of dead
claims left behind (a runner killed with SIGKILL never tears down): the
runner calls it at start-up, `sim-ctrl cleanup` on demand. Backends raise `PermanentError` (retrying
cannot help: an image with no local command) or `TemporaryError` (the next
try may work).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

Manifest = dict[str, Any]


@dataclass(frozen=True)
class GameContext:
    """Who the objects belong to."""

    job_name: str
    namespace: str
    """A DNS-1123 name unique per game (and per try), e.g. sim-t-000007-1."""
    claim: str = ""
    """A digest of the claim token (`runner.cleanup.claim_digest`): labels what the
    game starts, so that `cleanup` can tell a dead claim's leftovers from a live game."""
    runner: str = ""
    """The runner (worker) that plays the game."""
    store: str = ""
    """A digest naming the job store the claim is in: `cleanup` with one store never
    touches the games of another store's runners on the same engine."""
    tournament: str = ""
    """The job's tournament (a cluster backend labels the game's namespace with it)."""


ClaimIsLive = Callable[[str, str], bool]
"""(job name, claim digest) -> whether that claim is still current in the store."""


@dataclass
class ContainerOutcome:
    pod: str
    container: str
    state: str
    """"running", "terminated", "waiting" or "failed-to-start"."""
    exit_code: int | None = None
    reason: str = ""

    @property
    def key(self) -> str:
        return f"{self.pod}/{self.container}"


@dataclass
class WaitOutcome:
    finished: bool
    """True when every sufficient container has terminated."""
    timed_out: bool
    containers: list[ContainerOutcome] = field(default_factory=list)

    def container(self, name: str) -> ContainerOutcome | None:
        """Find by "pod/container" or by container name alone."""
        for outcome in self.containers:
            if name in (outcome.key, outcome.container):
                return outcome
        return None


class Handle:
    """What `launch` returns; only its backend looks inside."""

    context: GameContext


class Backend(abc.ABC):
    name = "backend"

    @abc.abstractmethod
    def launch(self, objects: list[Manifest], context: GameContext) -> Handle:
        """Create and start the game's objects.

        Raises:
            PermanentError: the objects cannot run on this backend at all.
            TemporaryError: starting failed in a way a retry may fix.
        """

    @abc.abstractmethod
    def wait(self, handle: Handle, sufficient_containers: list[str], timeout: float) -> WaitOutcome:
        """Block until the sufficient containers terminated or `timeout` wall seconds."""

    @abc.abstractmethod
    def logs(self, handle: Handle, pod: str, container: str) -> str:
        """The container's output so far (stdout and stderr)."""

    @abc.abstractmethod
    def teardown(self, handle: Handle) -> None:
        """Stop and remove everything of the game; never raises for what is already gone."""

    def cleanup(self, store: str, is_live: ClaimIsLive) -> list[str]:
        """Remove the leftovers of games of `store` whose claims are no longer live.

        Args:
            store: the `GameContext.store` digest of the store `is_live` asks;
                games of other stores are left alone.
            is_live: whether a (job name, claim digest) is still current.

        Returns:
            One line per game removed (empty: nothing was left). The base
            backend starts nothing that outlives it and has nothing to remove.
        """
        return []
