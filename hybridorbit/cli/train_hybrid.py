"""Train the hybrid's planner (`hybridorbit.policies.hybrid`): SAC on semi-MDP decisions in the
closed loop.

    python -m hybridorbit.train --preset hybrid --seed 0 --out runs/hybrid-s0 [--episodes N]
        [--resume]

Why the closed loop and not the vector env: the planner's action changes the classic plan
(Lambert transfer, Pc-triggered avoidance, keeping references), whose planners run once per
event per member in Python; a planner decision spans 30 steps of 30 s, so an episode has ~10-30
decisions and ~2 s of closed loop. Training on exactly what is evaluated (truth simulator,
sensors, the shared UKF navigator, the shared CBF safety filter built by
`hybridorbit.closedloop.parts.build_parts`) removes every train/test gap of filter or estimator
configuration. ``--rollouts N`` flies N training episodes in lockstep per collection step (one
batched truth simulator and navigator, `closedloop.loop.run_episodes`), then runs the SAC
updates their transitions are owed; the default 1 flies one episode at a time.

Per episode: draw a training mission (`sample_training_mission`, stage 3 with probability
``p_stage3``, else stage 2: the test and generalisation sets are never drawn), draw the
domain randomisation (`hybridorbit.mission.randomisation`: density, J2 and Cd scales, thrust
magnitude and pointing error, sensor-noise scale, debris count), fly it with the
stochastic planner, turn its decisions into semi-MDP transitions
(`hybridorbit.policies.hybrid.semi_mdp_transitions`), then run ``updates_per_transition`` SAC
updates per
new transition. The curriculum widens the
randomisation linearly from nominal to its full ranges over ``dr_ramp_episodes``.

Every ``validate_every`` episodes the deterministic planner flies a fixed validation set (12
stage-3 missions, half of them at density x1.5 / J2 x1.2 / noise x4); the best by (strict
success, -Delta-v) is kept as ``best.pt``; episode 0 validates the zero-action planner (the
traditional plan tracked by SMC) as the baseline the learning must beat. Every episode's seeds
derive from (seed, episode), and ``last.pt`` (agent, optimiser, replay, counters) is written
atomically every ``checkpoint_every`` episodes: ``--resume`` continues bit for bit, with the
run's own settings (config.json); of the flags it takes only ``--episodes``, ``--max-wall-s``,
``--validate-every`` and ``--n-validation`` that differ from them, and refuses another
``--seed``, ``--tracker`` or ``--obs-version``, naming the flag. ``--obs-version obs-v4`` (the
default) gives the planner the estimate's uncertainty and the avoidance planner's assessment,
and a decision before every avoidance plan (`hybridorbit.policies.hybrid`).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hybridorbit.cli.common import OneLineParser, fail
from hybridorbit.training.hybrid import (
    FLAG_FIELDS,
    RESUMABLE_FIELDS,
    HybridTrainConfig,
    PlannerTrainer,
    export_planner,
)
from hybridorbit.training.run_folder import RunFolder, check_resume_compatible

PROG = "python -m hybridorbit.train --preset hybrid"


def build_parser() -> argparse.ArgumentParser:
    # The config's flags default to None: unset, they take HybridTrainConfig's default in a
    # new run and the run's own value on --resume.
    p = OneLineParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument(
        "--out", type=Path, default=None, help="run folder (default runs/hybrid-s<seed>)"
    )
    d = HybridTrainConfig
    p.add_argument("--seed", type=int, help=f"default {d.seed}")
    p.add_argument("--episodes", type=int, help=f"default {d.episodes}")
    p.add_argument("--max-wall-s", type=float, help=f"default {d.max_wall_s}")
    p.add_argument("--validate-every", type=int, help=f"default {d.validate_every}")
    p.add_argument("--tracker", help=f"smc or lqr, default {d.tracker}")
    p.add_argument(
        "--n-validation",
        type=int,
        help=f"validation missions, even, [2, 12], default {d.n_validation}",
    )
    p.add_argument(
        "--rollouts",
        type=int,
        help=f"training episodes flown in lockstep per collection step, [1, 256], default "
        f"{d.rollouts}",
    )
    p.add_argument(
        "--obs-version",
        help=f"the planner's observation layout, obs-v4 or obs-v1 (the shipped hybrid-v2's), "
        f"default {d.obs_version}",
    )
    p.add_argument("--resume", action="store_true", help="continue from <out>/last.pt")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--export", type=Path, default=None, help="ship this checkpoint (best.pt)")
    p.add_argument("--ship-as", type=Path, default=None, help="with --export: destination .pt")
    return p


def _export(args: argparse.Namespace) -> int:
    """--export: ship a checkpoint as the hybrid policy file with its card."""
    if args.ship_as is None or args.ship_as.suffix != ".pt":
        return fail("--ship-as: needed with --export, a path ending in .pt")
    if not args.export.is_file():
        return fail(f"--export: {args.export} does not exist")
    try:
        card = export_planner(args.export, args.ship_as, " ".join(sys.argv))
    except ValueError as exc:
        return fail(f"--export {args.export}: {exc}")
    print(
        f"shipped {args.ship_as} ({card['size_bytes'] / 1e6:.2f} MB, sha256 {card['sha256'][:12]})"
    )
    return 0


def _config(args: argparse.Namespace, folder: RunFolder) -> HybridTrainConfig:
    """The run's config: the flags given over the defaults, or on --resume over the run's own
    (a flag outside ``RESUMABLE_FIELDS`` may only repeat it). ValueError naming the flag."""
    given = {name: getattr(args, name) for name in FLAG_FIELDS if getattr(args, name) is not None}
    stored: dict[str, Any] = {}
    if args.resume:
        stored = folder.read_json("config.json").get("train", {})
        # Runs from before the layout was a setting trained on obs-v1.
        stored.setdefault("obs_version", "obs-v1")
        check_resume_compatible(stored, given, RESUMABLE_FIELDS)
    try:
        return HybridTrainConfig(**{**stored, **given})
    except TypeError as exc:  # a config.json from another version of the config
        raise ValueError(f"--resume: {folder.path / 'config.json'}: {exc}") from None


def _flag_names(message: str) -> str:
    """HybridTrainConfig.max_wall_s, or a bare max_wall_s in a resume refusal -> --max-wall-s:
    name the flag, not the field."""
    message = re.sub(r"HybridTrainConfig\.(\w+)", r"\1", message)
    return re.sub(
        r"\b(" + "|".join(FLAG_FIELDS) + r")\b", lambda m: "--" + m[1].replace("_", "-"), message
    )


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if args.export is not None:
        return _export(args)
    seed = HybridTrainConfig.seed if args.seed is None else args.seed
    folder = RunFolder(args.out or Path("runs") / f"hybrid-s{seed}", marker="last.pt")
    try:
        folder.check(args.resume)
    except ValueError as exc:
        return fail(str(exc))
    try:
        cfg = _config(args, folder)
    except ValueError as exc:
        return fail(_flag_names(str(exc)))
    try:
        folder.claim()
    except OSError as exc:
        return fail(f"--out: cannot create {folder.path}: {exc.strerror}")
    trainer = PlannerTrainer(cfg, folder.path)
    if args.resume:
        trainer.resume(folder.path / "last.pt")
        # Rows logged after the checkpoint go: training rows of episodes >= the checkpoint's,
        # validations after it (the checkpoint is written after its episode's validation).
        folder.truncate_logs(trainer.episode - 1, ["episodes.csv"], column="episode")
        folder.truncate_logs(trainer.episode, ["validation.csv"], column="episode")
    meta = {"train": dataclasses.asdict(cfg), "argv": sys.argv}
    folder.write_record(meta, " ".join([PROG, *argv]), args.resume)
    trainer.run(progress=not args.no_progress)
    best = trainer.best.validation
    print(
        f"{trainer.episode} episodes, {trainer.updates} updates, {trainer.wall_s:.0f} s; "
        f"best validation success {best.get('success', float('nan')):.3f}, "
        f"dv {best.get('dv_mean_m_s', float('nan')):.1f} m/s -> {folder.path}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
