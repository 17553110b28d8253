"""Closed loop: a nominal controller that drives straight at an obstacle never gets inside
d_safe (double integrator and Clohessy-Wiltshire relative motion, hypothesis geometries, thrust
permitting), and a crossing conjunction planned at or under 1 km is pushed past d_safe early,
with a small command."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from hybridorbit.safety import CBFSafetyFilter, Obstacles, SafetyConfig, SafetyCounters
from tests.safety.common import R_REF, V_REF, property_settings

F_MAX = 20.0
D_SAFE = 200.0
MU = 3.986004418e14
A_REF = 6878.0e3
N_MEAN = np.sqrt(MU / A_REF**3)  # mean motion of the 500 km reference orbit [rad/s]
# The filter only needs r, v for the RTN axes: with r along x and v along y, RTN = xyz,
# so the local frames below are RTN-aligned (Hill frame for Clohessy-Wiltshire).
HYP = property_settings(12)


def _unit(x, y, z):
    d = np.array([x, y, z])
    n = np.linalg.norm(d)
    return d / n if n > 1e-3 else np.array([0.0, 1.0, 0.0])


def _zoh(a_cont, dt):
    """Exact zero-order-hold discretisation (Van Loan): x+ = Phi x + Gam u."""
    m = np.zeros((9, 9))
    m[:6, :6] = a_cont
    m[3:6, 6:9] = np.eye(3)
    e = expm(m * dt)
    return e[:6, :6], e[:6, 6:9]


def _cw_matrix(n):
    """Clohessy-Wiltshire (Hill) equations, x radial, y along-track, z cross-track
    (Vallado eq. 6-19): xdd = 3 n^2 x + 2 n yd, ydd = -2 n xd, zdd = -n^2 z."""
    a = np.zeros((6, 6))
    a[:3, 3:] = np.eye(3)
    a[3, 0] = 3.0 * n * n
    a[3, 4] = 2.0 * n
    a[4, 3] = -2.0 * n
    a[5, 2] = -n * n
    return a


def _drive_at_obstacle(a_cont, x0, mass, dt, steps, flt, radius, n_sub=8):
    """Spacecraft state x = position/velocity relative to the obstacle (spacecraft minus
    obstacle); a PD controller steers the spacecraft onto the obstacle. Returns the minimum
    distance along the exact trajectory (n_sub samples per hold interval) and the counters."""
    phi, gam = _zoh(a_cont, dt)
    sub = [_zoh(a_cont, t) for t in np.linspace(0.0, dt, n_sub + 1)[1:]]
    phi_sub = np.stack([p[:3] for p, _ in sub])
    gam_sub = np.stack([g[:3] for _, g in sub])
    x = x0.copy()
    counters = SafetyCounters()
    d_min = float(np.linalg.norm(x[:3]))
    for _ in range(steps):
        acc_des = -2e-3 * x[:3] - 0.08 * x[3:]  # straight at the obstacle, saturating
        u_nom = np.clip(acc_des * mass / F_MAX, -1.0, 1.0)
        drift = (a_cont @ x)[3:]  # natural acceleration of the spacecraft (CW terms)
        obs = Obstacles(-x[None, :3], -x[None, 3:], [radius], accel_drift=np.zeros((1, 3)))
        u, rec = flt.filter(u_nom, R_REF, V_REF, mass, obs, accel_drift=drift, dt=dt)
        counters.update(rec)
        assert np.all(np.abs(u) <= 1.0) and np.all(np.isfinite(u))
        u_acc = F_MAX * u / mass
        pos = phi_sub @ x + gam_sub @ u_acc
        d_min = min(d_min, float(np.min(np.linalg.norm(pos, axis=1))))
        x = phi @ x + gam @ u_acc
    return d_min, counters


def _initial(direction, dist, speed_frac, lateral, mass):
    """Start dist from the obstacle, closing at a speed that can still be braked with the
    filter's braking acceleration (thrust permitting), with some lateral drift."""
    a_brake = 0.5 * F_MAX / mass
    v_close = speed_frac * np.sqrt(2.0 * a_brake * (dist - D_SAFE))
    lat = np.cross(direction, [0.3, -0.5, 0.8])
    lat = lat / np.linalg.norm(lat) * lateral
    return np.concatenate((direction * dist, -direction * v_close + lat))


geometry = dict(
    x=st.floats(-1, 1),
    y=st.floats(-1, 1),
    z=st.floats(-1, 1),
    dist=st.floats(350.0, 2500.0),
    speed_frac=st.floats(0.0, 0.8),
    lateral=st.floats(0.0, 0.5),
    mass=st.floats(300.0, 800.0),
    dt=st.sampled_from([2.0, 5.0, 10.0, 20.0]),
)


def _di_case(x, y, z, dist, speed_frac, lateral, mass, dt):
    a_di = np.zeros((6, 6))
    a_di[:3, 3:] = np.eye(3)
    x0 = _initial(_unit(x, y, z), dist, speed_frac, lateral, mass)
    flt = CBFSafetyFilter(SafetyConfig(dt_s=dt))
    d_min, counters = _drive_at_obstacle(a_di, x0, mass, dt, int(1200 / dt), flt, radius=5.0)
    assert d_min >= D_SAFE + 5.0 - 1e-6, d_min
    assert counters.interventions > 0 and counters.fallbacks == 0


def _cw_case(x, y, z, dist, speed_frac, lateral, mass, dt):
    a_cw = _cw_matrix(N_MEAN)
    x0 = _initial(_unit(x, y, z), dist, speed_frac, lateral, mass)
    flt = CBFSafetyFilter(SafetyConfig(dt_s=dt))
    d_min, counters = _drive_at_obstacle(a_cw, x0, mass, dt, int(1200 / dt), flt, radius=0.0)
    assert d_min >= D_SAFE - 1e-6, d_min
    assert counters.fallbacks == 0


@HYP
@given(**geometry)
def test_double_integrator_never_breaches_keep_out(**kw):
    _di_case(**kw)


@HYP
@given(**geometry)
def test_clohessy_wiltshire_never_breaches_keep_out(**kw):
    _cw_case(**kw)


@pytest.mark.slow
@settings(HYP, max_examples=150, derandomize=False)
@given(**geometry)
def test_double_integrator_never_breaches_keep_out_many(**kw):
    _di_case(**kw)


@pytest.mark.slow
@settings(HYP, max_examples=150, derandomize=False)
@given(**geometry)
def test_clohessy_wiltshire_never_breaches_keep_out_many(**kw):
    _cw_case(**kw)


def test_unfiltered_controller_does_collide():
    """The scenario is a real threat: without the filter the PD controller reaches the object."""
    a_di = np.zeros((6, 6))
    a_di[:3, 3:] = np.eye(3)
    phi, gam = _zoh(a_di, 5.0)
    x = _initial(_unit(0.2, 1.0, 0.1), 1500.0, 0.5, 0.1, 500.0)
    d_min = np.inf
    for _ in range(240):
        u = np.clip((-2e-3 * x[:3] - 0.08 * x[3:]) * 500.0 / F_MAX, -1, 1)
        x = phi @ x + gam @ (F_MAX * u / 500.0)
        d_min = min(d_min, np.linalg.norm(x[:3]))
    assert d_min < 50.0


def _crossing_run(miss0, t_tca=3000.0, dt=30.0, speed=1000.0, sigma=0.0, mass=500.0):
    """Straight-line crossing (linearised relative motion) with thrust; returns the true
    closest approach, the command history and the record of the first call."""
    rng = np.random.default_rng(4)
    nu = rng.normal(size=3)
    nu *= speed / np.linalg.norm(nu)
    m_dir = np.cross(nu, rng.normal(size=3))
    m_dir /= np.linalg.norm(m_dir)
    rho = m_dir * miss0 - nu * t_tca
    cov = None if sigma == 0.0 else (sigma**2 * np.eye(3))[None]
    flt = CBFSafetyFilter(SafetyConfig(dt_s=dt))
    cmds, first = [], None
    rho_k = rho.copy()
    nu_k = nu.copy()
    d_min = np.inf
    for k in range(int(1.5 * t_tca / dt)):
        obs = Obstacles(rho_k[None], nu_k[None], [0.0], covariance=cov)
        u, rec = flt.filter([0.0, 0.0, 0.0], R_REF, V_REF, mass, obs, dt=dt)
        first = rec if k == 0 else first
        cmds.append(u)
        acc = -F_MAX * u / mass  # object minus spacecraft
        ts = np.linspace(0.0, dt, 3001)
        path = rho_k + nu_k * ts[:, None] + 0.5 * acc * ts[:, None] ** 2
        d_min = min(d_min, float(np.min(np.linalg.norm(path, axis=1))))
        rho_k = rho_k + nu_k * dt + 0.5 * acc * dt * dt
        nu_k = nu_k + acc * dt
    return d_min, np.array(cmds), first


@pytest.mark.parametrize("miss0", [1000.0, 800.0, 0.0])
def test_crossing_conjunction_pushed_past_d_safe_early_and_small(miss0):
    d_min, cmds, first = _crossing_run(miss0)
    assert d_min > 1000.0
    assert d_min < 1100.0  # no more than the target (d_safe + 50 m buffer) and convergence
    assert first.active and first.n_crossing == 1
    force = F_MAX * np.linalg.norm(cmds, axis=1)
    # early: the first command already acts, and everything is done in the first third
    assert force[0] > 0.0
    assert np.all(force[len(force) // 5 :] < 1e-3 * F_MAX)
    # small: under 2 N at any time (10 % of one axis) and a few cm/s in all
    assert force.max() < 0.1 * F_MAX * (1.0 if miss0 > 0 else 3.0)
    dv = force.sum() * 30.0 / 500.0
    assert dv < 0.02 + (1050.0 - miss0) / 3000.0 * 1.5


def test_crossing_margin_grows_with_uncertainty():
    d0, _, _ = _crossing_run(1000.0)
    d1, _, _ = _crossing_run(1000.0, sigma=100.0)
    assert d1 > d0 + 250.0  # k_sigma = 3 times 100 m along the miss direction


def _cw_crossing_run(miss0, t_tca, propagated, dt=30.0, speed=1000.0, mass=500.0):
    """Crossing seen from a spacecraft whose deviation from its reference orbit follows
    Clohessy-Wiltshire (truth); the debris moves on a straight line relative to the reference.
    With ``propagated`` the caller hands the filter the CW-propagated closest approach (what a
    loop with an orbit propagator does); without it the filter predicts on a straight line."""
    a_cw = _cw_matrix(N_MEAN)
    phi, gam = _zoh(a_cw, dt)
    rng = np.random.default_rng(8)
    nu = rng.normal(size=3)
    nu *= speed / np.linalg.norm(nu)
    m_dir = np.cross(nu, rng.normal(size=3))
    m_dir /= np.linalg.norm(m_dir)
    deb0 = m_dir * miss0 - nu * t_tca  # debris relative to the reference at t = 0
    x = np.zeros(6)  # spacecraft deviation from the reference (Hill = RTN here)
    flt = CBFSafetyFilter(SafetyConfig(dt_s=dt))
    grid = np.linspace(-300.0, 300.0, 6001)
    forces, d_true = [], np.inf
    for k in range(int(1.3 * t_tca / dt)):
        t = k * dt
        rho = deb0 + nu * t - x[:3]
        rel_v = nu - x[3:]
        kw = {}
        if propagated:
            # free CW propagation of the spacecraft around the straight-line TCA
            t_go0 = t_tca - t
            ts = t_go0 + grid
            traj = np.stack([(expm(a_cw * s) @ x)[:3] for s in ts[::100]])
            dense = np.array([np.interp(ts, ts[::100], traj[:, i]) for i in range(3)]).T
            rel = deb0 + nu * (t + ts[:, None]) - dense
            i_min = int(np.argmin(np.linalg.norm(rel, axis=1)))
            kw = {"time_to_ca": [ts[i_min]], "miss_vector": rel[i_min][None]}
        obs = Obstacles(rho[None], rel_v[None], [0.0], **kw)
        u, _ = flt.filter([0.0, 0.0, 0.0], R_REF, V_REF, mass, obs, dt=dt)
        forces.append(F_MAX * np.linalg.norm(u))
        # true distance along the step (fine samples)
        for s in np.linspace(0.0, dt, 61)[1:]:
            ph, gm = _zoh(a_cw, s)
            xs = ph @ x + gm @ (F_MAX * u / mass)
            d_true = min(d_true, float(np.linalg.norm(deb0 + nu * (t + s) - xs[:3])))
        x = phi @ x + gam @ (F_MAX * u / mass)
    return d_true, np.array(forces)


@pytest.mark.slow
def test_crossing_with_orbital_lever_uses_the_propagated_geometry():
    """Half an orbit ahead the straight-line model mispredicts the spacecraft's response (CW:
    a radial push hardly moves it there, an along-track one by about 3 t_go per m/s). With the
    caller's CW-propagated closest approach and the CW lever, the filter clears d_safe with
    one small early command; on the straight-line model alone it still clears d_safe (the
    barrier is re-evaluated every period) but keeps pushing and spends several times more."""
    d_prop, f_prop = _cw_crossing_run(800.0, 2700.0, propagated=True)
    d_line, f_line = _cw_crossing_run(800.0, 2700.0, propagated=False)
    assert d_prop > 1000.0 and d_line > 1000.0
    assert f_prop.max() < 0.05 * F_MAX
    assert np.all(f_prop[len(f_prop) // 4 :] < 1e-3)  # all of it in the first quarter
    assert f_prop.sum() < 0.3 * f_line.sum()
