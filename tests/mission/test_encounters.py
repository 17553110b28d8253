"""Generated encounters really happen: fine independent propagation finds the planned miss."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar

from hybridorbit.astro.dynamics import ForceModel, accel_drag, accel_j2, accel_two_body
from hybridorbit.mission.encounters import EncounterSpec, place_object
from hybridorbit.mission.scenarios import get_scenario_set
from tests.mission.helpers import encounter_mission


def _rhs(ballistic: float, fm: ForceModel):
    def f(_t: float, y: np.ndarray) -> np.ndarray:
        r, v = y[:3], y[3:]
        a = accel_two_body(r) + accel_j2(r, j2=fm.j2 * fm.j2_scale)
        a = a + accel_drag(r, v, ballistic, fm.density_scale)
        return np.concatenate([v, a])

    return f


def _fine_min_distance(mission, k: int) -> tuple[float, float]:
    """Min sat-object distance near the planned TCA, both coasting, DOP853 at rtol 1e-11.

    An integrator independent of the RK4 that placed the object (scipy's Dormand-Prince 8(5,3)
    on the reference acceleration kernels), dense output, bounded scalar minimisation.
    """
    d = mission.debris[k]
    fm = mission.truth_force_model()
    sc = mission.truth_spacecraft()
    b_sat = float(sc.cd) * sc.area_m2 / mission.initial_state[6]
    t_lo, t_hi = d.tca_s - 60.0, d.tca_s + 60.0
    opts = {"method": "DOP853", "rtol": 1e-11, "atol": 1e-6, "dense_output": True}
    sat = solve_ivp(_rhs(b_sat, fm), (0.0, t_hi), mission.initial_state[:6], **opts)
    obj = solve_ivp(_rhs(d.ballistic_m2_kg, fm), (d.appear_s, t_hi), d.state0[:6], **opts)

    def dist(t: float) -> float:
        return float(np.linalg.norm(obj.sol(t)[:3] - sat.sol(t)[:3]))

    grid = np.linspace(t_lo, t_hi, 2401)
    j = int(np.argmin([dist(t) for t in grid]))
    res = minimize_scalar(
        dist,
        bounds=(grid[max(j - 1, 0)], grid[min(j + 1, 2400)]),
        method="bounded",
        options={"xatol": 1e-7},
    )
    return float(res.fun), float(res.x)


@pytest.mark.parametrize(
    ("kind", "speed", "miss"),
    [
        ("crossing", 7000.0, 500.0),
        ("crossing", 300.0, 800.0),
        ("crossing", 13000.0, 250.0),
        ("proximity", 0.5, 150.0),
        ("proximity", 4.0, 60.0),
    ],
)
def test_encounter_reaches_planned_miss_within_one_percent(kind, speed, miss):
    spec = EncounterSpec(
        kind=kind,
        appear_s=1000.0,
        tca_s=2500.0,
        miss_m=miss,
        rel_speed_m_s=speed,
        miss_angle_rad=0.7,
        ballistic_m2_kg=0.02,
        rel_direction_rtn=(0.3, -1.0, 0.4),
        d_safe_m=1000.0 if kind == "crossing" else 200.0,
    )
    m = encounter_mission([spec])
    d_min, t_min = _fine_min_distance(m, 0)
    assert d_min == pytest.approx(miss, rel=0.01)
    assert abs(t_min - 2500.0) < (1.0 if kind == "crossing" else 30.0)
    assert m.debris[0].rel_speed_m_s == pytest.approx(speed, rel=0.02)


def test_typical_debris_predicted_approach_under_1km():
    m = get_scenario_set("typical")[0]
    d_min, t_min = _fine_min_distance(m, 0)
    assert d_min < 1000.0
    assert d_min == pytest.approx(500.0, rel=0.01)
    assert t_min == pytest.approx(4000.0, abs=1.0)


def test_place_object_geometry():
    """Miss perpendicular to v_rel (closest approach of straight relative motion) and the
    crossing object's speed equals the spacecraft's (a circular-like object on another plane)."""
    r = np.array([6878e3, 0.0, 0.0])
    v = np.array([0.0, 7612.0 * math.cos(1.7), 7612.0 * math.sin(1.7)])
    spec = EncounterSpec(
        kind="crossing",
        appear_s=0.0,
        tca_s=10.0,
        miss_m=400.0,
        rel_speed_m_s=9000.0,
        miss_angle_rad=1.1,
    )
    r_o, v_o, miss_rtn = place_object(r, v, spec)
    assert np.linalg.norm(r_o - r) == pytest.approx(400.0)
    assert np.dot(r_o - r, v_o - v) == pytest.approx(0.0, abs=1e-6)
    assert np.linalg.norm(v_o) == pytest.approx(np.linalg.norm(v), rel=1e-12)
    assert np.linalg.norm(v_o - v) == pytest.approx(9000.0, rel=1e-9)
    assert np.linalg.norm(miss_rtn) == pytest.approx(400.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [("rel_speed_m_s", 50.0), ("miss_m", -1.0), ("d_safe_m", -5.0), ("appear_s", 20.0)],
)
def test_bad_encounter_spec_raises(field, value):
    kw = {
        "kind": "crossing",
        "appear_s": 0.0,
        "tca_s": 10.0,
        "miss_m": 100.0,
        "rel_speed_m_s": 1000.0,
    }
    kw[field] = value
    with pytest.raises(ValueError, match=field):
        EncounterSpec(**kw)
