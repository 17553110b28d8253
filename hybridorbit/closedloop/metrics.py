"""Per-episode figures and their aggregates with 95% intervals; paired tests between methods."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

# scipy.stats is imported inside the functions that use it: importing it costs ~0.5 s, more than
# the rest of `python -m hybridorbit.run --help` together (tests/test_startup.py).


BAD_END_REASONS = ("collision", "altitude_floor", "propellant_exhausted", "deadline_missed")
"""Episode end reasons that fail a mission whatever else it met."""


def is_bad_end(reason: str) -> bool:
    """A failing end: one of `BAD_END_REASONS`, or ``error: ...`` (the member's own parts
    raised in the lockstep loop)."""
    return reason.startswith("error") or reason in BAD_END_REASONS


@dataclass(frozen=True)
class Summary:
    """Mean, sample std and the 95% Student-t confidence interval of the mean."""

    mean: float
    std: float
    ci_low: float
    ci_high: float
    n: int

    def as_dict(self) -> dict[str, float]:
        """Plain dict for JSON and CSV."""
        return {
            "mean": self.mean,
            "std": self.std,
            "ci95_low": self.ci_low,
            "ci95_high": self.ci_high,
            "n": self.n,
        }


def summarize(values: ArrayLike, confidence: float = 0.95) -> Summary:
    """Mean, std (ddof=1) and the t-interval of the mean of finite ``values``."""
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return Summary(float("nan"), float("nan"), float("nan"), float("nan"), 0)
    mean = float(np.mean(x))
    if n == 1:
        return Summary(mean, 0.0, mean, mean, 1)
    std = float(np.std(x, ddof=1))
    from scipy import stats

    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * std / np.sqrt(n)
    return Summary(mean, std, mean - half, mean + half, n)


def success_interval(successes: Sequence[bool], confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a success rate (Wilson 1927): honest at 0 % and 100 %."""
    n = len(successes)
    if n == 0:
        return float("nan"), float("nan")
    p = float(np.mean(successes))
    from scipy import stats

    z = float(stats.norm.ppf(0.5 + confidence / 2))
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return float(centre - half), float(centre + half)


def paired_one_tailed_t(a: ArrayLike, b: ArrayLike) -> tuple[float, float]:
    """Paired t-test of H1: mean(a) < mean(b) over the same sequences. Returns (t, p).

    Pairs where either value is non-finite are dropped; fewer than two pairs give NaN.
    """
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(f"paired samples need equal shapes, got {x.shape} and {y.shape}")
    keep = np.isfinite(x) & np.isfinite(y)
    if keep.sum() < 2:
        return float("nan"), float("nan")
    from scipy import stats

    result = stats.ttest_rel(x[keep], y[keep], alternative="less")
    return float(result.statistic), float(result.pvalue)


def percentiles(values: Iterable[float], qs: Sequence[float] = (50, 99)) -> dict[str, float]:
    """Named percentiles, e.g. {"p50": ..., "p99": ...}; NaN for an empty sample."""
    x = np.asarray(list(values), dtype=np.float64)
    if x.size == 0:
        return {f"p{q:g}": float("nan") for q in qs}
    return {f"p{q:g}": float(np.percentile(x, q)) for q in qs}


def total_variation(commands: ArrayLike) -> float:
    """Sum over steps of |a_t - a_{t-1}|_1 for a (T, 3) command history (control smoothness)."""
    a = np.asarray(commands, dtype=np.float64)
    if a.shape[0] < 2:
        return 0.0
    return float(np.abs(np.diff(a, axis=0)).sum())


def aggregate(episodes: Sequence[Mapping[str, float]], keys: Sequence[str]) -> dict[str, dict]:
    """Summaries of the named per-episode figures across ``episodes``."""
    return {k: summarize([float(e.get(k, np.nan)) for e in episodes]).as_dict() for k in keys}
