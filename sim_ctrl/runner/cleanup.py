"""Which claims are live, and removing what games of dead claims left behind.

A runner killed with SIGKILL never tears its games down. Everything a
backend starts is labelled with the job, a digest of the claim token and a
digest naming the store (`GameContext`); `cleanup_leftovers` asks the store
which of those claims are still current (the job is running under that
token and its lease has not expired) and lets the backend remove the rest.

Called by `run-sim-jobs` at start-up (`runner.controller`) and by
`sim-ctrl cleanup`; `runner.job` labels the games with `claim_digest` and
`store_digest`.
"""

from __future__ import annotations

import hashlib
import logging
import time

from sim_ctrl.jobs.model import JobState
from sim_ctrl.runner.backends.base import Backend, ClaimIsLive
from sim_ctrl.store.base import JobStore

log = logging.getLogger(__name__)

DIGEST_CHARS = 16
"""Hex digits of the claim and store digests (labels stay short; 64 bits do not collide)."""


def claim_digest(token: str) -> str:
    """A digest of a claim token: enough to recognize the claim, useless to forge it."""
    return hashlib.sha256(f"claim:{token}".encode()).hexdigest()[:DIGEST_CHARS]


def store_digest(store: JobStore) -> str:
    """A digest naming the store, the same for every connection to it.

    SQLite: the resolved file path; MongoDB: its address and database; other
    stores: their class and object (then only this process matches).
    """
    path = getattr(store, "path", None)
    if path is not None:
        identity = f"sqlite:{path.resolve() if str(path) != ':memory:' else id(store)}"
    elif getattr(store, "where", None):
        identity = f"mongo:{store.where}"  # type: ignore[attr-defined]
    else:
        identity = f"{type(store).__name__}:{id(store)}"
    return hashlib.sha256(identity.encode()).hexdigest()[:DIGEST_CHARS]


def live_claims(store: JobStore) -> ClaimIsLive:
    """A check whether a (job name, claim digest) is the job's current, unexpired claim."""

    def is_live(job_name: str, digest: str) -> bool:
        job = store.get(job_name)
        if job is None or job.status is not JobState.RUNNING or not job.claim_token:
            return False
        if job.lease_expires is not None and job.lease_expires < time.time():
            return False
        return claim_digest(job.claim_token) == digest

    return is_live


def cleanup_leftovers(store: JobStore, backend: Backend) -> list[str]:
    """Remove the backend's leftovers of this store's dead claims; one line per game."""
    removed = backend.cleanup(store_digest(store), live_claims(store))
    for line in removed:
        log.info("cleanup: %s", line)
    return removed
