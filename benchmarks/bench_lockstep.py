"""Wall time of the closed loop flown in lockstep (N episodes, one batched truth simulator)
against the same episodes flown one at a time, in the same process.

    python benchmarks/bench_lockstep.py [--method traditional] [--scenario test] [--n 20]

Prints milliseconds per episode-step for both and their ratio, and checks that every member
gave its sequential episode's success, end reason and steps, with the largest relative Delta-v
difference. Batched today: the truth, the navigator, and the learned actors of one checkpoint
(one forward); the classic policies and the filter run one member at a time.
"""

from __future__ import annotations

import argparse
import time

from hybridorbit.closedloop.parts import EpisodeSetup, run_named_episode, run_named_episodes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--method", default="traditional")
    p.add_argument("--scenario", default="test")
    p.add_argument("--n", type=int, default=20)
    args = p.parse_args()
    setup = EpisodeSetup(method=args.method)
    indices = list(range(args.n))
    t0 = time.perf_counter()
    alone = [run_named_episode(setup, args.scenario, i).metrics for i in indices]
    t_alone = time.perf_counter() - t0
    t0 = time.perf_counter()
    batched = [r.metrics for r in run_named_episodes(setup, args.scenario, indices)]
    t_batch = time.perf_counter() - t0
    steps = sum(m["steps"] for m in alone)
    same_flags = all(
        (a["success"], a["reason"], a["steps"]) == (b["success"], b["reason"], b["steps"])
        for a, b in zip(alone, batched, strict=True)
    )
    dv_rel = max(
        abs(a["dv_total_m_s"] - b["dv_total_m_s"]) / max(a["dv_total_m_s"], 1.0)
        for a, b in zip(alone, batched, strict=True)
    )
    print(f"{args.method} on {args.scenario}, {args.n} episodes, {steps} episode-steps")
    print(f"  one at a time : {t_alone / steps * 1e3:7.3f} ms per episode-step")
    print(f"  lockstep N={args.n:<3d}: {t_batch / steps * 1e3:7.3f} ms per episode-step")
    print(f"  lockstep / one at a time: {t_batch / t_alone:.2f}")
    print(
        f"  same success, end reason, steps: {same_flags}; largest Delta-v difference {dv_rel:.1e}"
    )


if __name__ == "__main__":
    main()
