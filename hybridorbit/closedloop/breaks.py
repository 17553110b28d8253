"""Which objective an episode broke first, when, and what caused it (issue "failure table").

From one episode's series (TIMESERIES_CONTRACT) and the success figures `episode_metrics`
already has: the time each objective first broke, and for the first of them the phase in
force (the mission's active task and the policy's mode) and its cause:

- ``burn``: thrust in the orbit before the break moved the broken element (the Delta-v per
  source, the policy's mode for its own commands and "filter" for what the safety filter
  changed, per RTN axis; the source with most Delta-v along the element's axes, T and R for
  a, N for i, is named with its axis, and the avoidance burns of that orbit are counted).
- ``estimate``: the corridor broke while the navigator's own estimate, judged under the same
  truth J2 as the truth, still read inside it: the estimate hid the exit.
- ``drift``: less than `DRIFT_DV_M_S` along those axes in the orbit before (drag and J2
  carried it out).
- ``deadline`` (a transfer not reached) and ``end`` (collision, altitude floor, empty tank,
  error): the end reason says it.

The corridor is sampled at decisions (before each step), so an exit is dated at the first
decision that reads outside (at most one period late), or at the episode's end when only the
last step left it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import J2_EARTH, MU_EARTH
from hybridorbit.closedloop.metrics import is_bad_end
from hybridorbit.mission.env_kernels import mean_elements_fast
from hybridorbit.mission.tasks import Maintain, Mission

Array = NDArray[np.float64]

OBJECTIVES: tuple[str, ...] = ("corridor", "keep_out", "transfer", "thrust_limits", "bad_end")
"""The objectives of strict success, in `hybridorbit.experiments.tables.failure_rows`' order."""

CAUSES: tuple[str, ...] = ("burn", "estimate", "drift", "deadline", "end")
"""What `first_break` may name as the cause."""

ORBIT_S = 5700.0
"""About one LEO orbit [s]: a burn ended longer ago than this is not the cause."""

DRIFT_DV_M_S = 0.05
"""Less Delta-v than this [m/s] along the broken element's axes in the orbit before: drift."""

_AXES = ("R", "T", "N")


def _maintain_at(mission: Mission, t_s: Array) -> list[Maintain | None]:
    out: list[Maintain | None] = []
    for t in t_s:
        task = mission.orbit_task(float(t))
        out.append(task if isinstance(task, Maintain) else None)
    return out


def _corridor_use(mission: Mission, t_s: Array, mean: Array) -> Array:
    """max(|da| / corridor_a, |di| / corridor_i) (T,) of the maintain in force (0 elsewhere),
    and which element binds (0 a, 1 i)."""
    use = np.zeros(t_s.shape[0])
    for k, task in enumerate(_maintain_at(mission, t_s)):
        if task is None:
            continue
        use[k] = max(
            abs(mean[k, 0] - task.a_ref_m) / task.da_corridor_m,
            abs(mean[k, 3] - task.inc_ref_rad) / task.di_corridor_rad,
        )
    return use


def _binding(mission: Mission, t_s: float, mean: Array) -> str:
    task = mission.orbit_task(t_s)
    if not isinstance(task, Maintain):
        return "a"
    ra = abs(mean[0] - task.a_ref_m) / task.da_corridor_m
    ri = abs(mean[3] - task.inc_ref_rad) / task.di_corridor_rad
    return "a" if ra >= ri else "i"


def _sources(series: dict[str, np.ndarray], k0: int, k1: int, accel: Array, dt: float) -> dict:
    """Delta-v [m/s] per RTN axis (3,) of decisions k0..k1 by who commanded it: the policy's
    mode of the decision ("keep", "avoid", "transfer", ...) for the nominal command, "filter"
    for what the safety filter changed."""
    nominal = np.asarray(series["cmd_nominal"])[k0 : k1 + 1]
    applied = np.asarray(series["cmd_filtered"])[k0 : k1 + 1]
    modes = series.get("policy_mode")
    a = accel[k0 : k1 + 1, None] * dt
    out: dict[str, Array] = {}
    for j in range(applied.shape[0]):
        mode = str(modes[k0 + j]) if modes is not None and len(modes) > k0 + j else ""
        key = mode or "policy"
        out[key] = out.get(key, np.zeros(3)) + np.abs(nominal[j]) * a[j]
        out["filter"] = out.get("filter", np.zeros(3)) + np.abs(applied[j] - nominal[j]) * a[j]
    return out


def _burn_record(
    series: dict[str, np.ndarray], k: int, accel: Array, axes: tuple[int, ...]
) -> dict[str, Any]:
    """Who thrust in the orbit up to decision k (inclusive): Delta-v per source and RTN axis,
    the source with the most Delta-v along ``axes`` (the ones that move the broken element),
    its dominant axis, and the avoidance burns planned in that orbit."""
    t = np.asarray(series["t_s"], dtype=np.float64)
    dt = float(t[1] - t[0]) if t.size > 1 else 30.0
    k0 = int(np.searchsorted(t, t[k] - ORBIT_S, side="left"))
    src = _sources(series, k0, k, accel, dt)
    along = {name: float(np.sum(v[list(axes)])) for name, v in src.items()}
    main = max(along, key=lambda n: along[n]) if along else ""
    modes = series.get("policy_mode")
    n_avoid = 0
    if modes is not None and len(modes) > k:
        on = np.any(np.asarray(series["cmd_nominal"])[k0 : k + 1] != 0.0, axis=1)
        avoid = (np.asarray(modes[k0 : k + 1]) == "avoid") & on
        n_avoid = int(np.sum(avoid[1:] & ~avoid[:-1]) + (avoid[0] if avoid.size else 0))
    v = src.get(main, np.zeros(3))
    ax = max(axes, key=lambda i: v[i])
    return {
        "window_s": [float(t[k0]), float(t[k] + dt)],
        "dv_by_source_rtn_m_s": {n: [float(x) for x in d] for n, d in src.items()},
        "source": main,
        "axis": _AXES[ax],
        "dv_m_s": along.get(main, 0.0),
        "avoid_burns": n_avoid,
    }


def _break_times(
    mission: Mission, series: dict[str, np.ndarray], metrics: dict[str, Any], end_s: float
) -> dict[str, float | None]:
    """Mission time [s] each objective first broke (None: never)."""
    t = np.asarray(series["t_s"], dtype=np.float64)
    out: dict[str, float | None] = dict.fromkeys(OBJECTIVES)
    if metrics["left_corridor"]:
        outside = np.flatnonzero(_corridor_use(mission, t, series["truth_mean"]) > 1.0)
        out["corridor"] = float(t[outside[0]]) if outside.size else float(end_s)
    if metrics["keepout_violations"] > 0:
        d = np.asarray(series["min_distance_step_m"])
        inside = np.flatnonzero(np.any(d < np.asarray(series["d_safe_m"])[None, :], axis=1))
        out["keep_out"] = float(t[inside[0]]) if inside.size else float(end_s)
    if not metrics["transfer_done"]:
        missed = [
            task.deadline_s
            for task, rec in zip(mission.transfers, metrics["transfer_closest"], strict=False)
            if not rec.get("reached", False)
        ]
        out["transfer"] = float(min(min(missed, default=end_s), end_s))
    pen = np.zeros(t.shape[0])
    for key in ("pen_limit", "pen_no_thrust"):
        if f"reward_{key}" in series:
            pen = pen + np.abs(np.asarray(series[f"reward_{key}"]))
    hit = np.flatnonzero(pen[: t.shape[0]] != 0.0)
    if hit.size:
        out["thrust_limits"] = float(t[hit[0]])
    if is_bad_end(str(metrics["reason"])):
        out["bad_end"] = float(end_s)
    return out


def first_break(
    mission: Mission,
    series: dict[str, np.ndarray],
    metrics: dict[str, Any],
    end_s: float,
    f_max_n: float,
) -> dict[str, Any]:
    """The episode's break record: ``times`` (objective -> first break [s] or None) and, when
    any broke, ``first`` (objective, t_s, phase, mode, cause, element, burn, estimate)."""
    times = _break_times(mission, series, metrics, end_s)
    broken = {k: v for k, v in times.items() if v is not None}
    record: dict[str, Any] = {"times": times, "first": None}
    if not broken:
        return record
    # Earliest first; at a tie the order of OBJECTIVES (the corridor before an end it caused).
    objective = min(broken, key=lambda k: (broken[k], OBJECTIVES.index(k)))
    t_b = float(broken[objective])
    t = np.asarray(series["t_s"], dtype=np.float64)
    k = int(np.clip(np.searchsorted(t, t_b, side="right") - 1, 0, max(t.size - 1, 0)))
    active = mission.active_task(t_b)
    modes = series.get("policy_mode")
    mode = str(modes[k]) if modes is not None and len(modes) > k else ""
    accel = f_max_n / np.asarray(series["truth_state"])[:, 6]
    # No decision logged (a member that failed at its first step): no estimate to show.
    estimate = _estimate_view(mission, series, k) if t.size else _NO_ESTIMATE
    element = None
    if objective == "corridor" and t.size:
        element = _binding(mission, t_b, np.asarray(series["truth_mean"])[k])
    # The axes that move the broken element: T and R the mean a, N the inclination.
    axes = {"a": (0, 1), "i": (2,)}.get(element or "", (0, 1, 2))
    burn = _burn_record(series, max(k - 1, 0), accel, axes) if t.size else None
    first: dict[str, Any] = {
        "objective": objective,
        "t_s": t_b,
        "phase": type(active).__name__ if active is not None else "none",
        "mode": mode,
        "element": element,
        "burn": burn,
        "estimate": estimate,
    }
    thrust = burn is not None and burn["dv_m_s"] > DRIFT_DV_M_S
    if objective == "corridor":
        if estimate["use_est"] is not None and estimate["use_est"] <= 1.0:
            cause = "estimate"
        else:
            cause = "burn" if thrust else "drift"
    elif objective == "transfer":
        cause = "deadline"
        closest = [r for r in metrics["transfer_closest"] if not r.get("reached", False)]
        first["element"] = closest[0].get("binding") if closest else None
    elif objective == "bad_end":
        cause = "end"
    else:
        cause = "burn" if thrust else "drift"
    first["cause"] = cause
    record["first"] = first
    return record


_NO_ESTIMATE: dict[str, Any] = {
    "da_err_m": None,
    "di_err_rad": None,
    "use_est": None,
    "use_truth": None,
    "sigma_pos_m": None,
    "sigma_vel_m_s": None,
}


def _estimate_view(mission: Mission, series: dict[str, np.ndarray], k: int) -> dict[str, Any]:
    """The navigator's estimate at decision k: its mean a minus the truth's [m] and its
    corridor use (None outside a maintain), both under the truth J2 (navigation error only)."""
    est = np.asarray(series["est_state"])[k : k + 1, :6]
    j2 = J2_EARTH * mission.perturbation.j2_scale
    mean_est = mean_elements_fast(est, MU_EARTH, j2)
    truth = np.asarray(series["truth_mean"])[k]
    t_k = np.asarray(series["t_s"])[k : k + 1]
    in_maintain = isinstance(mission.orbit_task(float(t_k[0])), Maintain)
    use = float(_corridor_use(mission, t_k, mean_est)[0]) if in_maintain else None
    sigma = np.asarray(series["est_sigma"])[k]
    return {
        "da_err_m": float(mean_est[0, 0] - truth[0]),
        "di_err_rad": float(mean_est[0, 3] - truth[3]),
        "use_est": use,
        "use_truth": float(_corridor_use(mission, t_k, truth[None])[0]) if in_maintain else None,
        "sigma_pos_m": float(np.linalg.norm(sigma[:3])),
        "sigma_vel_m_s": float(np.linalg.norm(sigma[3:6])),
    }


def cause_label(first: dict[str, Any] | None) -> str:
    """One table cell for a first break: "burn avoid +T", "estimate", "drift", "deadline i",
    "end"."""
    if not first:
        return "unknown"
    cause = str(first.get("cause", "unknown"))
    if cause == "burn" and first.get("burn"):
        b = first["burn"]
        return f"burn {b['source']} {b['axis']}".strip()
    if cause == "deadline" and first.get("element"):
        return f"deadline {first['element']}"
    return cause


__all__ = ["CAUSES", "OBJECTIVES", "cause_label", "first_break"]
