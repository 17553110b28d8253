"""Linear MPC on the mean relative-element model: thrust bounds, L1 fuel plus tracking (cvxpy).

The "conventional optimal control" baseline the paper compares with. Model, error and drag
feed-forward are the LQR's (`hybridorbit.policies.classic.lqr`,
`hybridorbit.policies.classic.relative_motion.roe_model`): the rotated
mean-ROE state X (5,) about the reference (a_ref, i_ref), discretised by zero-order hold at the
MPC step ``step_s`` (a multiple of the decision period) over ``horizon`` steps (default one
orbit: the optimiser then sees both nodes and both apsides and puts each correction where it
is cheapest, which is what an L1 cost rewards).

    minimise   sum_k (x_k - r_k)' Q (x_k - r_k) + (x_N - r_N)' Q_N (x_N - r_N)
               + lam * sum_k ||u_k||_1 * step_s / u_unit
    subject to x_{k+1} = Ad x_k + Bd u_k,  x_0 = X(estimate),  |u_k,j| <= u_max

u is in units of the per-axis acceleration limit (|u| <= 1 means |F| <= F_max per axis) and x
in kilometres, so OSQP sees numbers of order one. lam is the price of 1 m/s of Delta-v in
units of the tracking cost (Q = 1 per km^2 per step on da): an error is corrected when holding
it over the horizon costs more than removing it, so small errors are left alone (a natural
deadband) and large ones are removed where the thrust is most effective.

Transfers: the reference r_k is not the target itself but a target that shifts linearly from
the error at the transfer command to zero at ``deadline - margin`` ("the reference shifts"), so
the optimiser spreads the work over the allowed time instead of spiralling at full thrust.

Model error: the mean elements come from the nominal-J2 theory, which under a different truth
J2 (x 1.2 in the high-perturbation set) leaves a +-1.9 km ripple in the mean a, more than the
corridor. Averaging it away lags this loop by half an orbit, so instead the MPC fits the J2
scale from the ripple's known shape (`hybridorbit.policies.classic.j2_ripple`) and keeps on the
corrected elements;
it holds (drag feed-forward only) for the quarter orbit before the first fit, and hands the
corrected mean a to the avoidance planner's corridor check.

The problem is built once with cvxpy Parameters (x0, the reference trajectory, u_max) and is
DPP-compliant, so each decision only updates parameter values and re-solves (OSQP, warm
started). Solve times are recorded (``solve_times_s``).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import DEG
from hybridorbit.astro.dynamics import Spacecraft
from hybridorbit.astro.elements import mean_elements
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.policies.classic.avoidance import AvoidanceConfig, AvoidancePlanner
from hybridorbit.policies.classic.j2_ripple import J2RippleConfig, J2RippleCorrector
from hybridorbit.policies.classic.lqr import (
    DecisionClock,
    LQRConfig,
    LQRStationKeeper,
    MeanElementFilter,
    _soft,
    checked_state,
    clocked_command,
    reference_of,
)
from hybridorbit.policies.classic.relative_motion import (
    discretise,
    mean_motion,
    roe_error,
    roe_model,
)

Array = NDArray[np.float64]

_log = logging.getLogger(__name__)

__all__ = ["MPCConfig", "MPCPolicy"]


@dataclass(frozen=True)
class MPCConfig:
    """Horizon, weights and solver of the linear MPC."""

    step_s: float = 300.0
    """MPC discretisation step [s] (the command of the first step is applied each decision)."""
    horizon: int = 64
    """Number of MPC steps (64 x 300 s: 3.4 orbits at 500 km, a whole transfer window)."""
    da_scale_m: float = 1000.0
    """Tracking scale of da [m] (Q = (1 km / scale)^2 per step)."""
    ecc_scale: float = 2.0e-4
    """Tracking scale of the e-vector error [-]."""
    inc_scale_rad: float = 0.004 * DEG
    """Tracking scale of the i error [rad]."""
    fuel_weight: float = 1.0
    """lam: cost of 1 m/s of Delta-v, in tracking-cost units."""
    terminal_weight: float = 10.0
    """Q_N = terminal_weight * Q."""
    solver: str = "CLARABEL"
    """cvxpy solver name: "OSQP" or "CLARABEL"."""
    transfer_margin_s: float = 3000.0
    """A transfer must be complete this long before its deadline [s]."""
    transfer_stage_weight: float = 1e-7
    """Tracking weight of the stages before the transfer's completion time (x Q)."""
    deadband_a_m: float = 40.0
    """Soft threshold on |da| [m]: above the ~45 m peak-to-peak residual of the first-order mean
    a (ASTRO_API.md), which the MPC sees unaveraged."""
    deadband_ecc: float = 1.0e-5
    """Soft threshold on |de| [-]."""
    deadband_inc_rad: float = 2.0e-4 * DEG
    """Soft threshold on |di| [rad]."""
    average_window_orbits: float = 0.0
    """Boxcar average of the mean elements, in periods (0: none; its T/2 lag destabilises a
    loop this fast)."""
    thrust_margin: float = 0.98
    """Fraction of the per-axis limit the plan may use (room for the feed-forward)."""
    j2_ripple: J2RippleConfig | None = field(default_factory=J2RippleConfig)
    """Fit of the truth's J2 scale that removes the model-error ripple from the mean elements
    (`hybridorbit.policies.classic.j2_ripple`; None: the nominal mean elements, which under J2 x
    1.2 ripple by
    +-1.9 km and which the MPC, fast and unaveraged, chases out of the corridor)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step_s) and self.step_s > 0):
            raise ValueError(f"MPCConfig.step_s: must be finite and > 0 s, got {self.step_s}")
        if not (isinstance(self.horizon, int) and 2 <= self.horizon <= 500):
            raise ValueError(f"MPCConfig.horizon: must be an int in [2, 500], got {self.horizon}")
        for name in ("da_scale_m", "ecc_scale", "inc_scale_rad", "fuel_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0) or (name != "fuel_weight" and v == 0):
                raise ValueError(f"MPCConfig.{name}: must be finite and > 0, got {v}")
        if self.solver not in ("OSQP", "CLARABEL"):
            raise ValueError(f"MPCConfig.solver: allowed OSQP, CLARABEL, got {self.solver!r}")
        if not (self.j2_ripple is None or isinstance(self.j2_ripple, J2RippleConfig)):
            raise ValueError(
                f"MPCConfig.j2_ripple: a J2RippleConfig or None, got {self.j2_ripple!r}"
            )
        if not 0 < self.thrust_margin <= 1:
            raise ValueError(
                f"MPCConfig.thrust_margin: must be in (0, 1], got {self.thrust_margin}"
            )


def _deadbanded(mean: Array, a_ref: float, inc_ref: float, cfg: MPCConfig) -> Array:
    """Mean elements with each error shrunk by its deadband (estimator noise buys no fuel)."""
    da = float(mean[0] - a_ref)
    da = math.copysign(max(abs(da) - cfg.deadband_a_m, 0.0), da)
    de = _soft(np.asarray(mean[1:3], dtype=np.float64).copy(), cfg.deadband_ecc)
    di = float(mean[3] - inc_ref)
    di = math.copysign(max(abs(di) - cfg.deadband_inc_rad, 0.0), di)
    return np.array([a_ref + da, de[0], de[1], inc_ref + di, mean[4], mean[5]])


class MPCPolicy:
    """Policy "mpc": linear MPC keeping/transfer on mean elements (module docstring), with the
    `hybridorbit.policies.classic.avoidance` impulse in Avoid windows. ``solve_times_s`` and
    ``last_trigger_pc``
    are the records the loop may read."""

    name = "mpc"

    def __init__(
        self,
        config: MPCConfig | None = None,
        spacecraft: Spacecraft | None = None,
        avoidance: AvoidanceConfig | None = None,
    ):
        """
        :param config: horizon, weights, solver.
        :param spacecraft: nominal spacecraft (thrust limit, Cd*A for the drag feed-forward).
        :param avoidance: settings of the avoidance planner used in Avoid windows (the same
            Pc-triggered impulse as the classic policies; the MPC does the keeping around it).
        """
        self.config = config or MPCConfig()
        self.spacecraft = spacecraft or Spacecraft()
        self.avoider = AvoidancePlanner(avoidance, self.spacecraft)
        self._ff = LQRStationKeeper(LQRConfig(), self.spacecraft)  # drag feed-forward only
        self._problems: dict[int, tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable]] = {}
        self.solve_times_s: list[float] = []
        """Wall time of every solve this episode [s]."""
        self.reset(None)

    # -- problem ------------------------------------------------------------------------------

    def _build(self, a_ref: float) -> tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable]:
        cfg = self.config
        n = mean_motion(a_ref)
        ad, bd = discretise(*roe_model(n), cfg.step_s)
        u_unit = self.spacecraft.f_max_n / self.spacecraft.wet_mass_kg
        bd_s = bd * u_unit / 1000.0  # u in units of the axis limit, x in km
        scales = np.array(
            [cfg.da_scale_m, a_ref * cfg.ecc_scale, a_ref * cfg.ecc_scale]
            + [a_ref * cfg.inc_scale_rad] * 2
        )
        q = np.diag((1000.0 / scales) ** 2)
        nx, nu, big_n = 5, 3, cfg.horizon
        x = cp.Variable((nx, big_n + 1))
        u = cp.Variable((nu, big_n))
        x0 = cp.Parameter(nx, name="x0")
        w = cp.Parameter(big_n, nonneg=True, name="w")
        umax = cp.Parameter(nonneg=True, name="umax")
        # Delta-v of u over one step, m/s: |u| * u_unit * step_s.
        lam = cfg.fuel_weight * u_unit * cfg.step_s
        cost = 0
        cons = [x[:, 0] == x0, cp.abs(u) <= umax]
        cons.append(x[:, 1:] == ad @ x[:, :-1] + bd_s @ u)
        q_sqrt = np.sqrt(np.diag(q))
        stage = cp.sum(cp.square(np.diag(q_sqrt) @ x[:, 1:]), axis=0)  # (N,) per stage
        # Fuel: the sum over steps of |u_k|_2 (L1 in time, so thrust is sparse; Euclidean
        # across axes, the Delta-v a vectored thruster really spends, so a combined T+N burn
        # costs what it costs). OSQP takes only QPs: there the per-axis L1 |u|_1 stands in.
        if cfg.solver == "OSQP":
            fuel = cp.sum(cp.abs(u))
        else:
            fuel = cp.sum(cp.norm(u, 2, axis=0))
        cost = w @ stage + lam * fuel
        prob = cp.Problem(cp.Minimize(cost), cons)
        if not prob.is_dpp():  # pragma: no cover - a construction error, not a runtime state
            raise RuntimeError("MPC problem is not DPP")
        return prob, {"x0": x0, "w": w, "umax": umax}, u

    def problem(self, a_ref: float) -> tuple[cp.Problem, dict[str, cp.Parameter], cp.Variable]:
        """The cached parametrised problem for a_ref (rounded to 1 km)."""
        key = round(a_ref / 1000.0)
        if key not in self._problems:
            self._problems[key] = self._build(key * 1000.0)
        return self._problems[key]

    # -- Policy protocol ---------------------------------------------------------------------

    def reset(self, mission: object, seed: int | None = None) -> None:
        """Start an episode with ``mission``'s timeline (None: keep the initial orbit)."""
        self._mission = mission
        self._filter = MeanElementFilter(0.0)
        self._ripple = J2RippleCorrector(self.config.j2_ripple) if self.config.j2_ripple else None
        self._fixed_ref: tuple[float, float] | None = None
        self.solve_times_s = []
        self.last_status = ""
        self._ff.reset(mission, seed)
        self.avoider.reset(mission)
        self._clock = DecisionClock()
        self._last_along: tuple[float, float] | None = None  # (t [s], along-track accel [m/s^2])

    @property
    def last_trigger_pc(self) -> float:
        """Pc that triggered the latest avoidance manoeuvre (NaN if none this episode)."""
        return self.avoider.last_trigger_pc

    def set_reference(self, a_ref: float, inc_ref: float) -> None:
        """Track (a_ref, inc_ref) instead of the mission's orbit task."""
        self._fixed_ref = (float(a_ref), float(inc_ref))

    def act(self, estimate: NavigationEstimate) -> Array:
        """Normalised RTN command (3,) in [-1, 1]; records the solve time."""
        command = clocked_command(
            estimate, self._clock, self.accel_command, self.spacecraft.f_max_n, self._mission
        )
        along_m_s2 = float(command[1]) * self.spacecraft.f_max_n / float(estimate.state[6])
        self._last_along = (float(estimate.t_s), along_m_s2)
        return command

    def accel_command(self, estimate: NavigationEstimate) -> Array:
        """RTN acceleration (3,) [m/s^2]: the first MPC input plus the drag feed-forward."""
        cfg = self.config
        state = checked_state(estimate)
        t = float(estimate.t_s)
        mean_now = self._mean_elements(t, state)  # every decision feeds the J2 fit
        active = self._mission.active_task(t) if self._mission is not None else None  # type: ignore[attr-defined]
        if (active is not None and hasattr(active, "debris")) or self.avoider.busy:
            orbit = self._mission.orbit_task(t)  # type: ignore[attr-defined]
            accel = self.avoider.step(
                estimate,
                getattr(active, "d_safe_m", None),
                getattr(orbit, "a_ref_m", None),
                getattr(active, "end_s", None),
                a_now=float(mean_now[0]),  # the corridor check on the ripple-corrected mean a
            )
            if accel is not None:
                return accel
        if t < self.avoider.hold_until_s + 60.0:
            # Between an avoidance impulse and its TCA, correcting the orbit would undo it.
            return self._ff.drag_feedforward(state)
        a_ref, inc_ref, task = self._reference(t, mean_now)
        if task is None and self._ripple is not None and self._ripple.fits == 0:
            # Until the J2 scale is fitted the mean a may be off by the whole ripple: keeping
            # on it would chase the ripple (a transfer's error dwarfs it and goes ahead).
            return self._ff.drag_feedforward(state)
        period = 2 * math.pi / mean_motion(a_ref)
        self._filter.window_s = cfg.average_window_orbits * period
        big = max(abs(mean_now[0] - a_ref), a_ref * abs(mean_now[3] - inc_ref))
        if big > 3000.0:
            self._filter.clear()
        mean = self._filter.update(t, mean_now)
        x_err = roe_error(_deadbanded(mean, a_ref, inc_ref, cfg), a_ref, inc_ref) / 1000.0
        tk = t + cfg.step_s * np.arange(1, cfg.horizon + 1)
        w = np.ones(cfg.horizon)
        w[-1] = cfg.terminal_weight
        if task is not None:
            # Transfer: only the state at completion time (and after) is tracked, so the L1
            # cost picks the cheapest burns (nodes, apsides) anywhere before it.
            t_end = task.deadline_s - cfg.transfer_margin_s  # type: ignore[attr-defined]
            late = tk >= t_end
            w = np.where(late, 1.0, cfg.transfer_stage_weight)
            if late.any():
                w[int(np.argmax(late))] = cfg.terminal_weight
            else:
                w[-1] = cfg.terminal_weight
        prob, par, u = self.problem(a_ref)
        par["x0"].value = x_err
        par["w"].value = w
        u_unit = self.spacecraft.f_max_n / self.spacecraft.wet_mass_kg
        par["umax"].value = cfg.thrust_margin * (self.spacecraft.f_max_n / state[6]) / u_unit
        t_start = time.perf_counter()
        try:
            prob.solve(solver=cfg.solver, warm_start=True)
        except cp.error.SolverError as exc:  # keep flying: no thrust this step, logged
            _log.warning("MPC solve failed at t=%.0f s: %s", t, exc)
            self.last_status = "error"
            self.solve_times_s.append(time.perf_counter() - t_start)
            return self._ff.drag_feedforward(state)
        self.solve_times_s.append(time.perf_counter() - t_start)
        self.last_status = str(prob.status)
        if u.value is None:
            return self._ff.drag_feedforward(state)
        accel = np.asarray(u.value[:, 0]) * u_unit
        return accel + self._ff.drag_feedforward(state)

    def _mean_elements(self, t: float, state: Array) -> Array:
        """Mean elements (6,) of the estimate: J2-ripple corrected when the fit is on."""
        if self._ripple is None:
            return mean_elements(state[:3], state[3:6])
        dv_along = 0.0
        if self._last_along is not None and t > self._last_along[0]:
            dv_along = self._last_along[1] * (t - self._last_along[0])  # held since then
        return self._ripple.update(t, state[:3], state[3:6], dv_along)

    def _reference(self, t: float, mean: Array) -> tuple[float, float, object]:
        """(a_ref, inc_ref, transfer task or None) in force at t."""
        if self._fixed_ref is not None:
            return self._fixed_ref[0], self._fixed_ref[1], None
        ref = reference_of(self._mission, t)
        if ref is None:
            self._fixed_ref = (float(mean[0]), float(mean[3]))
            return self._fixed_ref[0], self._fixed_ref[1], None
        task = self._mission.orbit_task(t)  # type: ignore[attr-defined]
        is_transfer = hasattr(task, "deadline_s")
        return ref[0], ref[1], task if is_transfer else None
