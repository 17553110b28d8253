"""SAC speed: gradient updates/s (attention vs MLP of the same width), env steps/s against SB3's
SAC on Pendulum-v1 (same network size, same run), actor latency at batch 1, threads, denormals.

    python benchmarks/bench_sac.py            # full (~3-5 min on the 2-core machine)
    python benchmarks/bench_sac.py --quick    # smoke run

Every ratio is measured against a reference in the same run (CPU contention from other processes
moves both numbers together).
"""

from __future__ import annotations

import argparse
import platform
import time
from collections.abc import Callable

import numpy as np
import torch

from hybridorbit.policies.learned.sac.agent import SAC
from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig, TrainLoopConfig
from hybridorbit.policies.learned.sac.networks import TokenLayout
from hybridorbit.policies.learned.sac.replay import ReplayBuffer
from hybridorbit.training.sac.loop import train_off_policy

# Stand-in for hybridorbit.mission's ObsLayout (the sizes).
LAYOUT = TokenLayout(
    own_dim=12, task_dim=10, n_tasks=2, debris_dim=8, n_debris_max=5, version="bench"
)
HIDDEN = 256
N_RES = 1  # input layer + 1 residual block: the same matmul count as SB3's net_arch [256, 256]


def filled_replay(layout: TokenLayout, n: int, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, layout.dim)).astype(np.float32)
    obs[:, -layout.n_debris_max :] = rng.integers(0, 2, (n, layout.n_debris_max))
    rb = ReplayBuffer(n, layout.dim, 3)
    rb.add(obs, rng.uniform(-1, 1, (n, 3)), rng.normal(size=n), np.roll(obs, 1, 0), np.zeros(n))
    return rb


def updates_per_s(agent: SAC, rb: ReplayBuffer, n: int, batch: int = 256) -> float:
    rng = np.random.default_rng(1)
    for _ in range(max(5, n // 10)):
        agent.update(rb.sample(batch, rng))
    t0 = time.perf_counter()
    for _ in range(n):
        agent.update(rb.sample(batch, rng))
    return n / (time.perf_counter() - t0)


def p50_latency_ms(fn: Callable[[], object], n: int) -> tuple[float, float]:
    for _ in range(50):
        fn()
    ts = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter()
        fn()
        ts[k] = time.perf_counter() - t0
    return float(np.median(ts) * 1e3), float(np.percentile(ts, 90) * 1e3)


def sac_config(network: str) -> SACConfig:
    net = NetworkConfig(network=network, d_model=64, n_heads=4, n_res_blocks=N_RES, hidden=HIDDEN)  # type: ignore[arg-type]
    return SACConfig(net=net)


def bench_updates(n: int) -> dict[str, float]:
    rb = filled_replay(LAYOUT, 10_000)
    out = {}
    for network in ("attention", "mlp"):
        out[network] = updates_per_s(SAC(LAYOUT, 3, sac_config(network)), rb, n)
    small = NetworkConfig(network="attention", d_model=32, n_heads=2, n_res_blocks=N_RES)
    out["attention d_model=32 heads=2"] = updates_per_s(SAC(LAYOUT, 3, SACConfig(net=small)), rb, n)
    # The shipped policy's sizes (train preset "paper"): d_model 32, 4 heads, hidden 128.
    for network in ("attention", "mlp"):
        net = NetworkConfig(network=network, d_model=32, n_heads=4, n_res_blocks=1, hidden=128)  # type: ignore[arg-type]
        out[f"paper preset {network}"] = updates_per_s(SAC(LAYOUT, 3, SACConfig(net=net)), rb, n)
    shared = NetworkConfig(d_model=32, n_heads=4, n_res_blocks=1, hidden=128, share_encoder=True)
    out["paper preset attention, shared encoder"] = updates_per_s(
        SAC(LAYOUT, 3, SACConfig(net=shared)), rb, n
    )
    return out


def bench_threads_denormal(n: int) -> dict[str, float]:
    rb = filled_replay(LAYOUT, 10_000)
    out = {}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        # 2 threads can be >10x slower under contention: fewer updates keep the run short.
        m = n if threads == 1 else max(10, n // 5)
        out[f"threads={threads}"] = updates_per_s(SAC(LAYOUT, 3, sac_config("mlp")), rb, m)
    torch.set_num_threads(1)
    for flush in (True, False):
        torch.set_flush_denormal(flush)
        out[f"flush_denormal={flush}"] = updates_per_s(SAC(LAYOUT, 3, sac_config("mlp")), rb, n)
        # A matmul on subnormal inputs: the case flush_denormal exists for.
        x = torch.full((256, 256), 1e-39)
        w = torch.full((256, 256), 1e-3)

        def denormal_mm(x: torch.Tensor = x, w: torch.Tensor = w) -> object:
            return torch.mm(x, w)

        p50, _ = p50_latency_ms(denormal_mm, 200)
        out[f"denormal_mm_ms flush={flush}"] = p50
    torch.set_flush_denormal(True)
    return out


def bench_latency(n: int) -> dict[str, tuple[float, float]]:
    out = {}
    obs = filled_replay(LAYOUT, 1).obs[0]
    for network in ("attention", "mlp"):
        agent = SAC(LAYOUT, 3, sac_config(network))

        def act_once(a: SAC = agent) -> object:
            return a.act(obs, deterministic=True)

        out[network] = p50_latency_ms(act_once, n)
    return out


def bench_pendulum(steps: int, learning_starts: int) -> dict[str, float]:
    """Env steps/s of SB3 SAC and ours on Pendulum-v1, 1 env, utd 1, same widths, same steps."""
    import gymnasium as gym
    from stable_baselines3 import SAC as SB3SAC

    out = {}
    env = gym.make("Pendulum-v1")
    sb3 = SB3SAC(
        "MlpPolicy",
        env,
        learning_starts=learning_starts,
        batch_size=256,
        policy_kwargs={"net_arch": [HIDDEN, HIDDEN]},
        seed=0,
        device="cpu",
        verbose=0,
    )
    t0 = time.perf_counter()
    sb3.learn(total_timesteps=steps)
    out["sb3"] = steps / (time.perf_counter() - t0)

    venv = gym.make_vec("Pendulum-v1", num_envs=1, vectorization_mode="sync")
    cfg = SACConfig(net=NetworkConfig(network="mlp", hidden=HIDDEN, n_res_blocks=N_RES))
    agent = SAC(TokenLayout(own_dim=3), 1, cfg, seed=0)
    loop = TrainLoopConfig(total_steps=steps, learning_starts=learning_starts, num_threads=1)
    res = train_off_policy(
        venv, agent, ReplayBuffer(steps, 3, 1), loop, np.random.default_rng(0), seed=0
    )
    out["ours"] = res.steps_per_s
    venv4 = gym.make_vec("Pendulum-v1", num_envs=4, vectorization_mode="sync")
    agent4 = SAC(TokenLayout(own_dim=3), 1, cfg, seed=0)
    res4 = train_off_policy(
        venv4, agent4, ReplayBuffer(steps, 3, 1), loop, np.random.default_rng(0), seed=0
    )
    out["ours_4envs"] = res4.steps_per_s
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short smoke run")
    args = parser.parse_args(argv)
    n_upd = 30 if args.quick else 300
    n_lat = 200 if args.quick else 2000
    steps, starts = (600, 300) if args.quick else (3000, 500)

    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    print(f"# bench_sac  torch {torch.__version__}  {platform.processor() or platform.machine()}")
    print(f"layout {LAYOUT}; hidden={HIDDEN} n_res_blocks={N_RES} d_model=64 n_heads=4; batch 256")

    ups = bench_updates(n_upd)
    print("\n## gradient updates/s (batch 256, 1 thread)")
    print("| network | updates/s | ms/update |")
    print("| --- | --- | --- |")
    for k, v in ups.items():
        print(f"| {k} | {v:.1f} | {1e3 / v:.2f} |")
    print(f"attention / mlp time per update: {ups['mlp'] / ups['attention']:.2f}x")
    paper = ups["paper preset mlp"] / ups["paper preset attention"]
    print(f"paper preset attention / mlp time per update: {paper:.2f}x")
    shared = ups["paper preset mlp"] / ups["paper preset attention, shared encoder"]
    print(f"paper preset attention with shared encoder / mlp time per update: {shared:.2f}x")
    # The yardstick: an SB3-sized SAC step (256x256 MLP), which the attention must not
    # multiply; our "mlp" row is that network (input layer + one residual block of 256).
    sb3 = ups["mlp"] / ups["paper preset attention, shared encoder"]
    print(f"paper preset attention with shared encoder / SB3-sized mlp (hidden 256): {sb3:.2f}x")

    td = bench_threads_denormal(n_upd)
    print("\n## threads and flush_denormal (mlp network, updates/s)")
    for k, v in td.items():
        print(f"- {k}: {v:.3f}")
    print(f"2 threads / 1 thread speed: {td['threads=2'] / td['threads=1']:.2f}x")

    lat = bench_latency(n_lat)
    print("\n## actor latency, batch 1, deterministic act() incl. numpy conversion")
    print("| network | p50 ms | p90 ms |")
    print("| --- | --- | --- |")
    for k, (p50, p90) in lat.items():
        print(f"| {k} | {p50:.3f} | {p90:.3f} |")

    pend = bench_pendulum(steps, starts)
    print(f"\n## Pendulum-v1 env steps/s ({steps} steps, learning_starts {starts}, utd 1, 256x256)")
    print("| agent | steps/s |")
    print("| --- | --- |")
    for k, v in pend.items():
        print(f"| {k} | {v:.1f} |")
    print(f"ours / sb3: {pend['ours'] / pend['sb3']:.2f}x (1 env), ")
    print(f"ours 4 envs / sb3: {pend['ours_4envs'] / pend['sb3']:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
