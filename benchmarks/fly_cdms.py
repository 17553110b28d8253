"""Fly every shared CARA CDM closed loop with each policy; one markdown table row per flight.

    python benchmarks/fly_cdms.py --policies traditional hybrid --out runs/fly_cdms

Each flight is ``python -m hybridorbit.run --cdm FILE --policy P`` (our spacecraft on the
primary's state, the secondary as the debris); the row gives the miss and the auto-chosen
method's Pc before (the CDM as written) and after (the flown closest approach, the CDM's
covariances at TCA), and the Delta-v flown.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path

from hybridorbit.cli.run import main as run_main

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "cara_cdm"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policies", nargs="+", default=["traditional", "hybrid"])
    p.add_argument("--out", type=Path, default=Path("runs/fly_cdms"))
    args = p.parse_args()
    rows = [
        "| CDM | policy | method | miss CDM m | miss flown m | Pc before | Pc after | dv m/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cdm in sorted(DATA.glob("*.cdm")):
        for pol in args.policies:
            out = args.out / f"{cdm.stem[:40]}-{pol}"
            with contextlib.redirect_stdout(io.StringIO()):
                rc = run_main(["--cdm", str(cdm), "--policy", pol, "--out", str(out)])
            if rc != 0:
                rows.append(f"| {cdm.stem[:31]} | {pol} | failed (exit {rc}) | | | | | |")
                continue
            ep = json.loads((out / "metrics.json").read_text())["per_episode"][0]
            c = ep["cdm"]
            rows.append(
                f"| {cdm.stem[:31]} | {pol} | {c['pc_method']} | {c['miss_cdm_m']:.0f} | "
                f"{c['miss_flown_m']:.0f} | {c['pc_before']:.3g} | {c['pc_after']:.3g} | "
                f"{ep['dv_total_m_s']:.3f} |"
            )
            print(rows[-1], flush=True)
    (args.out / "table.md").write_text("\n".join(rows) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
