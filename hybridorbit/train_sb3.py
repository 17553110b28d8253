"""``python -m hybridorbit.train_sb3``: the Stable-Baselines3 SAC baseline on our env (issue 14).

Examples::

    python -m hybridorbit.train_sb3 --seed 0 --out runs/sb3-s0                 # 740k env steps
    python -m hybridorbit.train_sb3 --seed 0 --out runs/sb3-s0 --max-steps-per-stage 100000
    python -m hybridorbit.train_sb3 --seed 0 --out runs/sb3-s0 --resume        # continue
    python -m hybridorbit.train_sb3 --export runs/sb3-s0/best.pt \\
        --ship-as policies/checkpoints/sb3_sac.pt \\
        --reference policies/checkpoints/sac_paper.json                       # ship + card

What it is: SB3's ``SAC("MlpPolicy", ...)``, i.e. what a user would take off the shelf, trained
on the env our SAC trains on (``hybridorbit.train_envs.MissionProvider`` with the paper preset's
filter, domain randomisation and reward), through the same curriculum (the same 16 fixed
validation missions every ``eval_every_steps``, the same success flag, promotion threshold,
min/max steps per stage and transfer-tolerance scales, via
``policies.sac.curriculum.Curriculum``) and the same data budget. Every setting that must match
ours is read from ``hybridorbit.train.PRESETS["paper"]`` (through ``TrainConfig``), not
copied, so the two runs cannot drift apart silently.

Departures from SB3's SAC defaults (everything else is SB3's: lr 3e-4 for actor, critic and
entropy coefficient, batch 256, tau 0.005, ent_coef "auto" starting at 1.0, target entropy
-dim(A) = -3, net_arch [256, 256] ReLU, target update every gradient step, no gSDE):

- ``n_envs`` 16 sub-envs (ours: 16), one batched ``OrbitControlVectorEnv`` behind SB3's
  ``VecEnv`` API (``hybridorbit.sb3_parts.OrbitSB3VecEnv``).
- ``train_freq`` 1 vector step, ``gradient_steps`` = utd_ratio x n_envs = 4 (SB3: 1 per step of
  1 env): 0.25 updates per transition, as ours.
- ``learning_starts`` 10 000 transitions (SB3: 100), ``buffer_size`` 400 000 (SB3: 1e6),
  ``gamma`` 0.995 (SB3: 0.99; a property of the 30 s decision period, not of the learner).
- Action deadband 0.25 as ours: the env adapter maps the actor's raw action through
  ``policies.sac.agent.deadband`` before the env, and the replay stores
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
of ``policies.sb3_sac``, by (stage, success, -dv) as ours), final.pt, episodes.csv, train.csv
(steps/s, updates/s, wall time), eval.csv, sb3/progress.csv (SB3's own losses) and summary.json.
SB3 is needed only to train: ``pip install -e '.[sb3]'``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hybridorbit.cli_common import OneLineParser, check_out_dir, check_range, fail
from hybridorbit.io import atomic_write_json

PROG = "python -m hybridorbit.train_sb3"
INSTALL_HINT = "stable-baselines3 is needed to train the SB3 baseline: pip install -e '.[sb3]'"
SEED_RANGE = (0, 2**31 - 1)
"""SB3 seeds numpy's legacy generator (< 2**32) with seed + sub-env index."""
TOTAL_STEPS_RANGE = (1, 100_000_000)
CHECKPOINT_RANGE = (1_000, 10_000_000)
MAX_PER_STAGE_RANGE = (30_000, 100_000_000)
"""Forced promotion: at least the paper preset's min_steps_per_stage."""
SB3_DEFAULT_NET_ARCH = (256, 256)
"""SB3's SAC ``MlpPolicy`` default (kept; ``--test-tiny`` shrinks it for the unit tests)."""
STATE_FORMAT = "hybridorbit-sb3-trainer-v1"
SEGMENT_SEED_TAG = 2
"""``derived_seed`` tag of the env reset after a promotion."""
RESUME_SEED_TAG = 3
"""``derived_seed`` tag of the env reset of a resume."""
RESUME_FILES = ("checkpoint.zip", "replay.pkl", "state.json", "config.json")
"""What ``--resume`` needs in the run folder."""

# The unit tests' run: every part (validation, promotion, checkpoints, resume) in seconds.
TINY: dict[str, Any] = {
    "n_envs": 4,
    "learning_starts": 200,
    "replay_capacity": 5_000,
    "min_steps_per_stage": 200,
    "max_steps_per_stage": 400,
    "eval_every_steps": 400,
    "eval_episodes": 2,
    "log_every_steps": 200,
}
TINY_NET_ARCH = (32, 32)
TINY_POOL_SIZE = 8


# ---------------------------------------------------------------------------------------------
# the run's settings
# ---------------------------------------------------------------------------------------------
def _preset_total_steps() -> int:
    from hybridorbit.train import PRESETS

    return int(PRESETS["paper"]["total_steps"])


def paper_config(
    seed: int, total_steps: int, tiny: bool = False, max_steps_per_stage: int | None = None
) -> Any:
    """Our paper preset's ``TrainConfig`` (what the SB3 run must match), for this seed/budget
    (and a forced-promotion length other than the preset's, as our runs may set)."""
    from hybridorbit.train import PRESETS
    from policies.sac.run_config import TrainConfig

    values = {**PRESETS["paper"], "seed": seed, "total_steps": total_steps, "max_wall_s": 0.0}
    if tiny:
        values.update(TINY)
    if max_steps_per_stage is not None:
        values["max_steps_per_stage"] = max_steps_per_stage
    values.update(progress=False, test_eval=False, figure=False)
    return TrainConfig.from_mapping(values)


def sb3_kwargs(cfg: Any, net_arch: Sequence[int]) -> dict[str, Any]:
    """SB3 SAC constructor arguments: SB3 defaults except the data budget and task fields."""
    loop = cfg.loop
    gradient_steps = loop.utd_ratio * cfg.n_envs
    if not float(gradient_steps).is_integer() or gradient_steps < 1:
        raise ValueError(
            f"utd_ratio x n_envs = {gradient_steps} must be a whole number of gradient steps"
        )
    return {
        "buffer_size": int(loop.replay_capacity),
        "learning_starts": int(loop.learning_starts),
        "batch_size": int(loop.batch_size),
        "gamma": float(cfg.agent.gamma),
        "train_freq": 1,
        "gradient_steps": int(gradient_steps),
        "seed": int(cfg.seed),
        "policy_kwargs": {"net_arch": [int(h) for h in net_arch]},
        "device": "cpu",
        "verbose": 0,
    }


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """What a new or resumed run trains with."""

    cfg: Any
    """The run's ``TrainConfig`` (``paper_config`` with the command line's progress/checkpoints)."""
    net_arch: tuple[int, ...]
    """Hidden widths of SB3's actor and critics."""
    tiny: bool
    """The unit tests' run (``TINY``)."""
    state: dict[str, Any]
    """The resumed run's state.json ({} for a new run)."""


def run_settings(args: argparse.Namespace) -> RunSettings:
    """The settings of ``args.out``: from the command line, or from the run folder on resume
    (where ``--total-steps`` / ``--max-steps-per-stage`` may extend the stored ones)."""
    from policies.sac.run_config import TrainConfig

    if args.resume:
        meta = _read_json(args.out / "config.json")
        state = _read_json(args.out / "state.json")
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
        total = args.total_steps or _preset_total_steps()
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


def make_provider(cfg: Any, tiny: bool = False) -> Any:
    """Our trainer's mission provider for ``cfg`` (filter, randomisation, reward, pools of
    256 missions per stage; ``tiny``: 8, for the unit tests)."""
    from hybridorbit.train_envs import make_provider as train_provider

    provider = train_provider("mission", cfg)
    if tiny:
        provider.pool_size = TINY_POOL_SIZE
    return provider


def derived_seed(seed: int, tag: int, segment: int) -> int:
    """The env reset seed of ``segment`` for the purpose ``tag`` (``SEGMENT_SEED_TAG``,
    ``RESUME_SEED_TAG``), in ``SEED_RANGE``."""
    seq = np.random.SeedSequence([seed, tag, segment])
    return int(seq.generate_state(1)[0] % SEED_RANGE[1])


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------
def train(args: argparse.Namespace, command: str) -> dict[str, Any]:
    """Train (or resume) the run ``args.out``; returns the summary written to summary.json."""
    from hybridorbit import sb3_parts
    from policies.torch_utils import configure_torch

    configure_torch(1)  # as ours: 1 thread, denormals flushed
    out: Path = args.out
    settings = run_settings(args)
    cfg = settings.cfg
    provider = make_provider(cfg, settings.tiny)
    env = sb3_parts.make_train_env(cfg, provider)
    if args.resume:
        model = sb3_parts.resumed_model(out, env, cfg, settings.state)
    else:
        model = sb3_parts.new_model(env, cfg, settings.net_arch, out)
    previous_meta = _read_json(out / "config.json") if args.resume else None
    atomic_write_json(out / "config.json", run_meta(settings, command, previous_meta))
    callback = sb3_parts.CurriculumCallback(cfg, provider, out, settings.state)
    steps0, updates0 = int(model.num_timesteps), int(model._n_updates)
    t0_s = time.perf_counter()
    try:
        model.learn(
            cfg.loop.total_steps - steps0 if args.resume else cfg.loop.total_steps,
            callback=callback,
            reset_num_timesteps=not args.resume,
            log_interval=None,
        )
        callback.save_checkpoint()
    finally:
        callback.close()
        env.close()
    run_s = max(time.perf_counter() - t0_s, 1e-9)
    sb3_parts.save_actor_of(model, out / "final.pt", cfg, provider.layout, callback.record())
    summary = run_summary(model, callback, steps0, updates0, run_s)
    atomic_write_json(out / "summary.json", summary)
    return summary


def run_meta(
    settings: RunSettings, command: str, previous: dict[str, Any] | None
) -> dict[str, Any]:
    """config.json: the settings, the command and commit; on resume (``previous``: the old
    config.json) the first command and every earlier command."""
    from hybridorbit.train_export import git_commit

    cfg = settings.cfg
    meta = {
        "seed": int(cfg.seed),
        "total_steps": int(cfg.loop.total_steps),
        "tiny": settings.tiny,
        "net_arch": list(settings.net_arch),
        "sb3_kwargs": sb3_kwargs(cfg, settings.net_arch),
        "train_config": dataclasses.asdict(cfg),
        "command": command,
        "git_commit": git_commit(),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if previous is not None:
        meta["first_command"] = previous.get("first_command", previous["command"])
        meta["resume_history"] = [
            *previous.get("resume_history", []),
            {k: previous.get(k) for k in ("command", "git_commit", "started_utc")},
        ]
    return meta


def run_summary(
    model: Any, callback: Any, steps0: int, updates0: int, run_s: float
) -> dict[str, Any]:
    """summary.json: the run's counters, rates of this invocation (``run_s`` [s] since
    ``steps0`` / ``updates0``), last validation and curriculum history."""
    steps, updates = int(model.num_timesteps), int(model._n_updates)
    return {
        "steps": steps,
        "updates": updates,
        "episodes": callback.episodes,
        "stage": callback.curriculum.stage,
        "wall_s": callback.wall_s(),
        "steps_per_s": (steps - steps0) / run_s,
        "updates_per_s": (updates - updates0) / run_s,
        "validation": callback.last_validation,
        "history": callback.curriculum.state_dict()["history"],
    }


# ---------------------------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------------------------
RUN_SUMMARY_KEYS = (
    "steps",
    "updates",
    "wall_s",
    "steps_per_s",
    "updates_per_s",
    "stage",
    "history",
)
"""The whole run's counters a card copies from summary.json."""


def export(src: Path, dst: Path, reference: Path | None, command: str) -> dict[str, Any]:
    """Ship ``src`` (best.pt / final.pt of a run): evaluate it on the "test" set through the
    env as our export does, copy the actor file to ``dst`` and write its card ``dst.json``
    (``shipping_card``; with ``reference``, one of our run folders, the wall-time ratio)."""
    from hybridorbit.train_export import evaluate_scenario_set, judging_provider
    from policies.sac.networks import layout_record
    from policies.sb3_sac import load_actor, save_actor
    from policies.torch_utils import configure_torch, safe_load

    configure_torch(1)
    agent, extra = load_actor(src)  # its own layout, checked against its version's sizes
    # The env encodes with the observation version the actor was trained on.
    version = str(layout_record(agent.layout)["version"])
    trained = _read_json(src.parent / "config.json").get("train_config", {})
    provider = judging_provider(
        bool(trained.get("filter", False)), float(trained.get("dt_s", 0.0)), version
    )
    evaluation = evaluate_scenario_set(agent, provider, "test")
    run = _read_json(src.parent / "summary.json")
    card = shipping_card(src, dst, extra, evaluation, command, provider.filter_on)
    if reference is not None:
        card["reference"] = _wall_ratio(run, reference)
    raw = safe_load(src)
    net_arch, action_deadband = raw["net_arch"], float(raw["action_deadband"])
    save_actor(dst, raw["state_dict"], net_arch, provider.layout, action_deadband, extra)
    data = dst.read_bytes()
    card["size_bytes"] = len(data)
    card["sha256"] = hashlib.sha256(data).hexdigest()
    dst.chmod(0o644)  # the atomic temp file is created 0600
    atomic_write_json(dst.with_suffix(".json"), card)
    return card


def shipping_card(
    src: Path,
    dst: Path,
    extra: dict[str, Any],
    evaluation: dict[str, Any],
    command: str,
    filter_on: bool,
) -> dict[str, Any]:
    """The card of a shipped actor: the best policy's counters (``extra``: steps, updates,
    wall_s at its validation), the whole run's (summary.json), the training command and
    commit, the validation and the test-set ``evaluation`` (flown behind the training filter
    when ``filter_on``)."""
    from hybridorbit.train_export import git_commit, test_env_note

    meta = _read_json(src.parent / "config.json")
    run = _read_json(src.parent / "summary.json")
    return {
        "policy": "sb3_sac",
        "file": dst.name,
        "trained_from": str(src),
        "algorithm": "stable_baselines3.SAC('MlpPolicy') + FilteredActionSAC replay semantics",
        "sb3_kwargs": meta.get("sb3_kwargs", {}),
        "train_command": meta.get("first_command", meta.get("command", "")),
        "resume_commands": [h.get("command") for h in meta.get("resume_history", [])],
        "git_commit": meta.get("git_commit", ""),
        "export_command": command,
        "export_git_commit": git_commit(),
        "exported_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "seed": extra.get("seed", meta.get("seed")),
        "steps": extra.get("steps"),
        "updates": extra.get("updates"),
        "wall_s": extra.get("wall_s"),
        "stage_reached": extra.get("stage"),
        "validation": extra.get("last_validation", {}),
        "run": {k: run.get(k) for k in RUN_SUMMARY_KEYS},
        "evaluation": {
            "test_env": evaluation,
            "note": test_env_note(filter_on, "hybridorbit.run --policy sb3_sac"),
        },
    }


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.is_file() else {}


def reference_counters(reference: Path) -> dict[str, Any]:
    """Env steps and wall time [s] of our trainer's run: ``reference`` is its run folder
    (summary.json) or a shipped card (``policies/checkpoints/sac_paper.json``: the counters at
    the shipped checkpoint), for when the run folder is gone."""
    ref = _read_json(reference if reference.suffix == ".json" else reference / "summary.json")
    if not all(isinstance(ref.get(k), int | float) and ref[k] > 0 for k in ("steps", "wall_s")):
        raise ValueError(
            f"--reference {reference}: needs a run folder with summary.json or a card .json, "
            "with steps and wall_s > 0"
        )
    return {"steps": int(ref["steps"]), "wall_s": float(ref["wall_s"])}


def _wall_ratio(run: dict[str, Any], reference: Path) -> dict[str, Any]:
    """This run's wall time over ``reference``'s (``reference_counters``), per env step."""
    ref = reference_counters(reference)
    if not run:
        raise ValueError(f"--reference {reference}: the SB3 run has no summary.json")
    ours_s_per_step = ref["wall_s"] / ref["steps"]
    sb3_s_per_step = float(run["wall_s"]) / int(run["steps"])
    return {
        "run": str(reference),
        **ref,
        "sb3_over_ours_wall_per_step": sb3_s_per_step / ours_s_per_step,
    }


# ---------------------------------------------------------------------------------------------
# the command line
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
        "preset's, obs-v3, as the shipped SB3 actor); a resumed run keeps its own",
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
    check_out_dir("--out", args.out)
    if args.resume:
        _check_resumable(args.out, args.total_steps)
    elif (args.out / "state.json").exists():
        raise ValueError(f"--out: {args.out} already holds a run; use --resume or another --out")


def _check_export_args(args: argparse.Namespace) -> None:
    if args.ship_as is None:
        raise ValueError("--export needs --ship-as PT")
    if not args.export.is_file():
        raise ValueError(f"--export: {args.export} is not a file")
    if args.reference is not None:
        reference_counters(args.reference)


def _check_resumable(out: Path, total_steps: int | None) -> None:
    missing = [f for f in RESUME_FILES if not (out / f).is_file()]
    if missing:
        raise ValueError(f"--resume: {out} lacks {', '.join(missing)}")
    done = _read_json(out / "state.json")["steps"]
    if total_steps is not None and total_steps <= done:
        raise ValueError(f"--total-steps: got {total_steps}, allowed > {done} (done)")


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
    summary = train(args, command)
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
