"""Classic mission controllers: the paper's traditional pulse method and a timeline-aware one.

Both read the uploaded plan from `reset(mission)` (`hybridorbit.mission.Mission`: tasks Maintain,
Avoid, Transfer) and act on the navigation estimate only. Building blocks:
`hybridorbit.policies.classic.lqr.LQRStationKeeper` (keeping),
`hybridorbit.policies.classic.avoidance.AvoidancePlanner` (Pc-triggered
impulse), `hybridorbit.policies.classic.transfer_planner` (Lambert plan, closed-loop finite burns).

* `TraditionalPulsePolicy` ("traditional"): the traditional method as the paper describes it:
  LQR maintenance, an independent avoidance impulse, and a Lambert transfer, each solved on its
  own and executed as pulses. Priority each decision: an avoidance burn in progress, then the
  transfer's burns (planned when the Transfer task starts), then LQR keeping of the orbit
  task's reference (a Maintain's reference, or the Transfer's target once it is flown). After an
  avoidance impulse the LQR brings the orbit back to the reference.
* `OptimisedClassicPolicy` ("classic"): the same pieces allowed to look at the whole timeline:
  - no keeping thrust while a transfer is next and the mean orbit is inside an inner corridor
    (``coast_fraction`` of the corridor): drag lost before a transfer is made up by the transfer
    itself, which is planned from wherever the orbit then is;
  - when a raising transfer follows, the avoidance impulse is taken along +T if that restores
    safety inside the corridor at no more than ``plus_t_ratio`` times the cheapest direction (its
    Delta-v then counts towards the raise instead of being undone later), and an orbit left
    above the reference is not brought back down before the transfer;
  - the transfer's first burn may be centred as early as the Transfer task allows (half a burn
    after its start) instead of after a fixed planning delay, and each impulse is split over
    two passes through its apse when the deadline leaves room (shorter arcs, smaller
    finite-burn losses).
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH
from hybridorbit.astro.dynamics import Spacecraft
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.mission.tasks import Maintain, Transfer
from hybridorbit.policies.classic.avoidance import AvoidanceConfig, AvoidancePlanner, Corridor
from hybridorbit.policies.classic.lqr import (
    DecisionClock,
    LQRConfig,
    LQRStationKeeper,
    checked_state,
    clocked_command,
)
from hybridorbit.policies.classic.transfer_planner import (
    TransferExecutor,
    TransferPlan,
    TransferPlannerConfig,
    plan_transfer,
)

Array = NDArray[np.float64]

_log = logging.getLogger(__name__)

__all__ = ["OptimisedClassicPolicy", "TraditionalPulsePolicy"]


def _is_transfer(task: object) -> bool:
    return task is not None and hasattr(task, "a_target_m")


def _is_avoid(task: object) -> bool:
    return task is not None and hasattr(task, "debris") and hasattr(task, "end_s")


class TraditionalPulsePolicy:
    """Policy "traditional": LQR + independent avoidance impulse + Lambert transfer (pulses)."""

    name = "traditional"

    def __init__(
        self,
        lqr: LQRConfig | None = None,
        avoidance: AvoidanceConfig | None = None,
        transfer: TransferPlannerConfig | None = None,
        spacecraft: Spacecraft | None = None,
        plan_delay_s: float = 600.0,
        keeper: object = None,
    ) -> None:
        """
        :param lqr: LQR keeping settings.
        :param avoidance: avoidance trigger and planner settings.
        :param transfer: Lambert planner and burn-execution settings.
        :param spacecraft: nominal spacecraft (thrust limit, Cd*A for the drag feed-forward).
        :param plan_delay_s: earliest first-burn centre after the transfer command [s].
        :param keeper: the keeping tracker, any object with `LQRStationKeeper`'s interface
            (`hybridorbit.policies.classic.smc.SlidingModeKeeper`, ...); None = the LQR with
            ``lqr``.
        """
        self.spacecraft = spacecraft or Spacecraft()
        self.keeper: Any = keeper if keeper is not None else LQRStationKeeper(lqr, self.spacecraft)
        self.avoider = AvoidancePlanner(avoidance, self.spacecraft)
        self.transfer_config = transfer or TransferPlannerConfig()
        self.plan_delay_s = float(plan_delay_s)
        if not (math.isfinite(self.plan_delay_s) and self.plan_delay_s >= 0):
            raise ValueError(f"plan_delay_s: must be finite and >= 0 s, got {plan_delay_s}")
        self.reset(None)

    # -- records the loop may read -----------------------------------------------------------

    @property
    def last_trigger_pc(self) -> float:
        """Pc that triggered the latest avoidance manoeuvre (NaN if none this episode)."""
        return self.avoider.last_trigger_pc

    # -- Policy protocol ---------------------------------------------------------------------

    def reset(self, mission: object, seed: int | None = None) -> None:
        """Start an episode of ``mission`` (None: keep the initial orbit)."""
        self.mission = mission
        self.keeper.reset(mission, seed)
        self.avoider.reset(mission)
        self.plans: dict[int, TransferPlan] = {}
        """Transfer plans by task index."""
        self._executors: dict[int, TransferExecutor] = {}
        self.mode = "keep"
        """What the last decision did: keep, coast, avoid, transfer."""
        self._clock = DecisionClock()
        self._mean = np.zeros(6)

    def act(self, estimate: NavigationEstimate) -> Array:
        """Normalised RTN command (3,) in [-1, 1]."""
        cmd = clocked_command(
            estimate, self._clock, self.accel_command, self.spacecraft.f_max_n, self.mission
        )
        note = getattr(self.keeper, "note_along_dv", None)
        if note is not None:
            # The keeper's J2-scale fit must see a with every commanded T burn taken out.
            accel_t = float(cmd[1]) * self.spacecraft.f_max_n / float(estimate.state[6])
            note(accel_t * self._clock.period_s)
        return cmd

    # -- decision ----------------------------------------------------------------------------

    def accel_command(self, estimate: NavigationEstimate) -> Array:
        """RTN acceleration (3,) [m/s^2] for this decision."""
        state = checked_state(estimate)
        t = float(estimate.t_s)
        # Orbit-averaged mean elements for every corridor decision (LQRStationKeeper.observe).
        self._mean = self.keeper.observe(estimate)
        mission = self.mission
        orbit_task = mission.orbit_task(t) if mission is not None else None  # type: ignore[attr-defined]
        active = mission.active_task(t) if mission is not None else None  # type: ignore[attr-defined]

        # 1. Avoidance (independent impulse), while an Avoid window is open or a burn runs.
        if _is_avoid(active) or self.avoider.busy:
            accel = self._avoid(estimate, active, orbit_task)
            if accel is not None:
                self.mode = "avoid"
                if not self.avoider.busy and np.any(accel != 0.0):
                    # The impulse is complete: the averaging window holds the old orbit, whose
                    # lag would hide the change from the next corridor decision.
                    self.keeper.clear_history()
                return accel

        # 2. Transfer burns.
        if _is_transfer(orbit_task):
            accel = self._transfer(estimate, orbit_task)
            if accel is not None:
                self.mode = "transfer"
                return accel

        # 3. Keeping, once the last avoidance manoeuvre's TCA has passed (before it, pulling
        # the orbit back to the reference would undo the manoeuvre).
        if t < self.avoider.hold_until_s + 60.0:
            self.mode = "coast"
            return self.keeper.drag_feedforward(state)
        return self._keep(estimate, orbit_task)

    def _avoid(
        self, estimate: NavigationEstimate, active: object, orbit_task: object
    ) -> Array | None:
        d_safe = getattr(active, "d_safe_m", None)
        end = getattr(active, "end_s", None)
        prefer, prefer_ratio = self._avoid_preference(float(estimate.t_s))
        a_ref = self._a_ref(orbit_task)
        a_now = float(self._mean[0])
        # The maintain's whole corridor (a, e, i); during a transfer the legacy a-only band
        # around the current orbit (the target's tolerances are not yet in force).
        corridor = Corridor.of_task(orbit_task) if isinstance(orbit_task, Maintain) else None
        return self.avoider.step(
            estimate, d_safe, a_ref, end, prefer, prefer_ratio, a_now, corridor, self._mean
        )

    def _avoid_preference(self, t: float) -> tuple[str | None, float]:
        """(direction the avoidance impulse should take if it costs at most ratio times the
        cheapest, ratio): the traditional method has none."""
        return None, 1.0

    def _a_ref(self, orbit_task: object) -> float | None:
        if orbit_task is None:
            return None
        if hasattr(orbit_task, "a_ref_m"):
            return float(orbit_task.a_ref_m)
        return None

    def _earliest_burn(self, t: float, task: object) -> float:
        return t + self.plan_delay_s

    def _transfer(self, estimate: NavigationEstimate, task: object) -> Array | None:
        idx = self._task_index(task)
        t = float(estimate.t_s)
        ex = self._executors.get(idx)
        if ex is None:
            state = np.asarray(estimate.state, dtype=np.float64)
            r = float(np.linalg.norm(state[:3]))
            period = 2 * math.pi * math.sqrt(r**3 / MU_EARTH)
            earliest = self._earliest_burn(t, task)
            deadline = float(task.deadline_s)  # type: ignore[attr-defined]
            latest = max(earliest, min(earliest + 1.05 * period, deadline - 1.5 * period))
            passes = 1
            for n in range(self._max_passes(), 1, -1):
                # Latest departure from which n passes per impulse still end before the deadline.
                latest_n = deadline - self._duration(n, float(task.a_target_m), r)  # type: ignore[attr-defined]
                if latest_n >= earliest:
                    passes, latest = n, min(latest, latest_n)
                    break
            plan = plan_transfer(
                state,
                t,
                float(task.a_target_m),  # type: ignore[attr-defined]
                float(task.inc_target_rad),  # type: ignore[attr-defined]
                earliest,
                latest,
                self.transfer_config,
            )
            self.plans[idx] = plan
            ex = TransferExecutor(plan, self.spacecraft, self.transfer_config, passes=passes)
            self._executors[idx] = ex
            _log.info("transfer planned: %.1f m/s, burns at %.0f and %.0f s", plan.dv_total,
                      plan.t1_s, plan.t2_s)  # fmt: skip
        if ex.phase == "done":
            return None
        accel = ex.step(estimate)
        if accel is None:
            self.keeper.clear_history()
        return accel

    def _max_passes(self) -> int:
        """Passes per impulse: the traditional method flies each impulse in one burn."""
        return 1

    @staticmethod
    def _duration(passes: int, a_target: float, r0: float) -> float:
        """Time from the first burn's centre to the end of an n-pass transfer [s] (estimate):
        half the transfer orbit, a period of each orbit per extra pass, half the last burn
        (~60 m/s at 0.04 m/s^2 split over the passes) and a quarter orbit of margin."""
        t0 = 2 * math.pi * math.sqrt(r0**3 / MU_EARTH)
        t1 = 2 * math.pi * math.sqrt(a_target**3 / MU_EARTH)
        half = 0.5 * 2 * math.pi * math.sqrt((0.5 * (r0 + a_target)) ** 3 / MU_EARTH)
        return half + (passes - 1) * (t0 + t1) + 0.5 * 1500.0 / passes + 0.25 * t1

    def _task_index(self, task: object) -> int:
        tasks = getattr(self.mission, "tasks", ())
        for i, tk in enumerate(tasks):
            if tk is task:
                return i
        return -1

    def _keep(self, estimate: NavigationEstimate, orbit_task: object) -> Array:
        self.mode = "keep"
        return self.keeper.accel_command(estimate)


class OptimisedClassicPolicy(TraditionalPulsePolicy):
    """Policy "classic": the traditional pieces, scheduled with the whole timeline in view."""

    name = "classic"

    def __init__(
        self,
        lqr: LQRConfig | None = None,
        avoidance: AvoidanceConfig | None = None,
        transfer: TransferPlannerConfig | None = None,
        spacecraft: Spacecraft | None = None,
        coast_fraction: float = 0.6,
        plus_t_ratio: float = 3.0,
        max_passes: int = 2,
    ) -> None:
        """
        :param coast_fraction: before a transfer, keep only outside this fraction of the corridor.
        :param plus_t_ratio: before a raise, take +T avoidance if it costs at most this many
            times the cheapest direction (its Delta-v is not lost: the raise needs that much less).
        :param max_passes: split each transfer impulse over up to this many passes through its
            apse, one orbit apart, when the deadline leaves room (shorter arcs, smaller
            finite-burn losses: 138 -> 131 m/s on the paper's transfer, measured).
        """
        if not 0.0 <= coast_fraction <= 1.0:
            raise ValueError(f"coast_fraction: must be in [0, 1], got {coast_fraction}")
        if not plus_t_ratio >= 1.0:
            raise ValueError(f"plus_t_ratio: must be >= 1, got {plus_t_ratio}")
        if not (isinstance(max_passes, int) and max_passes >= 1):
            raise ValueError(f"max_passes: must be an int >= 1, got {max_passes}")
        self.coast_fraction = float(coast_fraction)
        self.plus_t_ratio = float(plus_t_ratio)
        self.max_passes = max_passes
        super().__init__(lqr, avoidance, transfer, spacecraft, plan_delay_s=0.0)

    def _next_transfer(self, t: float) -> object:
        for task in getattr(self.mission, "tasks", ()):
            if _is_transfer(task) and task.start_s > t:
                return task
        return None

    def _avoid_preference(self, t: float) -> tuple[str | None, float]:
        # +T towards a coming raise, within the corridor that is still in force.
        nxt = self._next_transfer(t)
        if nxt is not None and float(nxt.a_target_m) > float(self._mean[0]):  # type: ignore[attr-defined]
            return "+T", self.plus_t_ratio
        return None, 1.0

    def _max_passes(self) -> int:
        return self.max_passes

    def _earliest_burn(self, t: float, task: object) -> float:
        # The burn's centre may come half a (typical 60 m/s) burn after the command.
        return max(t, float(task.start_s)) + 0.5 * 60.0 / (  # type: ignore[attr-defined]
            self.spacecraft.f_max_n / self.spacecraft.wet_mass_kg
        )

    def _keep(self, estimate: NavigationEstimate, orbit_task: object) -> Array:
        t = float(estimate.t_s)
        nxt = self._next_transfer(t)
        if isinstance(nxt, Transfer) and isinstance(orbit_task, Maintain):
            mean = self._mean
            da = abs(float(mean[0]) - orbit_task.a_ref_m)
            di = abs(float(mean[3]) - orbit_task.inc_ref_rad)
            inner_a = self.coast_fraction * orbit_task.da_corridor_m
            inner_i = self.coast_fraction * orbit_task.di_corridor_rad
            raising = nxt.a_target_m > orbit_task.a_ref_m
            # Above the reference before a raise is progress, not an error.
            a_ok = da < inner_a or (raising and float(mean[0]) > orbit_task.a_ref_m)
            if a_ok and di < inner_i:
                self.mode = "coast"
                self.keeper.accel_command(estimate)  # keep its averaging window current
                return np.zeros(3)
        self.mode = "keep"
        return self.keeper.accel_command(estimate)
