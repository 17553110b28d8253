"""The avoidance planner's Pc method (``AvoidanceConfig.pc_method``): "auto" keeps Foster where
the 2D assumptions hold and decides on 3D-Nc where they do not; a CDM's covariances reach it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.frames import rtn_basis
from hybridorbit.conjunction import collision_probability_batch
from hybridorbit.conjunction.cdm import read_cdm
from hybridorbit.conjunction.decide import first_safe_index
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.from_cdm import mission_from_cdm
from hybridorbit.mission.scenarios import get_scenario_set
from hybridorbit.policies.classic.avoidance import AvoidanceConfig, AvoidancePlanner, assess
from hybridorbit.policies.classic.relative_motion import cw_stm
from tests.cdm_data import LOCAL_CDM_DIR
from tests.policies.test_avoidance import _estimate_at_appearance

HST = "000020580_conj_000022015_20210315_212955_20210313_065123"
COV = np.diag([200.0**2] * 3 + [0.02**2] * 3)


def _crossing_estimate() -> tuple[NavigationEstimate, float]:
    """The typical mission's crossing (~km/s) when its object appears, track covariance COV."""
    mission = get_scenario_set("typical")[0]
    return _estimate_at_appearance(mission, COV), mission.debris[0].depart_s


def _slow_estimate(v_rel: float = 10.0, lead_s: float = 1500.0) -> NavigationEstimate:
    """A slow, long co-orbital encounter: the object crosses our orbit plane at ``v_rel``
    (normal) 100 m ahead along-track, ``lead_s`` from now (CW motion back from TCA)."""
    a = 6878e3
    r = np.array([a, 0.0, 0.0])
    v = np.array([0.0, math.sqrt(MU_EARTH / a), 0.0])
    n = math.sqrt(MU_EARTH / a**3)
    x_tca = np.array([0.0, 100.0, 0.0, 0.0, 0.0, v_rel])
    x0 = cw_stm(n, -lead_s) @ x_tca
    q = rtn_basis(r, v)
    rho, rho_dot = x0[:3], x0[3:] + n * np.array([-x0[1], x0[0], 0.0])
    return NavigationEstimate(
        t_s=0.0,
        state=np.concatenate([r, v, [500.0]]),
        covariance=np.eye(6),
        debris_ids=np.array([0]),
        debris_rel_position=(q.T @ rho)[None],
        debris_rel_velocity=(q.T @ rho_dot)[None],
        debris_covariance=np.diag([150.0**2] * 3 + [0.05**2] * 3)[None],
    )


def test_auto_equals_foster_on_a_high_speed_crossing() -> None:
    est, end = _crossing_estimate()
    auto = assess(est, end, 60.0, pc_method="auto")
    foster = assess(est, end, 60.0, pc_method="foster")
    assert auto.methods == ("foster",)
    assert "2D assumptions hold" in auto.reasons[0]
    assert foster.pc[0] > 1e-8  # a Pc that means something, not an underflow
    assert auto.pc[0] == pytest.approx(float(foster.pc[0]), rel=1e-12)
    # The 2D Pc on cov1 + cov2 is the grown track covariance of before: cov2 carries it all.
    np.testing.assert_array_equal(auto.cov, foster.cov)
    assert auto.cov1 is not None and auto.cov2 is not None
    np.testing.assert_allclose(auto.cov1[0, :3, :3] + auto.cov2[0, :3, :3], foster.cov[0])


def test_slow_encounter_is_decided_and_verified_with_nc3d() -> None:
    est = _slow_estimate()
    conj = assess(est, 3000.0, 60.0, pc_method="auto")
    assert conj.methods == ("nc3d",)
    assert "extended" in conj.reasons[0]
    assert 5.0 < float(np.linalg.norm(conj.v_rel[0])) < 20.0
    assert conj.cov1 is not None and conj.cov2 is not None
    r1, v1 = conj.own_at_tca[:, :3], conj.own_at_tca[:, 3:]
    (ref,) = collision_probability_batch(
        r1, v1, conj.cov1, r1 + conj.miss, v1 + conj.v_rel, conj.cov2, 10.0, "nc3d"
    )
    assert conj.pc[0] == pytest.approx(ref.pc, rel=1e-12)
    # Close to Foster here (a near-rectilinear pass), but not Foster's number.
    assert conj.pc[0] != pytest.approx(float(conj.foster[0]), rel=1e-5)
    # The trigger uses the 3D-Nc Pc, and the plan's check too (d_safe below the miss: the Pc
    # alone triggers).
    planner = AvoidancePlanner(AvoidanceConfig(d_safe_m=20.0))
    planner.step(est, d_safe_m=20.0, a_ref=math.inf, horizon_end_s=3000.0)
    assert len(planner.plans) == 1
    plan = planner.plans[0]
    assert plan.pc_method == "nc3d"
    assert plan.trigger_pc == pytest.approx(float(conj.pc[0]), rel=1e-12)
    assert plan.trigger_pc > 1e-4
    assert plan.planned_pc <= 0.3e-4
    # "foster" decides on the 2D Pc of the same encounter.
    old = AvoidancePlanner(AvoidanceConfig(d_safe_m=20.0, pc_method="foster"))
    old.step(est, d_safe_m=20.0, a_ref=math.inf, horizon_end_s=3000.0)
    assert old.plans[0].pc_method == "foster"
    assert old.plans[0].trigger_pc == pytest.approx(float(conj.foster[0]), rel=1e-12)


def test_bad_pc_method_is_refused_in_one_line() -> None:
    with pytest.raises(ValueError) as err:
        AvoidanceConfig(pc_method="nc3d")
    msg = str(err.value)
    assert msg == "AvoidanceConfig.pc_method: allowed auto, foster, got 'nc3d'"
    assert "\n" not in msg


def test_a_cdm_mission_hands_its_covariances_to_the_planner() -> None:
    record = read_cdm(
        LOCAL_CDM_DIR / "000020580_conj_000022015_20210315_212955_20210313_065123.cdm"
    )
    mission = mission_from_cdm(record, lead_orbits=0.5)
    planner = AvoidancePlanner()
    planner.reset(mission)
    np.testing.assert_array_equal(
        planner.tca_covariances[0], np.stack([record.primary.cov_eci, record.secondary.cov_eci])
    )
    est, end = _crossing_estimate()
    conj = assess(est, end, 60.0, tca_covariances=planner.tca_covariances)
    assert conj.cov2 is not None
    np.testing.assert_allclose(conj.cov[0], record.cov_pos_combined_eci)
    np.testing.assert_array_equal(conj.cov2[0], record.secondary.cov_eci)


def test_first_safe_index_brackets_by_doubling() -> None:
    calls: list[int] = []

    def safe(idx: np.ndarray) -> np.ndarray:
        calls.append(idx.size)
        return idx >= 37

    assert first_safe_index(safe, 3, 160) == 37
    assert len(calls) == 3  # the guess, the doubling, the bracket
    assert first_safe_index(lambda i: i >= 0, 5, 160) == 5
    assert first_safe_index(lambda i: i > 1000, 5, 160) == 160


def test_encounters_too_close_to_act_on_keep_foster() -> None:
    """The planner neither triggers on nor plans for an encounter within ``min_lead_s``, so
    ``choice_after_s`` leaves it Foster's (no choice, no 3D-Nc) and the others as they were."""
    est = _slow_estimate()
    conj = assess(est, 3000.0, 60.0, pc_method="auto")
    t_ca = float(conj.t_ca[0])
    late = assess(est, 3000.0, 60.0, pc_method="auto", choice_after_s=t_ca)
    assert late.methods == ("foster",)
    assert "too close to act on" in late.reasons[0]
    assert late.pc[0] == late.foster[0] == conj.foster[0]
    early = assess(est, 3000.0, 60.0, pc_method="auto", choice_after_s=t_ca - 1.0)
    assert early.methods == ("nc3d",)
    assert early.pc[0] == conj.pc[0]
