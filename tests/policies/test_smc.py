"""Sliding-mode keeper: reaching condition, convergence, model error, Delta-v, limits, batching.

The closed-loop scenarios fly together along the batch axis (truth = `astro.dynamics`, J2 +
drag, perfect estimate): one day of 30 s steps for all members at once.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.astro.elements import mean_elements, mean_to_rv
from hybridorbit.astro.maneuvers import drag_makeup_dv
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.policies.base import Policy
from hybridorbit.policies.classic.smc import (
    BoxcarAverager,
    SlidingModeBatch,
    SlidingModeKeeper,
    SMCConfig,
    node_weight,
    node_weight_mean,
    sliding_mode_accel,
)

DEG = math.pi / 180.0
A0 = 6878e3
I0 = 98.0 * DEG
DT = 30.0
DAY = 86400.0
PERIOD = 2 * math.pi * math.sqrt(A0**3 / 3.986004418e14)
W = round(PERIOD / DT)
BALLISTIC = 2.2 * 2.0 / 500.0

# Members: (da m, di deg, ex, density scale, J2 scale)
MEMBERS = [
    (0.0, 0.0, 0.0, 1.0, 1.0),  # 0: on the reference, nominal truth
    (0.0, 0.0, 0.0, 1.5, 1.0),  # 1: on the reference, density x1.5
    (2000.0, 0.02, 3e-4, 1.0, 1.0),  # 2: offset, nominal truth
    (-2000.0, -0.02, 0.0, 1.0, 1.0),  # 3: offset of the other sign
    (2000.0, 0.02, 3e-4, 1.5, 1.2),  # 4: offset, density x1.5 and J2 x1.2 in the truth
    (-2000.0, -0.02, 0.0, 1.5, 1.2),  # 5: the same, other sign
]
OFFSET = [2, 3, 4, 5]


def _states(members: list[tuple[float, float, float, float, float]]) -> np.ndarray:
    m = np.array([[A0 + da, ex, 0.0, I0 + di * DEG, 0.3, 0.0] for da, di, ex, *_ in members])
    r, v = mean_to_rv(m)
    return np.concatenate([r, v, np.full((len(members), 1), 500.0)], axis=1)


def _boxcar(x: np.ndarray) -> np.ndarray:
    """One-orbit trailing mean along axis 0 (NaN for the first W - 1 samples)."""
    c = np.cumsum(x, axis=0)
    out = np.full_like(x, np.nan)
    out[W - 1 :] = (c[W - 1 :] - np.concatenate([np.zeros((1, *x.shape[1:])), c[:-W]])) / W
    return out


@pytest.fixture(scope="module")
def day() -> dict[str, np.ndarray]:
    """All members flown for one day under one SlidingModeBatch (perfect estimate)."""
    sc = Spacecraft()
    fm = ForceModel(
        density_scale=np.array([m[3] for m in MEMBERS]), j2_scale=np.array([m[4] for m in MEMBERS])
    )
    s = _states(MEMBERS)
    batch = SlidingModeBatch(len(MEMBERS), SMCConfig(), sc)
    steps = round(DAY / DT)
    means, dvs, cmds, surf = [], [], [], []
    dv = np.zeros(len(MEMBERS))
    t = 0.0
    for _ in range(steps):
        batch.observe(t, s)
        accel = batch.command(s, A0, I0)
        cmd = np.clip(accel * s[:, 6:7] / sc.f_max_n, -1.0, 1.0)
        batch.note_applied(cmd * sc.f_max_n / s[:, 6:7])
        force = cmd * sc.f_max_n
        dv += np.linalg.norm(force, axis=1) / s[:, 6] * DT
        s = propagate(s, force, DT, 3, fm, sc, check=False)
        t += DT
        means.append(mean_elements(s[:, :3], s[:, 3:6]))
        dvs.append(dv.copy())
        cmds.append(cmd)
        surf.append(batch.surface.copy())
    mean = np.array(means)
    return {
        "mean": mean,
        "avg": _boxcar(mean[:, :, :4]),
        "dv": np.array(dvs),
        "cmd": np.array(cmds),
        "surface": np.array(surf),
    }


def test_reaching_condition_outside_the_boundary_layer_and_no_exit_after(day):
    # s . ds/dt <= -eta |s| for the a and i channels, with ds/dt the finite difference of the
    # test's own one-orbit average of the truth mean elements (= the orbit-averaged rate), on
    # every sample whose whole previous orbit was outside the layer (saturated control).
    cfg = SMCConfig()
    n = math.sqrt(3.986004418e14 / A0**3)
    v = n * A0
    avg = day["avg"]
    checks = [
        (0, A0, cfg.layer_a_m + cfg.deadband_a_m, 2 * cfg.gain_a_m_s2 / n),
        (3, I0, cfg.layer_inc_rad + cfg.deadband_inc_rad,
         cfg.gain_inc_m_s2 * node_weight_mean(cfg.node_cos_min) / v),
    ]  # fmt: skip
    for j, ref, layer, rate in checks:
        s = avg[:, OFFSET, j] - ref
        ds = (s[W:] - s[:-W]) / (W * DT)  # mean rate over the orbit ending at each sample
        s_now = s[W:]
        outside = np.array(
            [np.all(np.abs(s[k : k + W + 1]) > 1.2 * layer, axis=0) for k in range(len(s) - W)]
        )
        assert outside.sum() > 20  # the test does look at the reaching phase
        eta = 0.5 * rate  # half the nominal reaching rate: margin for drag and J2 model error
        lhs = (s_now * ds)[outside]
        assert np.all(lhs <= -eta * np.abs(s_now[outside])), (j, lhs.max())
        # Once inside the boundary layer, the averaged error stays inside it.
        for col in range(len(OFFSET)):
            inside = np.flatnonzero(np.abs(s[W:, col]) < layer)
            assert inside.size > 0
            assert np.all(np.abs(s[W + inside[0] :, col]) < 1.05 * layer), (j, col)


def test_converges_into_the_corridor_and_stays_under_model_error(day):
    # 2 km / 0.02 deg / e 3e-4 offsets, nominal truth and density x1.5 + J2 x1.2 (same gains):
    # inside the 1 km / 0.01 deg corridor within 6 h, and inside it for the rest of the day.
    avg = day["avg"]
    da = np.abs(avg[:, :, 0] - A0)
    di = np.abs(avg[:, :, 3] - I0)
    t_h = (np.arange(avg.shape[0]) + 1) * DT / 3600.0
    n = math.sqrt(3.986004418e14 / A0**3)
    cfg = SMCConfig()
    half_a = 0.5 * 2 * cfg.gain_a_m_s2 / n  # half the reaching rates [m/s], [rad/s]
    half_i = 0.5 * cfg.gain_inc_m_s2 * node_weight_mean(cfg.node_cos_min) / (n * A0)
    for col in OFFSET:
        ok = (da[:, col] < 1000.0) & (di[:, col] < 0.01 * DEG)
        first = np.flatnonzero(ok)[0]
        # Within the time the reaching phase needs at half its rate for the errors the keeper
        # sees (J2 x1.2: the nominal-theory mean a of the truth is ~1.4 km lower).
        t_a = max(da[W - 1, col] - 1000.0, 0.0) / half_a
        t_i = max(di[W - 1, col] - 0.01 * DEG, 0.0) / half_i
        assert t_h[first] < 1.0 + max(t_a, t_i) / 3600.0, (col, t_h[first], t_a, t_i)
        assert np.all(ok[first:]), col
    assert np.all(t_h[[np.flatnonzero((da[:, c] < 1e3) & (di[:, c] < 1e-2 * DEG))[0] for c in
                       (2, 3)]] < 6.0)  # fmt: skip
    # ... and by the end of the day close to the reference (tens of metres, 1e-4 deg).
    assert np.all(da[-1, OFFSET] < 100.0)
    assert np.all(di[-1, OFFSET] < 5e-4 * DEG)
    ecc = np.hypot(avg[-1, :, 1], avg[-1, :, 2])
    assert np.all(ecc[[2, 4]] < 5e-5)  # the 3e-4 offset removed


def test_one_day_keep_costs_at_most_1_2_drag_makeup(day):
    # Started on the reference: the Delta-v of the day is within 1.2x the drag make-up, for
    # the nominal atmosphere and for a 1.5x denser truth than the feed-forward's model. With
    # the denser truth part of the decay is still parked in the deadband at the end of the day:
    # Delta-v plus the Delta-v of the mean-a sag (n/2 |da|) is the make-up (+-20%) in both.
    avg = day["avg"]
    n = math.sqrt(3.986004418e14 / A0**3)
    for col, scale in ((0, 1.0), (1, 1.5)):
        bound = float(drag_makeup_dv(A0, DAY, BALLISTIC, scale))
        dv = day["dv"][-1, col]
        assert dv < 1.2 * bound, (col, dv / bound)
        sag = avg[W - 1, col, 0] - avg[-1, col, 0]
        assert 0.8 < (dv + 0.5 * n * sag) / bound < 1.2, (col, dv / bound, sag)
        assert np.nanmax(np.abs(avg[:, col, 0] - A0)) < 100.0
        assert np.nanmax(np.abs(avg[:, col, 3] - I0)) < 1e-3 * DEG
    assert 0.8 < day["dv"][-1, 0] / float(drag_makeup_dv(A0, DAY, BALLISTIC)) < 1.2


def test_commands_respect_the_thrust_limit(day):
    assert np.all(np.abs(day["cmd"]) <= 1.0)
    pol = SlidingModeKeeper()
    assert isinstance(pol, Policy) and pol.name == "smc"
    pol.reset(None)
    pol.set_reference(A0 + 1500e3, I0 + math.radians(0.5))
    est = NavigationEstimate(t_s=0.0, state=_states([MEMBERS[0]])[0], covariance=np.eye(6))
    cmd = pol.act(est)
    assert cmd.shape == (3,) and np.all(np.abs(cmd) <= 1.0)


class _WindowMission:
    """Duck-typed mission: keep a reference 2 km above, no thrust in [600, 1200) s."""

    no_thrust_windows = ((600.0, 1200.0),)

    def orbit_task(self, t):
        from hybridorbit.mission.tasks import Maintain

        return Maintain(0.0, A0 + 2000.0, I0 + 0.02 * DEG)


def test_zero_thrust_in_no_thrust_windows():
    pol = SlidingModeKeeper()
    pol.reset(_WindowMission())
    s = _states([MEMBERS[0]])
    for k in range(60):
        t = k * DT
        cmd = pol.act(NavigationEstimate(t_s=t, state=s[0].copy(), covariance=np.eye(6)))
        if 600.0 - DT < t < 1200.0:
            assert np.all(cmd == 0.0), t
        else:
            assert np.abs(cmd[1]) > 0.0, t
        s = propagate(s, cmd[None] * 20.0, DT, 1, check=False)


def test_batched_kernel_equals_single_member_calls():
    rng = np.random.default_rng(3)
    n = 64
    err = np.column_stack(
        [
            rng.normal(0, 3000, n),
            rng.normal(0, 5e-4, n),
            rng.normal(0, 5e-4, n),
            rng.normal(0, 0.02 * DEG, n),
        ]
    )
    u = rng.uniform(0, 2 * math.pi, n)
    a = A0 + rng.normal(0, 50e3, n)
    amax = 20.0 / rng.uniform(400, 500, n)
    cfg = SMCConfig()
    k, phi, db = cfg.keeping_gains()
    gains = np.where(rng.random((n, 1)) < 0.5, k, cfg.transfer_gains()[0])
    ff = np.column_stack([np.zeros(n), rng.normal(0, 1e-6, n), np.zeros(n)])
    rate = rng.normal(0, 1e-9, (n, 4))
    out = sliding_mode_accel(err, u, a, amax, gains, phi, db, feedforward=ff, ref_rate=rate)
    assert out.accel.shape == (n, 3)
    for i in range(n):
        one = sliding_mode_accel(
            err[i : i + 1], u[i : i + 1], a[i : i + 1], amax[i : i + 1], gains[i : i + 1],
            phi, db, feedforward=ff[i : i + 1], ref_rate=rate[i : i + 1],
        )  # fmt: skip
        np.testing.assert_allclose(one.accel[0], out.accel[i], rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(one.channels[0], out.channels[i], rtol=1e-12, atol=1e-18)
    assert np.all(np.abs(out.accel) <= amax[:, None] * (1 + 1e-15))
    # Without feed-forward the channels add up to the (clipped) command.
    bare = sliding_mode_accel(err, u, a, amax, gains, phi, db)
    np.testing.assert_allclose(bare.channels.sum(axis=1), bare.accel, rtol=1e-12, atol=1e-15)


def test_batch_of_keepers_equals_independent_keepers():
    # SlidingModeBatch with N members == N batches of one, over a few decisions, with a
    # per-member reset in the middle.
    s = _states(MEMBERS)
    big = SlidingModeBatch(len(MEMBERS))
    small = [SlidingModeBatch(1) for _ in MEMBERS]
    for step in range(8):
        t = step * DT
        if step == 4:
            mask = np.zeros(len(MEMBERS), bool)
            mask[2] = True
            big.reset(mask)
            small[2].reset()
            small[2]._t = t - DT  # the others' clock goes on; the reset member keeps the time
        big.observe(t, s)
        acc = big.command(s, A0, I0, transfer=np.arange(len(MEMBERS)) % 2 == 0)
        big.note_applied(acc)
        for i, sm in enumerate(small):
            sm.observe(t, s[i : i + 1])
            one = sm.command(s[i : i + 1], A0, I0, transfer=i % 2 == 0)
            sm.note_applied(one)
            np.testing.assert_allclose(one[0], acc[i], rtol=1e-12, atol=1e-18)
        s = propagate(s, acc * 500.0, DT, 1, check=False)


def test_boxcar_averager_window_reset_and_resize():
    avg = BoxcarAverager(2, 3, 1)
    for x in (1.0, 2.0, 3.0, 4.0):
        out = avg.update(np.array([[x], [10 * x]]))
    np.testing.assert_allclose(out[:, 0], [3.0, 30.0])  # mean of the last three
    avg.reset(np.array([True, False]))
    out = avg.update(np.array([[7.0], [50.0]]))
    np.testing.assert_allclose(out[:, 0], [7.0, (30 + 40 + 50) / 3])
    small = avg.resized(2)
    np.testing.assert_allclose(small.mean(np.zeros((2, 1)))[:, 0], [7.0, 45.0])


def test_node_weight_mean_matches_quadrature():
    u = np.linspace(0, 2 * math.pi, 200001)[:-1]
    for c0 in (0.0, 0.5, 0.8):
        assert abs(np.mean(np.cos(u) * node_weight(u, c0)) - node_weight_mean(c0)) < 1e-6
    assert abs(node_weight_mean(0.5) - 0.391) < 1e-3


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("gain_a_m_s2", 0.0),
        ("layer_inc_rad", -1.0),
        ("deadband_a_m", -1.0),
        ("node_cos_min", 1.0),
        ("radial_weight", 3.0),
        ("handover_fraction", 0.0),
        ("dt_s", math.nan),
    ],
)
def test_bad_config_values_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=rf"SMCConfig\.{field}: got {value}"):
        SMCConfig(**{field: value})


def test_bad_error_shape_raises():
    # the keeper's bad reference and state: tests/policies/test_lqr.py (both keepers)
    with pytest.raises(ValueError, match="error"):
        sliding_mode_accel(np.zeros((2, 3)), np.zeros(2), np.full(2, A0), 0.04, 1, 1, 0)


def test_standalone_flies_the_typical_transfer_by_its_deadline():
    # The "smc" policy on the typical mission's timeline (maintain, then the transfer to
    # 7078 km / 98.5 deg; no avoidance: it is a tracker): at the deadline the mean a, i and e
    # are within the Transfer's tolerances, at a Delta-v between the impulsive bound (127 m/s)
    # and 1.35x it.
    from hybridorbit.mission.scenarios import get_scenario_set
    from tests.policies._closed_loop import run

    mission = get_scenario_set("typical")[0]
    task = mission.tasks[-1]
    pol = SlidingModeKeeper()
    pol.reset(mission)
    out = run(pol.act, mission.initial_state, mission.duration_s, dt_s=DT)
    last = out["mean"][-1]
    assert abs(last[0] - task.a_target_m) < task.tol_a_m
    assert abs(last[3] - task.inc_target_rad) < task.tol_inc_rad
    assert math.hypot(last[1], last[2]) < task.tol_ecc
    assert 127.0 < out["dv"][-1] < 1.35 * 127.0, out["dv"][-1]
