"""Configuration of one refbox run, from defaults, a YAML file, the
environment and flags, in that order of precedence (flags win).

Every field has a unit and a reason; `RefboxSettings.merged` is what the
`rcll-refbox` command calls. The simulator's own rules options go in
`rules` (see `sim_ctrl.sim.config.RulesConfig`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

DEFAULT_PORT = 4444
"""rc11-sim-ctrl's refbox service port."""
DEFAULT_KEY = "randomkey"
"""The crypto key a team fragment gets when it sets none (sim_ctrl/templates/README.md)."""
ENV_PREFIX = "RCLL_REFBOX_"


@dataclass(frozen=True)
class RefboxSettings:
    team_cyan: str = ""
    """Cyan team name; empty: no cyan team."""
    key_cyan: str = DEFAULT_KEY
    team_magenta: str = ""
    """Magenta team name; empty: a single-team game."""
    key_magenta: str = DEFAULT_KEY
    robots_cyan: int = 3
    robots_magenta: int = 3
    seed: int = 1
    time_mode: str = "lockstep"
    """lockstep: time moves when every agent synced; realtime: game time = scale x wall time."""
    time_scale: float = 1.0
    """Game seconds per wall second in realtime mode."""
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    report: str = ""
    """File to write the game report to (it is also the last line of stdout)."""
    start: str = "auto"
    """auto: start when every team's agent is connected (or start_timeout passed);
    manual: wait for a controller's start_game."""
    start_timeout: float = 60.0
    """Wall seconds to wait for the agents before starting without them."""
    step_timeout: float = 2.0
    """Wall seconds an agent may take to sync one lockstep step before it is skipped."""
    max_skipped_steps: int = 3
    """Lockstep steps in a row a client may skip (no sync within step_timeout) before
    the game stops waiting for it, until it sends any message again. It bounds what a
    hung agent costs to max_skipped_steps x step_timeout wall seconds (then the game
    runs at full speed without it) instead of step_timeout on each of ~1,350 steps;
    a team whose clients are all unresponsive is recorded as TIMEOUT."""
    wait_budget: float = 60.0
    """Lockstep: wall seconds one team may keep the game waiting for its syncs, in
    total over the game (a chess clock). Once spent, steps no longer wait for that
    team: it plays on at whatever speed it answers, and the report records when.
    A game's wall time is then bounded by the budgets, not by the slowest team;
    a fast agent uses well under a second. inf: no limit."""
    max_line_bytes: int = 64 * 1024
    """Longest request line accepted, bytes."""
    rate_limit: float = 2000.0
    """Requests per wall second a client may send on average (token bucket)."""
    rate_burst: float = 5000.0
    """Requests a client may send at once before the rate limit applies."""
    team_rate_limit: float = 4000.0
    """Requests per wall second all connections of one team may send together on
    average: more connections do not buy a team more requests."""
    team_rate_burst: float = 10000.0
    """Requests one team's connections may send at once before team_rate_limit applies."""
    control_key: str = ""
    """Key a controller must present in hello; empty: the refbox draws a random one
    (printed on stderr, or written to control_key_file), so that no team's agent can
    start the game or read the report as a controller."""
    control_key_file: str = ""
    """File the drawn controller key is written to (mode 0600) instead of stderr."""
    hello_timeout: float = 10.0
    """Wall seconds a new connection has to say hello before it is closed."""
    max_pending_connections: int = 32
    """Connections that have not said hello yet, at most; a new one closes the oldest,
    so connections that never say hello cannot use up the file descriptors."""
    failed_hellos_per_minute: float = 10.0
    """Failed hellos (wrong key, team or role) one source address may make per minute;
    after that each hello from it waits hello_throttle_delay before it is checked."""
    hello_throttle_delay: float = 1.0
    """Wall seconds a hello from a throttled source address waits."""
    max_team_events: int = 5000
    """Events one team's requests may add to the report's event log (skill, drive,
    prepare, prepare_lost, off_limits); further ones are counted in the report's
    agents.<TEAM>.team_events.dropped, not stored, so a team that spams cheap requests
    cannot grow the report or the refbox. The reference agents add 450-650 in a
    1,200 s game (900 s + overtime)."""
    max_team_connections: int = 6
    """Open connections (after hello) one team may have: a central client and 3 robot
    clients, plus 2 to reconnect while an old connection is still closing. A hello
    beyond it is refused (-32003) and its connection closed."""
    rules: dict[str, Any] = field(default_factory=dict)
    """Overrides of the simulator's rules configuration."""

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def merged(
        cls,
        *,
        config_file: Path | None = None,
        environ: Mapping[str, str] | None = None,
        flags: Mapping[str, Any] | None = None,
    ) -> RefboxSettings:
        """Defaults < YAML file < environment (RCLL_REFBOX_<FIELD>) < flags (non-None).

        Raises:
            ValueError: an unknown key, a value of the wrong type, a bad mode.
        """
        values: dict[str, Any] = {}
        if config_file is not None:
            import yaml  # only for a config file: rcll-agent and run-game import this module

            data = yaml.safe_load(config_file.read_text(encoding="utf-8")) or {}
            if not isinstance(data, dict):
                raise ValueError(f"{config_file}: expected a mapping of settings")
            values.update({str(k).replace("-", "_"): v for k, v in data.items()})
        environ = os.environ if environ is None else environ
        for name in cls.field_names():
            raw = environ.get(ENV_PREFIX + name.upper())
            if raw is not None and name != "rules":
                values[name] = raw
        values.update({k: v for k, v in (flags or {}).items() if v is not None})
        unknown = sorted(set(values) - set(cls.field_names()))
        if unknown:
            raise ValueError(f"unknown refbox setting(s): {', '.join(unknown)}")
        return cls(**{name: _coerce(name, value) for name, value in values.items()})

    def __post_init__(self) -> None:
        if self.time_mode not in ("lockstep", "realtime"):
            raise ValueError(f"time_mode must be lockstep or realtime, not {self.time_mode!r}")
        if self.start not in ("auto", "manual"):
            raise ValueError(f"start must be auto or manual, not {self.start!r}")
        if self.time_scale <= 0:
            raise ValueError("time_scale must be more than 0")
        if not self.team_cyan and not self.team_magenta:
            raise ValueError("at least one team name is needed (team_cyan or team_magenta)")
        if self.max_skipped_steps < 1:
            raise ValueError("max_skipped_steps must be at least 1")
        for name in ("max_pending_connections", "max_team_connections"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1")
        if self.max_team_events < 0:
            raise ValueError("max_team_events must be at least 0")
        for name in (
            "rate_limit",
            "rate_burst",
            "team_rate_limit",
            "team_rate_burst",
            "hello_timeout",
            "failed_hellos_per_minute",
            "hello_throttle_delay",
            "step_timeout",
            "start_timeout",
            "wait_budget",
        ):
            if not getattr(self, name) >= 0:  # also refuses NaN
                raise ValueError(f"{name} must be a number >= 0")
        for name in ("robots_cyan", "robots_magenta"):
            if not 0 <= getattr(self, name) <= 3:
                raise ValueError(f"{name} must be 0..3")


def _coerce(name: str, value: Any) -> Any:
    default = {f.name: f for f in fields(RefboxSettings)}[name].default
    if name == "rules":
        if not isinstance(value, dict):
            raise ValueError("rules must be a mapping of rules options")
        return value
    try:
        if isinstance(default, bool):
            return value if isinstance(value, bool) else str(value).lower() in ("1", "true", "yes")
        if isinstance(default, int):
            return int(value)
        if isinstance(default, float):
            return float(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"refbox setting {name}: {error}") from error
    return "" if value is None else str(value)
