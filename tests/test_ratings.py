"""Ratings (sim_ctrl.results.ratings): the Davidson fit against known strengths,
scipy's optimiser and the order of games; bootstrap, points, head-to-head and
paired seeds on small hand-checked tournaments."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from sim_ctrl.results import ratings as R
from sim_ctrl.results.ratings import GameResult, rate


def synthetic(
    strengths: list[float], rounds: int, nu: float = 0.3, seed: int = 5
) -> list[GameResult]:
    """Games drawn from the Davidson model with these log-strengths; each pairing
    plays both colours on one seed per round."""
    rng = np.random.default_rng(seed)
    teams = [f"t{i}" for i in range(len(strengths))]
    games: list[GameResult] = []
    game_seed = 0
    for _ in range(rounds):
        for i in range(len(teams)):
            for j in range(i + 1, len(teams)):
                game_seed += 1
                for c, m in ((i, j), (j, i)):
                    pc, pm = math.exp(strengths[c]), math.exp(strengths[m])
                    pd = nu * math.sqrt(pc * pm)
                    u = rng.random() * (pc + pm + pd)
                    winner = "CYAN" if u < pc else ("MAGENTA" if u < pc + pm else "DRAW")
                    points = (int(rng.integers(0, 200)), int(rng.integers(0, 200)))
                    games.append(
                        GameResult(
                            teams[c], teams[m], points, winner, game_seed, f"j{len(games):05d}"
                        )
                    )
    return games


def test_the_fit_recovers_the_order_of_known_strengths() -> None:
    from scipy.stats import spearmanr

    strengths = [-1.2, -0.8, -0.3, 0.0, 0.4, 0.9, 1.3]
    result = rate(synthetic(strengths, rounds=20), samples=200)
    fitted = {r.team: r.rating for r in result.ratings}
    order = [fitted[f"t{i}"] for i in range(len(strengths))]
    assert spearmanr(strengths, order).statistic >= 0.95
    assert result.ratings[0].team == "t6" and result.ratings[-1].team == "t0"
    # the Elo-scale gap follows the log-strength gap (400/ln 10 per unit), roughly
    gap = (fitted["t6"] - fitted["t0"]) / R.ELO_SCALE
    assert 1.5 < gap < 3.5
    assert 0.15 < result.draw_parameter < 0.5
    for r in result.ratings:
        assert r.interval.low <= r.rating <= r.interval.high
        assert r.rank_range[0] <= r.rank <= r.rank_range[1]


def test_the_fit_is_the_maximum_scipy_finds() -> None:
    from scipy.optimize import minimize

    games = [g for g in synthetic([-0.5, 0.0, 0.7, 0.2], rounds=6) if g.head_to_head]
    index = {t: i for i, t in enumerate(sorted({g.cyan for g in games}))}
    pairs = R._encode(games, index)
    counts = np.bincount(pairs.codes, minlength=3 * len(pairs.a)).reshape(1, -1, 3)
    ours = R._fit(pairs, counts)[0]

    def objective(x: np.ndarray) -> tuple[float, np.ndarray]:
        value, grad, _ = R._objective(pairs, counts, x[None], hessian=False)
        return float(value[0]), grad[0]

    theirs = minimize(objective, np.zeros(5), jac=True, method="L-BFGS-B", options={"gtol": 1e-10})
    assert np.allclose(ours, theirs.x, atol=1e-5)


def test_the_order_of_the_games_changes_nothing() -> None:
    games = synthetic([0.0, 0.5, 1.0], rounds=5)
    shuffled = list(games)
    random.Random(3).shuffle(shuffled)
    assert rate(games, samples=50).to_dict() == rate(shuffled, samples=50).to_dict()


def test_the_bootstrap_is_seeded() -> None:
    games = synthetic([0.0, 0.3, 0.6], rounds=4)
    assert rate(games, samples=40, seed=2).to_dict() == rate(games, samples=40, seed=2).to_dict()
    assert rate(games, samples=40, seed=2).to_dict() != rate(games, samples=40, seed=3).to_dict()


def test_top_two_told_apart_only_with_enough_evidence() -> None:
    clear = rate(synthetic([0.0, 2.0, 4.0], rounds=15), samples=200)
    assert clear.top_two is not None
    assert clear.top_two["leader"] == "t2" and clear.top_two["told_apart"]
    close = rate(synthetic([0.0, 1.0, 1.02], rounds=2), samples=200)
    assert close.top_two is not None and not close.top_two["told_apart"]


def test_a_team_that_wins_everything_gets_a_finite_rating() -> None:
    games = [GameResult("a", "b", (50, 0), "CYAN", s) for s in range(5)]
    games += [GameResult("b", "a", (0, 50), "MAGENTA", s) for s in range(5)]
    result = rate(games, samples=20)
    assert [r.team for r in result.ratings] == ["a", "b"]
    assert all(math.isfinite(r.rating) for r in result.ratings)
    assert result.draw_parameter < 0.01  # no draws


def test_points_head_to_head_and_paired_seeds_by_hand() -> None:
    games = [
        GameResult("a", "b", (100, 40), "CYAN", 7, "j1"),
        GameResult("b", "a", (90, 60), "MAGENTA", 7, "j2"),  # a wins on game points
        GameResult("a", "b", (10, 10), "DRAW", 8, "j3"),
        GameResult("b", "a", (30, 0), "MAGENTA", 8, "j4"),
        GameResult("a", "", (70, 0), "CYAN", 9, "j5"),  # solo: points only
        GameResult("c", "c", (20, 20), "DRAW", 10, "j6"),  # against itself: points only
    ]
    result = rate(games, samples=10)
    assert result.games == 4
    points = {p.team: p for p in result.points}
    assert points["a"].games == 5 and points["a"].mean == pytest.approx(
        (100 + 60 + 10 + 0 + 70) / 5
    )
    assert points["a"].sd == pytest.approx(float(np.std([100, 60, 10, 0, 70], ddof=1)))
    interval = points["a"].interval
    assert interval is not None
    half = R.t_quantile_975(4) * points["a"].sd / math.sqrt(5)
    assert (interval.low, interval.high) == pytest.approx((48 - half, 48 + half))
    assert points["c"].games == 2
    h2h = {(h.team, h.opponent): h for h in result.head_to_head}
    a_b = h2h[("a", "b")]
    assert (a_b.games, a_b.wins, a_b.draws, a_b.losses) == (4, 3, 1, 0)
    assert (a_b.points_for, a_b.points_against) == (170, 170)
    assert (h2h[("b", "a")].wins, h2h[("b", "a")].losses) == (0, 3)
    [paired] = result.paired
    assert (paired.team, paired.opponent, paired.pairs) == ("a", "b", 2)
    # seed 7: a 100+60 vs b 40+90 -> +30; seed 8: a 10+0 vs b 10+30 -> -30
    assert (paired.team_better, paired.opponent_better, paired.equal) == (1, 1, 0)
    assert paired.mean_difference == 0.0
    assert paired.p_value == 1.0


def test_paired_seeds_name_the_selected_team_first() -> None:
    games = [
        GameResult("a", "b", (10, 50), "MAGENTA", 1, "j1"),
        GameResult("b", "a", (50, 10), "CYAN", 1, "j2"),
    ]
    [paired] = rate(games, ["b"], samples=0).paired
    assert (paired.team, paired.opponent, paired.mean_difference) == ("b", "a", 80.0)


def test_t_quantiles_match_scipy() -> None:
    from scipy.stats import t

    for df in (1, 2, 5, 29, 30, 31, 50, 200, 10_000):
        assert R.t_quantile_975(df) == pytest.approx(t.ppf(0.975, df), abs=1e-4)


def test_the_sign_test_matches_scipy() -> None:
    from scipy.stats import binomtest

    for better, worse in ((21, 15), (12, 24), (5, 0), (3, 3), (0, 1), (40, 10)):
        assert R._sign_test(better, worse) == pytest.approx(
            binomtest(better, better + worse).pvalue
        )
    assert R._sign_test(0, 0) is None


def test_no_games_no_ratings() -> None:
    result = rate([])
    assert result.ratings == [] and result.top_two is None and result.games == 0
    assert R.text_lines(result) == []
