"""Task timeline semantics and config validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridorbit.astro.dynamics import ForceModel
from hybridorbit.mission import Avoid, EnvConfig, Maintain, Mission, Perturbation, Transfer
from hybridorbit.mission.env import OrbitControlEnv
from hybridorbit.mission.observation import compile_missions
from hybridorbit.mission.perturbations import apply_actuator, misalignment_matrix
from hybridorbit.mission.scenarios import get_scenario_set
from tests.mission.helpers import A0, I0, initial_state, maintain_only


def test_active_and_next_task():
    m = get_scenario_set("typical")[0]
    assert m.active_task(1999.0).start_s == 0.0
    assert isinstance(m.active_task(2000.0), Avoid)
    assert isinstance(m.active_task(4700.0), Maintain)  # the avoid window closed at 4600 s
    assert isinstance(m.orbit_task(3000.0), Maintain)
    assert isinstance(m.active_task(5000.0), Transfer)
    assert isinstance(m.next_task(2500.0), Transfer)
    assert m.next_task(6000.0) is None


def test_negative_d_safe_raises():
    with pytest.raises(ValueError, match="d_safe"):
        Avoid(0.0, 10.0, (0,), d_safe_m=-1.0)


def test_unsorted_tasks_raise():
    tasks = (Transfer(100.0, A0 + 1e4, I0, 500.0), Maintain(0.0, A0, I0))
    with pytest.raises(ValueError, match="sorted"):
        Mission("x", tasks, 600.0, initial_state())


def test_n_max_exceeded_raises():
    m = get_scenario_set("new-threat")[0]
    with pytest.raises(ValueError, match="n_debris_max"):
        compile_missions([m], n_debris_max=3)
    with pytest.raises(ValueError, match="n_debris_max"):
        OrbitControlEnv(missions=[m], config=EnvConfig(n_debris_max=4))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("density_scale", 0.0),
        ("j2_scale", -1.0),
        ("cd_scale", 20.0),
        ("mass_error", 0.9),
        ("thrust_mag_error", -0.7),
        ("thrust_misalign_rad", 1.0),
        ("pos_sigma_m", -1.0),
        ("vel_sigma_m_s", 1e3),
        ("n_debris", 6),
    ],
)
def test_perturbation_validation_names_field_and_range(field, value):
    with pytest.raises(ValueError, match=rf"{field}.*allowed"):
        Perturbation(**{field: value})


def test_env_config_validation():
    with pytest.raises(ValueError, match="dt_s"):
        EnvConfig(dt_s=-30.0)
    with pytest.raises(ValueError, match="substeps"):
        EnvConfig(substeps=0)
    assert EnvConfig().n_substeps == 3 and EnvConfig(dt_s=60.0).n_substeps == 6


def _coast_end(pert: Perturbation, command=(0.0, 0.0, 0.0), steps: int = 40) -> np.ndarray:
    env = OrbitControlEnv(missions=[maintain_only(5000.0, pert)])
    env.reset(seed=0)
    for _ in range(steps):
        env.step(np.asarray(command, np.float32))
    return env.sim.state[0].copy()


@pytest.mark.parametrize(
    ("knob", "value", "command"),
    [
        ("density_scale", 3.0, (0, 0, 0)),
        ("j2_scale", 1.2, (0, 0, 0)),
        ("cd_scale", 2.0, (0, 0, 0)),
        ("mass_error", 0.2, (0, 1, 0)),
        ("thrust_mag_error", 0.2, (0, 1, 0)),
        ("thrust_misalign_rad", 0.1, (0, 1, 0)),
    ],
)
def test_every_truth_knob_changes_the_trajectory(knob, value, command):
    nominal = _coast_end(Perturbation(), command)
    perturbed = _coast_end(Perturbation(**{knob: value}), command)
    assert np.linalg.norm(perturbed[:3] - nominal[:3]) > 0.1  # metres


def test_actuator_errors_change_delivered_thrust():
    f = np.array([[0.0, 20.0, 0.0]])
    rot = misalignment_matrix(0.1, seed=3)[None]
    out = apply_actuator(f, np.array([1.2]), rot)
    assert np.linalg.norm(out) == pytest.approx(24.0)
    assert math.acos(out[0] @ f[0] / (24.0 * 20.0)) <= 0.1 + 1e-12
    assert np.allclose(rot[0] @ rot[0].T, np.eye(3))


def test_truth_force_model_scales():
    m = maintain_only(pert=Perturbation(density_scale=1.5, j2_scale=1.2))
    fm = m.truth_force_model(ForceModel())
    assert fm.density_scale == 1.5 and fm.j2_scale == 1.2
