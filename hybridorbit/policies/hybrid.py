"""The hybrid controller: a learned planner over the classic plan, flown by a robust tracker.

    estimate --> planner (SAC actor; every ``period_s`` and at every task change)
             --> plan parameters, relative to the traditional plan (zero = that plan)
             --> traditional plan (Lambert transfer, Pc-triggered avoidance impulse)
                 + tracker (LQR keeping by default, sliding mode as an option), every 30 s
             --> command --> safety filter (outside this module, as for every controller)

The planner decides *what* to fly; the tracker flies it. The action has four axes in [-1, 1]
(`ACTION_NAMES`), each a change to one parameter of
`hybridorbit.policies.classic.pulse.TraditionalPulsePolicy`:

0. ``keep_da``: the mean semi-major axis the tracker keeps, offset from the orbit task's
   reference by ``keep_da * keep_da_max_m`` (the corridor is +-1 km: a bias is how a keeper
   buys margin against drag it under-models, or keeps the altitude it will need next);
1. ``keep_di``: the same for the mean inclination (``keep_di_max_rad``);
2. ``avoid_margin``: the avoidance planner's miss margin (the factor on the safety distance it
   plans for) multiplied by ``2 ** (avoid_margin * avoid_log2_range)``: a larger margin costs
   Delta-v, a smaller one risks the filter's own push and a corridor exit;
3. ``transfer_delay``: the first transfer burn's earliest centre after the transfer command,
   ``plan_delay_s + transfer_delay * transfer_delay_range_s`` (>= 0), read when the transfer is
   planned (Lambert over the window that follows).

Why plan parameters and not waypoints: the classic plan is already close to the Delta-v floor
(1.05x on the test set) and fails by leaving the corridor under model error and sensor noise;
a residual over its parameters starts learning from a competent plan (a zero action reproduces
it exactly), keeps the Lambert plan's fuel economy, and needs a decision every 15 minutes
instead of every 30 s. The zero-action planner is the ablation (policy name ``hybrid_zero``:
the shipped hybrid with its planner off), so the learned planner's own share is measurable;
``traditional_smc`` is the zero planner over the sliding-mode tracker.

What the planner sees: its layout's tokens (`hybridorbit.mission.observation`). A planner of
layout obs-v4 (the planner trainer's default) also sees the estimate's 1-sigma of mean a and i
and, of the latest conjunction assessment the avoidance planner planned a burn for, the largest
Pc of the encounters still ahead, its time to TCA and its miss over d_safe (`plan_context`), and
it decides once more just before every avoidance plan (`AvoidancePlanner.before_plan`): the
miss margin is chosen per encounter, with that encounter in view. The shipped obs-v1 planner
(hybrid-v2) decides on the clock and at task changes only, as it was trained.

Planner decisions form a semi-MDP (Sutton, Precup & Singh 1999): a decision lasts k base
periods of the loop (30 s), its reward is the discounted sum of the loop's k step rewards,
and the successor is discounted by gamma^k (`semi_mdp_transitions`). Discounting by elapsed
time keeps one gamma per 30 s for every decision, whether it lasted 15 minutes or one step
(an event such as an avoidance window opening, or an avoidance plan for an obs-v4 planner, ends
the current decision early).

Bad planner output: an action holding NaN or inf is flown as the zero action (the classic
plan), its decision marked ``replaced`` and counted (``nonfinite_actions``, the episode
record's ``planner_nonfinite``); a wrongly shaped one is a programming error (ValueError).
A checkpoint of another observation or action layout is refused at load (`from_checkpoint`).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import DEG
from hybridorbit.astro.dynamics import Spacecraft
from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.policies.classic.avoidance import AvoidanceConfig
from hybridorbit.policies.classic.pulse import TraditionalPulsePolicy

if TYPE_CHECKING:
    from hybridorbit.mission.tasks import Mission

Array = NDArray[np.float64]

log = logging.getLogger(__name__)

__all__ = [
    "ACTION_NAMES",
    "HybridConfig",
    "HybridPolicy",
    "PlannerDecision",
    "check_action_layout",
    "sac_planner",
    "semi_mdp_transitions",
]


ACTION_NAMES: tuple[str, ...] = ("keep_da", "keep_di", "avoid_margin", "transfer_delay")
"""The planner's action axes, in order (module docstring)."""

Planner = Callable[[NDArray[np.float32]], Array]
"""Observation (D,) float32 -> action (4,) in [-1, 1]."""


@dataclass(frozen=True)
class HybridConfig:
    """How the planner's action maps onto the traditional plan, and when it decides."""

    period_s: float = 900.0
    """Planner period [s]; a task change (Maintain, Avoid, Transfer) also triggers a decision."""
    keep_da_max_m: float = 400.0
    """Largest offset of the kept mean a from the reference [m] (corridor half-width 1 km)."""
    keep_di_max_rad: float = 0.003 * DEG
    """Largest offset of the kept mean i [rad] (corridor half-width 0.01 deg)."""
    avoid_log2_range: float = 1.0
    """The avoidance miss margin is scaled by 2**(+-this) at the action's extremes."""
    transfer_delay_range_s: float = 1200.0
    """Largest change of the first transfer burn's earliest centre [s]."""
    tracker: str = "lqr"
    """Keeping tracker: "lqr" (the shipped planner's) or "smc" (sliding mode: ties the LQR on
    the nominal sets but loses under J2 model error, docs/HYBRID.md)."""

    def __post_init__(self) -> None:
        for name in ("period_s", "keep_da_max_m", "keep_di_max_rad", "transfer_delay_range_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"HybridConfig.{name}: must be finite and >= 0, got {v}")
        if not self.period_s > 0:
            raise ValueError(f"HybridConfig.period_s: must be > 0 s, got {self.period_s}")
        if not (math.isfinite(self.avoid_log2_range) and 0 <= self.avoid_log2_range <= 3):
            raise ValueError(
                f"HybridConfig.avoid_log2_range: must lie in [0, 3], got {self.avoid_log2_range}"
            )
        if self.tracker not in ("smc", "lqr"):
            raise ValueError(f"HybridConfig.tracker: 'smc' or 'lqr', got {self.tracker!r}")


@dataclass
class PlannerDecision:
    """One planner decision, recorded for training and reports."""

    step: int
    """Index of the loop step (0-based act call) at which it was taken."""
    t_s: float
    """Mission time [s]."""
    obs: NDArray[np.float32]
    """Observation the planner saw (D,)."""
    action: Array
    """Action flown (4,) in [-1, 1]: the planner's, clipped; the zero action where it
    returned NaN or inf (``replaced``)."""
    replaced: bool = False
    """The planner's action was not finite and the zero action (the classic plan) was flown
    instead (`HybridPolicy.nonfinite_actions` counts these)."""


def _make_keeper(tracker: str, spacecraft: Spacecraft) -> Any:
    if tracker == "lqr":
        from hybridorbit.policies.classic.lqr import LQRStationKeeper

        return LQRStationKeeper(None, spacecraft)
    from hybridorbit.policies.classic.smc import SlidingModeKeeper

    return SlidingModeKeeper(None, spacecraft)


class HybridPolicy(TraditionalPulsePolicy):
    """Policy "hybrid": a learned planner over the traditional plan and a keeping tracker.

    :param planner: observation -> action (4,); None = the zero action (the classic plan).
    :param config: action scales, planner period and tracker choice.
    :param layout: observation layout of ``planner`` (`hybridorbit.mission.observation.ObsLayout`).
    :param spacecraft: nominal spacecraft.
    :param name: policy name in reports ("hybrid"; "hybrid_zero" / "traditional_smc" for a
        zero planner).
    :param avoidance: the classic plan's avoidance settings (None: `AvoidanceConfig`'s
        defaults); the planner's ``avoid_margin`` scales this config's miss margin.
    """

    name = "hybrid"

    def __init__(
        self,
        planner: Planner | None = None,
        config: HybridConfig | None = None,
        layout: Any = None,
        spacecraft: Spacecraft | None = None,
        name: str = "hybrid",
        avoidance: AvoidanceConfig | None = None,
    ) -> None:
        self.config = config or HybridConfig()
        self.planner = planner
        self.layout = layout
        self.name = name
        spacecraft = spacecraft or Spacecraft()
        super().__init__(
            avoidance=avoidance,
            spacecraft=spacecraft,
            keeper=_make_keeper(self.config.tracker, spacecraft),
        )
        self._base_margin = self.avoider.config.miss_margin
        self._base_delay_s = self.plan_delay_s

    # -- Policy protocol ---------------------------------------------------------------------

    def reset(self, mission: object, seed: int | None = None) -> None:
        """Start an episode: clear the decision record and the plan offsets."""
        super().reset(mission, seed)
        self.decisions: list[PlannerDecision] = []
        """Every planner decision of this episode, in order."""
        self.nonfinite_actions = 0
        """Decisions of this episode whose planner action held NaN or inf and were replaced by
        the zero action (the episode record's ``planner_nonfinite``)."""
        self._step = 0
        self._next_decision_s = -math.inf
        self._tasks: tuple[int, int] = (-1, -1)
        self._prev_command = np.zeros(3)
        self._table: Any = None
        if mission is not None and self.planner is not None:
            from hybridorbit.mission.observation import compile_missions

            self._table = compile_missions([mission], int(self.layout.n_debris_max))  # type: ignore[list-item]
        self.action = np.zeros(len(ACTION_NAMES))
        """The plan offsets in force (4,)."""
        self._estimate: NavigationEstimate | None = None
        self._assessment: tuple[Any, float] | None = None
        """(conjunction, d_safe [m]) the avoidance planner last planned a burn for."""
        # obs-v4 planners also decide just before each avoidance plan (module docstring).
        plans_per_encounter = self.planner is not None and self._sees_assessments()
        self.avoider.before_plan = self._decide_before_plan if plans_per_encounter else None

    def observe_applied(self, command: Array) -> None:
        """The command that reached the thrusters (the observation's previous-command feature)."""
        self._prev_command = np.clip(np.asarray(command, dtype=np.float64).reshape(3), -1, 1)

    def act(self, estimate: NavigationEstimate) -> Array:
        """Normalised RTN command (3,) in [-1, 1]; plans first when a decision is due."""
        t = float(estimate.t_s)
        self._estimate = estimate
        if self._decision_due(t):
            self._decide(estimate)
        try:
            return super().act(estimate)
        finally:
            self._step += 1

    def _decide_before_plan(self, conjunction: Any, t_s: float, d_safe_m: float) -> None:
        """The avoidance planner is about to plan a burn for ``conjunction`` (obs-v4 planners
        only, `AvoidancePlanner.before_plan`): decide again with that assessment in the
        observation, so the miss margin is this encounter's. A decision taken earlier in the
        same step is taken back (it saw no assessment) rather than left as a zero-length one."""
        self._assessment = (conjunction, float(d_safe_m))
        if self.decisions and self.decisions[-1].step == self._step:
            dropped = self.decisions.pop()
            self.nonfinite_actions -= int(dropped.replaced)
        self._next_decision_s = t_s + self.config.period_s
        assert self._estimate is not None  # set by act, which runs the avoidance planner
        self._decide(self._estimate)

    # -- planning ------------------------------------------------------------------------------

    def _decision_due(self, t: float) -> bool:
        mission = self.mission
        if mission is None:
            return False
        tasks = (
            id(mission.active_task(t)),  # type: ignore[attr-defined]
            id(mission.orbit_task(t)),  # type: ignore[attr-defined]
        )
        if tasks != self._tasks or t >= self._next_decision_s - 1e-6:
            self._tasks = tasks
            self._next_decision_s = t + self.config.period_s
            return True
        return False

    def _sees_assessments(self) -> bool:
        """Whether the planner's layout carries the estimate's sigmas and the conjunction
        assessment (obs-v4, `observation.PLANNER_VERSIONS`)."""
        from hybridorbit.mission.observation import PLANNER_VERSIONS

        return getattr(self.layout, "version", None) in PLANNER_VERSIONS

    def encode(self, estimate: NavigationEstimate) -> NDArray[np.float32]:
        """The planner's observation: the learned policies' encoder (tokens), in the planner's
        layout (obs-v4: with `plan_context`; the shipped obs-v1 planner: without)."""
        from hybridorbit.mission.observation import encode_observation

        mission = cast("Mission", self.mission)  # set by reset; the protocol types it object
        context = self.plan_context(estimate) if self._sees_assessments() else None
        flat = encode_observation(
            estimate,
            mission,
            self._prev_command,
            layout=self.layout,
            table=self._table,
            plan_context=context,
        )
        return np.asarray(flat, dtype=np.float32)

    def plan_context(self, estimate: NavigationEstimate) -> Any:
        """obs-v4's `PlanContext` (one member): the estimate's 1-sigma of mean a and i, and of
        the encounters of the latest assessment the avoidance planner planned for that are
        still ahead, the one of largest Pc: its Pc, time to TCA and miss over d_safe (NaN
        before any)."""
        from hybridorbit.mission.observation import PlanContext
        from hybridorbit.policies.classic.avoidance import element_sigmas

        state = np.asarray(estimate.state, dtype=np.float64)
        sigmas = element_sigmas(state[:6], np.asarray(estimate.covariance, dtype=np.float64))
        pc = tca = miss = math.nan
        t = float(estimate.t_s)
        if self._assessment is not None:
            conj, d_safe = self._assessment
            ahead = np.asarray(conj.t_ca) > t
            if np.any(ahead):
                k = int(np.argmax(np.where(ahead, conj.pc, -1.0)))
                pc = float(conj.pc[k])
                tca = float(conj.t_ca[k]) - t
                miss = float(conj.distance[k]) / d_safe
        return PlanContext(*(np.array([v]) for v in (sigmas[0], sigmas[2], pc, tca, miss)))

    def _decide(self, estimate: NavigationEstimate) -> None:
        """Ask the planner and set the plan. A wrongly shaped action is a programming error
        (ValueError); a NaN or inf in any axis is a numerical one: the zero action (the classic
        plan) is flown instead, the decision marked ``replaced`` and counted in
        ``nonfinite_actions`` (the first of an episode logged at WARNING)."""
        t_s = float(estimate.t_s)
        replaced = False
        if self.planner is None:
            action = np.zeros(len(ACTION_NAMES))
            obs = np.zeros(0, dtype=np.float32)
        else:
            obs = self.encode(estimate)
            raw = np.asarray(self.planner(obs), dtype=np.float64).reshape(-1)
            if raw.shape != (len(ACTION_NAMES),):
                raise ValueError(
                    f"planner action: expected shape ({len(ACTION_NAMES)},), got {raw!r}"
                )
            # Checked before the clip: np.clip maps inf to +-1 and would hide it.
            replaced = not bool(np.all(np.isfinite(raw)))
            if replaced:
                self.nonfinite_actions += 1
                action = np.zeros(len(ACTION_NAMES))
                level = logging.WARNING if self.nonfinite_actions == 1 else logging.DEBUG
                log.log(
                    level,
                    "%s: planner action %s not finite at step %d, t=%.1f s; flying the zero "
                    "action (the classic plan) instead (the episode record's "
                    "planner_nonfinite counts every such decision)",
                    self.name,
                    raw.tolist(),
                    self._step,
                    t_s,
                )
            else:
                action = np.clip(raw, -1.0, 1.0)
        self.decisions.append(PlannerDecision(self._step, t_s, obs, action, replaced))
        self.apply_action(action, t_s)

    def apply_action(self, action: Array, t_s: float) -> None:
        """Set the plan parameters for ``action`` (4,) (module docstring) at time ``t_s``."""
        cfg = self.config
        self.action = np.asarray(action, dtype=np.float64).copy()
        keep_da, keep_di, margin, delay = self.action
        orbit = self.mission.orbit_task(t_s) if self.mission is not None else None  # type: ignore[attr-defined]
        if orbit is not None:
            if hasattr(orbit, "a_ref_m"):
                a_ref, i_ref = float(orbit.a_ref_m), float(orbit.inc_ref_rad)
            else:
                a_ref, i_ref = float(orbit.a_target_m), float(orbit.inc_target_rad)
            self.keeper.set_reference(
                a_ref + keep_da * cfg.keep_da_max_m, i_ref + keep_di * cfg.keep_di_max_rad
            )
        self.avoider.config = replace(
            self.avoider.config,
            miss_margin=self._base_margin * 2.0 ** (margin * cfg.avoid_log2_range),
        )
        self.plan_delay_s = max(0.0, self._base_delay_s + delay * cfg.transfer_delay_range_s)

    # -- loading -------------------------------------------------------------------------------

    @classmethod
    def from_checkpoint(
        cls, path: str | os.PathLike[str] | None = None, layout: Any = None
    ) -> HybridPolicy:
        """The planner of a trained checkpoint (SAC, 4 actions), deterministic (tanh(mean)).

        A checkpoint of another observation layout than ``layout``, or of another action layout
        than `ACTION_NAMES` (the stored axis names where it has them, else their count), is
        refused with a ValueError naming the file and both layouts (`check_action_layout`).

        :param path: checkpoint; None = the shipped ``hybridorbit/policies/checkpoints/hybrid.pt``.
        :param layout: the caller's observation layout; None = the checkpoint's own.
        """
        from hybridorbit.policies.learned.sac.policy import PACKAGE_CHECKPOINTS, SACPolicy

        # The learned policies' loader: layout check, non-finite weights and foreign files
        # refused naming the file, actor in eval mode.
        path = Path(path) if path is not None else PACKAGE_CHECKPOINTS / "hybrid.pt"
        learned = SACPolicy.from_checkpoint(path, layout)
        agent = learned.agent
        check_action_layout(path, agent.act_dim, learned.extra.get("action_names"))
        config = HybridConfig(**dict(learned.extra.get("hybrid_config", {})))
        policy = cls(sac_planner(agent), config, agent.layout)
        policy.source = str(path)  # type: ignore[attr-defined]
        return policy


def check_action_layout(path: str | os.PathLike[str], act_dim: int, names: Any = None) -> None:
    """Refuse a planner checkpoint whose action layout is not the hybrid's (`ACTION_NAMES`).

    :param path: the checkpoint (named in the message).
    :param act_dim: its actor's action axes.
    :param names: the axis names it stores (``extra["action_names"]``, written by the planner
        trainer); None for a checkpoint from before they were stored: only the count is checked.
    :raises ValueError: one message naming the file, the checkpoint's layout and the hybrid's.
    """
    expected = f"(hybrid) {len(ACTION_NAMES)}: {', '.join(ACTION_NAMES)}"
    if names is None:
        if int(act_dim) != len(ACTION_NAMES):
            raise ValueError(
                f"{path}: action layout mismatch: (checkpoint) act_dim={act_dim} "
                f"(no action names stored) vs {expected}"
            )
        return
    stored = (names,) if isinstance(names, str) else tuple(str(n) for n in names)
    if stored != ACTION_NAMES or int(act_dim) != len(stored):
        raise ValueError(
            f"{path}: action layout mismatch: (checkpoint) act_dim={act_dim}: "
            f"{', '.join(stored)} vs {expected}"
        )


def sac_planner(agent: Any, deterministic: bool = True) -> Planner:
    """A planner from a SAC agent: tanh(mean) (``deterministic``) or a sample, no autograd."""
    import torch

    def planner(obs: NDArray[np.float32]) -> Array:
        with torch.inference_mode():
            return np.asarray(agent.act(obs, deterministic=deterministic), dtype=np.float64)

    return planner


@dataclass
class Transitions:
    """Semi-MDP transitions of one episode. Shapes: (J, D), (J, 4), (J,), (J, D), (J,), (J,)."""

    obs: NDArray[np.float32]
    action: NDArray[np.float32]
    reward: NDArray[np.float32]
    next_obs: NDArray[np.float32]
    terminated: NDArray[np.float32]
    gamma_power: NDArray[np.float32]


def semi_mdp_transitions(
    decisions: list[PlannerDecision], step_rewards: Array, gamma: float
) -> Transitions:
    """Planner transitions from one finished episode.

    Decision j taken at loop step k_j lasts k = k_{j+1} - k_j steps; its reward is
    R_j = sum_{m=0}^{k-1} gamma^m r_{k_j + m} and its successor is decision j + 1, discounted by
    gamma^k. The last decision ends with the mission (terminated: the timeline is over, so
    nothing is bootstrapped; ``next_obs`` is then its own observation, never read).

    :param step_rewards: the loop's reward per step (T,).
    :param gamma: discount per loop step.
    """
    rewards = np.asarray(step_rewards, dtype=np.float64)
    if not decisions:
        dim = 0
        empty = np.zeros((0, dim), dtype=np.float32)
        z = np.zeros(0, dtype=np.float32)
        return Transitions(empty, np.zeros((0, len(ACTION_NAMES)), np.float32), z, empty, z, z)
    steps = [d.step for d in decisions] + [len(rewards)]
    obs, act, rew, nxt, term, power = [], [], [], [], [], []
    for j, d in enumerate(decisions):
        k0, k1 = steps[j], steps[j + 1]
        k = max(k1 - k0, 1)
        seg = rewards[k0:k1]
        rew.append(float(np.sum(seg * gamma ** np.arange(seg.size))))
        obs.append(d.obs)
        act.append(d.action)
        last = j == len(decisions) - 1
        nxt.append(d.obs if last else decisions[j + 1].obs)
        term.append(1.0 if last else 0.0)
        power.append(float(k))
    return Transitions(
        np.asarray(obs, dtype=np.float32),
        np.asarray(act, dtype=np.float32),
        np.asarray(rew, dtype=np.float32),
        np.asarray(nxt, dtype=np.float32),
        np.asarray(term, dtype=np.float32),
        np.asarray(power, dtype=np.float32),
    )
