"""Ratings with uncertainty for print-results: Bradley–Terry with draws.

`rate(games)` fits the Davidson model (a Bradley–Terry model with a draw
parameter) by maximum likelihood on all head-to-head games at once:

    P(i beats j) = π_i / D,  P(draw) = ν·√(π_i·π_j) / D,
    D = π_i + π_j + ν·√(π_i·π_j),  π_i = exp(θ_i)

on the outcome counts per pair, with a weak Gaussian prior on θ and log ν
(`RATING_PRIOR`: a team that won every game, or a tournament without draws,
still gets finite values, and the prior centres θ at 0). The fit depends
only on the counts, so it is deterministic and independent of the order
games finished in (unlike online Elo or TrueSkill updates).

Why not a package: choix has no draw model. scipy.optimize fits it (the
tests check our fit against its L-BFGS-B), but importing scipy.optimize
alone takes 0.6-1.8 s, most of print-results' 2 s budget on 2,000 games;
the negative log-likelihood is convex (a log-sum-exp of affine terms), so
`_fit` runs damped Newton steps with the exact Hessian in numpy, for the
full data and all bootstrap resamples at once.

Uncertainty: a nonparametric bootstrap (resampling whole games with
replacement, seeded by `RATING_BOOTSTRAP_SEED`, `RATING_BOOTSTRAP_SAMPLES`
times; drawn as the multinomial outcome counts per pair such a resample has)
gives 95 % percentile intervals of each rating, the range of ranks
each team holds in 95 % of resamples, and how often the leader stays ahead
of the second ("can the top two be told apart").

Besides: points per game per team (mean, sd, 95 % t-interval of the mean),
a head-to-head matrix, and the paired-seed comparison: the two games of a
pairing on one seed (each team once in each colour) form a pair whose
summed point difference removes the field's and the orders' luck.

Called by `sim_ctrl.cli.results` (print-results) and `sim_ctrl.results.plots`.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

# The fit's matrices are small (1,000 resamples x a few hundred cells): OpenBLAS's
# worker threads only wait for each other, worst on a busy machine (measured at
# load 11 on 2 cores: the Hessian's product 30 ms with its threads, 5 ms without).
# Effective only when numpy is not imported yet (print-results imports it here).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from sim_ctrl.config import (
    RATING_BOOTSTRAP_SAMPLES,
    RATING_BOOTSTRAP_SEED,
    RATING_ELO_BASE,
    RATING_PRIOR,
)

ELO_SCALE = 400.0 / math.log(10.0)
"""Elo points per unit of log-strength θ."""
LEVEL = 0.95
CYAN, MAGENTA, DRAW = "CYAN", "MAGENTA", "DRAW"


@dataclass(frozen=True)
class GameResult:
    """One counted game as the ratings read it (plain data, no store)."""

    cyan: str
    magenta: str
    """"" for a single-team game."""
    points: tuple[int, int]
    """[cyan, magenta] total points."""
    winner: str
    """CYAN, MAGENTA or DRAW."""
    seed: int = 0
    job: str = ""

    @property
    def head_to_head(self) -> bool:
        return bool(self.cyan and self.magenta and self.cyan != self.magenta)


@dataclass(frozen=True)
class Interval:
    low: float
    high: float

    def to_list(self) -> list[float]:
        return [round(self.low, 3), round(self.high, 3)]


@dataclass
class TeamRating:
    team: str
    rating: float
    """Elo scale (RATING_ELO_BASE + ELO_SCALE·θ)."""
    interval: Interval
    rank: int
    rank_range: tuple[int, int]
    games: int
    """Head-to-head games the rating rests on."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "team": self.team,
            "rating": round(self.rating, 1),
            "interval": [round(self.interval.low, 1), round(self.interval.high, 1)],
            "rank": self.rank,
            "rank_range": list(self.rank_range),
            "games": self.games,
        }


@dataclass
class PointsPerGame:
    team: str
    games: int
    mean: float
    sd: float | None
    """Sample standard deviation (None for one game)."""
    interval: Interval | None
    """95 % t-interval of the mean (None for one game)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "team": self.team,
            "games": self.games,
            "mean": round(self.mean, 2),
            "sd": None if self.sd is None else round(self.sd, 2),
            "interval": None if self.interval is None else self.interval.to_list(),
        }


@dataclass
class HeadToHead:
    """`team`'s record against `opponent`, both colours."""

    team: str
    opponent: str
    games: int = 0
    wins: int = 0
    draws: int = 0
    losses: int = 0
    points_for: int = 0
    points_against: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "team": self.team,
            "opponent": self.opponent,
            "games": self.games,
            "wins": self.wins,
            "draws": self.draws,
            "losses": self.losses,
            "points_for": self.points_for,
            "points_against": self.points_against,
        }


@dataclass
class PairedSeeds:
    """Pairs of games of `team` vs `opponent` on one seed, one with each colour order."""

    team: str
    opponent: str
    pairs: int
    team_better: int
    """Pairs in which `team` scored more points over both games."""
    opponent_better: int
    equal: int
    mean_difference: float
    """Mean over pairs of (team's points - opponent's points), both games summed."""
    interval: Interval | None
    p_value: float | None
    """Two-sided sign test of team_better against opponent_better (ties dropped)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "team": self.team,
            "opponent": self.opponent,
            "pairs": self.pairs,
            "team_better": self.team_better,
            "opponent_better": self.opponent_better,
            "equal": self.equal,
            "mean_difference": round(self.mean_difference, 2),
            "interval": None if self.interval is None else self.interval.to_list(),
            "p_value": None if self.p_value is None else round(self.p_value, 4),
        }


@dataclass
class Ratings:
    ratings: list[TeamRating]
    """Best first."""
    draw_parameter: float
    """ν of the Davidson model (0: no draws)."""
    samples: int
    seed: int
    top_two: dict[str, Any] | None
    """{leader, second, ahead: share of resamples with the leader ahead, told_apart}."""
    points: list[PointsPerGame]
    head_to_head: list[HeadToHead]
    paired: list[PairedSeeds]
    games: int
    """Head-to-head games rated."""
    colour: dict[str, Any] = field(default_factory=dict)
    """Cyan-minus-magenta points over head-to-head games: mean, interval, games."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": "davidson",
            "scale": f"elo ({RATING_ELO_BASE:g} + {ELO_SCALE:.1f} * log-strength)",
            "games": self.games,
            "draw_parameter": round(self.draw_parameter, 4),
            "bootstrap": {"samples": self.samples, "seed": self.seed, "level": LEVEL},
            "ratings": [r.to_dict() for r in self.ratings],
            "top_two": self.top_two,
            "points_per_game": [p.to_dict() for p in self.points],
            "head_to_head": [h.to_dict() for h in self.head_to_head],
            "paired_seeds": [p.to_dict() for p in self.paired],
            "colour": self.colour,
        }


# ---- the model -------------------------------------------------------------------
@dataclass(frozen=True)
class _Pairs:
    """Head-to-head games as outcome counts per unordered pair (a < b by index)."""

    a: np.ndarray
    b: np.ndarray
    codes: np.ndarray
    """Per game: pair index * 3 + (0 a won, 1 b won, 2 draw)."""
    teams: int

    @cached_property
    def scatter(self) -> np.ndarray:
        """pairs x 3 x (teams+1): which parameter each pair's (θa, θb, κ) is."""
        out = np.zeros((len(self.a), 3, self.teams + 1))
        rows = np.arange(len(self.a))
        out[rows, 0, self.a] = 1.0
        out[rows, 1, self.b] = 1.0
        out[:, 2, self.teams] = 1.0
        return out

    @cached_property
    def scatter_terms(self) -> np.ndarray:
        """(pairs·3·3) x (teams+1)²: where each pair's 3x3 curvature in its terms
        (θa, θb, κ + (θa+θb)/2) goes in the Hessian: Mᵀ·q·M scattered, q's entry
        (i, j) weighted by M's rows i and j (so no 3x3 products per resample)."""
        one = self.scatter  # pairs x 3 x (teams+1): the local parameters
        rows = np.einsum("ik,pkx->pix", _M, one)  # pairs x 3 x (teams+1): M's rows
        both = rows[:, :, None, :, None] * rows[:, None, :, None, :]
        return both.reshape(len(self.a) * 9, (self.teams + 1) ** 2)


def _encode(games: Sequence[GameResult], index: dict[str, int]) -> _Pairs:
    keys: dict[tuple[int, int], int] = {}
    codes = []
    for game in games:
        i, j = index[game.cyan], index[game.magenta]
        a, b = min(i, j), max(i, j)
        pair = keys.setdefault((a, b), len(keys))
        if game.winner == DRAW:
            outcome = 2
        else:
            winner = i if game.winner == CYAN else j
            outcome = 0 if winner == a else 1
        codes.append(pair * 3 + outcome)
    ordered = sorted(keys.items(), key=lambda kv: kv[1])
    return _Pairs(
        a=np.array([k[0] for k, _ in ordered], dtype=np.intp),
        b=np.array([k[1] for k, _ in ordered], dtype=np.intp),
        codes=np.array(codes, dtype=np.intp),
        teams=len(index),
    )


def _objective(
    pairs: _Pairs, counts: np.ndarray, x: np.ndarray, *, hessian: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Negative log-posterior of each set, its gradient and (optionally) Hessian.

    `counts` is (sets x pairs x 3), `x` (sets x teams+1) = [θ..., κ = log ν].
    Per pair the log-likelihood is linear terms minus N·logsumexp(M·[θa, θb, κ])
    with M = [[1, 0, 0], [0, 1, 0], [1/2, 1/2, 1]]: a concave function, so the
    negative log-posterior is convex and Newton's method converges.
    """
    n = pairs.teams
    wins_a, wins_b, draws = counts[..., 0], counts[..., 1], counts[..., 2]
    total = counts.sum(axis=2)
    theta, kappa = x[:, :n], x[:, n : n + 1]
    ta, tb = theta[:, pairs.a], theta[:, pairs.b]
    terms = np.stack([ta, tb, kappa + 0.5 * (ta + tb)])
    top = terms.max(axis=0)
    log_d = top + np.log(np.exp(terms - top).sum(axis=0))
    loglik = (wins_a * ta + wins_b * tb + draws * terms[2] - total * log_d).sum(axis=1)
    prior = 0.5 * (RATING_PRIOR * (theta * theta).sum(axis=1) + _DRAW_PRIOR * kappa[:, 0] ** 2)
    prob = np.exp(terms - log_d)  # 3 x sets x pairs
    # d(-loglik)/d(terms) = N·p - observed; chain through M
    dterms = total * prob - np.stack([wins_a, wins_b, draws])
    local = np.stack([dterms[0] + 0.5 * dterms[2], dterms[1] + 0.5 * dterms[2], dterms[2]])
    sets = x.shape[0]
    scatter = pairs.scatter.reshape(-1, n + 1)  # (pairs·3) x (teams+1), one-hot
    weights = np.r_[np.full(n, RATING_PRIOR), _DRAW_PRIOR]
    grad = np.moveaxis(local, 0, -1).reshape(sets, -1) @ scatter + weights * x
    if not hessian:
        return prior - loglik, grad, None
    # Hessian of N·logsumexp(M·y): N·Mᵀ(diag p - p pᵀ)M, per pair, scattered
    p = np.moveaxis(prob, 0, -1)  # sets x pairs x 3
    weighted = total[..., None] * p
    q = weighted[..., :, None] * -p[..., None, :]  # -N p pᵀ ...
    q[..., _DIAGONAL, _DIAGONAL] += weighted  # ... + N diag p
    hess = (q.reshape(sets, -1) @ pairs.scatter_terms).reshape(sets, n + 1, n + 1)
    hess += np.diag(weights)
    return prior - loglik, grad, hess


_DRAW_PRIOR = 1e-4
"""Prior weight on log ν: without draws ν stays finite (~1e-4), and any draw outweighs it."""
_M = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 1.0]])
_DIAGONAL = np.arange(3)


def _fit(pairs: _Pairs, counts: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Maximum a-posteriori [θ_0..θ_n-1, log ν] for each set of outcome counts.

    `counts` is (sets x pairs x 3): the full data, or every bootstrap resample
    at once. Damped Newton steps with the exact Hessian (a batched numpy solve
    of (teams+1)² systems), backtracking until the objective decreases
    enough; the objective is convex, so this finds the optimum in a handful
    of steps. (tests/test_ratings.py checks it against scipy.optimize's
    L-BFGS-B; scipy.optimize itself takes longer to import than the whole
    fit of 2,000 games with 1,000 resamples.) Returns (sets x teams+1).
    """
    n, sets = pairs.teams, counts.shape[0]
    x = np.zeros((sets, n + 1)) if start is None else start.copy()
    f, grad, hess = _objective(pairs, counts, x)
    for _ in range(_MAX_NEWTON):
        assert hess is not None
        step = -np.linalg.solve(hess, grad[..., None])[..., 0]
        slope = (grad * step).sum(axis=1)
        t = np.ones(sets)
        active = slope < -_TOLERANCE
        if not active.any():
            break
        for _ in range(40):
            trial = x + t[:, None] * step
            f_trial = _objective(pairs, counts, trial, hessian=False)[0]
            bad = active & (f_trial > f + 1e-4 * t * slope)
            if not bad.any():
                break
            t[bad] *= 0.5
        x = np.where(active[:, None], x + t[:, None] * step, x)
        x[:, n] = np.clip(x[:, n], -30.0, 10.0)
        f, grad, hess = _objective(pairs, counts, x)
    return x


_MAX_NEWTON = 100
_TOLERANCE = 1e-12
"""Newton stops once the predicted decrease of every set is below this."""


def _ranks(theta: np.ndarray) -> np.ndarray:
    """Rank of each team (1 best) for each row of `theta`; ties share the better rank."""
    theta = np.atleast_2d(theta)
    return (theta[:, None, :] > theta[:, :, None]).sum(axis=2) + 1


# ---- the public function ----------------------------------------------------------------
def rate(
    games: Iterable[GameResult],
    teams: Sequence[str] | None = None,
    *,
    samples: int = RATING_BOOTSTRAP_SAMPLES,
    seed: int = RATING_BOOTSTRAP_SEED,
) -> Ratings:
    """Ratings, intervals, ranks, points, head-to-head and paired seeds of `games`.

    Args:
        games: counted games (solo games count for points per game only;
            a team against itself is left out of everything but points).
        teams: the teams to rate (default: every team in `games`); a team
            with no head-to-head game gets no rating.
        samples: bootstrap resamples (0: no intervals).
        seed: the bootstrap's random seed.
    """
    games = list(games)
    named = sorted({t for g in games for t in (g.cyan, g.magenta) if t})
    wanted = list(dict.fromkeys(teams)) if teams is not None else named
    # a canonical order, so resampling (by index) does not depend on the order given
    h2h = sorted(
        (g for g in games if g.head_to_head),
        key=lambda g: (g.job, g.seed, g.cyan, g.magenta, g.points, g.winner),
    )
    rated = sorted({t for g in h2h for t in (g.cyan, g.magenta)})
    index = {team: i for i, team in enumerate(rated)}
    ratings: list[TeamRating] = []
    draw_parameter = 0.0
    top_two = None
    if rated:
        pairs = _encode(h2h, index)
        counts = np.bincount(pairs.codes, minlength=3 * len(pairs.a)).reshape(1, -1, 3)
        best = _fit(pairs, counts)[0]
        draw_parameter = float(np.exp(best[-1]))
        theta = best[: len(rated)]
        boot = _bootstrap(pairs, best, samples, seed)
        ratings, top_two = _team_ratings(rated, theta, boot, h2h, wanted)
    return Ratings(
        ratings=ratings,
        draw_parameter=draw_parameter,
        samples=samples,
        seed=seed,
        top_two=top_two,
        points=points_per_game(games, wanted),
        head_to_head=head_to_head(h2h, wanted),
        paired=paired_seeds(h2h, wanted),
        games=len(h2h),
        colour=_colour_effect(h2h),
    )


def _bootstrap(pairs: _Pairs, best: np.ndarray, samples: int, seed: int) -> np.ndarray:
    """θ of each resample (samples x teams), warm-started at the full fit."""
    if samples <= 0:
        return np.empty((0, pairs.teams))
    rng = np.random.default_rng(seed)
    n_games, cells = len(pairs.codes), 3 * len(pairs.a)
    # Resampling n games with replacement gives each (pair, outcome) cell a count
    # that is multinomial(n, observed share): drawn as such, not game by game
    # (the same distribution; 1,000 x cells numbers instead of 1,000 x n).
    observed = np.bincount(pairs.codes, minlength=cells) / n_games
    counts = rng.multinomial(n_games, observed, size=samples)
    fitted = _fit(pairs, counts.reshape(samples, -1, 3), np.tile(best, (samples, 1)))
    return fitted[:, : pairs.teams]


def _team_ratings(
    rated: list[str],
    theta: np.ndarray,
    boot: np.ndarray,
    h2h: list[GameResult],
    wanted: list[str],
) -> tuple[list[TeamRating], dict[str, Any] | None]:
    elo = RATING_ELO_BASE + ELO_SCALE * theta
    ranks = _ranks(theta)[0]
    played = {team: 0 for team in rated}
    for g in h2h:
        played[g.cyan] += 1
        played[g.magenta] += 1
    tail = 100 * (1 - LEVEL) / 2
    if len(boot):
        boot_elo = RATING_ELO_BASE + ELO_SCALE * boot
        low, high = np.percentile(boot_elo, [tail, 100 - tail], axis=0)
        boot_ranks = _ranks(boot)
        rank_low, rank_high = np.percentile(
            boot_ranks, [tail, 100 - tail], axis=0, method="nearest"
        )
    else:
        low = high = elo
        rank_low = rank_high = ranks
    result = [
        TeamRating(
            team=team,
            rating=float(elo[i]),
            interval=Interval(float(low[i]), float(high[i])),
            rank=int(ranks[i]),
            rank_range=(int(rank_low[i]), int(rank_high[i])),
            games=played[team],
        )
        for i, team in enumerate(rated)
        if team in wanted
    ]
    result.sort(key=lambda r: (-r.rating, r.team))
    top_two = None
    order = sorted(range(len(rated)), key=lambda i: (-theta[i], rated[i]))
    if len(order) >= 2 and len(boot):
        first, second = order[0], order[1]
        ahead = float(np.mean(boot[:, first] > boot[:, second]))
        top_two = {
            "leader": rated[first],
            "second": rated[second],
            "ahead": round(ahead, 4),
            "told_apart": ahead >= LEVEL,
        }
    return result, top_two


_T_975 = (
    12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281,
    2.2010, 2.1788, 2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860,
    2.0796, 2.0739, 2.0687, 2.0639, 2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423,
)  # fmt: skip
"""Student's t 97.5 % quantiles for 1..30 degrees of freedom (any statistics table)."""


def t_quantile_975(df: int) -> float:
    """Student's t 97.5 % quantile: the table up to 30 degrees of freedom, then the
    Cornish-Fisher expansion around the normal quantile (error < 1e-4 there).
    Not scipy.stats: importing it costs half a second of print-results' budget."""
    if df < 1:
        raise ValueError(f"degrees of freedom must be >= 1, not {df}")
    if df <= len(_T_975):
        return _T_975[df - 1]
    z = 1.959963984540054
    return (
        z
        + (z**3 + z) / (4 * df)
        + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)
        + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * df**3)
    )


def _t_interval(values: Sequence[float]) -> Interval | None:
    if len(values) < 2:
        return None
    arr = np.asarray(values, dtype=float)
    quantile = t_quantile_975(len(arr) - 1)
    half = quantile * float(arr.std(ddof=1)) / math.sqrt(len(arr))
    mean = float(arr.mean())
    return Interval(mean - half, mean + half)


def points_per_game(games: Iterable[GameResult], teams: Sequence[str]) -> list[PointsPerGame]:
    """Each team's total points per counted game (both colours, solo games too)."""
    scored: dict[str, list[int]] = defaultdict(list)
    for g in games:
        for index, team in enumerate((g.cyan, g.magenta)):
            if team:
                scored[team].append(g.points[index])
    result = []
    for team in teams:
        values = scored.get(team, [])
        if not values:
            continue
        arr = np.asarray(values, dtype=float)
        result.append(
            PointsPerGame(
                team=team,
                games=len(values),
                mean=float(arr.mean()),
                sd=float(arr.std(ddof=1)) if len(values) > 1 else None,
                interval=_t_interval(values),
            )
        )
    return sorted(result, key=lambda p: (-p.mean, p.team))


def head_to_head(games: Iterable[GameResult], teams: Sequence[str]) -> list[HeadToHead]:
    """Every (team, opponent) record with at least one game, team in `teams`."""
    table: dict[tuple[str, str], HeadToHead] = {}
    wanted = set(teams)
    for g in games:
        for index, (team, opponent) in enumerate(((g.cyan, g.magenta), (g.magenta, g.cyan))):
            if team not in wanted:
                continue
            line = table.setdefault((team, opponent), HeadToHead(team, opponent))
            line.games += 1
            line.points_for += g.points[index]
            line.points_against += g.points[1 - index]
            if g.winner == DRAW:
                line.draws += 1
            elif g.winner == (CYAN, MAGENTA)[index]:
                line.wins += 1
            else:
                line.losses += 1
    return [table[key] for key in sorted(table)]


def paired_seeds(games: Iterable[GameResult], teams: Sequence[str]) -> list[PairedSeeds]:
    """For each pair of teams (first in `teams` order, then by name): the pairs of
    games on one seed with swapped colours, and the summed point difference."""
    by_key: dict[tuple[int, str, str], list[GameResult]] = defaultdict(list)
    for g in sorted(games, key=lambda g: g.job):
        by_key[(g.seed, g.cyan, g.magenta)].append(g)
    differences: dict[tuple[str, str], list[int]] = defaultdict(list)
    for (seed, cyan, magenta), first in sorted(by_key.items()):
        if cyan > magenta:
            continue
        second = by_key.get((seed, magenta, cyan), [])
        for one, other in zip(first, second, strict=False):
            own = one.points[0] + other.points[1]
            theirs = one.points[1] + other.points[0]
            differences[(cyan, magenta)].append(own - theirs)
    wanted = set(teams)
    result = []
    for (a, b), diffs in sorted(differences.items()):
        if a not in wanted and b not in wanted:
            continue
        if b in wanted and a not in wanted:
            a, b, diffs = b, a, [-d for d in diffs]
        better = sum(d > 0 for d in diffs)
        worse = sum(d < 0 for d in diffs)
        p_value = _sign_test(better, worse)
        result.append(
            PairedSeeds(
                team=a,
                opponent=b,
                pairs=len(diffs),
                team_better=better,
                opponent_better=worse,
                equal=len(diffs) - better - worse,
                mean_difference=float(np.mean(diffs)),
                interval=_t_interval(diffs),
                p_value=None if p_value is None else float(p_value),
            )
        )
    return result


def _sign_test(better: int, worse: int) -> float | None:
    """Two-sided exact sign test: P(a split at least this uneven | no difference)."""
    n = better + worse
    if n == 0:
        return None
    tail = sum(math.comb(n, k) for k in range(min(better, worse) + 1))
    return min(1.0, 2.0 * tail / 2**n)


def _colour_effect(games: Sequence[GameResult]) -> dict[str, Any]:
    if not games:
        return {}
    diffs = [g.points[0] - g.points[1] for g in games]
    interval = _t_interval(diffs)
    return {
        "games": len(diffs),
        "mean_cyan_minus_magenta": round(float(np.mean(diffs)), 2),
        "interval": None if interval is None else interval.to_list(),
    }


# ---- from print-results' rows, and as text ------------------------------------------------
def from_rows(rows: Iterable[Any]) -> list[GameResult]:
    """`GameResult`s of the counted `sim_ctrl.results.standings.GameRow`s."""
    result = []
    for row in rows:
        if not row.counted or row.score is None:
            continue
        # "" is a solo game, which counts for points only
        draw = row.winner in (DRAW, "")
        winner = DRAW if draw else (CYAN if row.winner == row.cyan else MAGENTA)
        score = (row.score[0], row.score[1])
        result.append(GameResult(row.cyan, row.magenta, score, winner, row.seed, row.job))
    return result


def text_lines(ratings: Ratings) -> list[str]:
    """The ratings section of print-results' table output."""
    from sim_ctrl.results.format import table

    lines: list[str] = []
    if ratings.ratings:
        lines.append(
            f"ratings (Davidson model, Elo scale; {LEVEL:.0%} bootstrap intervals over "
            f"{ratings.samples} resamples of {ratings.games} games, seed {ratings.seed}):"
        )
        lines += table(
            ("rank", "team", "rating", "low", "high", "ranks", "games"),
            [
                (
                    r.rank,
                    r.team,
                    round(r.rating),
                    round(r.interval.low),
                    round(r.interval.high),
                    f"{r.rank_range[0]}-{r.rank_range[1]}",
                    r.games,
                )
                for r in ratings.ratings
            ],
        )
        if ratings.top_two:
            top = ratings.top_two
            verdict = "told apart" if top["told_apart"] else "NOT told apart"
            lines.append(
                f"top two: {top['leader']} ahead of {top['second']} in {top['ahead']:.1%} "
                f"of resamples: {verdict} at the {LEVEL:.0%} level"
            )
    if ratings.points:
        lines += ["", "points per game (mean, sd, 95% interval of the mean):"]
        lines += table(
            ("team", "games", "mean", "sd", "low", "high"),
            [
                (
                    p.team,
                    p.games,
                    p.mean,
                    p.sd,
                    None if p.interval is None else p.interval.low,
                    None if p.interval is None else p.interval.high,
                )
                for p in ratings.points
            ],
        )
    if ratings.head_to_head:
        lines += ["", "head to head (row against column: wins-draws-losses):"]
        lines += _matrix(ratings)
    if ratings.paired:
        lines += ["", "paired seeds (both colours on one seed; difference = team - opponent):"]
        lines += table(
            (
                "team",
                "opponent",
                "pairs",
                "better",
                "worse",
                "equal",
                "mean_diff",
                "low",
                "high",
                "p",
            ),
            [
                (
                    p.team,
                    p.opponent,
                    p.pairs,
                    p.team_better,
                    p.opponent_better,
                    p.equal,
                    p.mean_difference,
                    None if p.interval is None else p.interval.low,
                    None if p.interval is None else p.interval.high,
                    None if p.p_value is None else f"{p.p_value:.3f}",
                )
                for p in ratings.paired
            ],
        )
    return lines


def _matrix(ratings: Ratings) -> list[str]:
    from sim_ctrl.results.format import table

    rows = sorted({h.team for h in ratings.head_to_head})
    columns = sorted({h.opponent for h in ratings.head_to_head})
    cells = {(h.team, h.opponent): f"{h.wins}-{h.draws}-{h.losses}" for h in ratings.head_to_head}
    return table(
        ("team", *columns), [(team, *(cells.get((team, c), "") for c in columns)) for team in rows]
    )
