"""Train the hybrid's planner (`hybridorbit.policies.hybrid`): SAC on semi-MDP decisions in the
closed loop.

    python -m hybridorbit.training.hybrid --seed 0 --out runs/hybrid-s0 [--episodes N] [--resume]
    (also: python -m hybridorbit.train --preset hybrid ...)

Why the closed loop and not the vector env: the planner's action changes the classic plan
(Lambert transfer, Pc-triggered avoidance, keeping references), whose planners run once per
event per member in Python; a planner decision spans 30 steps of 30 s, so an episode has ~10-30
decisions and ~2 s of closed loop. Training on exactly what is evaluated (truth simulator,
sensors, the shared UKF navigator, the shared CBF safety filter built by
`hybridorbit.closedloop.parts.build_parts`) removes every train/test gap of filter or estimator
configuration; the cost is one process stepping one episode at a time.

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
atomically every ``checkpoint_every`` episodes: ``--resume`` continues bit for bit.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from hybridorbit.cli.common import OneLineParser, fail
from hybridorbit.io import atomic_write_json
from hybridorbit.training.hybrid import (
    FLAG_FIELDS,
    HybridTrainConfig,
    PlannerTrainer,
    export_planner,
)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="python -m hybridorbit.training.hybrid", description=__doc__.split("\n")[0]
    )
    p.add_argument(
        "--out", type=Path, default=None, help="run folder (default runs/hybrid-s<seed>)"
    )
    p.add_argument("--seed", type=int, default=HybridTrainConfig.seed)
    p.add_argument("--episodes", type=int, default=HybridTrainConfig.episodes)
    p.add_argument("--max-wall-s", type=float, default=HybridTrainConfig.max_wall_s)
    p.add_argument("--validate-every", type=int, default=HybridTrainConfig.validate_every)
    p.add_argument("--tracker", default=HybridTrainConfig.tracker, help="smc or lqr")
    p.add_argument(
        "--n-validation",
        type=int,
        default=HybridTrainConfig.n_validation,
        help="validation missions, even, [2, 12]",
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


def _run_folder_problem(out: Path, resume: bool) -> str | None:
    """Why ``out`` cannot take this run (the one-line error), or None once it exists for it."""
    if out.exists() and not out.is_dir():
        return f"--out: {out} exists and is not a folder"
    last = out / "last.pt"
    if resume and not last.is_file():
        return f"--resume: {last} does not exist"
    if not resume and last.exists():
        return f"--out: {out} already holds a run (last.pt); pass --resume or another --out"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"--out: cannot create {out}: {exc.strerror}"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.export is not None:
        return _export(args)
    try:
        cfg = HybridTrainConfig(**{name: getattr(args, name) for name in FLAG_FIELDS})
    except ValueError as exc:
        # HybridTrainConfig.max_wall_s -> --max-wall-s: name the flag, not the field.
        return fail(
            re.sub(r"HybridTrainConfig\.(\w+)", lambda m: "--" + m[1].replace("_", "-"), str(exc))
        )
    out = args.out or Path("runs") / f"hybrid-s{cfg.seed}"
    problem = _run_folder_problem(out, args.resume)
    if problem is not None:
        return fail(problem)
    from hybridorbit.policies.learned.sac.csv_log import CsvLog

    trainer = PlannerTrainer(cfg, out)
    if args.resume:
        trainer.resume(out / "last.pt")
        # Rows logged after the checkpoint go: training rows of episodes >= the checkpoint's,
        # validations after it (the checkpoint is written after its episode's validation).
        CsvLog.truncate_after(out / "episodes.csv", trainer.episode - 1, column="episode")
        CsvLog.truncate_after(out / "validation.csv", trainer.episode, column="episode")
    atomic_write_json(out / "config.json", {"train": dataclasses.asdict(cfg), "argv": sys.argv})
    trainer.run(progress=not args.no_progress)
    print(
        f"{trainer.episode} episodes, {trainer.updates} updates, {trainer.wall_s:.0f} s; "
        f"best validation success {trainer.best[0]:.3f}, dv {-trainer.best[1]:.1f} m/s -> {out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
