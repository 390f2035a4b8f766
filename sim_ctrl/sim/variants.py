"""Named rule variants: the other rules every reference agent must cope with.

An agent that assumes the default timings (a machine is still processing
when its put is reported, a ring takes about 50 s, ...) falls apart under
other rules. `RULE_VARIANTS` is the matrix the reference agents are held to
(tests/test_variants.py) and measured on (benchmarks/bench_agents.py): each
entry is a set of `RulesConfig` overrides, usable as `--rule K=V` options of
`sim-ctrl play` or as `rules:` of a refbox configuration.
"""

from __future__ import annotations

from typing import Any

from sim_ctrl.sim.config import RulesConfig

PROCESSING_FIELDS = (
    "bs_dispense_time",
    "rs_processing_time",
    "cs_processing_time",
    "ds_processing_time",
)
"""The machine durations (uniform ranges, game seconds) the duration variants change,
with `output_transfer_time` (the conveyor to the output)."""


def _scaled_processing(factor: float) -> dict[str, Any]:
    defaults = RulesConfig()
    out: dict[str, Any] = {
        name: tuple(bound * factor for bound in getattr(defaults, name))
        for name in PROCESSING_FIELDS
    }
    out["output_transfer_time"] = defaults.output_transfer_time * factor
    return out


RULE_VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "durations-0": _scaled_processing(0.0),
    "durations-x2": _scaled_processing(2.0),
    "speed-half": {"robot_speed": RulesConfig().robot_speed / 2},
    "no-lost-prepares": {"prepare_loss_probability": 0.0},
    "lost-prepares-30": {"prepare_loss_probability": 0.3},
    "production-300": {"production_time": 300.0},
}
"""Variant name -> rules overrides (the defaults for what is not named)."""

STARTUP_SECONDS = 100.0
"""Game seconds before a team's first product can be under way whatever the game's
length (robots enter, caps are buffered): a shorter game has proportionally less
of the rest to score in."""


def rules(variant: str) -> RulesConfig:
    """The rules of a named variant.

    Raises:
        KeyError: an unknown name; the message lists the known ones.
    """
    try:
        overrides = RULE_VARIANTS[variant]
    except KeyError:
        raise KeyError(
            f"unknown rule variant {variant!r}; known: {', '.join(RULE_VARIANTS)}"
        ) from None
    return RulesConfig(**overrides)


def time_share(variant: str) -> float:
    """The share of the default game's scoring time a variant's game has.

    1.0 for a full-length game; for a shorter production phase, the time after
    `STARTUP_SECONDS` relative to the default's. A floor on a variant's scores
    (half the default mean) is scaled by this.
    """
    config = rules(variant)
    default = RulesConfig().production_time
    if config.production_time >= default:
        return 1.0
    return max(config.production_time - STARTUP_SECONDS, 0.0) / (default - STARTUP_SECONDS)
