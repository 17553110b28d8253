"""BatchOrbitUKF and BatchNavigator against OrbitUKF / Navigator run alone, member by member.

Facts from outside the code under test: each member must equal an ``OrbitUKF`` (filterpy's
``UnscentedKalmanFilter``) or a ``Navigator`` run alone on the same inputs; the chi-square
distribution of the NEES of a consistent filter (Bar-Shalom et al. 2001 sec. 5.4) over a J2
truth trajectory (tests/estimation/harness.py).

Tolerances: position 1e-6 m, velocity 1e-9 m/s, scale states 1e-9 relative, covariance 1e-9
relative to its largest entry; counters and outcomes exact. Measured on the development
machine over these sequences: 0 m, 9e-13 m/s, 3e-13 and 7e-12. Not bit-for-bit only because
the batch ages stored gated fixes on propagate's array kernel (numpy ``exp``) where OrbitUKF,
holding a single fix, takes the one-state float path (``math.exp``): a last-bit difference
that the filter carries on (hybridorbit/estimation/batch_ukf.py explains why the batch never
takes the float path). Predict and update are otherwise bit-identical here (stacked LAPACK /
BLAS calls per member); the tolerance also covers a BLAS build whose stacked ``matmul``
rounds differently from filterpy's ``np.dot``. The N- and order-independence tests compare
members of different batches and are exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from hybridorbit.astro.dynamics import ForceModel, propagate
from hybridorbit.estimation import (
    BatchNavigator,
    BatchOrbitUKF,
    DebrisMeasurement,
    Navigator,
    OrbitUKF,
    SensorConfig,
    UKFConfig,
)
from hybridorbit.estimation.ukf import DU_M, VU_MPS
from hybridorbit.mission.estimate import NavigationEstimate
from tests.estimation.harness import (
    ORBIT_S,
    P0,
    assert_consistent,
    initial_truth,
    run_monte_carlo,
)

COV = SensorConfig().own_covariance
TRUTH_FM = ForceModel(density_scale=1.5, j2_scale=1.2)
N_STEPS = 60
POS_TOL_M, VEL_TOL_MPS, REL_TOL = 1e-6, 1e-9, 1e-9


@dataclass
class Stream:
    """One member's inputs: initial estimate, when it stops, and per step (dt, thrust, z)."""

    x0: np.ndarray
    stop: int
    steps: list[tuple[float, np.ndarray, object]] = field(default_factory=list)


def _stream(seed: int, member: int, n_steps: int = N_STEPS) -> Stream:
    """Random inputs of one member from its own generator: dt in 10-60 s, random burns,
    dropouts, single outliers, bursts of random outliers (no consistent majority), a sensor
    jump of 20 km (a consistent run: re-initialisation), an under-reported noise stretch (the
    window-NIS monitor), malformed fixes, and an early stop."""
    rng = np.random.default_rng([seed, member])
    truth = initial_truth(1, rng)
    x0 = truth[0].copy()
    x0[:6] += rng.multivariate_normal(np.zeros(6), P0)
    stop = int(rng.integers(n_steps // 2, n_steps)) if member % 3 else n_steps
    s = Stream(x0, stop=stop)
    kind = member % 4
    jump_at = int(rng.integers(5, 25)) if kind == 1 else n_steps
    burst_at = int(rng.integers(5, 30)) if kind == 2 else -100
    noisy_from = 3 if kind == 3 else n_steps
    for k in range(n_steps):
        dt = float(rng.choice([10.0, 30.0, 30.0, 30.0, 45.0, 60.0]))
        thrust = rng.uniform(-20.0, 20.0, 3) if rng.random() < 0.3 else np.zeros(3)
        truth = propagate(truth, thrust[None], dt, 3, TRUTH_FM)
        noise = np.r_[10.0 * rng.standard_normal(3), 0.05 * rng.standard_normal(3)]
        z = truth[0, :6] + noise * (3.0 if k >= noisy_from else 1.0)
        if k >= jump_at:
            z = z + np.r_[20e3 * truth[0, :3] / np.linalg.norm(truth[0, :3]), 0.0, 0.0, 0.0]
        u = rng.random()
        meas: object = (z, COV)
        if burst_at <= k < burst_at + 6:
            meas = (z + np.r_[rng.normal(0.0, 5e3, 3), 0.0, 0.0, 0.0], COV)
        elif u < 0.12:
            meas = None
        elif u < 0.18:
            meas = (z + np.r_[rng.normal(0.0, 3e3, 3), 0.0, 0.0, 0.0], COV)
        elif u < 0.20:
            meas = (z * np.nan, COV)
        elif u < 0.22:
            meas = (z, -np.eye(6))
        s.steps.append((dt, thrust, meas))
    return s


def _inputs(streams: list[Stream], k: int) -> tuple[np.ndarray, ...]:
    act = np.array([k < s.stop for s in streams])
    dt = np.array([s.steps[k][0] for s in streams])
    thrust = np.array([s.steps[k][1] for s in streams])
    has = np.array([s.steps[k][2] is not None for s in streams])
    z = np.zeros((len(streams), 6))
    r = np.broadcast_to(COV, (len(streams), 6, 6)).copy()
    for i, s in enumerate(streams):
        meas = s.steps[k][2]
        if isinstance(meas, tuple):
            z[i], r[i] = meas
    return act, dt, thrust, has, z, r


def _run_reference(s: Stream) -> tuple[list[np.ndarray], list[np.ndarray], list[str], OrbitUKF]:
    ukf = OrbitUKF()
    ukf.reset(s.x0, P0)
    xs, ps, outcomes = [], [], []
    for dt, thrust, meas in s.steps[: s.stop]:
        ukf.predict(dt, thrust)
        outcomes.append(ukf.update(None) if meas is None else ukf.update(*meas))  # type: ignore[misc]
        xs.append(ukf.kf.x.copy())
        ps.append(ukf.kf.P.copy())
    return xs, ps, outcomes, ukf


def _run_batch(streams: list[Stream]) -> tuple[np.ndarray, np.ndarray, np.ndarray, BatchOrbitUKF]:
    n = len(streams)
    batch = BatchOrbitUKF(n)
    batch.reset(np.array([s.x0 for s in streams]), P0)
    xs = np.full((N_STEPS, n, batch.n), np.nan)
    ps = np.full((N_STEPS, n, batch.n, batch.n), np.nan)
    outcomes = np.full((N_STEPS, n), "", dtype="<U13")
    for k in range(N_STEPS):
        act, dt, thrust, has, z, r = _inputs(streams, k)
        batch.predict(dt, thrust, act)
        out = batch.update(z, r, has, act)
        assert np.all(out[~act] == "inactive")
        xs[k, act], ps[k, act], outcomes[k, act] = batch.x[act], batch.P[act], out[act]
    return xs, ps, outcomes, batch


def _assert_close(x: np.ndarray, x_ref: np.ndarray, p: np.ndarray, p_ref: np.ndarray) -> None:
    """Filter-internal (canonical) states and covariances, compared in SI tolerances."""
    np.testing.assert_allclose(x[:3] * DU_M, x_ref[:3] * DU_M, rtol=0, atol=POS_TOL_M)
    np.testing.assert_allclose(x[3:6] * VU_MPS, x_ref[3:6] * VU_MPS, rtol=0, atol=VEL_TOL_MPS)
    np.testing.assert_allclose(x[6:], x_ref[6:], rtol=REL_TOL, atol=0)
    np.testing.assert_allclose(p, p_ref, rtol=0, atol=REL_TOL * np.abs(p_ref).max())


@pytest.fixture(scope="module")
def streams() -> list[Stream]:
    return [_stream(7, i) for i in range(24)]


@pytest.fixture(scope="module")
def batch_run(streams: list[Stream]) -> tuple[np.ndarray, np.ndarray, np.ndarray, BatchOrbitUKF]:
    return _run_batch(streams)


def test_each_member_equals_orbit_ukf_alone(
    streams: list[Stream], batch_run: tuple[np.ndarray, np.ndarray, np.ndarray, BatchOrbitUKF]
) -> None:
    xs, ps, outcomes, batch = batch_run
    seen: dict[str, int] = {}
    window_reinits = 0
    for i, s in enumerate(streams):
        x_ref, p_ref, out_ref, ukf = _run_reference(s)
        for k in range(s.stop):
            _assert_close(xs[k, i], x_ref[k], ps[k, i], p_ref[k])
        assert list(outcomes[: s.stop, i]) == out_ref
        assert np.all(outcomes[s.stop :, i] == "")  # stopped members were never touched
        assert batch.counters_of(i) == ukf.counters
        assert batch.last_nis[i] == pytest.approx(ukf.last_nis, rel=1e-9, nan_ok=True)
        for k, o in enumerate(out_ref):
            seen[o] = seen.get(o, 0) + 1
            if o == "reinitialised" and out_ref[max(k - 4, 0) : k] != ["gated"] * 4:
                window_reinits += 1
    # The sequences exercise every branch: dropouts, rejections, gating, both re-initialisation
    # paths, runs of random outliers that re-initialise nothing, and early stops.
    assert all(seen.get(o, 0) > 0 for o in ("dropout", "rejected", "gated", "updated"))
    assert seen["reinitialised"] > window_reinits > 0
    assert any(s.stop < N_STEPS for s in streams) and any(s.stop == N_STEPS for s in streams)
    bursts = [i for i in range(len(streams)) if i % 4 == 2]
    assert any(batch.counters_of(i).gated_measurements >= 5 for i in bursts)


def test_member_result_does_not_depend_on_n_or_order(
    streams: list[Stream], batch_run: tuple[np.ndarray, np.ndarray, np.ndarray, BatchOrbitUKF]
) -> None:
    xs, ps, outcomes, batch = batch_run
    perm = np.random.default_rng(1).permutation(len(streams))
    xs_p, ps_p, out_p, batch_p = _run_batch([streams[j] for j in perm])
    np.testing.assert_array_equal(xs_p, xs[:, perm])
    np.testing.assert_array_equal(ps_p, ps[:, perm])
    np.testing.assert_array_equal(out_p, outcomes[:, perm])
    sub = [3, 9, 14, 20, 1, 6, 7, 22]  # N = 8, other order
    xs_s, ps_s, _, batch_s = _run_batch([streams[j] for j in sub])
    np.testing.assert_array_equal(xs_s, xs[:, sub])
    np.testing.assert_array_equal(ps_s, ps[:, sub])
    xs_1, ps_1, _, _ = _run_batch([streams[5]])  # N = 1
    np.testing.assert_array_equal(xs_1[:, 0], xs[:, 5])
    np.testing.assert_array_equal(ps_1[:, 0], ps[:, 5])
    for name, arr in batch.counters.items():
        np.testing.assert_array_equal(batch_p.counters[name], arr[perm])
        np.testing.assert_array_equal(batch_s.counters[name], arr[sub])


def test_take_keeps_members_and_their_state(
    streams: list[Stream], batch_run: tuple[np.ndarray, np.ndarray, np.ndarray, BatchOrbitUKF]
) -> None:
    """An episode that ends leaves the batch: the rest go on in a smaller batch, unchanged."""
    full = _run_batch(streams[:8])
    batch = BatchOrbitUKF(8)
    batch.reset(np.array([s.x0 for s in streams[:8]]), P0)
    for k in range(N_STEPS):
        act, dt, thrust, has, z, r = _inputs(streams[:8], k)
        if k == 20:
            keep = np.flatnonzero(act)
            batch = batch.take(keep)
            members = [streams[j] for j in keep]
        if k >= 20:
            act, dt, thrust, has, z, r = _inputs(members, k)
        batch.predict(dt, thrust, act)
        batch.update(z, r, has, act)
    np.testing.assert_array_equal(batch.x, full[3].x[keep])
    np.testing.assert_array_equal(batch.P, full[3].P[keep])


def test_rare_branches_cholesky_retry_and_covariance_repair() -> None:
    """A rank-one covariance in one member: jittered Cholesky retries as OrbitUKF, counted for
    that member only; an indefinite covariance is clipped (counted) as OrbitUKF does."""
    truth = initial_truth(4, np.random.default_rng(2))
    v = np.arange(1.0, 9.0)
    singular = np.outer(v, v) * 1e-12
    batch, clean = BatchOrbitUKF(4), BatchOrbitUKF(4)
    batch.reset(truth, P0)
    clean.reset(truth, P0)
    ref = OrbitUKF()
    ref.reset(truth[2], P0)
    batch.P[2] = singular
    ref.kf.P = singular.copy()
    batch.predict(30.0, None)
    clean.predict(30.0, None)
    ref.predict(30.0)
    z = truth[:, :6] + 3.0
    batch.update(z, COV)
    clean.update(z, COV)
    ref.update(z[2], COV)
    assert ref.counters.cholesky_retries > 0
    assert batch.counters_of(2) == ref.counters
    _assert_close(batch.x[2], ref.kf.x, batch.P[2], ref.kf.P)
    others = [0, 1, 3]
    np.testing.assert_array_equal(batch.x[others], clean.x[others])
    np.testing.assert_array_equal(batch.P[others], clean.P[others])
    assert np.all(batch.counters["cholesky_retries"][others] == 0)
    # Conditioning of an indefinite covariance.
    bad = np.diag([1e-10, -1e-12, 1e-10, 1e-10, 1e-10, 1e-10, 1e-10, 1e-10])
    batch.P[1] = bad
    ref.kf.P = bad.copy()
    batch._condition(np.array([0, 1]))
    ref._condition()
    np.testing.assert_array_equal(batch.P[1], ref.kf.P)
    assert batch.counters["covariance_repairs"][1] == 1
    assert batch.counters["covariance_repairs"][0] == 0


def test_non_finite_member_does_not_touch_the_others() -> None:
    truth = initial_truth(3, np.random.default_rng(4))
    broken = truth.copy()
    broken[1, :3] = 0.0  # r = 0: the sigma points' dynamics divide by zero
    batch, clean = BatchOrbitUKF(3), BatchOrbitUKF(3)
    batch.reset(broken, P0)
    clean.reset(truth, P0)
    with np.errstate(all="ignore"):
        batch.predict(30.0, None)
    clean.predict(30.0, None)
    assert batch.counters["propagation_failures"].tolist() == [0, 1, 0]
    ok = np.array([True, False, True])
    np.testing.assert_array_equal(batch.x[ok], clean.x[ok])
    np.testing.assert_array_equal(batch.P[ok], clean.P[ok])
    batch.update(truth[:, :6], COV, active=ok)
    clean.update(truth[:, :6], COV, active=ok)
    np.testing.assert_array_equal(batch.x[ok], clean.x[ok])


def test_interface_errors_and_masks() -> None:
    truth = initial_truth(2, np.random.default_rng(5))
    batch = BatchOrbitUKF(2)
    with pytest.raises(RuntimeError, match="reset"):
        batch.predict(30.0)
    batch.reset(truth, P0)
    with pytest.raises(ValueError, match="dt_s"):
        batch.predict(np.array([30.0, -1.0]))
    batch.predict(np.array([30.0, -1.0]), active=np.array([True, False]))  # inactive: unread
    with pytest.raises(ValueError, match="thrust"):
        batch.predict(30.0, np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="active"):
        batch.predict(30.0, active=np.array([1, 0]))
    out = batch.update(np.full((2, 6), np.nan), COV, has_measurement=np.array([False, False]))
    assert out.tolist() == ["dropout", "dropout"]
    with pytest.raises(ValueError, match="covariance"):
        batch.reset(truth, -np.eye(6))
    assert batch.counters["predicts"].tolist() == [1, 0]
    assert batch.state.shape == (2, 7) and batch.covariance.shape == (2, 6, 6)
    est, sigma = batch.j2_scale
    assert est.shape == (2,) and np.all(sigma > 0)
    plain = BatchOrbitUKF(2, UKFConfig(estimate_drag_scale=False, estimate_j2_scale=False))
    plain.reset(truth, P0)
    assert plain.x.shape == (2, 6) and plain.drag_scale[1].tolist() == [0.0, 0.0]


# ----------------------------------------------------------------- BatchNavigator


def _nav_streams(n: int, seed: int, n_steps: int = 40) -> list[dict[str, object]]:
    """Per-member navigator inputs from its own generator: uneven epochs (a repeated epoch is
    update only), burns, GNSS dropouts and two debris objects seen on and off."""
    out = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        own = initial_truth(1, rng)
        x0 = own[0].copy()
        x0[:6] += rng.multivariate_normal(np.zeros(6), P0)
        debris = np.repeat(own, 2, axis=0)
        debris[:, 0] += [2e3, -3e3]
        t = 100.0 * i
        steps = []
        for _ in range(n_steps):
            dt = float(rng.choice([0.0, 30.0, 30.0, 60.0]))
            thrust = rng.uniform(-10.0, 10.0, 3) if rng.random() < 0.3 else np.zeros(3)
            if dt > 0:
                own = propagate(own, thrust[None], dt, 3)
                debris = propagate(debris, None, dt, 3)
            t += dt
            z = own[0, :6] + np.r_[10 * rng.standard_normal(3), 0.05 * rng.standard_normal(3)]
            meas = None if rng.random() < 0.15 else (z, COV)
            rel = debris[:, :6] - own[0, :6]
            rel += np.c_[rng.normal(0.0, 100.0, (2, 3)), rng.normal(0.0, 0.1, (2, 3))]
            deb = [
                DebrisMeasurement(j + 3, rel[j, :3], rel[j, 3:], SensorConfig().debris_covariance)
                for j in range(2)
                if rng.random() < 0.6
            ]
            steps.append((t, thrust, meas, deb))
        stop = int(rng.integers(n_steps // 2, n_steps + 1))
        out.append({"x0": x0, "t0": 100.0 * i, "stop": stop, "steps": steps})
    return out


def _assert_estimates_close(a: NavigationEstimate, b: NavigationEstimate) -> None:
    assert a.t_s == b.t_s
    np.testing.assert_allclose(a.state[:3], b.state[:3], rtol=0, atol=POS_TOL_M)
    np.testing.assert_allclose(a.state[3:], b.state[3:], rtol=0, atol=VEL_TOL_MPS)
    np.testing.assert_allclose(
        a.covariance, b.covariance, rtol=0, atol=REL_TOL * np.abs(b.covariance).max()
    )
    np.testing.assert_array_equal(a.debris_ids, b.debris_ids)
    np.testing.assert_allclose(a.debris_rel_position, b.debris_rel_position, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.debris_rel_velocity, b.debris_rel_velocity, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.debris_covariance, b.debris_covariance, rtol=1e-9, atol=1e-12)


def test_batch_navigator_members_equal_navigators_alone() -> None:
    n = 10
    streams = _nav_streams(n, 3)
    navs = [Navigator() for _ in range(n)]
    batch = BatchNavigator(n)
    x0 = np.array([s["x0"] for s in streams])
    t0 = np.array([s["t0"] for s in streams])
    batch.reset(x0, P0, t0)
    for nav, s in zip(navs, streams, strict=True):
        nav.reset(s["x0"], P0, s["t0"])  # type: ignore[arg-type]
    for k in range(40):
        act = np.array([k < s["stop"] for s in streams])  # type: ignore[operator]
        rows = [s["steps"][k] for s in streams]  # type: ignore[index]
        t = np.array([r[0] for r in rows])
        thrust = np.array([r[1] for r in rows])
        batch.step_measurements(t, thrust, [r[2] for r in rows], [r[3] for r in rows], act)
        for i in np.flatnonzero(act):
            est = navs[i].step(t[i], thrust[i], rows[i][2], rows[i][3])
            _assert_estimates_close(batch.estimate(i), est)
    for i, nav in enumerate(navs):
        assert batch.counters_of(i) == nav.counters
        assert batch.counters["steps"][i] == nav.counters["steps"]
    assert sum(nav.counters["debris_updates"] for nav in navs) > 0
    assert sum(nav.counters["dropouts"] for nav in navs) > 0
    with pytest.raises(ValueError, match="t_s"):
        batch.step(t - 1.0, None, x0[:, :6], COV)


def test_batch_navigator_nees_consistent_over_j2_truth() -> None:
    """The batched navigator over 20 runs of the nominal J2 + drag truth (with the modelled
    acceleration noise) passes test_ukf's NEES checks, and equals the per-run Navigators."""
    steps = int(2 * ORBIT_S / 30.0)
    q = UKFConfig().accel_sigma_mps2
    res = run_monte_carlo(20, steps, 11, accel_noise_mps2=q, batched=True)
    assert_consistent(res)
    ref = run_monte_carlo(20, steps, 11, accel_noise_mps2=q)
    np.testing.assert_allclose(res.pos_err_m, ref.pos_err_m, rtol=0, atol=POS_TOL_M)
    np.testing.assert_allclose(res.nees, ref.nees, rtol=1e-6)
    assert res.counters == ref.counters
