"""Interface behaviour: validation, null object, no-thrust windows, records, counters."""

import numpy as np
import pytest

from hybridorbit.safety import (
    CBFSafetyFilter,
    Obstacles,
    PassThroughFilter,
    SafetyConfig,
    SafetyCounters,
    rtn_basis,
)

R0 = np.array([6878.0e3, 0.0, 0.0])
V0 = np.array([0.0, 7612.6, 0.0])
MASS = 500.0


def _incoming(dist=400.0, speed=2.0):
    """One proximity object straight ahead along T, closing."""
    return Obstacles([[0.0, dist, 0.0]], [[0.0, -speed, 0.0]], [2.0])


def test_rtn_basis_is_orthonormal_and_right_handed():
    rng = np.random.default_rng(1)
    for _ in range(20):
        r, v = rng.normal(size=3) * 7e6, rng.normal(size=3) * 7e3
        c = rtn_basis(r, v)
        np.testing.assert_allclose(c @ c.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(np.cross(c[0], c[1]), c[2], atol=1e-12)
        np.testing.assert_allclose(c[0], r / np.linalg.norm(r), atol=1e-12)
        assert c[1] @ v > 0.0  # T points along the motion


@pytest.mark.parametrize(
    "kwargs",
    [
        {"f_max_n": 0.0},
        {"f_max_n": -1.0},
        {"gamma_crossing": 1.5},
        {"norm_limit_n": -2.0},
        {"backend": "gurobi"},
        {"corridor_alt_min_m": 6e5, "corridor_alt_max_m": 5e5},
        {"deviation_weights_rtn": (1.0, 0.0, 1.0)},
    ],
)
def test_bad_config_raises_value_error(kwargs):
    with pytest.raises(ValueError, match="SafetyConfig"):
        SafetyConfig(**kwargs)


def test_bad_obstacles_raise_value_error():
    with pytest.raises(ValueError, match="radius"):
        Obstacles([[1.0, 0, 0]], [[0.0, 0, 0]], [-1.0])
    with pytest.raises(ValueError, match="rel_position"):
        Obstacles([[1.0, 0]], [[0.0, 0, 0]], [1.0])
    with pytest.raises(ValueError, match="rel_velocity"):
        Obstacles([[1.0, 0, 0]], [[0.0, 0, 0], [0, 0, 0]], [1.0])
    with pytest.raises(ValueError, match="finite"):
        Obstacles([[np.nan, 0, 0]], [[0.0, 0, 0]], [1.0])
    with pytest.raises(ValueError, match="kind"):
        Obstacles([[1.0, 0, 0]], [[0.0, 0, 0]], [1.0], kind=["sideways"])
    with pytest.raises(ValueError, match="covariance"):
        Obstacles([[1.0, 0, 0]], [[0.0, 0, 0]], [1.0], covariance=np.eye(3))


def test_indefinite_covariance_and_negative_time_to_ca_are_refused():
    indefinite = np.array([[[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])  # eig -1
    with pytest.raises(ValueError, match=r"Obstacles\.covariance.*positive semi-definite"):
        Obstacles([[1.0, 0, 0]], [[0.0, 0, 0]], [1.0], covariance=indefinite)
    with pytest.raises(ValueError, match=r"Obstacles\.time_to_ca.*-5.*>= 0"):
        Obstacles([[1.0, 0, 0]], [[0.0, 0, 0]], [1.0], time_to_ca=[-5.0], miss_vector=[[0, 0, 0]])
    # rounding-level negative eigenvalues of a PSD matrix are accepted
    q = np.random.default_rng(0).normal(size=(3, 2))
    Obstacles([[1.0, 0, 0]], [[0.0, 0, 0]], [1.0], covariance=(q @ q.T)[None])
    Obstacles([[1.0, 0, 0]], [[0.0, 0, 0]], [1.0], time_to_ca=[0.0], miss_vector=[[1, 0, 0]])


def test_bad_call_arguments_raise_value_error():
    flt = CBFSafetyFilter()
    with pytest.raises(ValueError, match="u_nominal_rtn"):
        flt.filter([0.0, 0.0], R0, V0, MASS)
    with pytest.raises(ValueError, match="mass"):
        flt.filter([0.0, 0.0, 0.0], R0, V0, -1.0)
    with pytest.raises(ValueError, match="r"):
        flt.filter([0.0, 0.0, 0.0], R0[:2], V0, MASS)
    with pytest.raises(ValueError, match="RTN"):
        flt.filter([0.0, 0.0, 0.0], R0, R0, MASS)
    with pytest.raises(ValueError, match="dt"):
        flt.filter([0.0, 0.0, 0.0], R0, V0, MASS, dt=0.0)
    with pytest.raises(ValueError, match="finite"):
        flt.filter([0.0, 0.0, 0.0], [np.inf, 0.0, 0.0], V0, MASS)


def test_nonfinite_nominal_gives_bounded_flagged_command():
    flt = CBFSafetyFilter(SafetyConfig(dt_s=5.0))
    for obs in (None, _incoming(300.0, 3.0)):
        a, rec = flt.filter([np.nan, 0.3, np.inf], R0, V0, MASS, obs)
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
        assert rec.fallback and rec.status == "nonfinite_nominal"
    # with an incoming object, the replacement command brakes (pushes away from it, -T)
    assert a[1] < 0.0


def test_no_thrust_window_forces_zero():
    flt = CBFSafetyFilter()
    a, rec = flt.filter([0.5, -1.0, 0.2], R0, V0, MASS, _incoming(), no_thrust=True)
    np.testing.assert_array_equal(a, np.zeros(3))
    assert rec.status == "no_thrust" and rec.active
    a, rec = PassThroughFilter().filter([0.5, -1.0, 0.2], R0, V0, MASS, no_thrust=True)
    np.testing.assert_array_equal(a, np.zeros(3))


def test_pass_through_clips_and_is_inactive():
    a, rec = PassThroughFilter().filter([2.0, -0.5, -3.0], R0, V0, MASS, _incoming(210.0, 5.0))
    np.testing.assert_array_equal(a, [1.0, -0.5, -1.0])
    assert not rec.active and not rec.relaxed and rec.status == "pass_through"
    f, _ = PassThroughFilter().filter_eci([0.0, 100.0, 0.0], R0, V0, MASS)
    np.testing.assert_allclose(f, [0.0, 20.0, 0.0])


def test_nominal_safe_is_returned_bit_for_bit():
    flt = CBFSafetyFilter()
    far = Obstacles([[5e4, 0, 0]], [[0.0, 0.1, 0]], [1.0])
    u = np.array([0.123456789, -0.987654321, 0.5])
    a, rec = flt.filter(u, R0, V0, MASS, far)
    np.testing.assert_array_equal(a, u)
    assert not rec.active and rec.status == "nominal_safe" and rec.iterations == 0


def test_filter_eci_matches_filter_rtn():
    flt = CBFSafetyFilter(SafetyConfig(dt_s=5.0))
    c = rtn_basis(R0 + 1e3, V0 + 1.0)
    u = np.array([0.0, 1.0, 0.2])
    a, _ = flt.filter(u, R0 + 1e3, V0 + 1.0, MASS, _incoming(300.0, 2.0))
    f, _ = flt.filter_eci(20.0 * c.T @ u, R0 + 1e3, V0 + 1.0, MASS, _incoming(300.0, 2.0))
    np.testing.assert_allclose(f, 20.0 * c.T @ a, atol=1e-9)


def test_intervention_record_and_counters():
    flt = CBFSafetyFilter(SafetyConfig(dt_s=5.0))
    counters = SafetyCounters()
    # accelerating at an object 400 m ahead closing at 2 m/s: the filter must brake
    a, rec = flt.filter([0.0, 1.0, 0.0], R0, V0, MASS, _incoming(400.0, 2.0))
    counters.update(rec)
    assert rec.active and a[1] < 1.0 and "proximity[0]" in rec.active_constraints
    assert rec.deviation_n == pytest.approx(20.0 * np.linalg.norm(a - [0, 1, 0]))
    # 205 m ahead closing at 5 m/s cannot be stopped in time with 0.04 m/s^2: relaxed
    a, rec = flt.filter([0.0, 0.0, 0.0], R0, V0, MASS, _incoming(205.0, 5.0))
    counters.update(rec)
    assert rec.relaxed and rec.slack_proximity > 0.0 and not rec.fallback
    np.testing.assert_allclose(a, [0.0, -1.0, 0.0], atol=1e-6)  # brakes flat out
    _, rec = flt.filter([0.0, 0.0, 0.0], R0, V0, MASS)
    counters.update(rec)
    d = counters.as_dict()
    assert d["calls"] == 3 and d["interventions"] == 2 and d["relaxations"] == 1
    assert d["fallbacks"] == 0 and 0.0 < d["solve_time_p50_s"] <= d["solve_time_p99_s"]
    counters.reset()
    assert counters.calls == 0 and counters.solve_time_p50_s == 0.0


def test_kind_auto_uses_speed_threshold_and_override():
    flt = CBFSafetyFilter()
    slow = Obstacles([[0, 2e4, 0]], [[0, -5.0, 0]], [1.0])
    fast = Obstacles([[0, 2e4, 0]], [[0, -500.0, 0]], [1.0])
    assert flt.filter([0, 0, 0], R0, V0, MASS, slow)[1].n_proximity == 1
    assert flt.filter([0, 0, 0], R0, V0, MASS, fast)[1].n_crossing == 1
    forced = Obstacles([[0, 2e4, 0]], [[0, -5.0, 0]], [1.0], kind=["crossing"])
    assert flt.filter([0, 0, 0], R0, V0, MASS, forced)[1].n_crossing == 1
    # receding crossing object (closest approach behind us): no barrier
    gone = Obstacles([[0, 2e4, 0]], [[0, 500.0, 0]], [1.0])
    assert flt.filter([0, 0, 0], R0, V0, MASS, gone)[1].n_crossing == 0


def test_more_obstacles_than_reserved_rows_rebuilds():
    flt = CBFSafetyFilter(SafetyConfig(max_obstacles=2, dt_s=5.0))
    rng = np.random.default_rng(3)
    k = 7
    dirs = rng.normal(size=(k, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    obs = Obstacles(dirs * 400.0, -dirs * 1.5, np.zeros(k))
    a, rec = flt.filter([1.0, 1.0, 1.0], R0, V0, MASS, obs)
    assert rec.n_proximity == k and np.all(np.isfinite(a))


def test_norm_limit_polytope_is_inner_and_its_conservatism_is_reported():
    cfg = SafetyConfig(norm_limit_n=15.0, dt_s=5.0)
    flt = CBFSafetyFilter(cfg)
    assert 0.05 < flt.norm_conservatism < 0.06  # 64 facets: 5.8 %
    assert flt.norm_inner_radius_n == pytest.approx(15.0 * (1 - flt.norm_conservatism))
    rng = np.random.default_rng(5)
    for _ in range(50):
        u = rng.uniform(-1, 1, 3)
        a, _ = flt.filter(u, R0, V0, MASS, _incoming(rng.uniform(250, 600), 2.0))
        assert np.linalg.norm(20.0 * a) <= 15.0 + 1e-6
    # along a unit direction the polytope reaches at least the inner radius
    a, _ = flt.filter([0.0, 0.0, 1.0], R0, V0, MASS)
    assert 20.0 * np.linalg.norm(a) >= flt.norm_inner_radius_n - 1e-6


def test_check_failure_falls_back_to_bounded_closed_form(monkeypatch):
    flt = CBFSafetyFilter(SafetyConfig(dt_s=5.0))

    def broken(warm):  # a solver that "succeeds" with garbage, OSQP's known trap
        return np.full(flt._n, 7.0), "solved", 3

    monkeypatch.setattr(flt, "_solve", broken)
    a, rec = flt.filter([0.0, 1.0, 0.0], R0, V0, MASS, _incoming(400.0, 2.0))
    assert rec.fallback and rec.status == "fallback"
    assert np.all(np.abs(a) <= 1.0) and np.all(np.isfinite(a))
    assert a[1] < 1.0  # the closed form still serves the barrier (no acceleration at it)


def test_qpsolvers_backend_matches_osqp():
    pytest.importorskip("qpsolvers")
    rng = np.random.default_rng(11)
    fo = CBFSafetyFilter(SafetyConfig(dt_s=5.0))
    fq = CBFSafetyFilter(SafetyConfig(dt_s=5.0, backend="qpsolvers:clarabel"))
    for _ in range(10):
        u = rng.uniform(-1, 1, 3)
        obs = _incoming(rng.uniform(250.0, 500.0), rng.uniform(0.5, 2.5))
        a1, _ = fo.filter(u, R0, V0, MASS, obs)
        a2, _ = fq.filter(u, R0, V0, MASS, obs)
        np.testing.assert_allclose(a1, a2, atol=1e-5)


def test_corridor_pushes_back_from_the_lower_bound():
    alt = np.linalg.norm(R0) - 6378137.0
    cfg = SafetyConfig(corridor_alt_min_m=alt - 300.0, corridor_alt_max_m=alt + 5e3, dt_s=10.0)
    flt = CBFSafetyFilter(cfg)
    v_down = V0 + np.array([-3.0, 0.0, 0.0])  # sinking at 3 m/s, 300 m above the floor
    a, rec = flt.filter([-1.0, 0.0, 0.0], R0, v_down, MASS)
    assert rec.active and a[0] > 0.0 and "corridor_low" in rec.active_constraints
    a, rec = flt.filter([0.0, 0.0, 0.0], R0, V0, MASS)  # circular, mid-corridor: untouched
    assert not rec.active
