"""Training of the hybrid's planner in the closed loop (the engine of `python -m hybridorbit.train
--preset hybrid`): missions with domain randomisation, the planner's SAC on semi-MDP
transitions and its closed-loop validation. The planner learner's adapter over the training
framework: its checkpoints and logs go through the run folder
(``hybridorbit.training.run_folder``), its validations and checkpoints follow the framework's
cadence (``hybridorbit.training.cadence``, in episodes), best.pt is the framework's best-keeper's
(``hybridorbit.training.best_keeper``: the validation missions are stage 3) and the export
writes the framework's policy card (``hybridorbit.training.export.write_card``)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from hybridorbit.training.best_keeper import BestKeeper, validation_score
from hybridorbit.training.cadence import Cadence
from hybridorbit.training.csv_log import CsvLog
from hybridorbit.training.run_folder import RunClock, RunFolder, run_commands

__all__ = ["HybridTrainConfig", "PlannerTrainer", "export_planner", "validation_missions"]

VALIDATION_STAGE = 3
"""The curriculum stage of the validation missions (the best-keeper's score counts it)."""

COUNTERS: dict[str, int | None] = {
    "episode": None,
    "updates": None,
    "env_steps": -1,
    "decisions": -1,
}
"""The trainer's counters a checkpoint holds, each with its value when a checkpoint lacks it:
None (required), -1 (unknown: written before the counter existed)."""


@dataclass(frozen=True)
class HybridTrainConfig:
    """Settings of one planner training run (one default per knob)."""

    seed: int = 0
    """Seeds the networks, the missions, the randomisation and the sensor noise."""
    episodes: int = 3000
    """Training episodes (closed-loop missions)."""
    max_wall_s: float = 5400.0
    """Stop after this much wall time [s] (checked between episodes)."""
    gamma: float = 0.998
    """Discount per 30 s loop step (0.94 per 15-minute decision; horizon ~4 h)."""
    batch_size: int = 128
    """SAC minibatch."""
    updates_per_transition: float = 4.0
    """SAC updates per new planner transition."""
    learning_starts: int = 256
    """Transitions stored before the first update."""
    replay_capacity: int = 200_000
    """Replay size (transitions)."""
    lr: float = 3e-4
    """Actor, critic and temperature learning rate."""
    init_alpha: float = 0.05
    """Initial entropy temperature (small: exploration stays near the classic plan)."""
    target_entropy: float = -6.0
    """SAC target entropy [nats] (-1.5 per axis: a ~0.1-0.2 spread around the mean)."""
    d_model: int = 32
    """Attention width of the token encoder."""
    hidden: int = 128
    """Residual MLP width."""
    p_stage3: float = 0.85
    """Probability of a stage-3 (maintain + avoid + transfer) mission, else stage 2."""
    dr_ramp_episodes: int = 400
    """Episodes over which the randomisation widens from nominal to its full ranges."""
    validate_every: int = 50
    """Episodes between validations."""
    checkpoint_every: int = 10
    """Episodes between ``last.pt`` writes."""
    n_validation: int = 12
    """Validation missions per validation, even, 2-12: half nominal, half hard (the set's
    first ``n/2`` of each kind; fewer only for quick checks)."""
    rollouts: int = 1
    """Closed-loop training episodes flown in lockstep per collection step (`closedloop.loop.
    run_episodes`, one batched truth and navigator); the SAC updates of their transitions follow
    the step. 1: one episode at a time, as before this knob existed."""
    tracker: str = "lqr"
    """The hybrid's keeping tracker: "smc" or "lqr"
    (`hybridorbit.policies.hybrid.HybridConfig.tracker`)."""
    obs_version: str = "obs-v4"
    """The planner's observation layout: "obs-v4" (the estimate's sigmas and the avoidance
    assessment, a decision before every avoidance plan) or "obs-v1" (the shipped hybrid-v2
    planner's: tokens only, decisions on the clock and at task changes)."""

    def __post_init__(self) -> None:
        ints = ("episodes", "batch_size", "learning_starts", "replay_capacity", "d_model", "hidden")
        for name in (*ints, "validate_every", "checkpoint_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"HybridTrainConfig.{name}: must be an int >= 1, got {v!r}")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**31):
            raise ValueError(
                f"HybridTrainConfig.seed: must be an int in [0, 2^31), got {self.seed}"
            )
        if not (isinstance(self.n_validation, int) and self.n_validation in range(2, 13, 2)):
            raise ValueError(
                f"HybridTrainConfig.n_validation: must be an even int in [2, 12], "
                f"got {self.n_validation!r}"
            )
        if not (isinstance(self.rollouts, int) and 1 <= self.rollouts <= 256):
            raise ValueError(
                f"HybridTrainConfig.rollouts: must be an int in [1, 256], got {self.rollouts!r}"
            )
        if self.tracker not in ("smc", "lqr"):
            raise ValueError(f"HybridTrainConfig.tracker: 'smc' or 'lqr', got {self.tracker!r}")
        if self.obs_version not in ("obs-v1", "obs-v4"):
            raise ValueError(
                f"HybridTrainConfig.obs_version: 'obs-v4' or 'obs-v1', got {self.obs_version!r}"
            )
        if not (isinstance(self.dr_ramp_episodes, int) and self.dr_ramp_episodes >= 0):
            raise ValueError(
                "HybridTrainConfig.dr_ramp_episodes: must be an int >= 0, "
                f"got {self.dr_ramp_episodes}"
            )
        checks = {
            "max_wall_s": (1.0, 1e6),
            "gamma": (0.5, 0.99999),
            "updates_per_transition": (0.0, 64.0),
            "lr": (1e-7, 1e-1),
            "init_alpha": (1e-6, 10.0),
            "target_entropy": (-50.0, 10.0),
            "p_stage3": (0.0, 1.0),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"HybridTrainConfig.{name}: must lie in [{lo}, {hi}], got {v!r}")


# Full randomisation ranges (uniform unless noted). The high-perturbation set (density x1.5,
# J2 x1.2) and the noise sweep (x2, x4, x8) lie inside them; their missions never do.
def _training_mission(cfg: HybridTrainConfig, episode: int, width: float) -> tuple[Any, float]:
    from hybridorbit.mission.randomisation import draw_randomisation, perturbation_of
    from hybridorbit.mission.scenarios import sample_training_mission

    rng = np.random.default_rng([cfg.seed, 1, episode])
    knobs = draw_randomisation(rng, width)
    stage = 3 if rng.random() < cfg.p_stage3 else 2
    # The closed loop scales its own sensors by the noise scale (build_parts).
    pert = perturbation_of(knobs, observation_noise=False)
    return sample_training_mission(rng, stage, pert), knobs["noise_scale"]


@cache
def validation_missions(seed: int = 0) -> tuple[tuple[Any, float], ...]:
    """The fixed validation set: 12 stage-3 missions (mission, noise scale); the last six with
    density x1.5, J2 x1.2 and noise x4. Drawn from their own seed, never from the test sets.
    Built once per seed (missions are frozen): every validation of a run flies the same set."""
    from hybridorbit.mission.perturbations import Perturbation
    from hybridorbit.mission.scenarios import sample_training_mission

    rng = np.random.default_rng([seed, 99])
    out = []
    for k in range(12):
        hard = k >= 6
        pert = Perturbation(density_scale=1.5, j2_scale=1.2) if hard else Perturbation()
        out.append((sample_training_mission(rng, 3, pert), 4.0 if hard else 1.0))
    return tuple(out)


def run_closed_loops(
    policies: Sequence[Any],
    missions: Sequence[Any],
    noise_scales: Sequence[float],
    rngs: Sequence[np.random.Generator],
) -> list[Any]:
    """Episodes of ``policies[i]`` on ``missions[i]`` behind the shared navigator and safety
    filter, flown in lockstep (one batched navigator when there are several)."""
    from hybridorbit.closedloop.loop import LoopConfig, run_episodes
    from hybridorbit.closedloop.parts import EpisodeSetup, build_parts
    from hybridorbit.estimation import BatchNavigator, NavigatorConfig
    from hybridorbit.mission.env import EnvConfig

    setups = [EpisodeSetup(method="coast", filter_on=True, noise_scale=k) for k in noise_scales]
    parts = [
        replace(build_parts(setup, mission), policy=policy)
        for setup, mission, policy in zip(setups, missions, policies, strict=True)
    ]
    n = len(parts)
    # One member: its own Navigator (the sequential loop, bit for bit as before batching).
    navigator = BatchNavigator(n, NavigatorConfig()) if n > 1 else None
    config = LoopConfig(env=EnvConfig(dt_s=setups[0].dt_s))
    return run_episodes(missions, parts, rngs, config, batch_navigator=navigator)


class PlannerTrainer:
    """State of one training run: agent, replay, counters; ``run()`` trains to the budget."""

    def __init__(self, cfg: HybridTrainConfig, out: Path) -> None:
        import torch

        from hybridorbit.mission.observation import ObsLayout
        from hybridorbit.policies.hybrid import ACTION_NAMES, HybridConfig, HybridPolicy
        from hybridorbit.policies.learned.sac.agent import SAC
        from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig
        from hybridorbit.policies.learned.sac.replay import ReplayBuffer
        from hybridorbit.policies.learned.torch_utils import configure_torch

        configure_torch(num_threads=1, flush_denormal=True)
        self.cfg = cfg
        self.out = out
        self.folder = RunFolder(out, marker="last.pt")
        self.layout = ObsLayout(version=cfg.obs_version)
        self.hybrid_config = HybridConfig(tracker=cfg.tracker)
        net = NetworkConfig(d_model=cfg.d_model, hidden=cfg.hidden, share_encoder=True)
        # One learning rate for the actor, the critics and the temperature.
        rates: dict[str, Any] = dict.fromkeys(("actor_lr", "critic_lr", "alpha_lr"), cfg.lr)
        entropy: dict[str, Any] = {
            "init_alpha": cfg.init_alpha,
            "target_entropy": cfg.target_entropy,
        }
        sac_cfg = SACConfig(gamma=cfg.gamma, net=net, **rates, **entropy)
        self.agent = SAC(self.layout, len(ACTION_NAMES), sac_cfg, seed=cfg.seed)
        # Zero mean head: the untrained planner's deterministic action is exactly the classic
        # plan, so learning starts from it (and episode 0's validation measures it).
        with torch.no_grad():
            out_layer = self.agent.actor.head.out
            out_layer.weight[..., : len(ACTION_NAMES)] = 0.0
            out_layer.bias[..., : len(ACTION_NAMES)] = 0.0
        self.replay = ReplayBuffer(cfg.replay_capacity, self.layout.dim, len(ACTION_NAMES))
        self.episode = 0
        self.updates = 0
        self.env_steps = 0
        """Closed-loop control steps flown in training episodes (the env steps of the SAC's
        training table; a planner decision spans several)."""
        self.decisions = 0
        self.wall_s = 0.0
        self.best = BestKeeper()
        self.policy_cls = HybridPolicy

    # -- persistence -----------------------------------------------------------------------------

    def _extra(self) -> dict[str, Any]:
        from hybridorbit.policies.hybrid import ACTION_NAMES

        return {
            **{name: getattr(self, name) for name in COUNTERS},
            "wall_s": self.wall_s,
            **self.best.state_dict(),  # best_score, best_validation
            # best.pt's success and -Delta-v [m/s], as checkpoints before the best-keeper held
            "best_success": self.best.validation.get("success", -1.0),
            "best_neg_dv": -self.best.validation.get("dv_mean_m_s", math.inf),
            "replay": self.replay.state_dict(),
            "hybrid_config": dataclasses.asdict(self.hybrid_config),
            # The action layout: a loader compares these names, not only their count.
            "action_names": list(ACTION_NAMES),
            "train_config": json.dumps(dataclasses.asdict(self.cfg)),
        }

    def save(self, name: str, with_replay: bool = True) -> Path:
        extra = self._extra()
        if not with_replay:
            extra.pop("replay")
        return self.agent.save(self.out / name, extra)

    def resume(self, path: Path) -> None:
        from hybridorbit.policies.hybrid import check_action_layout
        from hybridorbit.policies.learned.sac.agent import SAC

        agent, extra = SAC.load(path, layout=self.layout)
        check_action_layout(path, agent.act_dim, extra.get("action_names"))
        self.agent = agent
        self.replay.load_state_dict(extra["replay"])
        for name, missing in COUNTERS.items():
            value = extra[name] if missing is None else extra.get(name, missing)
            setattr(self, name, int(value))
        self.wall_s = float(extra["wall_s"])
        self.best = _best_keeper_of(extra)

    # -- training --------------------------------------------------------------------------------

    def planner(self, deterministic: bool) -> Any:
        from hybridorbit.policies.hybrid import sac_planner

        return sac_planner(self.agent, deterministic)

    def validate(self) -> dict[str, float]:
        half = self.cfg.n_validation // 2
        missions = validation_missions()
        chosen = [(k, missions[k]) for k in (*range(half), *range(6, 6 + half))]
        policies = [
            self.policy_cls(self.planner(True), self.hybrid_config, self.layout) for _ in chosen
        ]
        results = run_closed_loops(
            policies,
            [mission for _, (mission, _) in chosen],
            [noise for _, (_, noise) in chosen],
            [np.random.default_rng([7, k]) for k, _ in chosen],
        )
        arr = np.asarray(
            [(float(r.metrics["success"]), float(r.metrics["dv_total_m_s"])) for r in results]
        )
        return {
            "success": float(arr[:, 0].mean()),
            "success_nominal": float(arr[:half, 0].mean()),
            "success_hard": float(arr[half:, 0].mean()),
            "dv_mean_m_s": float(arr[:, 1].mean()),
        }

    def train_step(self, n: int) -> list[dict[str, Any]]:
        """Fly episodes ``self.episode`` .. ``+ n - 1`` in lockstep with the stochastic planner,
        store their transitions, then run the SAC updates they are owed; one log row each."""
        from hybridorbit.policies.hybrid import semi_mdp_transitions

        cfg = self.cfg
        episodes = range(self.episode, self.episode + n)
        widths = [
            1.0 if cfg.dr_ramp_episodes == 0 else min(1.0, ep / cfg.dr_ramp_episodes)
            for ep in episodes
        ]
        drawn = [_training_mission(cfg, ep, w) for ep, w in zip(episodes, widths, strict=True)]
        policies = [
            self.policy_cls(self.planner(False), self.hybrid_config, self.layout) for _ in drawn
        ]
        results = run_closed_loops(
            policies,
            [mission for mission, _ in drawn],
            [noise for _, noise in drawn],
            [np.random.default_rng([cfg.seed, 2, ep]) for ep in episodes],
        )
        n_new = 0
        decisions = []
        for policy, res in zip(policies, results, strict=True):
            tr = semi_mdp_transitions(policy.decisions, res.series["reward_total"], cfg.gamma)
            self.replay.add(
                tr.obs, tr.action, tr.reward, tr.next_obs, tr.terminated, tr.gamma_power
            )
            if self.env_steps >= 0:
                self.env_steps += len(res.series["reward_total"])
                self.decisions += len(tr.reward)
            n_new += len(tr.reward)
            decisions.append(len(tr.reward))
        losses: dict[str, float] = {}
        if len(self.replay) >= cfg.learning_starts:
            rng = np.random.default_rng([cfg.seed, 4, self.episode])
            n_updates = round(cfg.updates_per_transition * n_new)
            for _ in range(n_updates):
                out = self.agent.update(self.replay.sample(cfg.batch_size, rng))
                self.updates += 1
            if n_updates:
                losses = {k: float(v) for k, v in out.items()}
        return [
            {
                "episode": ep,
                "mission": mission.name,
                "noise_scale": round(noise, 3),
                "dr_width": round(w, 3),
                "decisions": n_dec,
                "return": float(np.sum(res.series["reward_total"])),
                "success": bool(res.metrics["success"]),
                "dv_m_s": float(res.metrics["dv_total_m_s"]),
                "reason": str(res.metrics["reason"]),
                "planner_nonfinite": int(res.metrics["planner_nonfinite"]),
                "updates": self.updates,
                "critic_loss": losses.get("critic_loss", float("nan")),
                "alpha": losses.get("alpha", float("nan")),
            }
            for ep, (mission, noise), w, n_dec, res in zip(
                episodes, drawn, widths, decisions, results, strict=True
            )
        ]

    def run(self, progress: bool = True) -> None:
        from tqdm import tqdm

        cfg = self.cfg
        episodes_log = CsvLog(self.out / "episodes.csv", EPISODE_COLUMNS)
        validation_log = CsvLog(self.out / "validation.csv", VALIDATION_COLUMNS)
        clock = RunClock(self.wall_s)
        validations = Cadence(cfg.validate_every, self.episode)
        checkpoints = Cadence(cfg.checkpoint_every, self.episode)
        bar = tqdm(total=cfg.episodes, initial=self.episode, disable=not progress, unit="ep")
        if self.episode == 0:
            self._validate_and_keep(validation_log, clock)
        while self.episode < cfg.episodes and not clock.out_of(cfg.max_wall_s):
            rows = self.train_step(min(cfg.rollouts, cfg.episodes - self.episode))
            self.episode += len(rows)
            self.wall_s = clock.elapsed_s()
            for row in rows:
                row["wall_s"] = round(self.wall_s, 1)
                episodes_log.write(row)
            episodes_log.flush()
            bar.update(len(rows))
            success = np.mean([row["success"] for row in rows])
            bar.set_postfix(succ=f"{success:.2f}", dv=f"{rows[-1]['dv_m_s']:.0f}", upd=self.updates)
            if validations.due(self.episode):
                self._validate_and_keep(validation_log, clock)
            if checkpoints.due(self.episode):
                self.save("last.pt")
        self.save("last.pt")
        self.write_summary()
        bar.close()
        episodes_log.close()
        validation_log.close()

    def write_summary(self) -> None:
        """summary.json: the run's totals, with the keys the SAC trainer's summary uses for them
        (``python -m hybridorbit.seeds --train-root`` reads wall_s, steps and updates)."""
        counted = self.env_steps >= 0
        self.folder.write_json(
            "summary.json",
            {
                "episodes": self.episode,
                "steps": self.env_steps if counted else None,
                "decisions": self.decisions if counted else None,
                "updates": self.updates,
                "wall_s": round(self.wall_s, 1),
                "best_validation_success": self.best.validation.get("success", -1.0),
                "best_validation_dv_m_s": self.best.validation.get("dv_mean_m_s", math.inf),
            },
        )

    def _validate_and_keep(self, log: CsvLog, clock: RunClock) -> None:
        val = self.validate()
        score = validation_score(VALIDATION_STAGE, val["success"], val["dv_mean_m_s"])
        kept = {"episode": float(self.episode), "updates": float(self.updates), **val}
        improved = self.best.offer(score, kept, lambda: self.save("best.pt", with_replay=False))
        row = {"episode": self.episode, "updates": self.updates, **val, "best": improved}
        row["wall_s"] = round(clock.elapsed_s(), 1)
        log.write(row)
        log.flush()


def _best_keeper_of(extra: dict[str, Any]) -> BestKeeper:
    """The best-keeper of a planner checkpoint; one written before the keeper holds only
    best.pt's success and -Delta-v, which give its score."""
    if "best_score" in extra:
        return BestKeeper.from_state(extra)
    success, dv = float(extra["best_success"]), -float(extra["best_neg_dv"])
    if success < 0:  # no validation yet
        return BestKeeper()
    score = validation_score(VALIDATION_STAGE, success, dv)
    return BestKeeper(score, {"success": success, "dv_mean_m_s": dv})


EPISODE_COLUMNS = (
    "episode",
    "mission",
    "noise_scale",
    "dr_width",
    "decisions",
    "return",
    "success",
    "dv_m_s",
    "reason",
    "planner_nonfinite",
    "updates",
    "critic_loss",
    "alpha",
    "wall_s",
)
"""episodes.csv: one row per training episode (``episode`` = its 0-based index;
``planner_nonfinite``: its planner actions that held NaN or inf, flown as the zero action)."""


VALIDATION_COLUMNS = (
    "episode",
    "updates",
    "success",
    "success_nominal",
    "success_hard",
    "dv_mean_m_s",
    "best",
    "wall_s",
)
"""validation.csv: one row per validation (``episode`` = episodes trained before it)."""


def export_planner(src: Path, dst: Path, command: str) -> dict[str, Any]:
    """Ship the planner checkpoint ``src`` (a run's ``best.pt``, or its ``last.pt`` without the
    replay) as ``dst`` with a JSON card.

    The card records where it came from (run folder, its config, the validation history, the
    file's sha256); closed-loop numbers are added by whoever evaluates it, with their command.
    """
    import shutil

    from hybridorbit.io import atomic_write
    from hybridorbit.policies.hybrid import HybridPolicy
    from hybridorbit.policies.learned.sac.agent import SAC
    from hybridorbit.training.export import write_card

    HybridPolicy.from_checkpoint(src)  # refuses a foreign, mismatched or non-finite file
    run = RunFolder(src.parent, marker="last.pt")
    config = run.read_json("config.json")
    validation = []
    if (run.path / "validation.csv").is_file():
        with (run.path / "validation.csv").open(newline="") as fh:
            validation = list(csv.DictReader(fh))
    agent, extra = SAC.load(src)
    if "replay" in extra:
        # A last.pt: the shipped file is the same agent without the replay it trained from.
        agent.save(dst, {k: v for k, v in extra.items() if k != "replay"})
    else:
        with src.open("rb") as fh:
            atomic_write(dst, lambda out: shutil.copyfileobj(fh, out))
    commands = run_commands(config)
    # Run folders from before the run record kept only the argv of their last start.
    commands["train_command"] = commands["train_command"] or " ".join(config.get("argv", []))
    card = {
        "policy": "hybrid",
        "file": dst.name,
        "trained_from": str(src),
        "train_config": config.get("train", {}),
        **commands,
        "export_command": command,
        "validation_history": validation,
    }
    return write_card(dst, card)


FLAG_FIELDS = (
    "seed",
    "episodes",
    "max_wall_s",
    "validate_every",
    "tracker",
    "n_validation",
    "rollouts",
    "obs_version",
)
"""HybridTrainConfig fields set by the flag of the same name (``--max-wall-s`` -> max_wall_s)."""

RESUMABLE_FIELDS = ("episodes", "max_wall_s", "validate_every", "n_validation")
"""Fields a resume may change: the budget and what is validated when (validation flies the
deterministic planner on its own seeds, so it leaves the training trajectory alone); the
others (seed, tracker, SAC settings) shape the trajectory so far."""
