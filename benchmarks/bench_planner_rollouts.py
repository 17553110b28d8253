"""Planner trainer: closed-loop training episodes per CPU-second, one at a time against
lockstep collection steps, measured in the same run.

    python benchmarks/bench_planner_rollouts.py [--sizes 1 16 64] [--episodes 64]

Each size N runs `PlannerTrainer.train_step(N)` (stochastic planner, the trainer's own mission
draws and randomisation at full width) until ``--episodes`` episodes are flown (N = 1 flies
``--episodes // 8`` of them: it is the slow one), with updates off (``learning_starts`` above
the run) so that only the collection is timed. Printed: CPU seconds per episode and the
ratio of episodes per CPU-second to N = 1.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from hybridorbit.training.hybrid import HybridTrainConfig, PlannerTrainer


def _cpu_s_per_episode(n: int, episodes: int) -> float:
    cfg = HybridTrainConfig(learning_starts=10**9, dr_ramp_episodes=0, rollouts=n)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = PlannerTrainer(cfg, Path(tmp))
        c0 = time.process_time()
        flown = 0
        while flown < episodes:
            flown += len(trainer.train_step(min(n, episodes - flown)))
            trainer.episode += n
        return (time.process_time() - c0) / flown


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", nargs="+", type=int, default=[1, 16, 64])
    p.add_argument("--episodes", type=int, default=64)
    args = p.parse_args()
    print("N     CPU s / episode   episodes per CPU-s (x N=1)")
    base = None
    for n in args.sizes:
        per = _cpu_s_per_episode(n, max(n, args.episodes // 8) if n == 1 else args.episodes)
        base = per if base is None else base
        print(f"{n:<5d} {per:15.3f}   {1 / per:8.3f} ({base / per:5.2f}x)")


if __name__ == "__main__":
    main()
