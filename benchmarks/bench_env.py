"""Vector env throughput: `OrbitControlVectorEnv` at N envs against N single envs in a loop.

Both sides run the same curriculum stage-3 training missions (maintain, 1-3 debris, transfer),
the same random actions, autoreset included (the loop resets a single env when it ends). The
reference is the honest alternative a trainer would write: N `OrbitControlEnv` objects stepped
one after the other in Python (each is the same batched core with N = 1, so the physics and the
reward are identical; the ratio is what batching buys).

Wall time (perf_counter) and CPU time (process_time) are both printed: the machine is shared, so
under load the CPU time is the steadier figure. Rows run interleaved, best of ``--repeats``.

    python benchmarks/bench_env.py                 # N = 256, 200 vector steps, best of 5
    python benchmarks/bench_env.py --quick         # smoke run

A third row times the vector env on obs-v3 (the period-averaged mean a: one ring buffer per
member, a masked mean per observation) against the same env on obs-v2, the layout it extends.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from hybridorbit.mission import EnvConfig
from hybridorbit.mission.env import OrbitControlEnv
from hybridorbit.mission.vector_env import OrbitControlVectorEnv


def _time(fn) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--steps", type=int, default=200, help="vector steps per timing")
    p.add_argument("--loop-steps", type=int, default=20, help="loop sweeps (N env steps each)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    if args.quick:
        args.num_envs, args.steps, args.loop_steps, args.repeats = 32, 20, 4, 1
    n = args.num_envs
    pool_size = 128
    venv = OrbitControlVectorEnv(n, stage=3, pool_size=pool_size, pool_seed=0)
    venv.reset(seed=0)
    by_version = {
        v: OrbitControlVectorEnv(
            n, stage=3, config=EnvConfig(obs_version=v), pool_size=pool_size, pool_seed=0
        )
        for v in ("obs-v2", "obs-v3")
    }
    for env in by_version.values():
        env.reset(seed=0)
    pool = venv.pool(3)
    # The loop's envs draw from the same pool of missions (no mission generation in the timing).
    singles = [OrbitControlEnv(missions=list(pool.missions)) for _ in range(n)]
    for i, env in enumerate(singles):
        env.reset(seed=i)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.3, 0.3, (max(args.steps, args.loop_steps), n, 3)).astype(np.float32)

    def run_vector() -> None:
        for k in range(args.steps):
            venv.step(actions[k])

    def run_loop() -> None:
        for k in range(args.loop_steps):
            for i, env in enumerate(singles):
                _, _, te, tr, _ = env.step(actions[k, i])
                if te or tr:
                    env.reset()

    def run_version(v: str):  # type: ignore[no-untyped-def]
        def go() -> None:
            for k in range(args.steps):
                by_version[v].step(actions[k])

        return go

    run_vector()  # warm-up: pools, caches
    for v in by_version:
        run_version(v)()
    best_v = (np.inf, np.inf)
    best_l = (np.inf, np.inf)
    best_ver = {v: (np.inf, np.inf) for v in by_version}
    for _ in range(args.repeats):
        wv, cv = _time(run_vector)
        wl, cl = _time(run_loop)
        best_v = min(best_v, (cv, wv))
        best_l = min(best_l, (cl, wl))
        for v in by_version:
            wx, cx = _time(run_version(v))
            best_ver[v] = min(best_ver[v], (cx, wx))
    cpu_v, wall_v = best_v
    cpu_l, wall_l = best_l
    steps_v = args.steps * n
    steps_l = args.loop_steps * n
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    print(f"N = {n}, stage-3 training missions (pool {pool_size}), dt = 30 s, 3 RK4 substeps")
    print(f"{'':28s} {'steps/s (CPU)':>14s} {'steps/s (wall)':>15s} {'us/step (CPU)':>14s}")
    for name, s, c, w in (
        ("vector env (one call)", steps_v, cpu_v, wall_v),
        ("N single envs, Python loop", steps_l, cpu_l, wall_l),
    ):
        print(f"{name:28s} {s / c:14,.0f} {s / w:15,.0f} {1e6 * c / s:14.2f}")
    print(
        f"ratio vector / loop: {(steps_v / cpu_v) / (steps_l / cpu_l):.1f}x (CPU), "
        f"{(steps_v / wall_v) / (steps_l / wall_l):.1f}x (wall)"
    )
    (c2, w2), (c3, w3) = best_ver["obs-v2"], best_ver["obs-v3"]
    print(
        f"vector env obs-v3 / obs-v2 step time: {c3 / c2:.3f}x (CPU), {w3 / w2:.3f}x (wall); "
        f"{steps_v / c3:,.0f} vs {steps_v / c2:,.0f} steps/s (CPU)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
