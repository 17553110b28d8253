"""``python -m hybridorbit.train``: curriculum training of the SAC (or DDPG) orbit controller.

Examples::

    python -m hybridorbit.train --preset smoke --out runs/smoke
    python -m hybridorbit.train --preset paper --out runs/paper --seed 0
    python -m hybridorbit.train --out runs/paper --resume            # continue a run
    python -m hybridorbit.train --preset paper --algo ddpg --set total_steps=200000
    python -m hybridorbit.train --preset smoke --filter on --set intervention_penalty=0.1
    python -m hybridorbit.train --preset hybrid --seed 0 --out runs/hybrid-s0   # the planner

Configuration = ``TrainConfig`` defaults <- preset <- ``--config FILE.toml`` <- explicit flags
<- ``--set key=value`` (repeatable). A key is a dotted path (``agent.gamma``,
``curriculum.max_steps_per_stage``) or a field name that names one field (``gamma``); see
``hybridorbit.training.sac.run_config``. The resolved config is written, nested, to
``RUN/config.json``.
The run folder receives: config.json, episodes.csv (one row per episode), train.csv (losses,
alpha, steps/s every log_every_steps), eval.csv (curriculum validations), checkpoint.pt (full
state, for --resume), best.pt (best validated policy), summary.json, eval_test.json (the final
weights and best.pt on the scenario set "test", through the training env) and
fig_training.png (figure 4.1).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from hybridorbit.checks import check_out_dir
from hybridorbit.training.envs import make_provider, reward_config
from hybridorbit.training.export import (
    evaluate_test_set,
    export_policy,
    git_commit,
    validate_checkpoint,
)
from hybridorbit.training.presets import PRESETS, RESUMABLE_OVERRIDES

logger = logging.getLogger("hybridorbit.cli.train")


class CliError(Exception):
    """A bad command line: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise CliError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m hybridorbit.train",
        description="Train the SAC/DDPG orbit controller through the 3-stage curriculum.",
    )
    p.add_argument(
        "--preset",
        choices=[*sorted(PRESETS), HYBRID_PRESET],
        default=None,
        help="base settings (hybrid: the hybrid's planner, docs/HYBRID.md)",
    )
    p.add_argument(
        "--config", type=Path, default=None, help="TOML file of TrainConfig keys (flat or tables)"
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a TrainConfig field: a dotted path (agent.gamma) or a field name that "
        "names one field (gamma); repeatable",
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
    """TrainConfig from defaults <- (base or preset) <- --config <- flags <- --set.

    Every layer goes through ``hybridorbit.training.sac.run_config.resolve_mapping``
    (dotted paths or bare
    field names, values converted to the fields' types) and the config is built once, from the
    merged {path: value}; ``base`` is such a mapping (a resumed run's stored config).

    :return: the config and the explicit layers' {path: value} (--config, flags, --set).
    """
    from hybridorbit.training.sac.run_config import TrainConfig, resolve_mapping

    values: dict[str, Any] = dict(base) if base is not None else {}
    explicit: dict[str, Any] = {}
    try:
        if base is None and args.preset:
            values.update(resolve_mapping(PRESETS[args.preset]))
        if args.config is not None:
            try:
                data = tomllib.loads(args.config.read_text())
            except (OSError, tomllib.TOMLDecodeError) as exc:
                raise CliError(f"--config {args.config}: {exc}") from None
            explicit.update(resolve_mapping(data.get("train", data)))
        flags = {name: getattr(args, name) for name in _CONFIG_FLAGS}
        if args.filter is not None:
            flags["filter"] = args.filter == "on"
        if args.no_progress:
            flags["progress"] = False
        explicit.update(resolve_mapping({k: v for k, v in flags.items() if v is not None}))
        for item in args.overrides:
            if "=" not in item:
                raise CliError(f"--set {item!r} must look like key=value")
            key, raw = item.split("=", 1)
            explicit.update(resolve_mapping({key.strip(): raw.strip()}))
    except ValueError as exc:
        raise CliError(str(exc)) from None
    values.update(explicit)
    try:
        cfg = TrainConfig.from_mapping(values)
        reward_config(cfg.reward)  # the env's own checks, before any work
    except ValueError as exc:
        raise CliError(str(exc)) from None
    return cfg, explicit


_CONFIG_FLAGS = ("seed", "algo", "total_steps", "n_envs", "max_wall_s")
"""Flags that set the config field of the same name (``--total-steps`` -> total_steps)."""


HYBRID_PRESET = "hybrid"
"""``--preset hybrid`` trains the hybrid's planner (`hybridorbit.training.hybrid`, its own
flags)."""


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
        from hybridorbit.cli.train_hybrid import main as train_hybrid

        return train_hybrid(hybrid_args)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.validate is not None:
            return _validate_command(args)
        if args.export is not None:
            return _export_command(args, argv)
        cfg, out = _run_config_and_folder(args)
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
    try:
        trainer = _make_trainer(args, cfg, out)
    except (ValueError, FileNotFoundError) as exc:
        print(f"{parser.prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    _write_run_record(out, args, cfg, argv, trainer.provider.layout)
    if args.resume:
        logger.info(
            "resumed %s at step %d, stage %d", out, trainer.counters.steps, trainer.curriculum.stage
        )
    summary = trainer.train()
    _report_training(summary, out)
    if cfg.test_eval and args.env == "mission":
        result = evaluate_test_set(trainer, out / "eval_test.json")
        for weights in ("final", "best"):
            ev = result[weights]
            if ev is not None:
                print(
                    f"test set ({weights} weights, through the env): success "
                    f"{ev['success_rate']:.2f}, dv {ev['dv_mean_mps']:.1f} +- "
                    f"{ev['dv_std_mps']:.1f} m/s, actor {ev['decision_ms_p50']:.2f} ms/step"
                )
    if cfg.figure:
        _write_training_figure(out)
    return 0


def _validate_command(args: argparse.Namespace) -> int:
    """``--validate CKPT``: the checkpoint on a stage's fixed validation missions, as JSON."""
    from hybridorbit.policies.learned.torch_utils import checkpoint_dict, safe_load

    path = args.validate
    if not path.is_file():
        raise CliError(f"--validate {path}: no such checkpoint")
    try:
        # read once: a run's checkpoint.pt with its replay is 100+ MB
        ckpt = checkpoint_dict(safe_load(path), path)
    except ValueError as exc:
        raise CliError(f"--validate {exc}") from None
    vcfg, _ = resolve_config(args, base=None if args.preset else _stored_config(path, ckpt))
    try:
        report = validate_checkpoint(path, vcfg, ckpt=ckpt)
    except ValueError as exc:  # a foreign, mismatched or non-finite checkpoint
        raise CliError(f"--validate {path}: {exc}") from None
    print(json.dumps(report, indent=2))
    return 0


def _stored_config(path: Path, ckpt: Any) -> dict[str, Any] | None:
    """The config the checkpoint ``ckpt`` (read from ``path``) was trained with, as resolved
    {path: value}, so that ``--validate`` judges it on its own observation layout, filter and
    tolerances (a --preset replaces it; --set and the flags go on top): a run's checkpoint holds
    it, a shipped file's card (PATH with .json) copies it. None where neither does (a bare
    agent)."""
    from hybridorbit.training.sac.run_config import TrainConfig, resolve_mapping

    try:
        stored = ckpt.get("extra", {}).get("trainer", {}).get("train_config")
        card = path.with_suffix(".json")
        if not stored and card.is_file():
            stored = json.loads(card.read_text()).get("train_config")
        if not stored:
            return None
        return resolve_mapping(dataclasses.asdict(TrainConfig.from_mapping(stored)))
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise CliError(f"--validate {path}: {' '.join(str(exc).split())}") from None


def _export_command(args: argparse.Namespace, argv: Sequence[str] | None) -> int:
    """``--export CKPT --ship-as PT``: evaluate the checkpoint on the test set and ship it."""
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


def _run_config_and_folder(args: argparse.Namespace) -> tuple[Any, Path]:
    """The run's config (a resume: the stored one, with only resumable fields changed) and its
    run folder."""
    if args.resume:
        if args.out is None:
            raise CliError("--resume needs --out RUN (the run folder to continue)")
        ckpt = args.out / "checkpoint.pt"
        cfg_path = args.out / "config.json"
        if not ckpt.exists() or not cfg_path.exists():
            raise CliError(f"--resume: {ckpt} or {cfg_path} does not exist")
        # The stored config goes through the CLI's conversion too: JSON has lists for tuples,
        # older runs wrote tolerance_scales and reward as strings, and runs from before
        # TrainConfig's sections wrote it flat.
        from hybridorbit.training.sac.run_config import (
            TrainConfig,
            resolve_key,
            resolve_mapping,
        )

        try:
            old = TrainConfig.from_mapping(json.loads(cfg_path.read_text())["config"])
        except (ValueError, KeyError, json.JSONDecodeError) as exc:
            raise CliError(f"--resume: {cfg_path}: {' '.join(str(exc).split())}") from None
        stored = resolve_mapping(dataclasses.asdict(old))
        cfg, explicit = resolve_config(args, base=stored)
        resumable = {resolve_key(k) for k in RESUMABLE_OVERRIDES}
        changed = sorted(k for k in explicit if k not in resumable and stored[k] != explicit[k])
        if changed:
            raise CliError(f"--resume cannot change {', '.join(changed)} (trajectory fields)")
    else:
        cfg, _ = resolve_config(args)
        try:
            cfg.check_init_from()
        except ValueError as exc:
            raise CliError(str(exc)) from None
    preset = args.preset or "custom"
    out: Path = args.out or Path("runs") / f"{preset}-{cfg.algo}-s{cfg.seed}"
    try:
        check_out_dir("--out", out)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    return cfg, out


def _make_trainer(args: argparse.Namespace, cfg: Any, out: Path) -> Any:
    """The trainer (resumed from OUT/checkpoint.pt with ``--resume``).

    Everything that can refuse its input (the warm-start or resume checkpoint: missing,
    foreign, non-finite weights) runs before config.json is written, so a refused run leaves
    no config behind (and a refused resume keeps the old one); a refused new run's empty
    folder goes too.
    """
    from hybridorbit.training.sac.trainer import Trainer

    created = not out.exists()
    provider = make_provider(args.env, cfg)
    try:
        trainer = Trainer(cfg, provider, out, warm_start=not args.resume)
        if args.resume:
            trainer.load_checkpoint(out / "checkpoint.pt")
    except (ValueError, FileNotFoundError):
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise
    return trainer


def _write_run_record(
    out: Path, args: argparse.Namespace, cfg: Any, argv: Sequence[str] | None, layout: Any
) -> None:
    """RUN/config.json: the resolved config, command, commit, layout (a resume appends its
    command to the history and keeps the first command)."""
    from hybridorbit.policies.learned.sac.networks import layout_record

    command = " ".join(
        ["python -m hybridorbit.train", *(argv if argv is not None else sys.argv[1:])]
    )
    meta = {
        "config": dataclasses.asdict(cfg),
        "preset": args.preset,
        "env": args.env,
        "command": command,
        "git_commit": git_commit(),
        "layout": layout_record(layout),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if args.resume:
        old = json.loads((out / "config.json").read_text())
        resumed_from = {k: old.get(k) for k in ("command", "git_commit", "started_utc")}
        meta["resume_history"] = [*old.get("resume_history", []), resumed_from]
        meta["command"], meta["first_command"] = command, old.get("first_command", old["command"])
    # allow_nan=False: the config was validated finite; a NaN here is a bug to see at once.
    (out / "config.json").write_text(json.dumps(meta, indent=2, allow_nan=False))


def _report_training(summary: Any, out: Path) -> None:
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


def _write_training_figure(out: Path) -> None:
    """Figure 4.1 (fig_training.png) and its Delta-v fit (fit_dv.json) from episodes.csv."""
    from hybridorbit.training.figures import plot_training_curves

    try:
        fit = plot_training_curves(out / "episodes.csv", out / "fig_training.png")
    except (ValueError, RuntimeError) as exc:
        logger.warning("figure 4.1 not written: %s", exc)
        return
    if fit is None:
        return
    (out / "fit_dv.json").write_text(json.dumps(dataclasses.asdict(fit), indent=2))
    print(
        f"dV fit: dV0 {fit.dv0_mps:.1f} m/s, k {fit.k_per_episode:.4g}/episode, "
        f"dV_inf {fit.dv_inf_mps:.1f} m/s, drop {100 * fit.drop_fraction:.0f}%"
        + ("" if fit.plateau_seen else " (extrapolated: no plateau yet)")
    )


if __name__ == "__main__":
    raise SystemExit(main())
