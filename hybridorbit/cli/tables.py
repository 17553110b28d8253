"""The paper's tables from sweep episode records: Markdown + CSV, and the success-vs-noise plot.

    python -m hybridorbit.tables runs/sweep      # every episode file under runs/sweep/episodes

(each ``hybridorbit.cli.sweep`` run writes the tables of its own jobs; this rebuilds them over every
episode stored in a folder, e.g. after several sweeps into the same ``--out``).

The headline table (one row per method: strict success with n and its Wilson interval on test,
high-perturbation, new-threat and test at 8x noise, Delta-v on test, decision time) is what the
README shows and ``benchmarks/closed_loop_summary.csv`` holds; both, and docs/RESULTS.md's
tables, are written from one run:

    python -m hybridorbit.tables runs/sweep_v10 --summary-csv benchmarks/closed_loop_summary.csv \\
        --headline-md README.md --tables-md docs/RESULTS.md

``--headline-md`` replaces the block between ``<!-- headline:begin -->`` and
``<!-- headline:end -->`` in a file that has one, and writes the block as the whole file
otherwise; ``--tables-md`` does the same with every table of tables.md and the
``<!-- tables:begin -->`` / ``<!-- tables:end -->`` block (docs/RESULTS.md). Every file is
written atomically.
"""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from pathlib import Path

from hybridorbit.experiments.tables import (
    block_markers,
    headline_rows,
    read_records,
    summary_rows,
    write_headline_csv,
    write_headline_markdown,
    write_paired_csv,
    write_tables,
    write_tables_markdown,
)


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    from hybridorbit.cli.common import OneLineParser, fail

    p = OneLineParser(
        prog="python -m hybridorbit.tables",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("folder", type=Path, help="a sweep's --out folder")
    p.add_argument(
        "--summary-csv",
        type=Path,
        metavar="PATH",
        help="also write the headline table as CSV here (benchmarks/closed_loop_summary.csv)",
    )
    p.add_argument(
        "--headline-md",
        type=Path,
        metavar="PATH",
        help="also write the headline table as Markdown here: into the file's marked block "
        "when it has one (README.md), else as the whole file",
    )
    p.add_argument(
        "--tables-md",
        type=Path,
        metavar="PATH",
        help="also write every table as Markdown here: into the file's marked block when it "
        "has one (docs/RESULTS.md), else as the whole file",
    )
    p.add_argument(
        "--paired-csv",
        type=Path,
        metavar="PATH",
        help="also write every method against traditional (and hybrid against hybrid_zero) on "
        "the same sequences here: success difference with exact McNemar p, mean Delta-v "
        "difference with Wilcoxon signed-rank p (benchmarks/closed_loop_paired.csv)",
    )
    p.add_argument(
        "--block",
        default="tables",
        metavar="NAME",
        help="with --tables-md: the marked block <!-- NAME:begin --> ... <!-- NAME:end --> "
        "to write (default tables)",
    )
    args = p.parse_args(argv)
    try:
        block_markers(args.block)
    except ValueError as exc:
        return fail(f"--block: {exc}")
    records = read_records(args.folder)
    if not records:
        return fail(f"folder: no episode records under {args.folder / 'episodes'}")
    print(write_tables(records, args.folder))
    argv_used = [str(args.folder)]
    if args.summary_csv is not None:
        argv_used += ["--summary-csv", str(args.summary_csv)]
    if args.paired_csv is not None:
        argv_used += ["--paired-csv", str(args.paired_csv)]
    if args.headline_md is not None:
        argv_used += ["--headline-md", str(args.headline_md)]
    if args.tables_md is not None:
        argv_used += ["--tables-md", str(args.tables_md)]
        if args.block != "tables":
            argv_used += ["--block", args.block]
    command = shlex.join(["python", "-m", "hybridorbit.tables", *argv_used])
    if args.summary_csv is not None:
        write_headline_csv(headline_rows(summary_rows(records)), args.summary_csv)
    if args.paired_csv is not None:
        write_paired_csv(records, args.paired_csv)
    try:
        if args.headline_md is not None:
            write_headline_markdown(records, args.headline_md, command)
    except ValueError as exc:
        return fail(f"--headline-md {args.headline_md}: {exc}")
    try:
        if args.tables_md is not None:
            write_tables_markdown(records, args.tables_md, command, args.block)
    except ValueError as exc:
        return fail(f"--tables-md {args.tables_md}: {exc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
