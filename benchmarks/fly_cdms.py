"""Fly every shared CARA CDM closed loop with each policy; one CSV row per flight, and the
markdown table of docs/CONJUNCTION.md rendered from that CSV.

    python benchmarks/fly_cdms.py --policies traditional hybrid --out runs/fly_cdms

Each flight is ``python -m hybridorbit.run --cdm FILE --policy P --no-figures --compare none``
(our spacecraft on the primary's state, the secondary as the debris; the avoidance planner
decides on the auto method with the CDM's covariances); the row gives the miss and the
auto-chosen method's Pc before (the CDM as written) and after (the flown closest approach, the
CDM's covariances at TCA), and the Delta-v flown. Writes ``OUT/flights.csv``, copies it to
``--csv`` (default benchmarks/fly_cdms.csv) and splices the table into ``--doc`` (default
docs/CONJUNCTION.md) between its ``fly_cdms`` markers. ``--from-csv`` only re-renders the doc
from the CSV.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
from pathlib import Path

from hybridorbit.cli.run import main as run_main
from hybridorbit.experiments.cdm_flights import flight_row, read_csv, write_csv, write_doc

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "cara_cdm"
COMMAND = "python benchmarks/fly_cdms.py --policies traditional hybrid --out runs/fly_cdms"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policies", nargs="+", default=["traditional", "hybrid"])
    p.add_argument("--out", type=Path, default=Path("runs/fly_cdms"))
    p.add_argument("--data", type=Path, default=DATA, help="folder of *.cdm")
    p.add_argument("--csv", type=Path, default=REPO / "benchmarks" / "fly_cdms.csv")
    p.add_argument("--doc", type=Path, default=REPO / "docs" / "CONJUNCTION.md")
    p.add_argument("--from-csv", action="store_true", help="re-render --doc from --csv only")
    args = p.parse_args()
    if args.from_csv:
        write_doc(read_csv(args.csv), args.doc, COMMAND)
        return 0
    rows = []
    for cdm in sorted(args.data.glob("*.cdm")):
        for pol in args.policies:
            out = args.out / f"{cdm.stem[:40]}-{pol}"
            argv = ["--cdm", str(cdm), "--policy", pol, "--out", str(out)]
            with contextlib.redirect_stdout(io.StringIO()):
                rc = run_main([*argv, "--no-figures", "--compare", "none"])
            if rc != 0:
                raise SystemExit(f"{cdm.name} {pol}: run failed (exit {rc})")
            ep = json.loads((out / "metrics.json").read_text())["per_episode"][0]
            rows.append(flight_row(cdm.stem, pol, ep))
            print(rows[-1], flush=True)
    flights = write_csv(rows, args.out / "flights.csv")
    shutil.copyfile(flights, args.csv)
    write_doc(rows, args.doc, COMMAND)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
