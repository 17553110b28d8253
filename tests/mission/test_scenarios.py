"""Scenario sets: the paper's numbers, determinism, set relations, curriculum stages."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from hybridorbit.astro.constants import J2_EARTH
from hybridorbit.astro.elements import mean_elements
from hybridorbit.mission import Avoid, Maintain, Perturbation, Transfer, get_scenario_set
from hybridorbit.mission.scenarios import orbit_period_s, sample_training_missions

DEG = math.pi / 180


def test_typical_matches_paper_section_4_2():
    (m,) = get_scenario_set("typical")
    mean = mean_elements(m.initial_state[:3], m.initial_state[3:6])
    assert mean[0] == pytest.approx(6878e3, abs=1.0)  # MEAN a0, not osculating
    assert mean[3] == pytest.approx(98.0 * DEG, abs=1e-9)
    assert math.hypot(mean[1], mean[2]) < 1e-6
    assert m.initial_state[6] == 500.0
    assert isinstance(m.active_task(0.0), Maintain)
    assert isinstance(m.active_task(2500.0), Avoid)
    d = m.debris[0]
    assert d.appear_s == 2000.0 and d.miss_m < 1000.0 and d.kind == "crossing"
    assert m.next_task(1000.0).start_s == 2000.0
    tr = m.transfers[0]
    assert tr.start_s == 5000.0
    assert tr.a_target_m == 7078e3 and tr.inc_target_rad == pytest.approx(98.5 * DEG)
    # Deadline 3.5 orbits after the command: room for the ~127 m/s bound at 0.04 m/s^2/axis.
    assert tr.deadline_s - 5000.0 == pytest.approx(3.5 * orbit_period_s(6878e3), abs=10.0)
    assert (tr.deadline_s - 5000.0) > 127.0 / 0.04
    assert m.duration_s == tr.deadline_s


def test_sets_are_deterministic_and_pickleable():
    a = get_scenario_set("test", seed=3)
    b = get_scenario_set("test", seed=3)
    c = get_scenario_set("test", seed=4)
    assert len(a) == 20
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.initial_state, y.initial_state)
        assert [d.state0.tobytes() for d in x.debris] == [d.state0.tobytes() for d in y.debris]
    assert not np.array_equal(a[0].initial_state, c[0].initial_state)
    back = pickle.loads(pickle.dumps(a[5]))
    assert np.array_equal(back.initial_state, a[5].initial_state)
    assert back.tasks == a[5].tasks


def test_test_set_contents():
    for m in get_scenario_set("test"):
        kinds = {type(t) for t in m.tasks}
        assert kinds == {Maintain, Avoid, Transfer}
        assert 1 <= len(m.debris) <= 3
        assert all(d.miss_m < d.d_safe_m for d in m.debris)  # avoidance is needed


def test_high_perturbation_is_the_test_set_with_scaled_truth():
    test = get_scenario_set("test")
    high = get_scenario_set("high-perturbation")
    for t, h in zip(test, high, strict=True):
        assert t.tasks == h.tasks
        # Same orbit in the sense that matters: the same MEAN elements under each set's truth J2.
        mean_t = mean_elements(t.initial_state[:3], t.initial_state[3:6], j2=J2_EARTH)
        mean_h = mean_elements(h.initial_state[:3], h.initial_state[3:6], j2=1.2 * J2_EARTH)
        np.testing.assert_allclose(mean_h[[0, 3]], mean_t[[0, 3]], rtol=1e-9)
        assert h.perturbation.density_scale == 1.5 and h.perturbation.j2_scale == 1.2
        assert h.truth_force_model().j2_scale == 1.2
        # Encounters re-placed with the perturbed truth: objects start elsewhere.
        assert not np.allclose(t.debris[0].state0, h.debris[0].state0)


def test_new_threat_has_five_objects_and_faster_crossings():
    sets = get_scenario_set("new-threat")
    assert all(len(m.debris) == 5 for m in sets)
    speeds = [d.rel_speed_m_s for m in sets for d in m.debris if d.kind == "crossing"]
    assert min(speeds) > 9000.0


def test_unknown_set_lists_valid_names():
    with pytest.raises(ValueError, match=r"typical.*test.*high-perturbation.*new-threat"):
        get_scenario_set("nope")


def test_debris_count_knob_is_applied():
    sets = get_scenario_set("test", perturbation=Perturbation(n_debris=2))
    assert all(len(m.debris) == 2 for m in sets)


def test_curriculum_stages():
    rng = np.random.default_rng(0)
    s1 = sample_training_missions(rng, 1, 10)
    s2 = sample_training_missions(rng, 2, 10)
    s3 = sample_training_missions(rng, 3, 10)
    assert all({type(t) for t in m.tasks} == {Maintain} and not m.debris for m in s1)
    assert all(any(isinstance(t, Transfer) for t in m.tasks) and not m.debris for m in s2)
    assert all(1 <= len(m.debris) <= 3 for m in s3)
    das = [abs(m.transfers[0].a_target_m - m.tasks[0].a_ref_m) for m in s2]
    assert min(das) >= 5e3 - 1 and max(das) <= 200e3 + 1 and np.ptp(das) > 50e3
    with pytest.raises(ValueError, match="stage"):
        sample_training_missions(rng, 4, 1)
    again = sample_training_missions(np.random.default_rng(0), 1, 10)
    assert all(
        np.array_equal(x.initial_state, y.initial_state) for x, y in zip(s1, again, strict=True)
    )


@pytest.mark.parametrize("name", ["test", "high-perturbation", "new-threat"])
def test_the_200_sequence_sets_extend_the_20_sequence_sets(name: str) -> None:
    small = get_scenario_set(name, seed=0)
    large = get_scenario_set(f"{name}-200", seed=0)
    assert len(small) == 20 and len(large) == 200
    for a, b in zip(small, large[:20], strict=True):
        assert a.name == b.name
        np.testing.assert_array_equal(a.initial_state, b.initial_state)
        assert [d.tca_s for d in a.debris] == [d.tca_s for d in b.debris]
        assert a.perturbation == b.perturbation
    assert len({m.name for m in large}) == 200
