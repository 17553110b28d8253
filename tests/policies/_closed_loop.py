"""Perfect-knowledge closed loop for the classic-controller tests (truth = astro.dynamics)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.astro.elements import mean_elements, mean_to_rv
from hybridorbit.mission.estimate import NavigationEstimate

DEG = math.pi / 180.0


def mean_state(a: float, inc_deg: float, raan: float = 0.3, u: float = 0.0) -> np.ndarray:
    """Truth state (7,) whose MEAN elements are a, e = 0, inc, raan, u, mass 500 kg."""
    r, v = mean_to_rv(np.array([a, 0.0, 0.0, inc_deg * DEG, raan, u]))
    return np.concatenate([r, v, [500.0]])


def run(
    command: Callable[[NavigationEstimate], np.ndarray],
    state: np.ndarray,
    duration_s: float,
    dt_s: float = 30.0,
    substeps: int = 3,
    force_model: ForceModel | None = None,
    spacecraft: Spacecraft | None = None,
    estimate_extra: Callable[[float, np.ndarray], dict] | None = None,
) -> dict[str, np.ndarray]:
    """Fly ``command`` (normalised RTN) for duration_s; returns t, mean elements, dv history."""
    fm = force_model or ForceModel()
    sc = spacecraft or Spacecraft()
    s = np.asarray(state, dtype=np.float64)[None]
    n = round(duration_s / dt_s)
    ts, means, dvs, states = [], [], [], []
    dv = 0.0
    t = 0.0
    for _ in range(n):
        extra = estimate_extra(t, s[0]) if estimate_extra else {}
        est = NavigationEstimate(t_s=t, state=s[0].copy(), covariance=np.eye(6), **extra)
        cmd = np.asarray(command(est), dtype=np.float64)
        assert cmd.shape == (3,) and np.all(np.abs(cmd) <= 1.0)
        force = cmd * sc.f_max_n
        dv += float(np.linalg.norm(force)) / s[0, 6] * dt_s
        s = propagate(s, force[None], dt_s, substeps, fm, sc)
        t += dt_s
        ts.append(t)
        means.append(mean_elements(s[0, :3], s[0, 3:6]))
        dvs.append(dv)
        states.append(s[0].copy())
    return {
        "t": np.array(ts),
        "mean": np.array(means),
        "dv": np.array(dvs),
        "state": np.array(states),
    }
