"""``python -m hybridorbit.seeds``: learned controllers across training seeds, with intervals.

    python -m hybridorbit.seeds --root runs/seedeval --train-root runs \\
        --group "sac=v6-s0,v6-s1,v6-s2" --group "sb3_sac=sb3-s0,sb3-s1,sb3-s2" \\
        --scenarios test high-perturbation new-threat --out docs/data/seeds/RESULTS_seeds.md

Each ``ROOT/SCENARIO/RUN/metrics.json`` is the output of ``python -m hybridorbit.run --out``
for one seed's checkpoint on one scenario set (closed loop: UKF and CBF filter). The report
gives, per seed, strict success with its 95 % Wilson interval and Delta-v mean and standard
deviation; across seeds, the mean of the per-seed values with a 95 % hierarchical bootstrap
interval: resample the seeds, then each drawn seed's episodes, 10,000 times (with three seeds the
seed level alone would give only three distinct means). Each interval draws from its own random
stream, keyed by the seed, the group's runs, the scenario set and the metric, so a group's
intervals do not depend on which other groups share the report or on their order. The median
seed is the one in the middle by (test success, then lower test Delta-v): the checkpoint to
ship, not the best. Where the episodes carry their Delta-v floors, a table sets each seed's
Delta-v against them: the mean ratio and the spread of the excess, beside the floors' own
spread. Where they carry the Delta-v commanded per thrust axis, a table gives its mean per
sequence along R, T and N, over the sequence and in its transfer windows. Where
``TRAIN_ROOT/RUN/summary.json`` exists, its training wall time and env steps are listed too,
and when best.pt was taken where the summary says. ``--include EARLIER.json`` copies the
groups of an earlier report (its JSON twin, on the same scenario sets) into this one as they
were computed, so that a new group sits beside runs whose checkpoints or episode files are no
longer at hand; the table says which rows were copied and from where.
The markdown and a JSON twin (``--out`` with ``.json``) are written atomically.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from hybridorbit.cli.common import OneLineParser, fail
from hybridorbit.experiments.seeds import (
    read_included,
    summarise,
    to_markdown,
)
from hybridorbit.io import atomic_write_json, atomic_write_text


def _parse_group(text: str) -> tuple[str, list[str]]:
    name, sep, runs = text.partition("=")
    run_list = [r.strip() for r in runs.split(",") if r.strip()]
    if not sep or not name.strip() or not run_list:
        raise ValueError(f"--group: got {text!r}, allowed NAME=RUN[,RUN...]")
    return name.strip(), run_list


def main(argv: Sequence[str] | None = None) -> int:
    parser = OneLineParser(prog="python -m hybridorbit.seeds", description=__doc__.split("\n")[0])
    parser.add_argument("--root", type=Path, required=True, help="ROOT/SCENARIO/RUN/metrics.json")
    parser.add_argument("--group", action="append", required=True, help="NAME=RUN[,RUN...]")
    parser.add_argument("--scenarios", nargs="+", default=["test"])
    parser.add_argument("--train-root", type=Path, default=None, help="TRAIN_ROOT/RUN/summary.json")
    parser.add_argument("--out", type=Path, required=True, help="markdown file (+ .json twin)")
    parser.add_argument(
        "--include",
        type=Path,
        action="append",
        default=[],
        metavar="EARLIER.json",
        help="copy the groups of an earlier report (JSON twin, same --scenarios)",
    )
    args = parser.parse_args(argv)
    try:
        groups = dict(_parse_group(g) for g in args.group)
        if "test" not in args.scenarios:
            raise ValueError("--scenarios: must include test (the median seed is chosen on it)")
        included = read_included(args.include, args.scenarios, groups)
        report = summarise(args.root, groups, args.scenarios, args.train_root)
        report["groups"].update(included)
    except ValueError as exc:
        return fail(str(exc))
    report["command"] = "python -m hybridorbit.seeds " + shlex.join(argv or sys.argv[1:])
    atomic_write_json(args.out.with_suffix(".json"), report)
    atomic_write_text(args.out, to_markdown(report))
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}")
    for name, group in report["groups"].items():
        print(f"{name}: median seed {group['median_seed']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
