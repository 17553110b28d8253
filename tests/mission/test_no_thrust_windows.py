"""A decision whose zero-order-hold period touches a no-thrust window never thrusts inside it.

The fact checked is an interval one: a command held over [t, t + dt) overlaps a window
[w0, w1) exactly when t < w1 and w0 < t + dt. With 30 s decisions and windows on a 10 s grid,
a window that opens 10 s into a decision used to get 20 s of thrust (the filter looked at the
decision instant only; the training env's filter hook did not look at all). Behind a filter the
whole decision is zeroed, in the env as in the closed loop; without one the env only charges the
penalty (seconds inside times |command|).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hybridorbit.mission.env import OrbitControlEnv
from hybridorbit.mission.scenarios import get_scenario_set
from hybridorbit.mission.tasks import window_overlap_s


def _mission(w0: float):
    m = get_scenario_set("typical")[0]
    return replace(m, debris=(), tasks=m.tasks[:1], no_thrust_windows=((w0, w0 + 600.0),))


@pytest.mark.parametrize(
    ("t0", "blocked"),
    [(570.0, False), (580.0, True), (590.0, True), (600.0, True), (1170.0, True), (1200.0, False)],
)
def test_thrust_blocked_is_interval_overlap(t0: float, blocked: bool) -> None:
    m = _mission(600.0)
    assert m.thrust_blocked(t0, t0 + 30.0) is blocked
    want = max(0.0, min(1200.0, t0 + 30.0) - max(600.0, t0))
    got = window_overlap_s(np.array([[[600.0, 1200.0]]]), np.array([t0]), np.array([t0 + 30.0]))
    assert got[0] == pytest.approx(want)


def _fly_full_thrust(with_filter: bool) -> tuple[list[float], float]:
    """Mass before and after each of 25 decisions of full along-track thrust, and the summed
    no-thrust penalty, on a mission whose window opens at 610 s: 10 s into the decision that
    starts at 600 s."""
    identity = (lambda est, cmd: (cmd, {})) if with_filter else None
    env = OrbitControlEnv(action_filter=identity)
    env.reset(seed=0, options={"mission": _mission(610.0)})
    mass, pen = [], 0.0
    for _ in range(25):
        mass.append(float(env.sim.state[0, 6]))
        _, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0], np.float32))
        pen += float(info["reward_terms"]["pen_no_thrust"])
    mass.append(float(env.sim.state[0, 6]))
    return mass, pen


def test_behind_a_filter_the_straddling_decision_is_zeroed() -> None:
    mass, pen = _fly_full_thrust(with_filter=True)
    burn = -np.diff(mass)
    assert np.all(burn[:20] > 0)  # decisions 0-570 s: thrust
    assert burn[20] == 0.0  # 600-630 s touches the window opening at 610 s
    assert pen == 0.0


def test_without_a_filter_the_env_charges_the_seconds_inside() -> None:
    mass, pen = _fly_full_thrust(with_filter=False)
    assert -np.diff(mass)[20] > 0.0
    assert pen < 0.0
