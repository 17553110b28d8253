"""Curriculum promotion logic (paper eq. 8) and the figure-4.1 fit: facts from outside the code."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.training.curriculum import Curriculum, CurriculumConfig
from hybridorbit.training.figures import fit_dv_decay


def _cfg(**kw: object) -> CurriculumConfig:
    base = {
        "promote_success": 0.7,
        "min_steps_per_stage": 1_000,
        "eval_every_steps": 500,
        "eval_episodes": 8,
    }
    base.update(kw)
    return CurriculumConfig(**base)  # type: ignore[arg-type]


def test_promotes_only_above_threshold_and_after_min_steps() -> None:
    cur = Curriculum(_cfg())
    # Above the threshold but too early: stays (min_steps_per_stage not reached).
    d = cur.report(500, 0.9)
    assert (d.promoted, d.reason, cur.stage) == (False, "too-early", 1)
    # Exactly at the threshold is not "exceeds": stays.
    d = cur.report(1_000, 0.7)
    assert not d.promoted and cur.stage == 1
    d = cur.report(1_500, 0.75)
    assert d.promoted and d.reason == "threshold" and (d.stage, d.new_stage) == (1, 2)
    assert cur.stage == 2 and cur.steps_in_stage(1_500) == 0
    # The new stage restarts the minimum-steps clock.
    assert not cur.report(2_000, 1.0).promoted
    assert cur.report(2_500, 1.0).promoted and cur.stage == 3
    # The last stage never promotes further.
    d = cur.report(10_000, 1.0)
    assert (d.promoted, d.reason, cur.stage, cur.final) == (False, "final-stage", 3, True)


def test_never_demotes_and_records_regression(caplog: pytest.LogCaptureFixture) -> None:
    cur = Curriculum(_cfg(start_stage=3))
    cur.report(500, 0.9)
    with caplog.at_level("WARNING"):
        d = cur.report(1_000, 0.1)
    assert cur.stage == 3 and not d.promoted and d.reason == "regressed"
    assert "does not demote" in caplog.text
    assert [h.stage for h in cur.history] == [3, 3]


def test_forced_promotion_after_max_steps() -> None:
    cur = Curriculum(_cfg(max_steps_per_stage=2_000))
    assert not cur.report(1_500, 0.0).promoted
    d = cur.report(2_000, 0.0)
    assert d.promoted and d.reason == "forced" and cur.stage == 2


def test_due_schedule_and_fixed_validation_seeds() -> None:
    cfg = _cfg()
    cur = Curriculum(cfg)
    assert not cur.due(499) and cur.due(500)
    cur.report(500, 0.0)
    assert not cur.due(999) and cur.due(1_000)
    seeds = cfg.validation_seeds(2)
    assert seeds == cfg.validation_seeds(2) and len(set(seeds)) == cfg.eval_episodes
    assert set(seeds).isdisjoint(cfg.validation_seeds(3))


def test_state_round_trip() -> None:
    cur = Curriculum(_cfg())
    cur.report(1_000, 0.8)
    cur.report(1_500, 0.2)
    other = Curriculum(_cfg())
    other.load_state_dict(cur.state_dict())
    assert other.stage == cur.stage == 2
    assert other.history == cur.history
    assert other.stage_start_step == 1_000 and other.last_eval_step == 1_500


@pytest.mark.parametrize(
    ("field", "value"),
    [("promote_success", 1.5), ("start_stage", 4), ("eval_episodes", 0), ("n_stages", 0)],
)
def test_bad_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        CurriculumConfig(**{field: value})  # type: ignore[arg-type]


def test_dv_fit_recovers_known_decay() -> None:
    # A synthetic learning curve with known parameters plus noise: the fit must find them.
    rng = np.random.default_rng(0)
    n = np.arange(400)
    dv = 120.0 * np.exp(-0.02 * n) + 150.0 + rng.normal(0.0, 3.0, n.size)
    fit = fit_dv_decay(dv)
    assert fit.converged and fit.plateau_seen
    assert fit.k_per_episode == pytest.approx(0.02, rel=0.1)
    assert fit.dv_inf_mps == pytest.approx(150.0, abs=2.0)
    assert fit.dv0_mps == pytest.approx(120.0, rel=0.08)
    assert fit.drop_fraction == pytest.approx(120.0 / 270.0, rel=0.05)
