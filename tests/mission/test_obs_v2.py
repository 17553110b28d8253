"""obs-v2's own features against two-body physics and against obs-v1.

The steering features claim a sign: thrust along-track with the sign of "e steering" moves the
eccentricity toward its target, thrust cross-track with the sign of "i steering" moves the
inclination toward its target. Both are checked with the RK4 propagator on a two-body force
model (osculating elements then change by thrust alone; no Gauss equation is coded anywhere in
the package), on random orbits, one 30 s decision at full thrust.
"""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.astro.constants import MU_EARTH, R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.astro.elements import coe_to_rv, rv_to_coe
from hybridorbit.mission import EnvConfig, ObsLayout
from hybridorbit.mission.observation import (
    OWN_FEATURES_V2,
    compile_missions,
    encode_batch,
    task_indices,
)
from hybridorbit.mission.tasks import DEG, Mission, Transfer

TWO_BODY = ForceModel(j2=0.0, drag=False)
N_ORBITS = 64


def _orbits(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Random LEO orbits (N, 6 classical elements) and their (N, 7) states at 500 kg."""
    rng = np.random.default_rng(seed)
    a = R_EARTH + rng.uniform(450e3, 650e3, N_ORBITS)
    coe = np.column_stack(
        [
            a,
            rng.uniform(2e-3, 8e-3, N_ORBITS),
            rng.uniform(90.0, 100.0, N_ORBITS) * DEG,
            rng.uniform(0, 2 * np.pi, N_ORBITS),
            rng.uniform(0, 2 * np.pi, N_ORBITS),
            rng.uniform(0, 2 * np.pi, N_ORBITS),
        ]
    )
    r, v = coe_to_rv(coe)
    return coe, np.column_stack([r, v, np.full(N_ORBITS, 500.0)])


def _node_frame(coe: np.ndarray) -> np.ndarray:
    """(a, e cos w, e sin w, i, raan, u) rows: the encoder's mean-element layout."""
    a, e, inc, raan, argp, nu = coe.T
    return np.column_stack([a, e * np.cos(argp), e * np.sin(argp), inc, raan, argp + nu])


def _own(coe: np.ndarray, state: np.ndarray, e_t: np.ndarray, i_t: np.ndarray, version: str):
    """Own blocks (N, 16) of missions whose only task is a transfer to (e_t, i_t)."""
    missions = [
        Mission(
            name=f"m{k}",
            tasks=(
                Transfer(0.0, float(coe[k, 0]), float(i_t[k]), 6000.0, ecc_target=float(e_t[k])),
            ),
            duration_s=6000.0,
            initial_state=state[k],
        )
        for k in range(len(coe))
    ]
    layout = ObsLayout(n_debris_max=0, version=version)
    table = compile_missions(missions, 0)
    t = np.zeros(len(coe))
    empty = np.zeros((len(coe), 0, 3))
    flat = encode_batch(
        table, t, state, _node_frame(coe), empty, empty, np.zeros((len(coe), 0), bool),
        np.zeros((len(coe), 3)), Spacecraft(), layout, task_indices(table, t),
    )  # fmt: skip
    return flat[:, : layout.own_dim].astype(np.float64)


def _after_one_decision(state: np.ndarray, thrust_rtn_n: np.ndarray) -> np.ndarray:
    out = propagate(state, thrust_rtn_n, 30.0, substeps=3, force_model=TWO_BODY)
    return rv_to_coe(out[:, :3], out[:, 3:6], MU_EARTH)


def test_local_frame_e_vector_is_e_cos_nu_and_minus_e_sin_nu() -> None:
    coe, state = _orbits(1)
    own = _own(coe, state, coe[:, 1], coe[:, 2], "obs-v2")
    e, nu = coe[:, 1], coe[:, 5]
    np.testing.assert_allclose(own[:, 2], e * np.cos(nu) / 0.01, atol=1e-6)
    # The e-vector points at perigee: past perigee (sin nu > 0) it lies behind, along -t_hat.
    np.testing.assert_allclose(own[:, 3], -e * np.sin(nu) / 0.01, atol=1e-6)


def test_e_steering_sign_moves_e_toward_its_target() -> None:
    coe, state = _orbits(2)
    rng = np.random.default_rng(3)
    # Targets 2e-3 away on either side, so the sign of (e - e_t) is unambiguous.
    e_t = np.clip(coe[:, 1] + rng.choice([-2e-3, 2e-3], N_ORBITS), 0.0, None)
    steer = _own(coe, state, e_t, coe[:, 2], "obs-v2")[:, 9]
    # Skip the few orbits near nu = +-90 deg, where along-track thrust hardly changes e.
    clear = np.abs(steer) > 0.2
    assert clear.sum() > N_ORBITS // 2
    f = 20.0 * np.sign(steer)
    with_sign = _after_one_decision(state, np.column_stack([0 * f, f, 0 * f]))
    against = _after_one_decision(state, np.column_stack([0 * f, -f, 0 * f]))
    gap_with = np.abs(with_sign[:, 1] - e_t)
    gap_against = np.abs(against[:, 1] - e_t)
    assert np.all(gap_with[clear] < gap_against[clear])


def test_i_steering_sign_moves_i_toward_its_target() -> None:
    coe, state = _orbits(4)
    rng = np.random.default_rng(5)
    i_t = coe[:, 2] + rng.choice([-0.05, 0.05], N_ORBITS) * DEG
    steer = _own(coe, state, coe[:, 1], i_t, "obs-v2")[:, 10]
    clear = np.abs(steer) > 0.2  # away from the poles of the orbit (u = +-90 deg)
    assert clear.sum() > N_ORBITS // 2
    f = 20.0 * np.sign(steer)
    with_sign = _after_one_decision(state, np.column_stack([0 * f, 0 * f, f]))
    against = _after_one_decision(state, np.column_stack([0 * f, 0 * f, -f]))
    assert np.all(np.abs(with_sign[clear, 2] - i_t[clear]) < np.abs(against[clear, 2] - i_t[clear]))


def test_v2_changes_only_its_four_features() -> None:
    coe, state = _orbits(6)
    v1 = _own(coe, state, coe[:, 1] * 0.5, coe[:, 2] + 0.02 * DEG, "obs-v1")
    v2 = _own(coe, state, coe[:, 1] * 0.5, coe[:, 2] + 0.02 * DEG, "obs-v2")
    kept = [k for k in range(v1.shape[1]) if k not in OWN_FEATURES_V2]
    np.testing.assert_array_equal(v1[:, kept], v2[:, kept])
    assert not np.allclose(v1[:, sorted(OWN_FEATURES_V2)], v2[:, sorted(OWN_FEATURES_V2)])


def test_unknown_versions_are_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"ObsLayout.version.*obs-v2"):
        ObsLayout(version="obs-v9")
    with pytest.raises(ValueError, match=r"EnvConfig.obs_version"):
        EnvConfig(obs_version="v2")
    assert EnvConfig(obs_version="obs-v2").layout == ObsLayout(version="obs-v2")
