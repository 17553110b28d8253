"""The keep-out sphere over the whole control period, classification by measured speed, and one
status vocabulary (the defects a hostile test found).

Geometry: the spacecraft sits at R0 with velocity V0, r along x and v along y, so RTN = ECI
axes here and a normalised command a moves the object (object minus spacecraft) by
-0.5 f_max a / m t^2 over the hold time t. Every check of the continuous-time distance below
is this file's own: the exact minimum of |p + w t + 0.5 acc t^2| over [0, dt] from the real
roots of its derivative (a cubic), cross-checked on a fine grid.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import hybridorbit.safety.filter
from hybridorbit.safety import CBFSafetyFilter, Obstacles, SafetyConfig
from hybridorbit.safety.records import STATUSES

R0 = np.array([6878.0e3, 0.0, 0.0])
V0 = np.array([0.0, 7612.6, 0.0])
F_MAX = 20.0
D_SAFE = 200.0


def _min_distance(p, w, acc, dt):
    """Exact min over t in [0, dt] of |p + w t + acc t^2 / 2| (numpy, independent of safety)."""
    p, w, acc = (np.asarray(x, dtype=np.float64) for x in (p, w, acc))
    coeffs = [0.5 * acc @ acc, 1.5 * acc @ w, w @ w + p @ acc, p @ w]  # d/dt |.|^2 / 2
    ts = [0.0, dt]
    if np.any(np.abs(coeffs) > 0.0):
        first = next(i for i, c in enumerate(coeffs) if c != 0.0)
        if first < 3:
            roots = np.roots(coeffs[first:])
            ts += [float(t.real) for t in roots if abs(t.imag) < 1e-9 and 0.0 < t.real < dt]
    grid = np.concatenate((np.asarray(ts), np.linspace(0.0, dt, 2001)))
    path = p + w * grid[:, None] + 0.5 * acc * grid[:, None] ** 2
    return float(np.min(np.linalg.norm(path, axis=1)))


def _rel_acc(a, mass):
    return -F_MAX * np.asarray(a) / mass  # object minus spacecraft; RTN = ECI here


def _check_record(rec):
    """One status vocabulary, one meaning each, never contradicting the flags."""
    assert rec.status in STATUSES, rec.status
    if rec.status == "nominal_safe":
        assert not rec.active and not rec.relaxed and not rec.fallback, rec
    if rec.status == "relaxed":
        assert rec.relaxed and not rec.fallback, rec
    if rec.relaxed:
        assert rec.status in ("relaxed", "fallback", "nonfinite_nominal"), rec
    if rec.status in ("solved", "solved_cold"):
        assert not rec.relaxed and not rec.fallback, rec


def test_fast_proximity_object_crossing_the_sphere_within_one_step():
    """400 m ahead, closing at 30 m/s, dt 30 s, labelled 'proximity', nominal thrust toward it:
    it crosses the whole sphere inside the period. Nothing can keep 200 m (the thrust moves it
    by metres), so the record says relaxed, the object is treated by its measured speed, and
    the command is the best push there is (no command in the box does better)."""
    mass, dt = 500.0, 30.0
    p, w = np.array([0.0, 400.0, 0.0]), np.array([0.0, -30.0, 0.0])
    obs = Obstacles([p], [w], [2.0], kind="proximity")
    u_nom = np.array([0.0, 1.0, 0.0])
    a, rec = CBFSafetyFilter(SafetyConfig(dt_s=dt)).filter(u_nom, R0, V0, mass, obs)
    _check_record(rec)
    assert rec.relaxed and rec.status == "relaxed" and rec.active
    assert rec.n_crossing == 1 and rec.n_proximity == 0  # 30 m/s > 10 m/s: a crossing
    assert rec.keep_out_deficit_m > 190.0
    assert a[1] <= 0.0  # no thrust toward the object
    d = _min_distance(p, w, _rel_acc(a, mass), dt)
    assert d > _min_distance(p, w, _rel_acc(u_nom, mass), dt) + 1.0
    grid = np.linspace(-1.0, 1.0, 5)
    best = max(
        _min_distance(p, w, _rel_acc((x, y, z), mass), dt) for x in grid for y in grid for z in grid
    )
    assert d >= best - 1e-6, (d, best)


def test_slow_object_passing_through_the_sphere_between_samples():
    """9.9 m/s (a proximity object by speed) passing 180 m abeam, from 234 m before to 232 m
    after the period: both samples lie outside the sphere, the path does not."""
    mass, dt = 500.0, 30.0
    p, w = np.array([180.0, 150.0, 0.0]), np.array([0.0, -9.9, 0.0])
    a, rec = CBFSafetyFilter(SafetyConfig(dt_s=dt)).filter(
        [0.0, 0.0, 0.0], R0, V0, mass, Obstacles([p], [w], [0.0])
    )
    _check_record(rec)
    assert rec.relaxed and rec.status == "relaxed" and rec.n_proximity == 1
    assert rec.keep_out_deficit_m > 10.0
    assert a[0] == pytest.approx(-1.0)  # pushes it outward (+R for the object) flat out


def test_slow_pass_just_outside_is_kept_outside_without_relaxing():
    """The same pass 206 m abeam: the nominal's full push toward it (+R) would carry the path
    to 198 m; the filter trims it so the continuous path stays outside, with no relaxation."""
    mass, dt = 300.0, 30.0
    p, w = np.array([206.0, 150.0, 0.0]), np.array([0.0, -9.9, 0.0])
    u_nom = np.array([1.0, 0.0, 0.0])
    assert _min_distance(p, w, _rel_acc(u_nom, mass), dt) < D_SAFE
    a, rec = CBFSafetyFilter(SafetyConfig(dt_s=dt)).filter(
        u_nom, R0, V0, mass, Obstacles([p], [w], [0.0])
    )
    _check_record(rec)
    assert rec.active and not rec.relaxed and rec.status == "solved"
    assert "keep_out[0]" in rec.active_constraints
    assert _min_distance(p, w, _rel_acc(a, mass), dt) >= D_SAFE
    assert 0.3 < a[0] < 1.0  # trimmed, not reversed


def test_kind_label_cannot_downgrade_a_fast_object():
    flt = CBFSafetyFilter()
    fast = Obstacles([[0, 2e4, 0]], [[0, -500.0, 0]], [1.0], kind="proximity")
    rec = flt.filter([0, 0, 0], R0, V0, 500.0, fast)[1]
    assert rec.n_crossing == 1 and rec.n_proximity == 0
    slow = Obstacles([[0, 2e4, 0]], [[0, -5.0, 0]], [1.0], kind="proximity")
    assert flt.filter([0, 0, 0], R0, V0, 500.0, slow)[1].n_proximity == 1


@pytest.mark.parametrize(
    ("obs", "mass"),
    [
        (Obstacles([[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0]], [0.0]), 500.0),  # at 0 m
        (Obstacles([[0.0, 0.0, 0.0]], [[0.0, -1.0, 0.0]], [0.0]), 500.0),
        (Obstacles([[0.0, 150.0, 0.0]], [[0.0, 0.5, 0.0]], [0.0]), 500.0),  # inside, leaving
        (Obstacles([[0.0, 205.0, 0.0]], [[0.0, -5.0, 0.0]], [2.0]), 1e30),  # no authority
    ],
)
def test_unrecoverable_states_say_relaxed_consistently(obs, mass):
    a, rec = CBFSafetyFilter().filter([0.0, 1.0, 0.0], R0, V0, mass, obs)
    _check_record(rec)
    assert rec.relaxed and rec.status == "relaxed"
    assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)


def test_status_vocabulary_is_documented():
    for status in STATUSES:
        assert f"'{status}'" in hybridorbit.safety.filter.__doc__, status
    with open("docs/ARCHITECTURE.md", encoding="utf-8") as fh:
        doc = fh.read()
    assert all(f"| `{s}` |" in doc for s in STATUSES)


def test_closed_loop_passes_the_measured_kind():
    """The loop hands the filter 'auto' (classification by measured speed), not the mission's
    label: a mission 'proximity' object closing at 30 m/s is a crossing to the filter."""
    from hybridorbit.closedloop.loop import _obstacles_from

    class _Deb:
        kind = "proximity"

    class _Mission:
        debris = (_Deb(), _Deb())

    class _Est:
        debris_ids = np.array([0, 1])
        debris_rel_position = np.array([[0.0, 400.0, 0.0], [0.0, 900.0, 0.0]])
        debris_rel_velocity = np.array([[0.0, -30.0, 0.0], [0.0, -1.0, 0.0]])
        debris_covariance = np.tile(np.eye(6), (2, 1, 1))

    seen = {}

    def make(rel_pos, rel_vel, radius, cov, kinds):
        seen["kinds"] = list(kinds)
        return Obstacles(rel_pos, rel_vel, radius, cov, kind=kinds)

    obs = _obstacles_from(_Est(), _Mission(), make)
    assert seen["kinds"] == ["auto", "auto"]
    rec = CBFSafetyFilter().filter([0, 0, 0], R0, V0, 500.0, obs)[1]
    assert rec.n_crossing == 1 and rec.n_proximity == 1


# ---------------------------------------------------------------- property: continuous time
PROP = settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
    suppress_health_check=[HealthCheck.too_slow],
)

_unit3 = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
_object = st.fixed_dictionaries(
    {
        "dir": _unit3,
        "dist": st.one_of(st.floats(0.0, 600.0), st.floats(600.0, 5000.0)),
        "speed": st.one_of(st.floats(0.0, 10.0), st.floats(10.0, 3000.0)),
        "aim": _unit3,  # lateral offset of the velocity from straight at us
        "lateral": st.floats(0.0, 1.5),
        "radius": st.floats(0.0, 10.0),
        "kind": st.sampled_from(["auto", "proximity", "crossing"]),
    }
)


def _unit(v, fallback=(0.0, 1.0, 0.0)):
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    return v / n if n > 1e-3 else np.asarray(fallback)


@PROP
@given(
    objects=st.lists(_object, min_size=1, max_size=3),
    u=_unit3,
    mass=st.floats(100.0, 1000.0),
    dt=st.sampled_from([5.0, 10.0, 30.0, 60.0]),
    norm_limit=st.sampled_from([None, 25.0]),
)
def test_keep_out_never_entered_within_a_step_without_relaxed(objects, u, mass, dt, norm_limit):
    """Random fast and slow objects, any label, any nominal: over the whole hold interval of
    the filtered command (exact closest approach of the relative motion), no object comes
    inside d_safe + radius unless the record says relaxed."""
    pos, vel = [], []
    for o in objects:
        d = _unit(o["dir"])
        aim = _unit(-d + o["lateral"] * _unit(o["aim"]))
        pos.append(d * o["dist"])
        vel.append(aim * o["speed"])
    obs = Obstacles(pos, vel, [o["radius"] for o in objects], kind=[o["kind"] for o in objects])
    flt = CBFSafetyFilter(SafetyConfig(dt_s=dt, norm_limit_n=norm_limit))
    a, rec = flt.filter(np.asarray(u), R0, V0, mass, obs)
    _check_record(rec)
    assert np.all(np.abs(a) <= 1.0 + 1e-12)
    acc = _rel_acc(a, mass)
    for p, w, o in zip(pos, vel, objects, strict=True):
        d_min = _min_distance(p, w, acc, dt)
        assert rec.relaxed or d_min >= D_SAFE + o["radius"] - 1e-6, (d_min, o, rec)
