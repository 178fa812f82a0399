"""The pre-registered statistics (training.experiments.analysis) against closed forms,
tables, independent quadrature and hand computations written out here."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from training.experiments.analysis import (
    budget_from_plateau,
    comparison_verdict,
    delta,
    hierarchical_bootstrap,
    holm,
    onset,
    paired_t,
    plateau,
    t_cdf,
    t_quantile,
    t_two_sided_p,
    threshold_verdict,
    welch,
)

SPI = 64 * 200  # env steps per iteration of the decisive suite


def _quadrature_cdf(x: float, df: float) -> float:
    """Reference t CDF: Gauss-Legendre (40 nodes) on 400 panels of [0, |x|]."""
    nodes, weights = np.polynomial.legendre.leggauss(40)
    log_norm = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    edges = np.linspace(0.0, abs(x), 401)
    half, mid = np.diff(edges) / 2, (edges[:-1] + edges[1:]) / 2
    u = mid[:, None] + half[:, None] * nodes[None, :]
    density = np.exp(log_norm - (df + 1) / 2 * np.log1p(u * u / df))
    return 0.5 + math.copysign(float(np.sum(half[:, None] * weights * density)), x)


# ---------------------------------------------------------------------- Student t
@pytest.mark.parametrize("df", [1.0, 1.5, 2.0, 3.0, 5.3, 7.77, 10.0, 40.0, 300.0])
@pytest.mark.parametrize("x", [-7.0, -2.0, -0.4, 0.0, 1e-7, 0.3, 1.0, 2.5, 6.0])
def test_t_cdf_matches_quadrature(x: float, df: float) -> None:
    assert t_cdf(x, df) == pytest.approx(_quadrature_cdf(x, df), abs=1e-11)


@pytest.mark.parametrize("x", [0.01, 0.5, 2.0, 30.0, 1e3, 1e6])
def test_t_cdf_closed_forms_and_tail_precision(x: float) -> None:
    # df 1 (Cauchy), 2 and 3 have closed forms; the two-sided p keeps relative precision
    assert t_cdf(x, 1) == pytest.approx(0.5 + math.atan(x) / math.pi, abs=1e-13)
    assert t_two_sided_p(x, 1) == pytest.approx(2 / math.pi * math.atan(1 / x), rel=1e-10)
    assert t_cdf(-x, 2) == pytest.approx(0.5 - x / (2 * math.sqrt(2 + x * x)), abs=1e-13)
    theta = math.atan(x / math.sqrt(3))
    cdf3 = 0.5 + (theta + math.sin(theta) * math.cos(theta)) / math.pi
    assert t_cdf(x, 3) == pytest.approx(cdf3, abs=1e-13)


def test_t_known_table_values() -> None:
    assert t_quantile(0.975, 4) == pytest.approx(2.776445105, abs=1e-9)
    assert t_quantile(0.975, 10) == pytest.approx(2.228138852, abs=1e-9)
    assert t_quantile(0.025, 10) == pytest.approx(-2.228138852, abs=1e-9)
    assert t_two_sided_p(2.0, 5) == pytest.approx(0.1019395, abs=1e-7)
    assert t_two_sided_p(-2.0, 5) == t_two_sided_p(2.0, 5)
    # df 2: t_p = (2p - 1) / sqrt(2 p (1 - p))
    assert t_quantile(0.975, 2) == pytest.approx(0.95 / math.sqrt(2 * 0.975 * 0.025), rel=1e-12)
    assert t_quantile(0.5, 3.3) == 0.0
    assert t_cdf(1.96, math.inf) == pytest.approx(0.9750021048517795, abs=1e-12)


def test_t_quantile_inverts_cdf_for_fractional_df() -> None:
    rng = np.random.default_rng(1)
    for p, df in zip(rng.uniform(1e-6, 1 - 1e-6, 40), rng.uniform(1.0, 60.0, 40), strict=True):
        q = t_quantile(p, df)
        assert t_cdf(q, df) == pytest.approx(p, abs=1e-13)
        assert t_quantile(1 - p, df) == pytest.approx(-q, rel=1e-9)


def test_t_rejects_bad_arguments() -> None:
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError):
            t_cdf(1.0, bad)
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError):
            t_quantile(bad, 4)


# ---------------------------------------------------------------------- 6.1 Welch
def test_welch_hand_computation() -> None:
    # a: mean 3, var 2.5 -> var/n 0.5; b: mean 2.5, var 1/3 -> var/n 1/12
    # se^2 = 7/12; df = (7/12)^2 / (0.5^2 / 4 + (1/12)^2 / 3) = (49/144) / (28/432) = 5.25
    result = welch([1, 2, 3, 4, 5], [2, 2, 3, 3])
    se = math.sqrt(7 / 12)
    assert result["diff"] == pytest.approx(0.5)
    assert result["se"] == pytest.approx(se)
    assert result["df"] == pytest.approx(5.25)
    assert (result["n_a"], result["n_b"]) == (5, 4)
    assert (result["mean_a"], result["mean_b"]) == pytest.approx((3.0, 2.5))
    p = 2 * (1 - _quadrature_cdf(0.5 / se, 5.25))
    assert result["p"] == pytest.approx(p, abs=1e-11)
    half = t_quantile(0.975, 5.25) * se
    assert _quadrature_cdf(half / se, 5.25) == pytest.approx(0.975, abs=1e-11)
    assert (result["low"], result["high"]) == pytest.approx((0.5 - half, 0.5 + half))
    narrow = welch([1, 2, 3, 4, 5], [2, 2, 3, 3], level=0.5)
    assert narrow["high"] - narrow["low"] < result["high"] - result["low"]
    reverse = welch([2, 2, 3, 3], [1, 2, 3, 4, 5])
    assert reverse["diff"] == -0.5 and reverse["low"] == pytest.approx(-result["high"])


def test_welch_degenerate_cases() -> None:
    assert welch([1.0], [1.0, 2.0]) is None
    assert welch([1.0, 2.0], []) is None
    constant = welch([1.0, 1.0, 1.0], [0.0, 0.0, 0.0])
    assert (constant["p"], constant["se"]) == (0.0, 0.0)
    assert constant["low"] == constant["high"] == 1.0
    assert constant["df"] == 4.0
    same = welch([2.0, 2.0], [2.0, 2.0])
    assert same["p"] == 1.0 and same["low"] == same["high"] == 0.0
    # one side constant: Welch's df is the other side's n - 1
    assert welch([1.0, 2.0, 4.0], [0.0, 0.0, 0.0, 0.0])["df"] == pytest.approx(2.0)
    with pytest.raises(ValueError):
        welch([1.0, math.nan], [1.0, 2.0])


# ---------------------------------------------------------------------- 6.1 bootstrap
def test_hierarchical_bootstrap_deterministic_and_fast() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(1.0, 1.0, (5, 100)) + rng.normal(0, 0.5, (5, 1))
    b = rng.normal(0.0, 1.0, (5, 100)) + rng.normal(0, 0.5, (5, 1))
    start = time.perf_counter()
    first = hierarchical_bootstrap(a, b)
    assert time.perf_counter() - start < 1.0
    assert first == hierarchical_bootstrap(a, b)
    assert first != hierarchical_bootstrap(a, b, seed=1)
    assert first["diff"] == pytest.approx(a.mean() - b.mean())
    assert first["low"] < first["diff"] < first["high"]
    wide = hierarchical_bootstrap(a, b, resamples=2000, level=0.99)
    assert wide["low"] < first["low"] and wide["high"] > first["high"]


def test_hierarchical_bootstrap_shares_the_episode_draw() -> None:
    # every seed equal and B = A - 1 episode by episode: with one episode draw shared by
    # both conditions, every resample gives exactly 1 (independent draws would not)
    episodes = np.random.default_rng(0).normal(0.0, 5.0, 100)
    a = np.tile(episodes, (5, 1))
    result = hierarchical_bootstrap(a, a - 1.0, resamples=500)
    assert result["low"] == pytest.approx(1.0) and result["high"] == pytest.approx(1.0)
    # seeds are resampled per condition: seed offsets alone give a spread
    seeds = np.arange(5.0)[:, None] * np.ones((1, 100))
    spread = hierarchical_bootstrap(seeds, np.zeros((3, 100)), resamples=500)
    assert spread["low"] < 2.0 < spread["high"] and spread["diff"] == 2.0


def test_hierarchical_bootstrap_rejects_mismatched_episodes() -> None:
    with pytest.raises(ValueError):
        hierarchical_bootstrap(np.zeros((5, 100)), np.zeros((5, 99)))
    with pytest.raises(ValueError):
        hierarchical_bootstrap(np.zeros(5), np.zeros(5))


# ---------------------------------------------------------------------- 6.2 Holm
def test_holm_worked_example() -> None:
    # sorted: 0.005 x 4 = 0.02, 0.01 x 3 = 0.03, 0.03 x 2 = 0.06, 0.04 x 1 -> max 0.06
    adjusted = holm({"a": 0.01, "b": 0.04, "c": 0.03, "d": 0.005})
    assert list(adjusted) == ["a", "b", "c", "d"]
    assert list(adjusted.values()) == pytest.approx([0.03, 0.06, 0.06, 0.02])


def test_holm_family_of_eleven_with_missing_comparisons() -> None:
    names = ["1a", "1b", "1c-s", "1c-n", "2-4", "2-5", "2-10", "C1", "C2", "4a", "4b"]
    raw = dict.fromkeys(names, 1.0) | {"1a": 0.001, "1b": 0.004, "2-4": 0.004}
    adjusted = holm(raw)
    assert adjusted["1a"] == pytest.approx(0.011)  # (12 - 1) p
    assert adjusted["1b"] == adjusted["2-4"] == pytest.approx(0.04)  # tie: 10 p, then 9 p
    assert all(adjusted[name] == 1.0 for name in names if raw[name] == 1.0)


def test_holm_monotone_and_bounded() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        raw = {f"c{k}": float(p) for k, p in enumerate(rng.uniform(0, 0.2, 11) ** 2)}
        adjusted = holm(raw)
        order = sorted(raw, key=raw.get)
        values = [adjusted[name] for name in order]
        assert values == sorted(values)
        assert all(raw[n] <= adjusted[n] <= 1.0 for n in raw)
    with pytest.raises(ValueError):
        holm({"a": math.nan})


# ---------------------------------------------------------------------- 6.3 verdicts
def test_delta() -> None:
    assert delta([10.0, 12.0, 14.0], 2.0) == pytest.approx(1.0)


def test_comparison_verdict_branches() -> None:
    better = welch([10, 11, 12, 13, 14], [1, 2, 3, 4, 5])
    worse = welch([1, 2, 3, 4, 5], [10, 11, 12, 13, 14])
    assert comparison_verdict(better, 0.001, delta=0.5) == "holds"
    # first match wins: significant and D > 0 holds even when D is below delta
    assert comparison_verdict(better, 0.001, delta=100.0) == "holds"
    assert comparison_verdict(worse, 0.001, delta=0.5) == "contradicted (reversed)"
    # not significant after Holm: a reversal with its upper bound below delta is no benefit
    assert comparison_verdict(worse, 0.2, delta=0.5) == "contradicted (no benefit)"
    tight = welch([5.0, 5.1, 4.9, 5.0, 5.05], [5.0, 4.95, 5.1, 5.0, 4.9])
    assert comparison_verdict(tight, 1.0, delta=1.0) == "contradicted (no benefit)"
    noisy = welch([0, 10, -10, 5, -5], [1, -9, 11, 4, -4])
    assert comparison_verdict(noisy, 1.0, delta=1.0) == "not decided"
    assert comparison_verdict(None, 0.0, delta=1.0) == "not decided"


def test_comparison_verdict_uses_the_bonferroni_level() -> None:
    # delta between the 95% and the 1 - 0.05/11 upper bounds: not yet "no benefit"
    result = welch([0.0, 1.0, 2.0, 0.5, 1.5], [0.9, 1.1, 1.0, 0.8, 1.2])
    diff, se, df = result["diff"], result["se"], result["df"]
    upper_95 = diff + t_quantile(0.975, df) * se
    upper_bonferroni = diff + t_quantile(1 - 0.05 / 22, df) * se
    assert result["high"] == pytest.approx(upper_95)
    between = 0.5 * (upper_95 + upper_bonferroni)
    assert comparison_verdict(result, 1.0, delta=between) == "not decided"
    assert comparison_verdict(result, 1.0, delta=upper_bonferroni + 1e-9) == (
        "contradicted (no benefit)"
    )
    # a family of one uses the plain 95% interval
    assert comparison_verdict(result, 1.0, delta=between, m=1) == "contradicted (no benefit)"


# ---------------------------------------------------------------------- 6.4 threshold
def test_threshold_verdict_branches() -> None:
    tau = [1.0] * 5
    assert threshold_verdict([0.5, 0.6, 0.7, 0.8, 0.9], tau, "below") == "holds"
    assert threshold_verdict([0.5, 0.6, 0.7, 0.8, 1.9], tau, "below") == "not decided"
    assert threshold_verdict([0.5, 0.6, 0.7, 1.8, 1.9], tau, "below") == "not decided"
    assert threshold_verdict([0.5, 1.6, 1.7, 1.8, 1.9], tau, "below") == "contradicted"
    assert threshold_verdict([1.5, 1.6, 1.7, 1.8, 1.9], tau, "above") == "holds"
    assert threshold_verdict([0.5, 0.6, 0.7, 1.8, 1.9], tau, "above") == "contradicted"
    # each seed against its own threshold; equality is not on the claimed side
    assert threshold_verdict([2.0, 3.0, 1.0, 1.0, 1.0], [2.5, 3.5, 1.5, 1.5, 1.5], "below") == (
        "holds"
    )
    assert threshold_verdict([1.0, 1.0, 1.0, 0.5, 0.5], tau, "below") == "contradicted"


def test_threshold_verdict_missing_seeds() -> None:
    assert threshold_verdict([0.5, 0.6, 0.7, 0.8], [1.0] * 4, "below") == "not decided"
    assert threshold_verdict([1.5, 1.6, 1.7], [1.0] * 3, "below") == "contradicted"
    assert threshold_verdict([1.5, 1.6], [1.0] * 2, "below") == "not decided"
    assert threshold_verdict([0.5, 0.6], [1.0] * 2, "below", expected=2) == "holds"
    with pytest.raises(ValueError):
        threshold_verdict([0.5] * 6, [1.0] * 6, "below")
    with pytest.raises(ValueError):
        threshold_verdict([0.5] * 5, [1.0] * 4, "below")


# ---------------------------------------------------------------------- 3 plateau
def _curve(shape, steps: int = 6_100_000, spi: int = SPI) -> np.ndarray:
    """R(i) = shape(end step of iteration i), i = 1 ... steps // spi."""
    return np.array([shape(i * spi) for i in range(1, steps // spi + 1)], dtype=np.float64)


def test_plateau_hand_computation() -> None:
    # 250k steps per iteration: (1.5M, 2M] holds iterations 7, 8; (1M, 1.5M] holds 5, 6
    R = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 10.0, 10.4]
    result = plateau(R, 250_000, 2_000_000)
    assert result["W"] == pytest.approx(10.2) and result["W_prev"] == pytest.approx(5.5)
    assert result["R0"] == 1.0 and result["gain"] == pytest.approx(4.7)
    assert result["threshold"] == pytest.approx(0.05 * 9.2) and not result["fired"]
    flat = plateau([1.0, 2, 3, 4, 10.0, 10.2, 10.4, 10.6], 250_000, 2_000_000)
    # gain 10.5 - 10.1 = 0.4 <= 0.05 x 9.5 = 0.475
    assert flat["fired"] and flat["t"] == 2_000_000
    with pytest.raises(ValueError):
        plateau(R[:7], 250_000, 2_000_000)  # iteration 8 ends at 2M and is missing


def test_plateau_linear_rise_never_fires_and_caps() -> None:
    R = _curve(lambda step: step / 1e5)
    result = budget_from_plateau(R, SPI)
    assert (result["B"], result["plateaued"], result["next_t"]) == (6_000_000, False, None)
    assert [check["t"] for check in result["checked"]] == list(range(2_000_000, 6_000_001, 500_000))
    assert not any(check["fired"] for check in result["checked"])


def test_plateau_flat_curves_fire() -> None:
    flat_after_1m = budget_from_plateau(_curve(lambda step: min(step, 1_000_000) / 1e5), SPI)
    assert (flat_after_1m["B"], flat_after_1m["plateaued"]) == (2_000_000, True)
    # flat after 1.5M: (1M, 1.5M] still rises, so 2M does not fire and 2.5M does
    flat = budget_from_plateau(_curve(lambda step: min(step, 1_500_000) / 1e5), SPI)
    assert (flat["B"], flat["plateaued"]) == (2_500_000, True)
    assert [check["fired"] for check in flat["checked"]] == [False, True]


def test_plateau_a_drop_counts() -> None:
    rise_then_drop = budget_from_plateau(
        _curve(lambda step: step / 1e5 if step <= 1_000_000 else 10.0 - (step - 1e6) / 1e6),
        SPI,
    )
    assert (rise_then_drop["B"], rise_then_drop["plateaued"]) == (2_000_000, True)
    assert rise_then_drop["checked"][0]["gain"] < 0
    # below R0 the 5% bound is negative; a small drop still fires
    sinking = _curve(lambda step: -10.0 - step / 1e7 if step > SPI else 0.0)
    check = plateau(sinking, SPI, 2_000_000)
    assert check["threshold"] < check["gain"] < 0 and check["fired"]


def test_budget_from_plateau_waits_for_data() -> None:
    rising = lambda step: step / 1e5  # noqa: E731
    early = budget_from_plateau(_curve(rising, steps=1_990_000), SPI)
    assert early == {"B": None, "plateaued": False, "checked": [], "next_t": 2_000_000}
    # 2M // 12800 = 156 iterations reach 2M; the rising curve then needs 2.5M
    at_2m = budget_from_plateau(_curve(rising, steps=156 * SPI), SPI)
    assert (at_2m["B"], at_2m["next_t"], len(at_2m["checked"])) == (None, 2_500_000, 1)
    # iterations beyond t are not used at t
    longer = budget_from_plateau(_curve(rising, steps=2_400_000), SPI)
    assert longer["checked"] == at_2m["checked"]
    with pytest.raises(ValueError):
        budget_from_plateau(_curve(rising), SPI, cap=5_900_000)


# ---------------------------------------------------------------------- 5 secondary
def _low(value: float) -> dict:
    return {"low": value, "high": value + 1.0}


def test_onset() -> None:
    windows = [(500_000 * k, _low(low)) for k, low in enumerate([-1, 0.5, -0.2, 0.3, 0.4], 1)]
    assert onset(windows) == 2_000_000
    assert onset(windows[::-1]) == 2_000_000  # the order given does not matter
    assert onset([(500_000, _low(0.1)), (1_000_000, _low(0.2))]) == 500_000
    assert onset(windows + [(3_000_000, _low(-0.1))]) is None
    assert onset(windows + [(3_000_000, None)]) is None
    assert onset([(500_000, _low(0.1)), (1_000_000, None), (1_500_000, _low(1))]) == 1_500_000
    assert onset([(500_000, _low(0.0))]) is None  # "above 0" is strict
    assert onset([]) is None


def test_paired_t_hand_computation() -> None:
    # x - y = [1, 2, 3]: mean 2, sd 1, se 1/sqrt(3), df 2, t = 2 sqrt(3)
    result = paired_t([3.0, 5.0, 7.0], [2.0, 3.0, 4.0])
    assert (result["diff"], result["df"], result["n"]) == (2.0, 2, 3)
    half = 0.95 / math.sqrt(2 * 0.975 * 0.025) / math.sqrt(3)
    assert (result["low"], result["high"]) == pytest.approx((2 - half, 2 + half))
    t = 2 * math.sqrt(3)
    assert result["p"] == pytest.approx(1 - t / math.sqrt(2 + t * t), abs=1e-13)
    assert paired_t([1.0], [0.0]) is None
    assert paired_t([2.0, 3.0], [1.0, 2.0])["p"] == 0.0
    with pytest.raises(ValueError):
        paired_t([1.0, 2.0], [1.0])
