"""The two tiers of errors on the orchestration side (STYLE rule 6).

`PermanentError`: retrying cannot help (a bad template, an unknown team, an
image with no local command); fail now and say what to fix.
`TemporaryError`: it may work next time (a store hiccup, a refbox that died,
a pod that was never scheduled); the job is retried.
Third-party exceptions are wrapped with `raise ... from error`.
"""

from __future__ import annotations


class SimCtrlError(Exception):
    """Base of sim_ctrl's own errors; the message says what to fix."""


class PermanentError(SimCtrlError):
    pass


class TemporaryError(SimCtrlError):
    pass


class TemplateError(PermanentError):
    """A template is missing, does not parse, or uses an undefined variable."""


class UnknownTeamError(PermanentError):
    """No team-<NAME>.j2 fragment for a team name."""


class DuplicateTournamentError(PermanentError):
    pass


class StoreError(TemporaryError):
    """The job store could not be reached or did not answer."""


class StoreGoneError(StoreError):
    """The store a runner opened is no longer there (its SQLite file was deleted
    or replaced): whatever it writes goes nowhere, so the runner must stop."""


class BadStoreUrlError(PermanentError):
    pass
