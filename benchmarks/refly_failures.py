"""Re-fly a sweep's failed episodes to record which objective broke first and why.

    python benchmarks/refly_failures.py runs/sweep_200 runs/sweep_200_breaks

Copies every episode record of SRC into DST (same layout, ``episodes/METHOD/SCENARIO/...``);
each failed one is flown again in lockstep (`hybridorbit.closedloop.parts.run_named_episodes`,
the same mission, parts and sensor-noise draw as the sweep) and gets the re-flight's
``first_break`` record (`hybridorbit.closedloop.breaks.first_break`): its ``first`` is None when
the re-flight met every objective (the code changed since SRC was flown). Success, Delta-v and
the rest stay SRC's, so ``python -m hybridorbit.tables DST`` writes SRC's tables plus the
first-break table. Resumable: a DST record that already has ``first_break`` is kept.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from collections import defaultdict
from pathlib import Path

from hybridorbit.closedloop.parts import EpisodeSetup, run_named_episodes
from hybridorbit.experiments.tables import read_result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src", type=Path)
    p.add_argument("dst", type=Path)
    p.add_argument("--methods", nargs="*", default=None, help="only these methods' failures")
    p.add_argument("--batch", type=int, default=25, help="episodes flown in lockstep")
    args = p.parse_args(argv)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    todo: dict[tuple, list[tuple[int, Path, dict]]] = defaultdict(list)
    for path in sorted((args.src / "episodes").rglob("*.json")):
        rec = read_result(path)
        if rec is None or "job" not in rec:
            continue
        out = args.dst / path.relative_to(args.src)
        out.parent.mkdir(parents=True, exist_ok=True)
        done = read_result(out) if out.exists() else None
        if done is not None and "first_break" in done:
            continue
        job = rec["job"]
        if rec["success"] or (args.methods and job["method"] not in args.methods):
            shutil.copyfile(path, out)
            continue
        if job["knobs"] or job["noise_scale"] != 1.0 or not job["filter_on"] or job["seed"]:
            raise SystemExit(f"{path}: only nominal, noise x1, filter-on, seed-0 jobs")
        todo[(job["method"], job["scenario"])].append((int(job["index"]), out, rec))
    for (method, scenario), eps in sorted(todo.items()):
        for k in range(0, len(eps), args.batch):
            chunk = eps[k : k + args.batch]
            results = run_named_episodes(
                EpisodeSetup(method=method), scenario, [i for i, _, _ in chunk]
            )
            for (_, out, rec), res in zip(chunk, results, strict=True):
                rec = dict(rec)
                rec["first_break"] = {
                    **res.metrics["first_break"],
                    "reflown_commit": commit,
                    "reflown_success": bool(res.metrics["success"]),
                }
                out.write_text(json.dumps(rec, indent=1, default=float))
            print(method, scenario, f"{k + len(chunk)}/{len(eps)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
