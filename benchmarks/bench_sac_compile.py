"""Does torch.compile speed up a SAC update on this CPU? Paper-preset sizes, one thread.

    python benchmarks/bench_sac_compile.py

Compiles the actor, critic and target critic with ``torch.compile`` (inductor) and times
updates against an uncompiled agent in the same run, before and after (the machine is shared,
so the plain agent is timed twice around the compiled one).
"""

from __future__ import annotations

import time

import numpy as np
import torch
from bench_sac import LAYOUT, filled_replay, updates_per_s

from hybridorbit.policies.learned.sac.agent import SAC
from hybridorbit.policies.learned.sac.config import NetworkConfig, SACConfig


def main() -> int:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    rb = filled_replay(LAYOUT, 10_000)
    net = NetworkConfig(d_model=32, n_heads=4, n_res_blocks=1, hidden=128, share_encoder=True)
    plain = SAC(LAYOUT, 3, SACConfig(net=net))
    before = updates_per_s(plain, rb, 300)
    compiled = SAC(LAYOUT, 3, SACConfig(net=net))
    t0 = time.perf_counter()
    compiled.actor = torch.compile(compiled.actor)
    compiled.critic = torch.compile(compiled.critic)
    compiled.critic_targ = torch.compile(compiled.critic_targ)
    compiled.update(rb.sample(256, np.random.default_rng(0)))
    compile_s = time.perf_counter() - t0
    fast = updates_per_s(compiled, rb, 300)
    after = updates_per_s(plain, rb, 300)
    print(f"compile + first update: {compile_s:.1f} s")
    print(f"updates/s: plain {before:.1f} (before), compiled {fast:.1f}, plain {after:.1f} (after)")
    print(f"compiled / plain: {fast / (0.5 * (before + after)):.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
