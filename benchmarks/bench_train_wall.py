"""Training wall time per env step: our SAC trainer against SB3's SAC, on the same env, same run.

    python benchmarks/bench_train_wall.py [--steps 16000] [--rounds 2]

Both trainers run the paper preset as shipped (16 sub-envs, the CBF filter, domain
randomisation, obs-v3, 0.25 updates per transition, batch 256): ``python -m hybridorbit.train
--preset paper`` and ``python -m hybridorbit.train_sb3``, each for ``--steps`` env transitions
into a temporary folder. The time per env step is read off each run's own train.csv between
its first two rows after ``learning_starts`` (10,000 transitions), i.e. over the learning
phase only: env stepping, the filter and the gradient steps, without the random warm-up, the
curriculum validations (every 20,000) or the checkpoint writes. The trainers alternate
(ours, SB3, ours, SB3, ...) so that a change in the machine's load hits both; the printed
ratio is the median over rounds of SB3's time per step over ours.

Needs ``pip install -e '.[sb3]'``.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import tempfile
import time
from pathlib import Path

from hybridorbit.cli.train import PRESETS

LEARNING_STARTS = int(PRESETS["paper"]["learning_starts"])
"""Transitions of random warm-up before the first update (both trainers read the preset)."""
LOG_EVERY = int(PRESETS["paper"]["log_every_steps"])
"""Transitions between train.csv rows: the timed span is the first one after the warm-up."""


def learning_s_per_step(train_csv: Path) -> float:
    """Seconds per env step between the first two train.csv rows at or past learning_starts."""
    with train_csv.open() as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["step"]) >= LEARNING_STARTS]
    if len(rows) < 2:
        raise SystemExit(f"{train_csv}: fewer than two rows past {LEARNING_STARTS} steps")
    a, b = rows[0], rows[1]
    return (float(b["wall_s"]) - float(a["wall_s"])) / (int(b["step"]) - int(a["step"]))


def run_ours(out: Path, steps: int) -> float:
    from hybridorbit.cli.train import main as train

    argv = ["--preset", "paper", "--seed", "0", "--out", str(out), "--no-progress"]
    for key, value in (
        ("total_steps", steps),
        ("max_wall_s", 0),
        ("test_eval", "false"),
        ("figure", "false"),
    ):
        argv += ["--set", f"{key}={value}"]
    if train(argv) != 0:
        raise SystemExit("our trainer failed")
    return learning_s_per_step(out / "train.csv")


def run_sb3(out: Path, steps: int) -> float:
    from hybridorbit.cli.train_sb3 import main as train_sb3

    argv = ["--seed", "0", "--out", str(out), "--total-steps", str(steps), "--no-progress"]
    argv += ["--checkpoint-every", str(10 * steps)]
    if train_sb3(argv) != 0:
        raise SystemExit("the SB3 trainer failed")
    return learning_s_per_step(out / "train.csv")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=16_000, help="env transitions per run (> 15000)")
    p.add_argument("--rounds", type=int, default=2, help="ours/SB3 pairs, alternated")
    args = p.parse_args(argv)
    if args.steps <= LEARNING_STARTS + LOG_EVERY or args.rounds < 1:
        p.error(f"--steps must exceed {LEARNING_STARTS + LOG_EVERY} and --rounds must be >= 1")
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            t0 = time.perf_counter()
            ours = run_ours(Path(tmp) / f"ours-{k}", args.steps)
            sb3 = run_sb3(Path(tmp) / f"sb3-{k}", args.steps)
            ratios.append(sb3 / ours)
            print(
                f"round {k}: ours {1 / ours:.1f} steps/s, SB3 {1 / sb3:.1f} steps/s in the "
                f"learning phase; SB3 / ours wall per step {sb3 / ours:.2f} "
                f"({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
    print(
        f"training wall time per env step, SB3 / ours: {statistics.median(ratios):.2f} "
        f"(median of {args.rounds} rounds: {', '.join(f'{r:.2f}' for r in ratios)})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
