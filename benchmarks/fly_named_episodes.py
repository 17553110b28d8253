"""Fly named episodes of a scenario set in lockstep and write success, Delta-v and the break
record per episode (the before/after measurements of docs/RESULTS.md, "Avoidance that keeps
the corridor").

    PYTHONPATH=CHECKOUT python benchmarks/fly_named_episodes.py METHOD SET 7,8,13 OUT.json

``PYTHONPATH`` picks the code measured (a `git archive` of the commit under test), so the
same command flies the before and the after.
"""

from __future__ import annotations

import json
import sys
import time

from hybridorbit.closedloop.parts import EpisodeSetup, run_named_episodes


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    method, scenario = args[0], args[1]
    idx = [int(x) for x in args[2].split(",")]
    t0 = time.perf_counter()
    res = run_named_episodes(EpisodeSetup(method=method), scenario, idx)
    rows = []
    for i, r in zip(idx, res, strict=True):
        m = r.metrics
        row = {
            "ep": i,
            "success": m["success"],
            "dv": m["dv_total_m_s"],
            "left_corridor": m["left_corridor"],
            "reason": m["reason"],
            "first_break": m.get("first_break"),
        }
        rows.append(row)
        print(i, row["success"], round(row["dv"], 2), row["left_corridor"], row["reason"])
    n_ok = sum(r["success"] for r in rows)
    print(f"wall {time.perf_counter() - t0:.0f} s, success {n_ok}/{len(rows)}")
    if len(args) > 3:
        with open(args[3], "w") as f:
            json.dump(rows, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
