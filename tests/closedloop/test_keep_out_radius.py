"""One keep-out radius: the filter the closed loop and training fly behind keeps exactly the
safety distance every mission scores its objects against."""

import pytest

from hybridorbit.closedloop.parts import make_safety_filter, safety_config
from hybridorbit.mission.scenarios import SCENARIO_SETS, get_scenario_set
from hybridorbit.training.envs import make_batch_filter


@pytest.mark.parametrize("name", SCENARIO_SETS)
def test_filter_distances_are_the_missions_safety_distances(name: str) -> None:
    cfg = safety_config(30.0)
    by_kind = {"crossing": cfg.d_safe_crossing_m, "proximity": cfg.d_safe_proximity_m}
    missions = get_scenario_set(name, seed=0)
    objects = [d for m in missions for d in m.debris]
    assert objects
    for d in objects:
        assert d.d_safe_m == by_kind[d.kind], (name, d.kind, d.d_safe_m)
    # the design's distances (1 km crossing, 200 m keep-out), not whatever both happen to hold
    assert (cfg.d_safe_crossing_m, cfg.d_safe_proximity_m) == (1000.0, 200.0)


def test_training_and_closed_loop_filters_share_the_configuration() -> None:
    hook = make_batch_filter(30.0)
    assert hook.safety_filter.config == make_safety_filter(30.0).config == safety_config(30.0)
