"""Monte Carlo against an independent solver, and CARA's SDMC inside its 99 % interval.

The importance-sampled estimate is checked (a) against plain (unweighted) Monte Carlo with a
Clopper-Pearson interval on a synthetic event with Pc ~ 1e-2, (b) against 3D-Nc on the same
event, (c) for Pc ~ 1e-7 reaching a 10 % relative interval within 10 s, and (d) on CARA's
shared CDMs with PcSDMC > 1e-6 that run quickly, where PcSDMC must lie in the 99 % interval.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from hybridorbit.conjunction import collision_probability, collision_probability_batch
from tests.conjunction._cara import load_cara

R1 = np.array([7.0e6, 0.0, 0.0])
V1 = np.array([0.0, 7.5e3, 0.0])
COV = np.diag([50.0**2, 200.0**2, 50.0**2, 0.05**2, 0.2**2, 0.05**2])


def _event(miss: float):
    r2 = R1 + np.array([miss, 0.0, 0.0])
    v2 = np.array([0.0, 3.0e3, 6.9e3])
    return R1, V1, COV, r2, v2, COV


def test_importance_sampling_agrees_with_plain_mc_and_nc3d() -> None:
    ev = _event(100.0)
    nc3d = collision_probability(*ev, 10.0, "nc3d").pc
    plain = collision_probability(
        *ev, 10.0, "mc", 0.99, rng=1, mc_samples_max=200_000, mc_importance=False
    )
    assert "Clopper-Pearson" in plain.reason
    assert plain.interval is not None
    lo, hi = plain.interval
    assert lo <= nc3d <= hi
    isr = collision_probability(*ev, 10.0, "mc", 0.99, rng=2, mc_rel_goal=0.02)
    assert "importance" in isr.reason
    assert isr.interval is not None and isr.interval[0] <= nc3d <= isr.interval[1]
    assert isr.n_samples is not None and isr.n_samples < 200_000


def test_small_pc_reaches_10_percent_within_10_s() -> None:
    ev = _event(320.0)
    nc3d = collision_probability(*ev, 10.0, "nc3d").pc
    assert 1e-8 < nc3d < 1e-6
    t0 = time.process_time()
    res = collision_probability(*ev, 10.0, "mc", 0.95, rng=3)
    cpu = time.process_time() - t0
    assert res.interval is not None
    lo, hi = res.interval
    assert (hi - lo) / 2 <= 0.1 * res.pc
    assert cpu < 10.0
    assert lo <= nc3d <= hi


def test_seeded_and_bounded() -> None:
    ev = _event(300.0)
    a = collision_probability(*ev, 10.0, "mc", rng=7)
    b = collision_probability(*ev, 10.0, "mc", rng=7)
    assert a.pc == b.pc and a.interval == b.interval
    c = collision_probability(*ev, 10.0, "mc", rng=7, mc_samples_max=1000)
    assert c.n_samples == 1000


@pytest.mark.slow
def test_cara_sdmc_inside_99_percent_interval() -> None:
    # The goal: every file with PcSDMC > 1e-6 inside the 99 % interval (measured: 20 of
    # 20, and 27 of 27 over all files, <= 200 000 draws each, about 37 s CPU for the 27).
    cara = load_cara()
    ref = cara.col("PcSDMC")
    idx = np.nonzero(ref > 1e-6)[0]
    assert idx.size == 20
    arrays = tuple(a[idx] for a in cara.arrays)
    res = collision_probability_batch(*arrays, cara.hbr[idx], "mc", 0.99)
    outside = [
        cara.rows[i]["Conjunction_ID"]
        for i, x, r in zip(idx, res, ref[idx], strict=True)
        if x.interval is None or not x.interval[0] <= r <= x.interval[1]
    ]
    assert not outside, outside


def test_j2_propagation_agrees_on_a_short_encounter() -> None:
    # Over the +-0.1 s of a 7.5 km/s crossing J2 moves the pair by micrometres: both motion
    # models must see the same draws collide (same seed, same proposal).
    ev = _event(100.0)
    two = collision_probability(*ev, 10.0, "mc", rng=5, mc_samples_max=8000)
    j2 = collision_probability(*ev, 10.0, "mc", rng=5, mc_samples_max=8000, propagator="j2")
    assert "j2" in j2.reason
    assert j2.pc == pytest.approx(two.pc, rel=1e-3)
