"""The job record and its states, as stored by every `JobStore` (the store layer owns it).

A job is one game: its name (`T:000007:A-vs-B`), tournament, teams, seed
and the parameters rendered from game.yaml.j2. States (DESIGN "Job
states"): pending -> running -> completed; running -> pending again on a
failed try while tries < max_tries, then failed; pending -> cancelled.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any


class JobState(StrEnum):
    PENDING = "pending"
    RUNNING = "running"
    COMPLETED = "completed"
    FAILED = "failed"
    CANCELLED = "cancelled"


@dataclass
class TemplateParameter:
    """One manifest to render for a game: {template, vars, sufficient_containers}."""

    template: str
    vars: dict[str, Any] = field(default_factory=dict)
    sufficient_containers: list[str] = field(default_factory=list)

    def to_doc(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_doc(cls, doc: dict[str, Any]) -> TemplateParameter:
        return cls(
            template=doc["template"],
            vars=dict(doc.get("vars") or {}),
            sufficient_containers=list(doc.get("sufficient_containers") or []),
        )


@dataclass
class JobParams:
    """What create-sim-job rendered: the input vars, the parameter document, the manifests."""

    parameter_vars: dict[str, Any]
    parameter_doc_yaml: str
    template_parameters: list[TemplateParameter]

    def to_doc(self) -> dict[str, Any]:
        return {
            "parameter_vars": dict(self.parameter_vars),
            "parameter_doc_yaml": self.parameter_doc_yaml,
            "template_parameters": [p.to_doc() for p in self.template_parameters],
        }

    @classmethod
    def from_doc(cls, doc: dict[str, Any]) -> JobParams:
        return cls(
            parameter_vars=dict(doc.get("parameter_vars") or {}),
            parameter_doc_yaml=doc.get("parameter_doc_yaml", ""),
            template_parameters=[
                TemplateParameter.from_doc(p) for p in doc.get("template_parameters", [])
            ],
        )


@dataclass
class Failure:
    """Why one try failed."""

    attempt: int
    reason: str
    at: float
    """Wall-clock time (Unix seconds)."""
    worker: str = ""

    def to_doc(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_doc(cls, doc: dict[str, Any]) -> Failure:
        return cls(doc["attempt"], doc["reason"], float(doc["at"]), doc.get("worker", ""))


@dataclass
class Job:
    name: str
    tournament: str
    team_cyan: str
    team_magenta: str
    seed: int
    params: JobParams
    status: JobState = JobState.PENDING
    tries: int = 0
    """Claims so far (each claim is one try)."""
    max_tries: int = 3
    failures: list[Failure] = field(default_factory=list)
    created_at: float = 0.0
    updated_at: float = 0.0
    last_failure_at: float | None = None
    claimed_by: str = ""
    claim_token: str = ""
    lease_expires: float | None = None
    iteration: int = 0
    """Which round of the tournament (create-tournament --iterations)."""
    template: str = "game.yaml.j2"
    """The parameter template the job was rendered from (update-jobs re-renders it)."""

    def to_doc(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "tournament": self.tournament,
            "team_cyan": self.team_cyan,
            "team_magenta": self.team_magenta,
            "seed": self.seed,
            "params": self.params.to_doc(),
            "status": str(self.status),
            "tries": self.tries,
            "max_tries": self.max_tries,
            "failures": [f.to_doc() for f in self.failures],
            "created_at": self.created_at,
            "updated_at": self.updated_at,
            "last_failure_at": self.last_failure_at,
            "claimed_by": self.claimed_by,
            "claim_token": self.claim_token,
            "lease_expires": self.lease_expires,
            "iteration": self.iteration,
            "template": self.template,
        }

    @classmethod
    def from_doc(cls, doc: dict[str, Any]) -> Job:
        return cls(
            name=doc["name"],
            tournament=doc["tournament"],
            team_cyan=doc["team_cyan"],
            team_magenta=doc.get("team_magenta", ""),
            seed=int(doc["seed"]),
            params=JobParams.from_doc(doc["params"]),
            status=JobState(doc.get("status", "pending")),
            tries=int(doc.get("tries", 0)),
            max_tries=int(doc.get("max_tries", 3)),
            failures=[Failure.from_doc(f) for f in doc.get("failures", [])],
            created_at=float(doc.get("created_at", 0.0)),
            updated_at=float(doc.get("updated_at", 0.0)),
            last_failure_at=doc.get("last_failure_at"),
            claimed_by=doc.get("claimed_by", ""),
            claim_token=doc.get("claim_token", ""),
            lease_expires=doc.get("lease_expires"),
            iteration=int(doc.get("iteration", 0)),
            template=doc.get("template", "game.yaml.j2"),
        )


@dataclass(frozen=True)
class Claim:
    """A job claimed by a runner; `token` proves the claim is still current."""

    job: Job
    token: str
    worker: str


def job_name(tournament: str, number: int, cyan: str, magenta: str, digits: int = 6) -> str:
    """`T:000007:A-vs-B` (a single-team game: `T:000007:A`)."""
    teams = f"{cyan}-vs-{magenta}" if magenta else cyan
    return f"{tournament}:{number:0{digits}d}:{teams}"


REQUEUEABLE_STATES = (JobState.COMPLETED, JobState.FAILED, JobState.CANCELLED)
"""States `JobStore.requeue` sends back to pending."""

UNREADABLE_REPORT = "sim_ctrl:unreadable-report"
"""The key of what a store returns for a stored report it cannot read (not JSON,
not an object): `{UNREADABLE_REPORT: "why"}`. A bad report is its job's problem,
never a crash of the reader: standings leave that job out and name it."""


def unreadable_report(problem: str) -> dict[str, Any]:
    """The stand-in a store returns for a report it cannot read."""
    return {UNREADABLE_REPORT: problem}


def read_report(text: Any) -> dict[str, Any]:
    """A stored report (JSON text or an already decoded value) as a dict, or the
    `unreadable_report` stand-in saying what is wrong with it."""
    if isinstance(text, (str, bytes)):
        try:
            text = json.loads(text)
        except ValueError as error:
            return unreadable_report(f"the stored report is not JSON: {error}")
    if not isinstance(text, dict):
        return unreadable_report(f"the stored report is a {type(text).__name__}, not a JSON object")
    return dict(text)
