"""3D-Nc batched over events against the per-event loop, and every method's CPU time.

    python benchmarks/bench_pc.py [--repeat N]

Uses NASA CARA's 27 shared CDMs (``../shared/data/cara_cdm``); prints CPU seconds of one call
of :func:`hybridorbit.conjunction.nc3d.nc3d_batch` on all 27 events, of 27 calls with one
event each, their ratio, and the largest difference between the two results (they must agree
to round-off), then CPU seconds of every method of ``collision_probability_batch`` on the 27
and the 2D-Nc / 3D-Nc CPU ratio. ``--data`` points at another copy of the CDM folder.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from hybridorbit.conjunction import collision_probability_batch, conjunction_arrays
from hybridorbit.conjunction.cdm import read_cdm
from hybridorbit.conjunction.nc3d import nc3d_batch

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "cara_cdm"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=1, help="timing repeats (best of)")
    p.add_argument("--mc", action="store_true", help="also time Monte Carlo (slow)")
    p.add_argument("--data", type=Path, default=DATA, help=f"CARA CDM folder (default {DATA})")
    args = p.parse_args()
    data = args.data
    rows = list(csv.DictReader((data / "expected_pc.csv").open()))
    recs = [read_cdm(data / f"{r['Conjunction_ID']}.cdm") for r in rows]
    a = [np.stack(x) for x in zip(*[conjunction_arrays(c) for c in recs], strict=True)]
    hbr = np.array([c.hbr_m for c in recs])
    best_b = best_l = np.inf
    for _ in range(args.repeat):
        t0 = time.process_time()
        batch = nc3d_batch(*a, hbr).pc
        best_b = min(best_b, time.process_time() - t0)
        t0 = time.process_time()
        loop = np.array(
            [nc3d_batch(*(x[i : i + 1] for x in a), hbr[i : i + 1]).pc[0] for i in range(len(recs))]
        )
        best_l = min(best_l, time.process_time() - t0)
    dev = float(np.max(np.abs(batch / loop - 1.0)))
    print(
        f"3D-Nc, {len(recs)} events: batched {best_b:.2f} s CPU, per-event loop {best_l:.2f} s CPU,"
    )
    print(f"  loop / batched = {best_l / best_b:.2f}x; max |batched/loop - 1| = {dev:.1e}")
    methods = ["foster", "circle", "elrod", "nc3d", "nc2d", "maxpc_dilution", "maxpc", "auto"] + (
        ["mc"] if args.mc else []
    )
    cpu: dict[str, float] = {}
    for m in methods:
        t0 = time.process_time()
        collision_probability_batch(*a, hbr, m)
        cpu[m] = time.process_time() - t0
        print(f"  {m:<15} all {len(recs)}: {cpu[m]:7.2f} s CPU")
    print(f"  every method above: {sum(cpu.values()):.2f} s CPU")
    print(f"  2D-Nc / 3D-Nc CPU = {cpu['nc2d'] / cpu['nc3d']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
