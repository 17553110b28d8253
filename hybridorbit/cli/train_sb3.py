"""``python -m hybridorbit.train_sb3``: the Stable-Baselines3 SAC baseline on our env (issue 14).

Examples::

    python -m hybridorbit.train_sb3 --seed 0 --out runs/sb3-s0                 # 740k env steps
    python -m hybridorbit.train_sb3 --seed 0 --out runs/sb3-s0 --max-steps-per-stage 100000
    python -m hybridorbit.train_sb3 --seed 0 --out runs/sb3-s0 --resume        # continue
    python -m hybridorbit.train_sb3 --export runs/sb3-s0/best.pt \\
        --ship-as hybridorbit/policies/checkpoints/sb3_sac.pt \\
        --reference hybridorbit/policies/checkpoints/sac_paper.json                       # ship +
        card

What it is: SB3's ``SAC("MlpPolicy", ...)``, i.e. what a user would take off the shelf, trained
on the env our SAC trains on (``hybridorbit.training.envs.MissionProvider`` with the paper preset's
filter, domain randomisation and reward), through the same curriculum (the same 16 fixed
validation missions every ``eval_every_steps``, the same success flag, promotion threshold,
min/max steps per stage and transfer-tolerance scales, via
``hybridorbit.training.curriculum.Curriculum``) and the same data budget. Every setting
that must match
ours is read from ``hybridorbit.training.presets.PRESETS["paper"]`` (through ``TrainConfig``), not
copied, so the two runs cannot drift apart silently.

Departures from SB3's SAC defaults (everything else is SB3's: lr 3e-4 for actor, critic and
entropy coefficient, batch 256, tau 0.005, ent_coef "auto" starting at 1.0, target entropy
-dim(A) = -3, net_arch [256, 256] ReLU, target update every gradient step, no gSDE):

- ``n_envs`` 16 sub-envs (ours: 16), one batched ``OrbitControlVectorEnv`` behind SB3's
  ``VecEnv`` API (``hybridorbit.training.sb3_parts.OrbitSB3VecEnv``).
- ``train_freq`` 1 vector step, ``gradient_steps`` = utd_ratio x n_envs = 4 (SB3: 1 per step of
  1 env): 0.25 updates per transition, as ours.
- ``learning_starts`` 10 000 transitions (SB3: 100), ``buffer_size`` 400 000 (SB3: 1e6),
  ``gamma`` 0.995 (SB3: 0.99; a property of the 30 s decision period, not of the learner).
- Action deadband 0.25 as ours: the env adapter maps the actor's raw action through
  ``hybridorbit.policies.learned.sac.agent.deadband`` before the env, and the replay stores
  ``inverse_deadband(applied command)`` (the safety filter's output, as our trainer stores it;
  ``FilteredActionSAC._store_transition`` is the only change to SB3's algorithm code path).
- Curriculum promotion resets every sub-env into the new stage (our trainer rebuilds its env);
  in-flight episodes are cut without a stored terminal, as ours. ``--max-steps-per-stage``
  takes our run's forced-promotion length when it overrides the preset's (the v6 runs: 100k).
- ``device`` "cpu" (SB3: "auto", the same on this CPU-only install); torch runs 1 intra-op
  thread with denormals flushed, as our trainer.

Not carried over from our trainer: its exact-resume sync points (a resume here restarts the
sub-envs from a fresh seeded reset at the checkpoint; SB3's model, optimisers and replay are
restored) and its SIGTERM handler (a killed run resumes from its last checkpoint).

The run folder: config.json, checkpoint.zip + replay.pkl + state.json (every
``--checkpoint-every`` steps, each written to a temp file then ``os.replace``d; state.json last,
so a resume finds a consistent trio), best.pt (SB3's actor in the plain-torch inference format
of ``hybridorbit.policies.learned.sb3_sac``, by (stage, success, -dv) as ours), final.pt,
episodes.csv, train.csv
(steps/s, updates/s, wall time), eval.csv, sb3/progress.csv (SB3's own losses) and summary.json.
SB3 is needed only to train: ``pip install -e '.[sb3]'``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from hybridorbit.checks import check_range
from hybridorbit.cli.common import OneLineParser, fail
from hybridorbit.training.run_folder import RunFolder, check_resume_compatible
from hybridorbit.training.sb3 import (
    CHECKPOINT_RANGE,
    MAX_PER_STAGE_RANGE,
    RESUME_FILES,
    SB3_DEFAULT_NET_ARCH,
    SEED_RANGE,
    TINY_NET_ARCH,
    TOTAL_STEPS_RANGE,
    RunSettings,
    export,
    paper_config,
    preset_total_steps,
    read_json,
    reference_counters,
)

PROG = "python -m hybridorbit.train_sb3"


INSTALL_HINT = "stable-baselines3 is needed to train the SB3 baseline: pip install -e '.[sb3]'"


def run_settings(args: argparse.Namespace) -> RunSettings:
    """The settings of ``args.out``: from the command line, or from the run folder on resume
    (where ``--total-steps`` / ``--max-steps-per-stage`` may extend the stored ones)."""
    from hybridorbit.training.sac.run_config import TrainConfig

    if args.resume:
        meta = read_json(args.out / "config.json")
        state = read_json(args.out / "state.json")
        # train_config: nested, or flat in run folders written before TrainConfig's sections.
        stored = TrainConfig.from_mapping(meta["train_config"])
        max_per_stage = args.max_steps_per_stage or stored.curriculum.max_steps_per_stage
        obs_version = stored.obs_version
        total = args.total_steps or meta["total_steps"]
        tiny = bool(meta["tiny"])
        cfg = paper_config(meta["seed"], total, tiny, max_per_stage)
        net_arch = tuple(meta["net_arch"])
    else:
        state = {}
        total = args.total_steps or preset_total_steps()
        tiny = bool(args.test_tiny)
        cfg = paper_config(args.seed, total, tiny, args.max_steps_per_stage)
        net_arch = TINY_NET_ARCH if tiny else SB3_DEFAULT_NET_ARCH
        obs_version = args.obs_version or cfg.obs_version
    run = {
        "progress": not args.no_progress,
        "checkpoint_every_steps": args.checkpoint_every,
        "obs_version": obs_version,
    }
    cfg = TrainConfig.from_mapping(run, cfg)
    return RunSettings(cfg, net_arch, tiny, state)


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog=PROG, description="Train / ship the Stable-Baselines3 SAC baseline.")
    p.add_argument("--seed", type=int, default=0, help=f"master seed, {list(SEED_RANGE)}")
    p.add_argument("--out", type=Path, default=None, help="run folder")
    p.add_argument(
        "--total-steps",
        type=int,
        default=None,
        help="env transitions to collect (default: the paper preset's total_steps, 740000; our "
        "runs stop on their wall-time limit first, so pass the steps the compared run reached)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=50_000,
        help=f"transitions between checkpoints, {list(CHECKPOINT_RANGE)}",
    )
    p.add_argument(
        "--max-steps-per-stage",
        type=int,
        default=None,
        help="force promotion after this many transitions in a stage (default: the paper "
        "preset's; pass our run's value, e.g. 100000 for the v6 runs)",
    )
    p.add_argument(
        "--obs-version",
        default=None,
        help="observation layout to train on, obs-v1, obs-v2 or obs-v3 (default: the paper "
        "preset's, obs-v3, as the shipped SB3 actor); a resume refuses another than its own",
    )
    p.add_argument("--resume", action="store_true", help="continue OUT from its checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    p.add_argument(
        "--export",
        type=Path,
        default=None,
        metavar="PT",
        help="instead of training: evaluate a run's best.pt/final.pt and ship it",
    )
    p.add_argument(
        "--ship-as",
        type=Path,
        default=None,
        metavar="PT",
        help="with --export: the shipped file (card: same name .json)",
    )
    p.add_argument(
        "--reference",
        type=Path,
        default=None,
        metavar="RUN",
        help="with --export: our trainer's run folder or shipped card (.json), for the "
        "wall-time ratio",
    )
    p.add_argument("--test-tiny", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def check_args(args: argparse.Namespace) -> None:
    """Every refusal before anything is written (ValueError, one line)."""
    if args.export is not None:
        _check_export_args(args)
        return
    check_range("--seed", args.seed, *SEED_RANGE)
    from hybridorbit.mission.observation import check_obs_version

    if args.obs_version is not None:
        check_obs_version("--obs-version", args.obs_version)
    for flag, value, bounds in (
        ("--total-steps", args.total_steps, TOTAL_STEPS_RANGE),
        ("--checkpoint-every", args.checkpoint_every, CHECKPOINT_RANGE),
        ("--max-steps-per-stage", args.max_steps_per_stage, MAX_PER_STAGE_RANGE),
    ):
        if value is not None:
            check_range(flag, value, *bounds)
    if args.out is None:
        raise ValueError("--out: a run folder is required")
    RunFolder(args.out, marker="state.json").check(args.resume, needs=RESUME_FILES)
    if args.resume:
        _check_resume(args)


def _check_export_args(args: argparse.Namespace) -> None:
    if args.ship_as is None:
        raise ValueError("--export needs --ship-as PT")
    if not args.export.is_file():
        raise ValueError(f"--export: {args.export} is not a file")
    if args.reference is not None:
        reference_counters(args.reference)


def _check_resume(args: argparse.Namespace) -> None:
    """A resume's ``--total-steps`` must go beyond the steps done, and an explicit
    ``--obs-version`` must be the run's own (the framework's compatibility check)."""
    done = read_json(args.out / "state.json")["steps"]
    if args.total_steps is not None and args.total_steps <= done:
        raise ValueError(f"--total-steps: got {args.total_steps}, allowed > {done} (done)")
    if args.obs_version is not None:
        from hybridorbit.training.sac.run_config import TrainConfig

        stored = TrainConfig.from_mapping(read_json(args.out / "config.json")["train_config"])
        flag = "--obs-version"  # the refusal names the flag
        check_resume_compatible({flag: stored.obs_version}, {flag: args.obs_version}, ())


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: 0 ok, 2 bad command line (nothing written), 1 SB3 missing."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = " ".join([PROG, *argv])
    args = build_parser().parse_args(argv)  # a bad flag: one line, SystemExit(2)
    try:
        check_args(args)
    except ValueError as exc:
        return fail(str(exc))
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if args.export is not None:
        return _export_and_report(args, command)
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        print(f"{PROG}: error: {INSTALL_HINT}", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    from hybridorbit.training.sb3_parts import train

    summary = train(run_settings(args), args.out, args.resume, command)
    print(
        f"trained {summary['steps']} steps / {summary['updates']} updates in "
        f"{summary['wall_s']:.0f} s ({summary['steps_per_s']:.1f} steps/s, "
        f"{summary['updates_per_s']:.1f} upd/s), stage {summary['stage']}; run folder {args.out}"
    )
    return 0


def _export_and_report(args: argparse.Namespace, command: str) -> int:
    try:
        card = export(args.export, args.ship_as, args.reference, command)
    except ValueError as exc:
        return fail(f"--export {args.export}: {exc}")
    ev = card["evaluation"]["test_env"]
    print(
        f"shipped {card['file']} ({card['size_bytes'] / 1e6:.2f} MB) from {card['trained_from']}"
        f": {card['steps']} steps, {card['updates']} updates, {card['wall_s']:.0f} s; test "
        f"success {ev['success_rate']:.2f}, dv {ev['dv_mean_mps']:.1f} m/s"
    )
    ref = card.get("reference")
    if ref:
        print(
            f"training wall time per env step, SB3 / ours ({ref['run']}): "
            f"{ref['sb3_over_ours_wall_per_step']:.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
