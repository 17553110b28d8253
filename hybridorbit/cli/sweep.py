"""Monte Carlo sweeps: methods x scenario sets x noise levels x perturbation knobs, resumable.

    python -m hybridorbit.sweep --methods sac traditional classic --scenarios test \
        high-perturbation new-threat --noise 1 2 4 --out runs/sweep

One JSON result file per episode, written atomically under ``OUT/episodes/``; a restarted sweep
skips every episode whose file exists, so an interrupted sweep resumes where it stopped and ends
with the same tables; the episodes of one setting are flown in lockstep units of up to
``--batch`` (default 20) on one batched truth simulator and navigator, each with its own
generator, so the results do not depend on the unit size; a result file found empty or
truncated is named in a warning and its episode recomputed. Episodes run in local processes
by default, or on Ray with ``--backend ray [--address ...]`` (optional extra
``hybridorbit[ray]``).

Flags are checked before anything is written (one line on stderr, exit code 2): noise scales in
[0, 100], seed in [0, 2**32 - 1], ``--max-episodes`` >= 1, ``--workers`` in [1, MAX_WORKERS]
(and never more processes than episodes left to run), every ``--knobs`` value within the
`Perturbation` range on every mission it will be applied to, and ``--backend ray`` only with
Ray installed. A value repeated in ``--methods``, ``--scenarios``, ``--noise``, ``--knobs`` or
``--filter`` runs once (each episode is one result file and counts once in the tables). Local
workers end within ``PARENT_POLL_S`` seconds when the sweep's main process dies, even by
SIGKILL.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from hybridorbit.checks import (
    BATCH_RANGE,
    check_batch,
    check_noise_scale,
    check_out_dir,
    check_seed,
)
from hybridorbit.cli.common import OneLineParser, fail
from hybridorbit.closedloop.registry import METHODS, SCENARIO_SETS, check_methods_available
from hybridorbit.experiments.sweep import (
    MAX_WORKERS,
    SweepConfig,
    check_backend,
    log,
    run_sweep,
)
from hybridorbit.experiments.tables import write_tables
from hybridorbit.io import atomic_write_json


def _parse_knob_set(text: str) -> tuple[tuple[str, float], ...]:
    """'density_scale=1.5,j2_scale=1.2' -> (("density_scale", 1.5), ("j2_scale", 1.2))."""
    if text in ("", "nominal"):
        return ()
    pairs = []
    for item in text.split(","):
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--knobs: expected name=value, got {item!r}")
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"--knobs: {item!r}: {value.strip()!r} is not a number") from None
        pairs.append((name.strip(), number))
    return tuple(pairs)


def check_knob_sets(
    knob_sets: Sequence[tuple[tuple[str, float], ...]],
    scenarios: Sequence[str],
    seed: int,
    max_episodes: int | None,
) -> None:
    """ValueError naming the knob unless every set applies to every mission it will meet.

    Scale knobs multiply the scenario's own value, so a value can be fine on "test" and out of
    range on "high-perturbation": the missions themselves are the only complete check.
    """
    from hybridorbit.closedloop.parts import apply_knobs
    from hybridorbit.mission.perturbations import Perturbation
    from hybridorbit.mission.scenarios import get_scenario_set

    fields = sorted(Perturbation.__dataclass_fields__)
    for knobs in knob_sets:
        text = ",".join(f"{k}={v:g}" for k, v in knobs)
        for name, _ in knobs:
            # Not hasattr: Perturbation has methods and properties that are no knobs.
            if name not in Perturbation.__dataclass_fields__:
                raise ValueError(f"--knobs {text}: unknown knob {name!r}; choose from {fields}")
        if not knobs:
            continue
        for scenario in scenarios:
            missions = get_scenario_set(scenario, seed=seed)[:max_episodes]
            for mission in missions:
                try:
                    apply_knobs(mission, knobs)
                except (ValueError, TypeError, OverflowError) as exc:
                    raise ValueError(f"--knobs {text} on {scenario!r}: {exc}") from None


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m hybridorbit.sweep", description=__doc__.split("\n")[0])
    p.add_argument(
        "--methods", nargs="+", default=["sac", "traditional", "classic"], choices=list(METHODS)
    )
    p.add_argument("--scenarios", nargs="+", default=["test"], choices=SCENARIO_SETS)
    p.add_argument(
        "--noise",
        nargs="+",
        type=float,
        default=[1.0],
        help="multipliers on the default sensor noise (10 m, 0.05 m/s)",
    )
    p.add_argument(
        "--knobs",
        nargs="+",
        default=["nominal"],
        help="perturbation sets, each 'name=value,...' (e.g. density_scale=1.5)",
    )
    p.add_argument("--filter", nargs="+", default=["on"], choices=["on", "off"])
    p.add_argument("--seed", type=int, default=0, help="scenario-set seed, [0, 2**32 - 1]")
    p.add_argument(
        "--max-episodes", type=int, default=None, help="first N (>= 1) missions of each set"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help=f"local worker processes, [1, {MAX_WORKERS}] (never more than episodes to run)",
    )
    p.add_argument(
        "--batch",
        type=int,
        default=20,
        help=f"most episodes one work unit flies in lockstep, {list(BATCH_RANGE)} (1: sequential)",
    )
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"))
    return p


def _unique(values: Sequence) -> tuple:
    """The values once each, first occurrence order (a repeated flag value adds nothing)."""
    return tuple(dict.fromkeys(values))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_backend(args.backend)
        for noise in args.noise:
            check_noise_scale("--noise", noise)
        check_seed("--seed", args.seed)
        if args.max_episodes is not None and args.max_episodes < 1:
            raise ValueError(f"--max-episodes: got {args.max_episodes}, allowed integers >= 1")
        if not 1 <= args.workers <= MAX_WORKERS:
            raise ValueError(
                f"--workers: got {args.workers}, allowed integers in [1, {MAX_WORKERS}]"
            )
        check_batch("--batch", args.batch)
        check_out_dir("--out", args.out)
        config = SweepConfig(
            methods=_unique(args.methods),
            scenarios=_unique(args.scenarios),
            noise_scales=_unique(args.noise),
            knob_sets=_unique([_parse_knob_set(k) for k in args.knobs]),
            filter_modes=_unique([f == "on" for f in args.filter]),
            seed=args.seed,
            max_episodes=args.max_episodes,
            out=args.out,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
            batch=args.batch,
        )
        check_knob_sets(config.knob_sets, config.scenarios, config.seed, config.max_episodes)
        check_methods_available(config.methods)
    except (ValueError, FileNotFoundError, ImportError) as exc:
        return fail(str(exc))
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    log.setLevel(logging.INFO)
    try:
        atomic_write_json(config.out / "sweep_config.json", asdict(config))
    except OSError as exc:  # what check_out_dir cannot see (read-only mount, quota, ...)
        return fail(f"--out {config.out}: cannot write: {exc}")
    records = run_sweep(config)
    tables = write_tables(records, config.out)
    print(tables)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
