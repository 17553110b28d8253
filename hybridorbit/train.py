"""``python -m hybridorbit.train``: curriculum training of the SAC (or DDPG) orbit controller.

Examples::

    python -m hybridorbit.train --preset smoke --out runs/smoke
    python -m hybridorbit.train --preset paper --out runs/paper --seed 0
    python -m hybridorbit.train --out runs/paper --resume            # continue a run
    python -m hybridorbit.train --preset paper --algo ddpg --set total_steps=200000
    python -m hybridorbit.train --preset smoke --filter on --set intervention_penalty=0.1
    python -m hybridorbit.train --preset hybrid --seed 0 --out runs/hybrid-s0   # the planner

Configuration = ``TrainConfig`` defaults <- preset <- ``--config FILE.toml`` <- explicit flags
<- ``--set key=value`` (repeatable). The resolved config is written to ``RUN/config.json``.
The run folder receives: config.json, episodes.csv (one row per episode), train.csv (losses,
alpha, steps/s every log_every_steps), eval.csv (curriculum validations), checkpoint.pt (full
state, for --resume), best.pt (best validated policy), summary.json, eval_test.json (the final
policy on the scenario set "test") and fig_training.png (figure 4.1).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import subprocess
import sys
import time
import tomllib
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from hybridorbit.cli_common import check_out_dir

logger = logging.getLogger("hybridorbit.train")

PRESETS: dict[str, dict[str, Any]] = {
    # Under 2 minutes on the 2-core machine: exercises every part (curriculum validation,
    # checkpoints, resume, figure), learns nothing useful.
    "smoke": {
        "total_steps": 2_000,
        "n_envs": 4,
        "learning_starts": 400,
        "utd_ratio": 0.25,
        "replay_capacity": 20_000,
        "d_model": 16,
        "n_heads": 2,
        "hidden": 64,
        "n_res_blocks": 1,
        "min_steps_per_stage": 500,
        "eval_every_steps": 1_000,
        "eval_episodes": 2,
        "checkpoint_every_steps": 1_000,
        "log_every_steps": 500,
        "test_eval": False,
    },
    # The shipped policy: sized for the 2-hour budget on 2 shared cores (see training.md).
    # The actor shares the critic's encoder (1.4x the steps per wall second) and stages 1-2
    # train with the transfer tolerances x3 and x2 (stage 3 and the test: x1). It trains behind
    # the closed loop's safety filter and with domain randomisation (v6).
    "paper": {
        "filter": True,
        "domain_randomisation": True,
        "total_steps": 1_200_000,
        "max_wall_s": 4_500.0,
        "share_encoder": True,
        "tolerance_scales": "3,2,1",
        "n_envs": 16,
        "learning_starts": 10_000,
        "utd_ratio": 0.25,
        "replay_capacity": 400_000,
        "d_model": 32,
        "n_heads": 4,
        "hidden": 128,
        "n_res_blocks": 1,
        "promote_success": 0.7,
        "min_steps_per_stage": 30_000,
        "max_steps_per_stage": 250_000,
        "eval_every_steps": 20_000,
        "eval_episodes": 16,
        "checkpoint_every_steps": 100_000,
        "log_every_steps": 5_000,
        "action_deadband": 0.25,
    },
}

# Fields that may change when a run is resumed (they do not change the trajectory so far).
RESUMABLE_OVERRIDES = {
    "total_steps",
    "max_wall_s",
    "progress",
    "test_eval",
    "figure",
    "checkpoint_every_steps",
    "log_every_steps",
    "num_threads",
    "max_steps_per_stage",
}


class CliError(Exception):
    """A bad command line: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise CliError(message)


def _field_types() -> dict[str, Any]:
    from policies.sac.trainer import TrainConfig

    hints = typing.get_type_hints(TrainConfig)
    return {f.name: hints[f.name] for f in dataclasses.fields(TrainConfig)}


def _coerce(name: str, raw: Any, types: dict[str, Any]) -> Any:
    """Convert a --set / TOML value to the field's type; CliError naming the field otherwise."""
    if name not in types:
        raise CliError(f"unknown config field {name!r}; known: {', '.join(sorted(types))}")
    tp = types[name]
    origin = typing.get_origin(tp)
    try:
        if tp is bool:
            if isinstance(raw, bool):
                return raw
            text = str(raw).strip().lower()
            if text in ("1", "true", "yes", "on"):
                return True
            if text in ("0", "false", "no", "off"):
                return False
            raise ValueError(raw)
        if tp is int:
            if isinstance(raw, float) and not raw.is_integer():
                raise ValueError(raw)
            return int(float(raw)) if isinstance(raw, str) and "e" in raw.lower() else int(raw)
        if tp is float:
            return float(raw)
        if origin is typing.Literal:
            allowed = typing.get_args(tp)
            if raw not in allowed:
                raise CliError(f"{name}={raw!r} must be one of {', '.join(map(str, allowed))}")
            return raw
        return str(raw)
    except (TypeError, ValueError):
        raise CliError(f"{name}={raw!r} is not a valid {getattr(tp, '__name__', tp)}") from None


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m hybridorbit.train",
        description="Train the SAC/DDPG orbit controller through the 3-stage curriculum.",
    )
    p.add_argument(
        "--preset",
        choices=[*sorted(PRESETS), HYBRID_PRESET],
        default=None,
        help="base settings (hybrid: the hybrid's planner, see python -m hybridorbit.train_hybrid)",
    )
    p.add_argument("--config", type=Path, default=None, help="TOML file of TrainConfig fields")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a TrainConfig field (repeatable)",
    )
    p.add_argument("--seed", type=int, default=None, help="master seed")
    p.add_argument(
        "--out", type=Path, default=None, help="run folder (default runs/PRESET-ALGO-sSEED)"
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--algo", choices=("sac", "ddpg"), default=None)
    p.add_argument(
        "--filter",
        choices=("on", "off"),
        default=None,
        help="train behind the safety filter (store the filtered action)",
    )
    p.add_argument("--total-steps", type=int, default=None, help="env transitions to collect")
    p.add_argument("--n-envs", type=int, default=None, help="sub-envs of the batched env")
    p.add_argument("--max-wall-s", type=float, default=None, help="stop after this wall time")
    p.add_argument(
        "--env",
        choices=("mission", "pendulum"),
        default="mission",
        help="'pendulum': Gymnasium Pendulum-v1 (sanity runs of the trainer)",
    )
    p.add_argument(
        "--export",
        type=Path,
        default=None,
        metavar="CKPT",
        help="instead of training: evaluate CKPT on the test set and ship it",
    )
    p.add_argument(
        "--ship-as",
        type=Path,
        default=None,
        metavar="PT",
        help="with --export: where the shipped policy goes (card: same name .json)",
    )
    p.add_argument(
        "--validate",
        type=Path,
        default=None,
        metavar="CKPT",
        help="instead of training: CKPT on the fixed validation missions of a stage "
        "(--set start_stage=S, eval_episodes=N, eval_seed=K); prints JSON",
    )
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def resolve_config(args: argparse.Namespace, base: dict[str, Any] | None = None) -> Any:
    """TrainConfig from defaults <- (base or preset) <- --config <- flags <- --set."""
    from policies.sac.trainer import TrainConfig

    types = _field_types()
    values: dict[str, Any] = dict(base) if base is not None else {}
    if base is None and args.preset:
        values.update(PRESETS[args.preset])
    explicit: dict[str, Any] = {}
    if args.config is not None:
        try:
            data = tomllib.loads(args.config.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise CliError(f"--config {args.config}: {exc}") from None
        data = data.get("train", data)
        explicit.update({k: _coerce(k, v, types) for k, v in data.items()})
    for flag, name in (
        ("seed", "seed"),
        ("algo", "algo"),
        ("total_steps", "total_steps"),
        ("n_envs", "n_envs"),
        ("max_wall_s", "max_wall_s"),
    ):
        value = getattr(args, flag)
        if value is not None:
            explicit[name] = _coerce(name, value, types)
    if args.filter is not None:
        explicit["filter"] = args.filter == "on"
    if args.no_progress:
        explicit["progress"] = False
    for item in args.overrides:
        if "=" not in item:
            raise CliError(f"--set {item!r} must look like key=value")
        key, raw = item.split("=", 1)
        explicit[key.strip()] = _coerce(key.strip(), raw.strip(), types)
    values.update(explicit)
    try:
        cfg = TrainConfig(**{k: v for k, v in values.items() if k in types})
        from policies.sac.trainer import reward_overrides

        reward_config(reward_overrides(cfg.reward))  # the env's own checks, before any work
    except ValueError as exc:
        raise CliError(str(exc)) from None
    return cfg, explicit


def git_commit() -> str:
    """The repository's HEAD commit (plus '-dirty' with uncommitted tracked changes), or ''."""
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            [
                "git",
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                "hybridorbit",
                "policies",
                "safety",
            ],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        top = subprocess.run(
            ["git", "rev-parse", "--show-toplevel"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""
    if Path(top).resolve() != root:
        # Running from a copy of the tree inside the repository (a frozen snapshot of the
        # working tree): HEAD alone does not identify the code.
        return f"{head}+snapshot:{root.relative_to(Path(top).resolve())}"
    return head + ("-dirty" if dirty else "")


class PendulumProvider:
    """Gymnasium Pendulum-v1 behind the trainer's provider interface (a sanity check of the
    trainer itself: no stages; 'success' = episode return above -200)."""

    def __init__(self) -> None:
        from policies.sac.networks import TokenLayout

        self.layout = TokenLayout(own_dim=3)

    def make_env(self, stage: int | str, n_envs: int, *, train: bool) -> Any:
        import gymnasium as gym

        env = gym.make_vec("Pendulum-v1", num_envs=n_envs, vectorization_mode="sync")
        return gym.wrappers.vector.RecordEpisodeStatistics(env)

    def make_validation_env(self, stage: int, seeds: Sequence[int]) -> Any:
        return self.make_env(stage, len(seeds), train=False)

    def metrics(self, info: dict[str, Any]) -> Any:
        from policies.sac.trainer import EpisodeMetrics

        ret = float(info.get("episode", {}).get("r", np.nan))
        return EpisodeMetrics(dv_mps=float("nan"), success=ret > -200.0, reason="time_limit")

    def applied_action(self, info: dict[str, Any], action: np.ndarray) -> np.ndarray:
        return action

    def set_policy(self, fn: Any) -> None:
        return None


def make_batch_filter(dt_s: float) -> Any:
    """The CBF-QP safety filter as the env's batched hook (``batch_sim.BatchFilter``).

    The filter is ``hybridorbit.experiment.make_safety_filter(dt_s)`` and the obstacles get
    its ``OBSTACLE_RADIUS_M``: the closed loop's configuration, so that a policy trained with
    ``--filter on`` meets the same filter when judged (issue 14; it used to train behind the
    straight-line crossing prediction and a 10 m radius). ``safety`` certifies one spacecraft
    per call, so members are looped over, but only those with a visible object (the others'
    commands need no certificate beyond the thrust box, which the env applies anyway). The
    hook carries ``safety_filter`` and ``obstacle_radius_m`` for inspection.
    """
    from hybridorbit.experiment import OBSTACLE_RADIUS_M, make_safety_filter
    from safety import Obstacles

    flt = make_safety_filter(dt_s)

    def batch_filter(
        t: np.ndarray,
        state: np.ndarray,
        rel_pos: np.ndarray,
        rel_vel: np.ndarray,
        mask: np.ndarray,
        cmd: np.ndarray,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        out = np.array(cmd, dtype=np.float64, copy=True)
        n_active = 0
        for i in np.flatnonzero(np.any(mask, axis=1)):
            ids = np.flatnonzero(mask[i])
            obstacles = Obstacles(
                rel_position=rel_pos[i, ids],
                rel_velocity=rel_vel[i, ids],
                radius=np.full(ids.size, OBSTACLE_RADIUS_M),
            )
            out[i], rec = flt.filter(cmd[i], state[i, :3], state[i, 3:6], float(state[i, 6]),
                                     obstacles)  # fmt: skip
            n_active += int(rec.active)
        return out, {"n_active": n_active}

    batch_filter.safety_filter = flt  # type: ignore[attr-defined]
    batch_filter.obstacle_radius_m = OBSTACLE_RADIUS_M  # type: ignore[attr-defined]
    return batch_filter


class MissionProvider:
    """The mission env (``hybridorbit.mission``) behind the trainer's provider interface.

    Training envs sample missions from the env's per-stage training pools (seeded by the run's
    seed); validation envs get a fixed list of missions drawn from the validation seeds, one per
    member; a scenario-set name ("test", "typical", ...) gives that set, one mission per member.

    Mission success is the env's ``success`` flag: no entry into any object's safety distance,
    the maintain corridor never left, no thrust in a no-thrust window, and every transfer
    reached within its deadline (or, without a transfer, the time limit reached).
    """

    def __init__(
        self,
        filter_on: bool,
        seed: int,
        dt_s: float = 0.0,
        pool_size: int = 256,
        reward: dict[str, float] | None = None,
        randomise: bool = False,
    ) -> None:
        from hybridorbit.mission import EnvConfig, ObsLayout

        env = {"reward": reward_config(reward or {})}
        self.env_config = EnvConfig(dt_s=dt_s, **env) if dt_s > 0 else EnvConfig(**env)
        self.layout = ObsLayout(n_debris_max=self.env_config.n_debris_max)
        self.filter_on = filter_on
        self.seed = seed
        self.pool_size = pool_size
        self.randomise = randomise
        self._filter = make_batch_filter(self.env_config.dt_s) if filter_on else None

    def demo_policy(self, name: str) -> Any:
        """The expert controller ``name`` (one of ``DEMO_POLICIES``) for demonstrations."""
        from hybridorbit.experiment import build_policy
        from policies.sac.demonstrations import DEMO_POLICIES

        if name not in DEMO_POLICIES:
            raise ValueError(f"demo_policy: got {name!r}, allowed {list(DEMO_POLICIES)}")
        return build_policy(name)

    def make_env(self, stage: int | str, n_envs: int, *, train: bool) -> Any:
        from hybridorbit.mission import get_scenario_set
        from hybridorbit.mission.vector_env import OrbitControlVectorEnv

        if isinstance(stage, str):
            missions = get_scenario_set(stage)
            return OrbitControlVectorEnv(len(missions) if n_envs <= 0 else n_envs,
                                         missions=missions, config=self.env_config,
                                         action_filter=self._filter)  # fmt: skip
        return OrbitControlVectorEnv(n_envs, stage=stage, config=self.env_config,
                                     pool_size=self.pool_size, pool_seed=self.seed,
                                     action_filter=self._filter,
                                     randomise=self.randomise and train)  # fmt: skip

    def make_validation_env(self, stage: int, seeds: Sequence[int]) -> Any:
        from hybridorbit.mission import sample_training_missions
        from hybridorbit.mission.vector_env import OrbitControlVectorEnv

        missions = [sample_training_missions(np.random.default_rng(s), stage, 1)[0]
                    for s in seeds]  # fmt: skip
        return OrbitControlVectorEnv(len(missions), missions=missions, config=self.env_config,
                                     action_filter=self._filter)  # fmt: skip

    def metrics(self, info: dict[str, Any]) -> Any:
        from policies.sac.trainer import EpisodeMetrics

        # The env's own flag (``BatchSim.episode_info``: every vector-env final info holds it),
        # so training, validation and the reports judge success one way.
        reason = str(info.get("reason", ""))
        success = bool(info["success"])
        return EpisodeMetrics(
            dv_mps=float(info.get("episode_dv_m_s", np.nan)), success=success, reason=reason
        )

    def applied_action(self, info: dict[str, Any], action: np.ndarray) -> np.ndarray:
        return np.asarray(info.get("command", action), dtype=np.float32)

    def set_policy(self, fn: Any) -> None:
        return None


def reward_config(overrides: dict[str, float]) -> Any:
    """``RewardConfig`` with ``overrides``; unknown names and bad values raise ValueError."""
    from hybridorbit.mission import RewardConfig

    known = {f.name for f in dataclasses.fields(RewardConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"reward: unknown field(s) {unknown}, allowed {sorted(known)}")
    return RewardConfig(**overrides)


def make_provider(env: str, cfg: Any) -> Any:
    """The env provider of the trainer: the mission env or Pendulum (sanity)."""
    if env == "pendulum":
        return PendulumProvider()
    from policies.sac.trainer import reward_overrides

    return MissionProvider(
        filter_on=bool(cfg.filter),
        randomise=bool(cfg.domain_randomisation),
        seed=int(cfg.seed),
        dt_s=float(cfg.dt_s),
        reward=reward_overrides(str(cfg.reward)),
    )


HYBRID_PRESET = "hybrid"
"""``--preset hybrid`` trains the hybrid's planner (`hybridorbit.train_hybrid`, its own flags)."""


def _hybrid_argv(argv: Sequence[str]) -> list[str] | None:
    """The remaining arguments when ``argv`` asks for ``--preset hybrid``, else None."""
    args = list(argv)
    for i, arg in enumerate(args):
        if arg == "--preset" and i + 1 < len(args) and args[i + 1] == HYBRID_PRESET:
            return args[:i] + args[i + 2 :]
        if arg == f"--preset={HYBRID_PRESET}":
            return args[:i] + args[i + 1 :]
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 2 bad command line, 1 failure)."""
    hybrid_args = _hybrid_argv(sys.argv[1:] if argv is None else argv)
    if hybrid_args is not None:
        from hybridorbit.train_hybrid import main as train_hybrid

        return train_hybrid(hybrid_args)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.validate is not None:
            if not args.validate.is_file():
                raise CliError(f"--validate {args.validate}: no such checkpoint")
            vcfg, _ = resolve_config(args)
            try:
                report = validate_checkpoint(args.validate, vcfg)
            except ValueError as exc:  # a foreign, mismatched or non-finite checkpoint
                raise CliError(f"--validate {args.validate}: {exc}") from None
            print(json.dumps(report, indent=2))
            return 0
        if args.export is not None:
            if args.ship_as is None:
                raise CliError("--export needs --ship-as PT")
            if not args.export.is_file():
                raise CliError(f"--export {args.export}: no such checkpoint")
            logging.basicConfig(level=getattr(logging, args.log_level))
            try:
                card = export_policy(args.export, args.ship_as, argv)
            except ValueError as exc:  # a foreign, mismatched or non-finite checkpoint
                raise CliError(f"--export {args.export}: {exc}") from None
            ev = card["evaluation"]["test_env"]
            print(
                f"shipped {args.ship_as} ({card['size_bytes'] / 1e6:.2f} MB): test success "
                f"{ev['success_rate']:.2f}, dv {ev['dv_mean_mps']:.1f} +- {ev['dv_std_mps']:.1f} "
                f"m/s, decision {ev.get('decision_ms_p50', float('nan')):.2f} ms"
            )
            return 0
        if args.resume and args.preset is not None and args.out is None:
            raise CliError("--resume needs --out RUN (the run folder to continue)")
        if args.resume:
            if args.out is None:
                raise CliError("--resume needs --out RUN (the run folder to continue)")
            ckpt = args.out / "checkpoint.pt"
            cfg_path = args.out / "config.json"
            if not ckpt.exists() or not cfg_path.exists():
                raise CliError(f"--resume: {ckpt} or {cfg_path} does not exist")
            stored = json.loads(cfg_path.read_text())["config"]
            cfg, explicit = resolve_config(args, base=stored)
            changed = sorted(
                k for k in explicit if k not in RESUMABLE_OVERRIDES and stored.get(k) != explicit[k]
            )
            if changed:
                raise CliError(f"--resume cannot change {', '.join(changed)} (trajectory fields)")
        else:
            cfg, _ = resolve_config(args)
        preset = args.preset or "custom"
        out: Path = args.out or Path("runs") / f"{preset}-{cfg.algo}-s{cfg.seed}"
        try:
            check_out_dir("--out", out)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    except CliError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2

    logging.basicConfig(
        level=getattr(logging, args.log_level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not args.resume and (out / "checkpoint.pt").exists():
        print(
            f"{parser.prog}: error: {out} already holds a run; use --resume or another --out",
            file=sys.stderr,
        )
        return 2
    from policies.sac.trainer import Trainer

    # Everything that can refuse its input (the warm-start or resume checkpoint: missing,
    # foreign, non-finite weights) runs before config.json is written, so a refused run leaves
    # no config behind (and a refused resume keeps the old one).
    created = not out.exists()
    provider = make_provider(args.env, cfg)
    try:
        trainer = Trainer(cfg, provider, out)
        if args.resume:
            trainer.load_checkpoint(out / "checkpoint.pt")
    except (ValueError, FileNotFoundError) as exc:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        print(f"{parser.prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    command = " ".join(
        ["python -m hybridorbit.train", *(argv if argv is not None else sys.argv[1:])]
    )
    meta = {
        "config": dataclasses.asdict(cfg),
        "preset": args.preset,
        "env": args.env,
        "command": command,
        "git_commit": git_commit(),
        "layout": _layout_record(provider.layout),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if args.resume:
        old = json.loads((out / "config.json").read_text())
        meta["resumed_from"] = {k: old.get(k) for k in ("command", "git_commit", "started_utc")}
        meta["resume_history"] = [*old.get("resume_history", []), meta["resumed_from"]]
        meta.pop("resumed_from")
        meta["command"], meta["first_command"] = command, old.get("first_command", old["command"])
    # allow_nan=False: the config was validated finite; a NaN here is a bug to see at once.
    (out / "config.json").write_text(json.dumps(meta, indent=2, allow_nan=False))
    if args.resume:
        logger.info("resumed %s at step %d, stage %d", out, trainer.steps, trainer.curriculum.stage)
    summary = trainer.train()
    logger.info(
        "done: %d steps, %d updates, %d episodes, stage %d, %.0f s (%s); %.1f steps/s, %.1f upd/s",
        summary.steps,
        summary.updates,
        summary.episodes,
        summary.stage,
        summary.wall_s,
        summary.stopped,
        summary.steps_per_s,
        summary.updates_per_s,
    )
    print(
        f"trained {summary.steps} steps / {summary.updates} updates in {summary.wall_s:.0f} s, "
        f"stage {summary.stage}; run folder {out}"
    )
    if cfg.test_eval and args.env == "mission":
        result = evaluate_test_set(trainer, out / "eval_test.json")
        print(
            f"test set: success {result['success_rate']:.2f}, dv {result['dv_mean_mps']:.1f} +- "
            f"{result['dv_std_mps']:.1f} m/s, actor {result['decision_ms_p50']:.2f} ms/step"
        )
    if cfg.figure:
        from hybridorbit.figures_training import plot_training_curves

        try:
            fit = plot_training_curves(out / "episodes.csv", out / "fig_training.png")
        except (ValueError, RuntimeError) as exc:
            logger.warning("figure 4.1 not written: %s", exc)
            fit = None
        if fit is not None:
            (out / "fit_dv.json").write_text(json.dumps(dataclasses.asdict(fit), indent=2))
            print(
                f"dV fit: dV0 {fit.dv0_mps:.1f} m/s, k {fit.k_per_episode:.4g}/episode, "
                f"dV_inf {fit.dv_inf_mps:.1f} m/s, drop {100 * fit.drop_fraction:.0f}%"
                + ("" if fit.plateau_seen else " (extrapolated: no plateau yet)")
            )
    return 0


def _layout_record(layout: Any) -> dict[str, Any]:
    from policies.sac.networks import layout_record

    return layout_record(layout)


def evaluate_scenario_set(agent: Any, provider: Any, scenario: str = "test") -> dict[str, Any]:
    """The agent's deterministic policy on a scenario set, through the env (no estimator, no
    filter unless the provider has one), plus the actor's decision time per step.

    :return: success rate, mean/std total Delta-v (all and successful missions), per-mission
        records, and the decision time (encode + actor, batch 1) p50/p95 in ms.
    """
    import torch

    from hybridorbit.mission import (
        NavigationEstimate,
        compile_missions,
        encode_observation,
        get_scenario_set,
    )
    from policies.sac.trainer import run_episodes, summarise

    # The env's members take the set's missions in order, so record k is mission k.
    missions = get_scenario_set(scenario)
    env = provider.make_env(scenario, 0, train=False)
    try:
        records = run_episodes(env, provider, lambda o: agent.act(o, deterministic=True), None)
    finally:
        env.close()
    result: dict[str, Any] = {"scenario": scenario, **summarise(records)}
    result["missions"] = [
        {
            "mission": missions[k].name if k < len(missions) else str(k),
            "success": r.success,
            "reason": r.reason,
            "dv_mps": round(r.dv_mps, 3),
            "return": round(r.episode_return, 3),
            "steps": r.length,
        }
        for k, r in enumerate(records)
    ]
    # Decision time: what the closed loop pays per decision (encode the estimate + actor).
    if missions:
        mission = missions[0]
        table = compile_missions([mission], int(provider.layout.n_debris_max))
        est = NavigationEstimate(t_s=0.0, state=np.asarray(mission.initial_state, float),
                                 covariance=np.eye(6))  # fmt: skip
        prev = np.zeros(3)
        times = np.zeros((300, 2))
        with torch.inference_mode():
            for k in range(times.shape[0]):
                t0 = time.perf_counter()
                obs = encode_observation(est, mission, prev, layout=provider.layout, table=table)
                t1 = time.perf_counter()
                prev = agent.act(obs, deterministic=True)
                times[k] = (t1 - t0, time.perf_counter() - t1)
        ms = 1e3 * times[50:]
        total = ms.sum(axis=1)
        result["decision_ms_p50"] = float(np.percentile(total, 50))
        result["decision_ms_p95"] = float(np.percentile(total, 95))
        result["encode_ms_p50"] = float(np.percentile(ms[:, 0], 50))
        result["actor_ms_p50"] = float(np.percentile(ms[:, 1], 50))
        result["torch_threads"] = torch.get_num_threads()
    return result


def validate_checkpoint(path: Path, cfg: Any) -> dict[str, Any]:
    """Deterministic policy of ``path`` on stage ``cfg.start_stage``'s fixed validation missions
    (``cfg.eval_episodes`` of them from ``cfg.eval_seed``): the model-selection measure, kept
    apart from the test set. The transfer tolerances are those of ``cfg.tolerance_scales`` for
    that stage (true ones by default), as in training."""
    from policies.sac.curriculum import CurriculumConfig
    from policies.sac.trainer import agent_class, apply_tolerance_scale, run_episodes, summarise
    from policies.torch_utils import configure_torch, safe_load

    configure_torch(1)
    algo = str(safe_load(path).get("algo", ""))
    provider = MissionProvider(filter_on=False, seed=0, dt_s=float(cfg.dt_s))
    agent, _ = agent_class(algo).load(path, layout=provider.layout)
    seeds = CurriculumConfig(
        eval_episodes=cfg.eval_episodes, eval_seed=cfg.eval_seed
    ).validation_seeds(cfg.start_stage)
    env = provider.make_validation_env(cfg.start_stage, seeds)
    scale = cfg.tolerance_scale(cfg.start_stage)
    apply_tolerance_scale(env, scale)
    try:
        records = run_episodes(env, provider, lambda o: agent.act(o, deterministic=True), seeds)
    finally:
        env.close()
    return {
        "checkpoint": str(path),
        "stage": cfg.start_stage,
        "tolerance_scale": scale,
        **summarise(records),
    }


def export_policy(src: Path, dst: Path, argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Ship a trained checkpoint: evaluate it on the "test" set through the env, drop the
    optimiser moments and replay (a small file), write ``dst`` atomically and its JSON card.

    The card holds the training command and commit (from the run's config.json), the step and
    update counters, wall time, the curriculum stage reached, the observation layout, the env
    decision period and the evaluation.
    """
    import hashlib

    from policies.sac.networks import layout_record
    from policies.sac.trainer import agent_class
    from policies.torch_utils import configure_torch, safe_load

    configure_torch(1)  # as in training and in the loop: 1 thread is fastest at batch 1
    raw = safe_load(src)
    algo = str(raw.get("algo", ""))
    trainer_state = raw.get("extra", {}).get("trainer", {})
    tcfg = trainer_state.get("train_config", {})
    provider = MissionProvider(filter_on=False, seed=0, dt_s=float(tcfg.get("dt_s", 0.0)))
    agent, _ = agent_class(algo).load(src, layout=provider.layout)
    del raw
    evaluation = evaluate_scenario_set(agent, provider, "test")
    for name in ("actor_opt", "critic_opt", "alpha_opt"):
        opt = getattr(agent, name, None)
        if opt is not None:
            opt.state.clear()  # Adam moments: not needed to act, half the file size
    run_dir = src.parent
    meta = (
        json.loads((run_dir / "config.json").read_text())
        if (run_dir / "config.json").exists()
        else {}
    )
    cur = trainer_state.get("curriculum", {})
    card: dict[str, Any] = {
        "policy": algo,
        "file": dst.name,
        "trained_from": str(src),
        "train_command": meta.get("first_command", meta.get("command", "")),
        "resume_commands": [h.get("command") for h in meta.get("resume_history", [])],
        "last_command": meta.get("command", ""),
        "git_commit": meta.get("git_commit", ""),
        "export_command": " ".join(["python -m hybridorbit.train", *(argv or [])]),
        "export_git_commit": git_commit(),
        "exported_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "steps": int(trainer_state.get("steps", 0)),
        "updates": int(trainer_state.get("updates", 0)),
        "episodes": int(trainer_state.get("episodes", 0)),
        "wall_s": float(trainer_state.get("wall_s", 0.0)),
        "stage_reached": int(cur.get("stage", 0)),
        "curriculum_history": cur.get("history", []),
        "last_validation": trainer_state.get("last_validation", {}),
        "obs_layout": layout_record(provider.layout),
        "env": {"dt_s": provider.env_config.dt_s, "n_substeps": provider.env_config.n_substeps},
        "train_config": tcfg,
        "evaluation": {
            "test_env": {k: v for k, v in evaluation.items()},
            "note": "through the env (truth observations, no UKF, no safety filter); the "
            "closed-loop evaluation (UKF + CBF filter) is added by hybridorbit.run",
        },
    }
    agent.save(dst, extra={"card": {k: card[k] for k in ("steps", "updates", "stage_reached")}})
    data = dst.read_bytes()
    card["size_bytes"] = len(data)
    card["sha256"] = hashlib.sha256(data).hexdigest()
    dst.chmod(0o644)  # the atomic temp file is created 0600
    tmp = dst.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(card, indent=2))
    os.replace(tmp, dst.with_suffix(".json"))
    return card


def evaluate_test_set(trainer: Any, path: Path, scenario: str = "test") -> dict[str, Any]:
    """``evaluate_scenario_set`` of the trainer's agent, written as JSON to ``path``."""
    result = evaluate_scenario_set(trainer.agent, trainer.provider, scenario)
    path.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    raise SystemExit(main())
