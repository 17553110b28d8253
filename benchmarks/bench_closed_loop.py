"""CPU time per member-step of the closed loop in lockstep at several batch sizes, against the
vector env's member-step measured in the same run.

    python benchmarks/bench_closed_loop.py [--methods traditional hybrid sac] [--sizes 1 64 256]

Each size N flies the first N missions of ``test-200`` (maintain, avoid, transfer; UKF +
filter; from mission 0 again past 200) as one lockstep batch (`run_named_episodes`; N = 1 is
the sequential loop, one `Navigator`), to the end of every episode, and divides the process
CPU time by the member-steps flown. The reference is `OrbitControlVectorEnv` at 256 members
stepping random actions (the batched physics the closed loop wraps). Printed: ms per
member-step, the episodes per CPU-second against N = 1, the ratio to the vector env's
member-step, and the process's peak resident memory so far (the largest N sets it).
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from hybridorbit.closedloop.parts import EpisodeSetup, run_named_episode, run_named_episodes
from hybridorbit.mission.vector_env import OrbitControlVectorEnv


def _vector_env_member_step_s(n: int = 256, steps: int = 100) -> float:
    venv = OrbitControlVectorEnv(n, stage=3, pool_size=64, pool_seed=0)
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, size=(steps, n, 3))
    c0 = time.process_time()
    for k in range(steps):
        venv.step(actions[k])
    return (time.process_time() - c0) / (n * steps)


def _peak_rss_gib() -> float:
    """Peak resident set of this process so far [GiB] (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def _closed_loop(method: str, n: int) -> tuple[float, int, int]:
    """(CPU seconds, member-steps, episodes) of the first ``n`` missions of test-200."""
    setup = EpisodeSetup(method=method)
    c0 = time.process_time()
    if n == 1:
        metrics = [run_named_episode(setup, "test-200", 0).metrics]
    else:
        # Beyond the set's 200 missions the batch starts over at mission 0 (same work per member).
        indices = [i % 200 for i in range(n)]
        metrics = [r.metrics for r in run_named_episodes(setup, "test-200", indices)]
    return time.process_time() - c0, sum(m["steps"] for m in metrics), len(metrics)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--methods", nargs="+", default=["traditional", "hybrid", "sac"])
    p.add_argument("--sizes", nargs="+", type=int, default=[1, 64, 256])
    args = p.parse_args()
    env_s = _vector_env_member_step_s()
    print(f"vector env (N = 256, random actions): {env_s * 1e6:.1f} us CPU per member-step")
    print("method        N   ms/member-step   episodes/CPU-s (x N=1)   x vector env   peak RSS")
    for method in args.methods:
        base = None
        for n in args.sizes:
            cpu_s, steps, episodes = _closed_loop(method, n)
            per_step, rate = cpu_s / steps, episodes / cpu_s
            base = rate if base is None else base
            print(
                f"{method:<12} {n:3d}   {per_step * 1e3:14.3f}   {rate:10.3f} ({rate / base:5.2f}x)"
                f"   {per_step / env_s:10.0f}x   {_peak_rss_gib():.2f} GiB"
            )


if __name__ == "__main__":
    main()
