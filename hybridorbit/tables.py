"""The paper's tables from sweep episode records: Markdown + CSV, and the success-vs-noise plot.

    python -m hybridorbit.tables runs/sweep      # every episode file under runs/sweep/episodes

(each ``hybridorbit.sweep`` run writes the tables of its own jobs; this rebuilds them over every
episode stored in a folder, e.g. after several sweeps into the same ``--out``).
"""

from __future__ import annotations

import csv
import io
import json
import logging
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hybridorbit.io import atomic_write, atomic_write_text
from hybridorbit.metrics import paired_one_tailed_t, success_interval, summarize

log = logging.getLogger(__name__)

# What the paper reports for its SAC agent on the 20-sequence test set (table 1); the other rows
# of the paper's tables were not given to this project, so they print as "-".
PAPER_TABLE1 = {"sac": {"success": 0.96, "dv_mean": 154.3, "dv_std": 12.7, "decision_ms": 8.5}}

PAIRED_REFERENCES = ("hybrid", "sac")
"""Methods whose Delta-v is t-tested (paired, one-tailed) against every other method."""

_COLUMNS = [
    "method",
    "scenario",
    "filter",
    "noise",
    "knobs",
    "n",
    "success_rate",
    "success_ci95",
    "complete_safe_rate",
    "corridor_exits",
    "dv_mean_m_s",
    "dv_std_m_s",
    "dv_ci95",
    "dv_lower_bound_m_s",
    "dv_over_bound",
    "e_pos_m",
    "e_vel_m_s",
    "decision_p50_ms",
    "decision_p99_ms",
    "keepout_violations",
    "filter_interventions",
    "filter_relaxations",
]


def _group_key(rec: dict) -> tuple:
    job = rec["job"]
    knobs = "_".join(f"{k}={v:g}" for k, v in job["knobs"]) or "nominal"
    flt = "on" if job["filter_on"] else "off"
    return (job["method"], job["scenario"], flt, job["noise_scale"], knobs)


_BAD_ENDS = ("collision", "altitude_floor", "propellant_exhausted", "deadline_missed")


def _complete_and_safe(rec: dict) -> bool:
    """The looser criterion (the environment's training flag): every transfer done by its
    deadline, no object inside d_safe, no bad end; the maintain corridor is not judged."""
    return (
        bool(rec["transfer_done"])
        and rec["keepout_violations"] == 0
        and rec["reason"] not in _BAD_ENDS
    )


def summary_rows(records: Sequence[dict]) -> list[dict]:
    """One row per (method, scenario, filter, noise, knobs) group with aggregate figures."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for rec in records:
        groups[_group_key(rec)].append(rec)
    rows = []
    for key in sorted(groups, key=lambda k: tuple(str(x) for x in k)):
        recs = groups[key]
        succ = [bool(r["success"]) for r in recs]
        complete_safe = [_complete_and_safe(r) for r in recs]
        lo, hi = success_interval(succ)
        dv = summarize([r["dv_total_m_s"] for r in recs])
        bound = summarize([r["dv_lower_bound_m_s"] for r in recs])
        ratio = summarize([r["dv_total_m_s"] / r["dv_lower_bound_m_s"] for r in recs])
        rows.append(
            {
                "method": key[0],
                "scenario": key[1],
                "filter": key[2],
                "noise": key[3],
                "knobs": key[4],
                "n": len(recs),
                "success_rate": float(np.mean(succ)),
                "success_ci95": f"[{lo:.2f}, {hi:.2f}]",
                "complete_safe_rate": float(np.mean(complete_safe)),
                "corridor_exits": int(sum(bool(r["left_corridor"]) for r in recs)),
                "dv_mean_m_s": dv.mean,
                "dv_std_m_s": dv.std,
                "dv_ci95": f"[{dv.ci_low:.1f}, {dv.ci_high:.1f}]",
                "dv_lower_bound_m_s": bound.mean,
                "dv_over_bound": ratio.mean,
                "e_pos_m": summarize([r["e_pos_m"] for r in recs]).mean,
                "e_vel_m_s": summarize([r["e_vel_m_s"] for r in recs]).mean,
                "decision_p50_ms": float(np.median([r["decision_p50_ms"] for r in recs])),
                "decision_p99_ms": float(np.max([r["decision_p99_ms"] for r in recs])),
                "keepout_violations": int(sum(r["keepout_violations"] for r in recs)),
                "filter_interventions": int(sum(r["filter_interventions"] for r in recs)),
                "filter_relaxations": int(sum(r["filter_relaxations"] for r in recs)),
            }
        )
    return rows


def _fmt(value: object) -> str:
    if isinstance(value, float):
        if not np.isfinite(value):
            return "-"
        return f"{value:.3g}" if abs(value) < 10 else f"{value:.1f}"
    return str(value)


def markdown_table(rows: Sequence[dict], columns: Sequence[str]) -> str:
    """A GitHub Markdown table of ``rows`` restricted to ``columns``."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        lines.append("| " + " | ".join(_fmt(row.get(c, "-")) for c in columns) + " |")
    return "\n".join(lines)


def paired_tests(records: Sequence[dict], reference: str = "sac") -> list[dict]:
    """Paired one-tailed t-tests of Delta-v: reference method < each other method, per group."""
    by_group: dict[tuple, dict[str, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    for rec in records:
        key = _group_key(rec)
        by_group[key[1:]][key[0]][rec["job"]["index"]] = rec["dv_total_m_s"]
    out = []
    for group, methods in sorted(by_group.items(), key=lambda kv: str(kv[0])):
        if reference not in methods:
            continue
        for other, values in sorted(methods.items()):
            if other == reference:
                continue
            common = sorted(set(values) & set(methods[reference]))
            t, p = paired_one_tailed_t(
                [methods[reference][i] for i in common], [values[i] for i in common]
            )
            out.append(
                {
                    "scenario": group[0],
                    "filter": group[1],
                    "noise": group[2],
                    "knobs": group[3],
                    "a": reference,
                    "b": other,
                    "n_pairs": len(common),
                    "t": t,
                    "p_one_tailed": p,
                }
            )
    return out


_TABLE1_COLUMNS = [
    c for c in _COLUMNS if c not in ("scenario", "noise", "knobs", "dv_ci95", "filter_relaxations")
]
_TABLE2_COLUMNS = (
    "method scenario filter n success_rate success_ci95 complete_safe_rate corridor_exits "
    "dv_mean_m_s dv_std_m_s dv_over_bound keepout_violations"
).split()
_OTHER_COLUMNS = (
    "method scenario filter noise knobs n success_rate complete_safe_rate corridor_exits "
    "dv_mean_m_s keepout_violations filter_relaxations"
).split()
_TEST_COLUMNS = ["scenario", "filter", "noise", "knobs", "a", "b", "n_pairs", "t", "p_one_tailed"]


def _write_summary_csv(rows: Sequence[dict], path: Path) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=_COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def _paper_rows() -> list[dict]:
    """The paper's own table-1 figures as rows beside ours."""
    return [
        {
            "method": f"paper: {m}",
            "success_rate": v["success"],
            "dv_mean_m_s": v["dv_mean"],
            "dv_std_m_s": v["dv_std"],
            "decision_p50_ms": v["decision_ms"],
        }
        for m, v in PAPER_TABLE1.items()
    ]


def _n_text(rows: Sequence[dict]) -> str:
    """The episodes per row as a heading states them: "n = 8" or "n = 3 to 20"."""
    ns = sorted({int(r["n"]) for r in rows})
    return f"n = {ns[0]}" if len(ns) == 1 else f"n = {ns[0]} to {ns[-1]}"


def _markdown_sections(rows: Sequence[dict], records: Sequence[dict]) -> list[str]:
    """Table 1 (nominal test set, with the paper's row), table 2 (generalisation sets), every
    other group, and the paired t-tests; a section without rows is left out."""
    test_rows = [
        r for r in rows if r["scenario"] == "test" and r["knobs"] == "nominal" and r["noise"] == 1.0
    ]
    gen_rows = [r for r in rows if r["scenario"] in ("high-perturbation", "new-threat")]
    other = [r for r in rows if r not in test_rows and r not in gen_rows]
    # Paired against every other method: the learned controllers' Delta-v claims.
    tests = [t for ref in PAIRED_REFERENCES for t in paired_tests(records, reference=ref)]
    # The headings state this sweep's own n (a quick look runs fewer than the sets' 20).
    table1 = "Table 1: test set"
    if test_rows:
        table1 += f" ({_n_text(test_rows)} episodes per row; the paper's row: its 20 sequences)"
    table2 = "Table 2: generalisation sets"
    if gen_rows:
        table2 += f" ({_n_text(gen_rows)} episodes per row)"
    sections = [
        (table1, test_rows, test_rows + _paper_rows(), _TABLE1_COLUMNS),
        (table2, gen_rows, gen_rows, _TABLE2_COLUMNS),
        ("Other groups (noise and knob sweeps, filter ablations)", other, other, _OTHER_COLUMNS),
        (
            "Paired one-tailed t-tests of Delta-v (H1: a uses less than b)",
            tests,
            tests,
            _TEST_COLUMNS,
        ),
    ]
    return [
        f"## {title}\n\n" + markdown_table(shown, columns)
        for title, present, shown, columns in sections
        if present
    ]


def write_tables(records: Sequence[dict], out: Path) -> str:
    """Write summary.csv, tables.md and success_vs_noise.png under ``out``; return the Markdown."""
    rows = summary_rows(records)
    _write_summary_csv(rows, out / "summary.csv")
    text = "\n\n".join(_markdown_sections(rows, records)) + "\n"
    atomic_write_text(out / "tables.md", text)
    _plot_success_vs_noise(rows, out / "success_vs_noise.png")
    return text


def _plot_success_vs_noise(rows: Sequence[dict], path: Path) -> None:
    noises = sorted({r["noise"] for r in rows})
    if len(noises) < 2:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for (method, scenario, flt), group in _by(rows, ("method", "scenario", "filter")).items():
        pts = sorted((r["noise"], r["success_rate"]) for r in group if r["knobs"] == "nominal")
        if len(pts) > 1:
            ax.plot(*zip(*pts, strict=True), marker="o", label=f"{method} {scenario} filter {flt}")
    ax.set_xlabel("sensor noise (x default: 10 m, 0.05 m/s)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    atomic_write(path, lambda f: f.write(buf.getvalue()))


def _by(rows: Sequence[dict], keys: Sequence[str]) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        out[tuple(r[k] for k in keys)].append(r)
    return out


def read_result(path: Path) -> dict | None:
    """The episode record at ``path``; None (and a warning naming the file) when it is missing
    its content: empty, truncated or not a JSON object (a copy cut short, a full disk)."""
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        log.warning("unreadable result file %s (%s); a sweep recomputes it", path, exc)
        return None
    if not isinstance(record, dict):
        log.warning("result file %s holds no JSON object; a sweep recomputes it", path)
        return None
    return record


def read_records(folder: Path) -> list[dict]:
    """Every readable episode record under ``folder/episodes`` (a sweep's ``--out``), sorted by
    path; unreadable files (an interrupted write) are skipped with `read_result`'s warning, as
    the sweep's resume would recompute them."""
    records = []
    for path in sorted((folder / "episodes").rglob("*.json")):
        rec = read_result(path)
        if rec is not None and "job" in rec:
            records.append(rec)
    return records


def main(argv: Sequence[str] | None = None) -> int:
    import argparse

    from hybridorbit.cli_common import fail

    p = argparse.ArgumentParser(prog="python -m hybridorbit.tables", description=__doc__)
    p.add_argument("folder", type=Path, help="a sweep's --out folder")
    args = p.parse_args(argv)
    records = read_records(args.folder)
    if not records:
        return fail(f"folder: no episode records under {args.folder / 'episodes'}")
    print(write_tables(records, args.folder))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
