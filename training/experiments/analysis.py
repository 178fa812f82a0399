"""The pre-registered statistics of the decisive suite (docs/preregistration.md, sections
3, 5 and 6), as pure functions: no file I/O, no plotting, numpy only (no scipy).

- Student-t distribution: ``t_cdf``, ``t_two_sided_p``, ``t_quantile``, via the
  regularised incomplete beta function (accurate to ~1e-13 for any real df >= 1, and p
  keeps its relative precision in the far tail). ``training.evaluate``'s fixed-step
  Simpson rule drifts for large x (6e-4 at x = 1000, df 1), and it imports torch.
- Section 6.1: ``welch`` (the primary statistic), ``hierarchical_bootstrap`` (sensitivity).
- Section 6.2: ``holm``. Section 6.3: ``delta``, ``comparison_verdict``. Section 6.4:
  ``threshold_verdict``.
- Section 3: ``plateau``, ``budget_from_plateau``. Section 5: ``onset`` (1b's secondary
  measure), ``paired_t`` (exp. 4 deployment costs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

_EPS = 1e-16
_TINY = 1e-300
_MAX_TERMS = 100_000


# ---------------------------------------------------------------------- Student t
def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz; Numerical
    Recipes' betacf). Converges quickly for x < (a + 1) / (a + b + 2)."""
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c = 1.0
    d = 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > _TINY else _TINY)
    h = d
    for m in range(1, _MAX_TERMS):
        m2 = 2 * m
        for aa in (
            m * (b - m) * x / ((qam + m2) * (a + m2)),
            -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2)),
        ):
            d = 1.0 + aa * d
            d = 1.0 / (d if abs(d) > _TINY else _TINY)
            c = 1.0 + aa / c
            c = c if abs(c) > _TINY else _TINY
            h *= d * c
        if abs(d * c - 1.0) < _EPS:
            return h
    raise ArithmeticError(f"incomplete beta did not converge (a={a}, b={b}, x={x})")


def _t_tail(x: float, df: float) -> float:
    """P(T > x) for x >= 0: 0.5 I_{df/(df+x^2)}(df/2, 1/2), computed from the tail itself
    so that small p-values keep their relative precision."""
    if x == 0.0:
        return 0.5
    if math.isinf(df):
        return 0.5 * math.erfc(x / math.sqrt(2.0))
    r2 = x * x / df
    if math.isinf(r2):
        return 0.0
    # z = df / (df + x^2) and 1 - z, with their logs taken from r2 (no cancellation near 1)
    z, one_minus_z = 1.0 / (1.0 + r2), r2 / (1.0 + r2)
    log_z, log_1mz = -math.log1p(r2), math.log(r2) - math.log1p(r2)
    a, b = 0.5 * df, 0.5
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * log_z + b * log_1mz
    front = math.exp(log_front)
    if z < (a + 1.0) / (a + b + 2.0):
        return 0.5 * front * _betacf(a, b, z) / a
    return 0.5 * (1.0 - front * _betacf(b, a, one_minus_z) / b)


def _check_df(df: float) -> float:
    df = float(df)
    if not df > 0.0:  # also rejects nan
        raise ValueError(f"degrees of freedom must be positive, got {df}")
    return df


def t_cdf(x: float, df: float) -> float:
    """Student-t CDF P(T <= x) for any real x and real df > 0 (df = inf: the normal)."""
    df, x = _check_df(df), float(x)
    if math.isnan(x):
        return math.nan
    return 1.0 - _t_tail(x, df) if x >= 0 else _t_tail(-x, df)


def t_two_sided_p(t: float, df: float) -> float:
    """Two-sided p-value P(|T| >= |t|), computed from the tail (exact for tiny p)."""
    df, t = _check_df(df), float(t)
    if math.isnan(t):
        return math.nan
    return min(1.0, 2.0 * _t_tail(abs(t), df))


def t_quantile(p: float, df: float) -> float:
    """The t with t_cdf(t, df) = p, for p in (0, 1), by bisection on the tail probability
    (to the last bit of the float)."""
    df, p = _check_df(df), float(p)
    if not 0.0 < p < 1.0:
        raise ValueError(f"quantile level must lie in (0, 1), got {p}")
    if p == 0.5:
        return 0.0
    q = min(p, 1.0 - p)  # 1 - p is exact for p >= 0.5
    lo, hi = 0.0, 1.0
    while _t_tail(hi, df) > q:
        lo, hi = hi, 2.0 * hi
    while True:
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if _t_tail(mid, df) > q else (lo, mid)
    t = 0.5 * (lo + hi)
    return t if p > 0.5 else -t


# ---------------------------------------------------------------------- section 6.1
def _values(values: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    out = np.asarray(values, dtype=np.float64).ravel()
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{what} must be finite, got {out.tolist()}")
    return out


def _t_summary(diff: float, se: float, df: float, level: float) -> dict[str, float]:
    """Interval diff +- t_{1-(1-level)/2, df} se and the two-sided p of diff / se. With
    se == 0 the interval has zero width and p is 0 (diff != 0) or 1 (diff == 0)."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    if se == 0.0:
        return {"low": diff, "high": diff, "p": 0.0 if diff != 0.0 else 1.0}
    half = t_quantile(1.0 - (1.0 - level) / 2.0, df) * se
    return {"low": diff - half, "high": diff + half, "p": t_two_sided_p(diff / se, df)}


def welch(
    a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, level: float = 0.95
) -> dict[str, Any] | None:
    """Section 6.1: Welch's t for A - B over per-seed values (D, se with ddof-1 variances,
    Welch-Satterthwaite df, the ``level`` interval and the two-sided p); None when a side
    has fewer than 2 values. When both variances are 0, df is n_a + n_b - 2 (Welch's df in
    the limit of equal variances with equal n) and the interval has zero width."""
    a, b = _values(a, "a"), _values(b, "b")
    if a.size < 2 or b.size < 2:
        return None
    mean_a, mean_b = float(a.mean()), float(b.mean())
    va, vb = float(a.var(ddof=1)) / a.size, float(b.var(ddof=1)) / b.size
    diff, se = mean_a - mean_b, math.sqrt(va + vb)
    if va + vb > 0.0:
        df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    else:
        df = float(a.size + b.size - 2)
    return {
        "diff": diff,
        "se": se,
        "df": df,
        **_t_summary(diff, se, df, level),
        "n_a": int(a.size),
        "n_b": int(b.size),
        "mean_a": mean_a,
        "mean_b": mean_b,
    }


def hierarchical_bootstrap(
    a: np.ndarray,
    b: np.ndarray,
    resamples: int = 10_000,
    seed: int = 0,
    level: float = 0.95,
) -> dict[str, float]:
    """Section 6.1's sensitivity analysis: hierarchical paired bootstrap of A - B over
    ``a`` [seeds_a, episodes] and ``b`` [seeds_b, episodes] (the same episodes in the same
    order). Each resample draws seeds with replacement per condition and one draw of
    episode indices shared by both conditions and every seed (the episode pairing); the
    statistic is the mean over resampled seeds of each seed's mean over the resampled
    episodes, A minus B. Percentile interval; ``diff`` is the estimate on the data."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or 0 in a.shape + b.shape:
        raise ValueError(f"need [seeds, episodes] arrays of one episode set: {a.shape}, {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("episode returns must be finite")
    if resamples < 1:
        raise ValueError(f"resamples must be positive, got {resamples}")
    rng = np.random.default_rng(seed)
    (seeds_a, episodes), seeds_b = a.shape, b.shape[0]
    pick_a = rng.integers(0, seeds_a, size=(resamples, seeds_a))
    pick_b = rng.integers(0, seeds_b, size=(resamples, seeds_b))
    pick_e = rng.integers(0, episodes, size=(resamples, episodes))
    # the shared episode draw as counts: every seed's resampled mean is then one product
    flat = (pick_e + episodes * np.arange(resamples)[:, None]).ravel()
    counts = np.bincount(flat, minlength=resamples * episodes).reshape(resamples, episodes)
    means_a, means_b = counts @ a.T / episodes, counts @ b.T / episodes  # [resamples, seeds]
    stats = np.take_along_axis(means_a, pick_a, axis=1).mean(axis=1) - np.take_along_axis(
        means_b, pick_b, axis=1
    ).mean(axis=1)
    low, high = np.quantile(stats, [(1.0 - level) / 2.0, 1.0 - (1.0 - level) / 2.0])
    return {"diff": float(a.mean() - b.mean()), "low": float(low), "high": float(high)}


# ---------------------------------------------------------------------- section 6.2
def holm(pvalues: dict[str, float]) -> dict[str, float]:
    """Section 6.2: Holm-adjusted p-values over the whole family, m = len(pvalues): with the
    p-values sorted ascending, p~_(i) = max over j <= i of min(1, (m - j + 1) p_(j)). The
    caller passes every comparison of the family, p = 1 for one not run, so m stays 11.
    Ties keep the given order (the adjusted values of tied p are equal either way)."""
    for name, p in pvalues.items():
        if not 0.0 <= p <= 1.0:  # also rejects nan
            raise ValueError(f"p-value of {name} must lie in [0, 1], got {p}")
    m = len(pvalues)
    adjusted, running = {}, 0.0
    for j, (name, p) in enumerate(sorted(pvalues.items(), key=lambda item: item[1]), start=1):
        running = max(running, min(1.0, (m - j + 1) * p))
        adjusted[name] = running
    return {name: adjusted[name] for name in pvalues}


# ---------------------------------------------------------------------- section 6.3
def delta(no_comms_y: Sequence[float] | np.ndarray, random_mean: float) -> float:
    """Section 6.3: delta(group) = 0.10 x (mean y of the no-comms seeds - the random
    policy's mean return on the same episodes)."""
    return 0.10 * (float(_values(no_comms_y, "no-comms y").mean()) - float(random_mean))


Verdict = Literal["holds", "contradicted (reversed)", "contradicted (no benefit)", "not decided"]


def comparison_verdict(
    result: dict[str, Any] | None,
    adjusted_p: float,
    delta: float,
    m: int = 11,
    alpha: float = 0.05,
) -> Verdict:
    """Section 6.3, first matching line wins: significant (Holm p~ < alpha) and D > 0 holds,
    significant and D < 0 is reversed; else an upper bound of the two-sided 1 - alpha/m
    (Bonferroni) Welch interval below ``delta`` is no benefit; else not decided. ``result``
    is ``welch``'s dict, or None for a comparison not run or given p = 1 by 6.2 (fewer
    than 5 seeds finished): such a comparison is never decided, whatever its data say."""
    if result is None:
        return "not decided"
    diff = result["diff"]
    if adjusted_p < alpha and diff > 0:
        return "holds"
    if adjusted_p < alpha and diff < 0:
        return "contradicted (reversed)"
    high = _t_summary(diff, result["se"], result["df"], 1.0 - alpha / m)["high"]
    if high < delta:
        return "contradicted (no benefit)"
    return "not decided"


# ---------------------------------------------------------------------- section 6.4
def threshold_verdict(
    errors: Sequence[float] | np.ndarray,
    thresholds: Sequence[float] | np.ndarray,
    claimed: Literal["below", "above"],
    expected: int = 5,
) -> Literal["holds", "contradicted", "not decided"]:
    """Section 6.4, per codec seed: e_s against its own tau_s. Holds when all ``expected``
    seeds are strictly on the claimed side; contradicted when at least 3 of 5 (a majority
    of ``expected``: expected // 2 + 1) are not, which fewer seeds than expected can
    already settle; otherwise (also with seeds missing and no such majority) not decided.
    e_s == tau_s is not on the claimed side (the rule's inequalities are strict)."""
    e, tau = _values(errors, "errors"), _values(thresholds, "thresholds")
    if e.size != tau.size:
        raise ValueError(f"{e.size} errors but {tau.size} thresholds")
    if e.size > expected:
        raise ValueError(f"{e.size} seeds, more than the {expected} expected")
    if claimed not in ("below", "above"):
        raise ValueError(f"claimed must be 'below' or 'above', got {claimed!r}")
    right = int(np.count_nonzero(e < tau if claimed == "below" else e > tau))
    wrong = e.size - right
    if wrong >= expected // 2 + 1:
        return "contradicted"
    if right == expected:
        return "holds"
    return "not decided"


# ---------------------------------------------------------------------- section 3
def _window_mean(R: np.ndarray, steps_per_iteration: int, end: int, window: int) -> float:
    """Mean of R(i) over the iterations i (1-based) whose end step i x steps lies in
    (end - window, end]."""
    ends = steps_per_iteration * np.arange(1, R.size + 1)
    inside = (ends > end - window) & (ends <= end)
    if not inside.any():
        raise ValueError(f"no iteration ends in ({end - window}, {end}]")
    return float(R[inside].mean())


def plateau(
    R: Sequence[float] | np.ndarray,
    steps_per_iteration: int,
    t: int,
    window: int = 500_000,
    fraction: float = 0.05,
) -> dict[str, Any]:
    """Section 3's plateau rule at t. ``R[i - 1]`` is R(i), the seed-mean training return of
    iteration i. W(t) is R's mean over iterations ending in (t - window, t], R0 = R(1);
    fired when gain = W(t) - W(t - window) <= fraction x (W(t) - R0). "A drop counts as a
    plateau" is also applied where W(t) <= R0 (the 5% bound is then negative): a gain <= 0
    fires as well. Needs every iteration that ends by t."""
    R = _values(R, "R")
    if steps_per_iteration < 1 or window < steps_per_iteration:
        raise ValueError(f"window {window} must hold iterations of {steps_per_iteration} steps")
    if R.size < t // steps_per_iteration:
        raise ValueError(f"R has {R.size} iterations, t = {t} needs {t // steps_per_iteration}")
    W = _window_mean(R, steps_per_iteration, t, window)
    W_prev = _window_mean(R, steps_per_iteration, t - window, window)
    R0 = float(R[0])
    gain, threshold = W - W_prev, fraction * (W - R0)
    return {
        "t": int(t),
        "W": W,
        "W_prev": W_prev,
        "R0": R0,
        "gain": gain,
        "threshold": threshold,
        "fired": bool(gain <= max(threshold, 0.0)),
    }


def budget_from_plateau(
    R: Sequence[float] | np.ndarray,
    steps_per_iteration: int,
    start: int = 2_000_000,
    step: int = 500_000,
    cap: int = 6_000_000,
) -> dict[str, Any]:
    """Section 3's budget B(group): the first t in start, start + step, ..., cap at which
    the no-comms curve ``R`` has plateaued (``plateau`` with window ``step``). While the
    data end before the next t to check, B is None and ``next_t`` names that t. A curve
    that never fires by the cap gets B = cap with ``plateaued`` False ("baseline not
    plateaued")."""
    R = _values(R, "R")
    if step < 1 or cap < start or (cap - start) % step:
        raise ValueError(f"the cap {cap} must lie on the grid {start} + k x {step}")
    checked: list[dict[str, Any]] = []
    for t in range(start, cap + 1, step):
        if R.size < t // steps_per_iteration:
            return {"B": None, "plateaued": False, "checked": checked, "next_t": t}
        checked.append(plateau(R, steps_per_iteration, t, window=step))
        if checked[-1]["fired"]:
            return {"B": t, "plateaued": True, "checked": checked, "next_t": None}
    return {"B": cap, "plateaued": False, "checked": checked, "next_t": None}


# ---------------------------------------------------------------------- section 5
def onset(windows: Sequence[tuple[int, dict[str, Any] | None]]) -> int | None:
    """Section 5's onset for 1b: the end of the first window from which the Welch interval
    of A - B (computed at 95% by the caller) lies above 0 in that window and every later
    one; None when the last window's does not. A window without a result (None) counts
    as not above 0."""
    ordered = sorted(windows, key=lambda item: item[0])
    ends = [end for end, _ in ordered]
    if len(set(ends)) != len(ends):
        raise ValueError(f"window ends repeat: {ends}")
    first = None
    for end, result in reversed(ordered):
        if result is None or not result["low"] > 0:
            break
        first = end
    return first


def paired_t(
    x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, level: float = 0.95
) -> dict[str, Any] | None:
    """Section 5's paired t over seeds of x - y (one policy evaluated twice: the exp. 4
    deployment costs), df = n - 1; None with fewer than 2 pairs. A zero spread gives a
    zero-width interval and p = 0 (or 1 when the mean difference is 0)."""
    x, y = _values(x, "x"), _values(y, "y")
    if x.size != y.size:
        raise ValueError(f"paired values need equal lengths, got {x.size} and {y.size}")
    if x.size < 2:
        return None
    d = x - y
    diff, se, df = float(d.mean()), float(d.std(ddof=1)) / math.sqrt(d.size), d.size - 1
    return {"diff": diff, "se": se, "df": df, **_t_summary(diff, se, df, level), "n": int(d.size)}
