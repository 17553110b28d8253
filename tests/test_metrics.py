"""Metrics against closed forms and scipy's reference statistics."""

import numpy as np
import pytest
from scipy import stats

from hybridorbit.closedloop.metrics import (
    paired_one_tailed_t,
    percentiles,
    success_interval,
    summarize,
    total_variation,
)


def test_summary_interval_matches_t_distribution():
    x = np.array([1.0, 2.0, 4.0, 7.0, 11.0])
    s = summarize(x)
    low, high = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert s.mean == pytest.approx(5.0)
    assert s.std == pytest.approx(np.std(x, ddof=1))
    assert (s.ci_low, s.ci_high) == pytest.approx((low, high))


def test_summary_ignores_non_finite_and_handles_empty():
    assert summarize([1.0, np.nan, 3.0]).n == 2
    assert np.isnan(summarize([]).mean)


def test_wilson_interval_closed_form_at_zero_successes():
    # Wilson (1927): with no success, the upper bound is z^2 / (n + z^2).
    z = stats.norm.ppf(0.975)
    low, high = success_interval([False] * 20)
    assert low == pytest.approx(0.0, abs=1e-12)
    assert high == pytest.approx(z**2 / (20 + z**2))


def test_paired_t_detects_a_consistent_saving():
    rng = np.random.default_rng(0)
    b = rng.normal(150.0, 10.0, 20)
    a = b - 5.0 + rng.normal(0.0, 1.0, 20)
    t, p = paired_one_tailed_t(a, b)
    d = a - b
    assert t == pytest.approx(d.mean() / (d.std(ddof=1) / np.sqrt(len(d))))
    assert p < 1e-6
    _, p_reverse = paired_one_tailed_t(b, a)
    assert p_reverse > 0.99


def test_paired_t_rejects_unequal_shapes():
    with pytest.raises(ValueError, match="equal shapes"):
        paired_one_tailed_t([1.0, 2.0], [1.0])


def test_percentiles_and_total_variation():
    assert percentiles(range(101)) == {"p50": 50.0, "p99": 99.0}
    commands = np.array([[0, 0, 0], [1, 0, 0], [1, -1, 0]], dtype=float)
    assert total_variation(commands) == 2.0
