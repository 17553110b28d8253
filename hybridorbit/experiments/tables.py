"""The paper's tables from sweep episode records: Markdown + CSV, the paired tests and the
success-vs-noise plot (the engine of `python -m hybridorbit.tables`), and the headline table:
one row per method flown, the README's results table and ``benchmarks/closed_loop_summary.csv``
(`headline_rows`, `write_headline_csv`, `headline_markdown`, `write_headline_markdown`)."""

from __future__ import annotations

import csv
import io
import json
import logging
import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hybridorbit.closedloop.metrics import (
    is_bad_end,
    paired_one_tailed_t,
    success_interval,
    summarize,
)
from hybridorbit.io import atomic_write, atomic_write_text
from hybridorbit.mission.scenarios import base_set

log = logging.getLogger(__name__)


# What the paper reports for its SAC agent on the 20-sequence test set (table 1); the other rows
# of the paper's tables were not given to this project, so they print as "-".
PAPER_TABLE1 = {"sac": {"success": 0.96, "dv_mean": 154.3, "dv_std": 12.7, "decision_ms": 8.5}}


PAIRED_REFERENCES = ("hybrid", "sac")
"""Methods whose Delta-v is t-tested (paired, one-tailed) against every other method."""


PAIRED_SUCCESS = (
    ("hybrid", "hybrid_zero"),
    ("hybrid", "traditional"),
    ("hybrid", "classic"),
    ("sac", "classic"),
    ("sac", "sb3_sac"),
)
"""Pairs whose strict success is compared per sequence (exact McNemar): what the learned planner
adds to its own zero-planner ablation and to the traditional method, the two learned
controllers against the best classic plan, and our SAC against Stable-Baselines3's."""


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


_GROUP_FIELDS = ("method", "scenario", "filter", "noise", "knobs")
"""The fields of `_group_key`, in its order: the first columns of every per-group row."""


def _grouped(records: Sequence[dict]) -> dict[tuple, list[dict]]:
    """Records by `_group_key` (method, scenario, filter, noise, knobs)."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for rec in records:
        groups[_group_key(rec)].append(rec)
    return groups


def _complete_and_safe(rec: dict) -> bool:
    """The looser criterion (the environment's training flag): every transfer done by its
    deadline, no object inside d_safe, no bad end; the maintain corridor is not judged."""
    return (
        bool(rec["transfer_done"])
        and rec["keepout_violations"] == 0
        and not is_bad_end(str(rec["reason"]))
    )


def summary_rows(records: Sequence[dict]) -> list[dict]:
    """One row per (method, scenario, filter, noise, knobs) group with aggregate figures."""
    groups = _grouped(records)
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
                **dict(zip(_GROUP_FIELDS, key, strict=True)),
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


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pairs (a succeeded where b failed,
    and the reverse): the binomial test of ``a_only`` out of ``a_only + b_only`` at 1/2."""
    n = a_only + b_only
    if n == 0:
        return 1.0
    k = min(a_only, b_only)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def _episodes_by_group(records: Sequence[dict]) -> list[tuple[tuple, dict[str, dict[int, dict]]]]:
    """(group (scenario, filter, noise, knobs), method -> mission index -> record), groups in
    a fixed order: what the paired tests pair."""
    by_group: dict[tuple, dict[str, dict[int, dict]]] = defaultdict(lambda: defaultdict(dict))
    for rec in records:
        key = _group_key(rec)
        by_group[key[1:]][key[0]][rec["job"]["index"]] = rec
    return sorted(by_group.items(), key=lambda kv: str(kv[0]))


def paired_success_tests(records: Sequence[dict], a: str, b: str) -> list[dict]:
    """Exact McNemar tests of strict success, ``a`` against ``b``, per group (scenario, filter,
    noise, knobs) over the sequences both flew."""
    out = []
    for group, methods in _episodes_by_group(records):
        if a not in methods or b not in methods:
            continue
        common = sorted(set(methods[a]) & set(methods[b]))
        pairs = [(bool(methods[a][i]["success"]), bool(methods[b][i]["success"])) for i in common]
        a_only = sum(x and not y for x, y in pairs)
        b_only = sum(y and not x for x, y in pairs)
        out.append(
            {
                "scenario": group[0],
                "filter": group[1],
                "noise": group[2],
                "knobs": group[3],
                "a": a,
                "b": b,
                "n_pairs": len(pairs),
                "both": sum(x and y for x, y in pairs),
                "a_only": a_only,
                "b_only": b_only,
                "neither": sum(not x and not y for x, y in pairs),
                "p_two_sided": mcnemar_exact(a_only, b_only),
            }
        )
    return out


PAIRED_COLUMNS = (
    "method reference scenario filter noise knobs n_pairs success_diff p_success dv_diff_m_s p_dv"
).split()
"""Columns of `paired_rows` (benchmarks/closed_loop_paired.csv)."""

PAIRED_REFERENCE = "traditional"
"""Every method is paired against it; the hybrid also against its zero-planner ablation."""


def paired_rows(records: Sequence[dict]) -> list[dict]:
    """Every method against `PAIRED_REFERENCE` (and ``hybrid`` against ``hybrid_zero``) on the
    sequences both flew, per (scenario, filter, noise, knobs): the success-rate difference with
    its exact McNemar p (two-sided), and the mean Delta-v difference [m/s] with the two-sided
    Wilcoxon signed-rank p (scipy; 1.0 when every pair is tied)."""
    from scipy import stats

    out = []
    for group, methods in _episodes_by_group(records):
        pairs = [(m, PAIRED_REFERENCE) for m in sorted(methods) if m != PAIRED_REFERENCE]
        pairs += [("hybrid", "hybrid_zero")]
        for a, b in pairs:
            if a not in methods or b not in methods:
                continue
            common = sorted(set(methods[a]) & set(methods[b]))
            if not common:
                continue
            sa = [bool(methods[a][i]["success"]) for i in common]
            sb = [bool(methods[b][i]["success"]) for i in common]
            a_only = sum(x and not y for x, y in zip(sa, sb, strict=True))
            b_only = sum(y and not x for x, y in zip(sa, sb, strict=True))
            da = np.array([methods[a][i]["dv_total_m_s"] for i in common], dtype=float)
            db = np.array([methods[b][i]["dv_total_m_s"] for i in common], dtype=float)
            diff = da - db
            p_dv = 1.0 if not np.any(diff != 0.0) else float(stats.wilcoxon(da, db).pvalue)
            out.append(
                {
                    "method": a,
                    "reference": b,
                    "scenario": group[0],
                    "filter": group[1],
                    "noise": group[2],
                    "knobs": group[3],
                    "n_pairs": len(common),
                    "success_diff": (sum(sa) - sum(sb)) / len(common),
                    "p_success": mcnemar_exact(a_only, b_only),
                    "dv_diff_m_s": float(np.mean(diff)),
                    "p_dv": p_dv,
                }
            )
    return out


FAILURE_COLUMNS = (
    "method scenario filter noise knobs n failed corridor keep_out transfer thrust_limits bad_end"
).split()
"""Columns of `failure_rows`."""


def failure_rows(records: Sequence[dict]) -> list[dict]:
    """Per (method, scenario, filter, noise, knobs): the episodes that failed strict success and
    how many of them broke each objective (one episode can break several, so the objective
    columns may sum past ``failed``): the maintain corridor left, an object inside its d_safe,
    a transfer not reached, a thrust-limit or no-thrust-window penalty, and an episode ended by
    collision, altitude floor, empty tank, a missed deadline or an error. Which objective broke
    first, and why: `first_break_rows`; this is the count."""
    groups = _grouped(records)
    out = []
    for key, recs in sorted(groups.items(), key=lambda kv: str(kv[0])):
        failed = [r for r in recs if not r["success"]]
        pen = [r.get("constraint_penalties") or {} for r in failed]
        out.append(
            {
                **dict(zip(_GROUP_FIELDS, key, strict=True)),
                "n": len(recs),
                "failed": len(failed),
                "corridor": sum(bool(r.get("left_corridor")) for r in failed),
                "keep_out": sum(int(r.get("keepout_violations", 0)) > 0 for r in failed),
                "transfer": sum(not r.get("transfer_done", True) for r in failed),
                "thrust_limits": sum(any(v != 0.0 for v in p.values()) for p in pen),
                "bad_end": sum(is_bad_end(str(r.get("reason", ""))) for r in failed),
            }
        )
    return out


FIRST_BREAK_COLUMNS = (
    "method scenario filter noise knobs failed recorded corridor keep_out transfer "
    "thrust_limits bad_end not_reproduced causes"
).split()
"""Columns of `first_break_rows`."""


def first_break_rows(records: Sequence[dict]) -> list[dict]:
    """Per group with failed episodes that carry a break record (``first_break``, written by
    `hybridorbit.closedloop.breaks.first_break`): how many of them broke each objective FIRST,
    how many did not fail again when re-flown for the record (``not_reproduced``), and the
    causes of the first break, most frequent first ("corridor/i burn filter N 9": the
    inclination corridor, broken by the safety filter's N thrust in the orbit before).
    Records without the key (flown before it existed) count only in ``failed``."""
    from hybridorbit.closedloop.breaks import OBJECTIVES, cause_label

    groups = _grouped(records)
    out = []
    for key, recs in sorted(groups.items(), key=lambda kv: str(kv[0])):
        failed = [r for r in recs if not r["success"]]
        recorded = [r for r in failed if isinstance(r.get("first_break"), dict)]
        if not recorded:
            continue
        firsts = [r["first_break"].get("first") for r in recorded]
        counts = dict.fromkeys(OBJECTIVES, 0)
        causes: dict[str, int] = defaultdict(int)
        for f in firsts:
            if not f:
                continue
            counts[f["objective"]] += 1
            element = (
                f"/{f['element']}" if f.get("element") and f["objective"] == "corridor" else ""
            )
            causes[f"{f['objective']}{element} {cause_label(f)}"] += 1
        ranked = sorted(causes.items(), key=lambda kv: (-kv[1], kv[0]))
        out.append(
            {
                **dict(zip(_GROUP_FIELDS, key, strict=True)),
                "failed": len(failed),
                "recorded": len(recorded),
                **counts,
                "not_reproduced": sum(1 for f in firsts if not f),
                "causes": "; ".join(f"{c} {n}" for c, n in ranked),
            }
        )
    return out


def write_paired_csv(records: Sequence[dict], path: Path) -> Path:
    """`paired_rows` as CSV at ``path``, atomically."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=PAIRED_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in paired_rows(records):
        writer.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()})
    return atomic_write_text(path, buf.getvalue())


_TABLE1_COLUMNS = [
    c for c in _COLUMNS if c not in ("scenario", "noise", "knobs", "dv_ci95", "filter_relaxations")
]


_TABLE2_COLUMNS = (
    "method scenario filter n success_rate success_ci95 complete_safe_rate corridor_exits "
    "dv_mean_m_s dv_std_m_s dv_over_bound keepout_violations"
).split()


_OTHER_COLUMNS = (
    "method scenario filter noise knobs n success_rate success_ci95 complete_safe_rate "
    "corridor_exits dv_mean_m_s keepout_violations filter_relaxations"
).split()


_TEST_COLUMNS = ["scenario", "filter", "noise", "knobs", "a", "b", "n_pairs", "t", "p_one_tailed"]


_MCNEMAR_COLUMNS = (
    "scenario filter noise knobs a b n_pairs both a_only b_only neither p_two_sided"
).split()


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
        r
        for r in rows
        if base_set(r["scenario"]) == "test" and r["knobs"] == "nominal" and r["noise"] == 1.0
    ]
    gen_rows = [r for r in rows if base_set(r["scenario"]) in ("high-perturbation", "new-threat")]
    other = [r for r in rows if r not in test_rows and r not in gen_rows]
    # Paired against every other method: the learned controllers' Delta-v claims.
    tests = [t for ref in PAIRED_REFERENCES for t in paired_tests(records, reference=ref)]
    success_tests = [t for a, b in PAIRED_SUCCESS for t in paired_success_tests(records, a, b)]
    failures = [r for r in failure_rows(records) if r["failed"]]
    first_breaks = first_break_rows(records)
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
        (
            "Paired exact McNemar tests of strict success (a_only: a met every objective, b not)",
            success_tests,
            success_tests,
            _MCNEMAR_COLUMNS,
        ),
        (
            "Failed episodes by broken objective (an episode can break several)",
            failures,
            failures,
            FAILURE_COLUMNS,
        ),
        (
            "Failed episodes by the objective broken first, and its cause (causes: objective"
            "/element, then burn SOURCE AXIS for the thrust of the orbit before, estimate or "
            "drift; hybridorbit.closedloop.breaks)",
            first_breaks,
            first_breaks,
            FIRST_BREAK_COLUMNS,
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


# --- the headline table: one row per method, the README's and closed_loop_summary.csv's ---

HEADLINE_SETS = (
    ("test", "test", 1.0, "test"),
    ("high_perturbation", "high-perturbation", 1.0, "high-perturbation"),
    ("new_threat", "new-threat", 1.0, "new-threat"),
    ("test_noise8", "test", 8.0, "test, 8x noise"),
)
"""(CSV prefix, scenario set, sensor-noise scale, Markdown heading) of the success columns."""

HEADLINE_ORDER = (
    "traditional",
    "hybrid_zero",
    "hybrid",
    "classic",
    "traditional_smc",
    "mpc",
    "lqr",
    "smc",
    "sac",
    "sb3_sac",
    "ddpg",
    "coast",
)
"""Row order: the classic plan and the hybrid built on it first, the keepers, the end-to-end
learned agents, then the do-nothing reference; any other method follows alphabetically."""

HEADLINE_COLUMNS = [
    "method",
    "filter",
    *(
        f"{prefix}_{field}"
        for prefix, *_ in HEADLINE_SETS
        for field in ("n", "success", "ci_low", "ci_high")
    ),
    "dv_test_mean_m_s",
    "dv_test_std_m_s",
    "dv_test_over_floor",
    "decision_p50_ms",
    "keepout_test",
]
"""The columns of ``benchmarks/closed_loop_summary.csv``: numbers at the precision the README
prints them (success and its Wilson 95 % interval 2 decimals, Delta-v 1, the ratio to the floor
and decision time 2); a set not flown is an empty cell."""

HEADLINE_BEGIN = "<!-- headline:begin -->"
HEADLINE_END = "<!-- headline:end -->"


def _headline_key(method: str, flt: str) -> tuple:
    rank = HEADLINE_ORDER.index(method) if method in HEADLINE_ORDER else len(HEADLINE_ORDER)
    return (rank, method, flt != "on")


def headline_rows(rows: Sequence[dict]) -> list[dict]:
    """One row per (method, filter) flown on any headline set (nominal knobs), from
    `summary_rows`: strict success with n and its Wilson interval per set, Delta-v on test (mean,
    std, mean ratio to each episode's floor), the median decision time over the test episodes
    and the keep-out entries on test. Values are strings at the printed precision; "" where the
    set was not flown."""
    cells: dict[tuple[str, str], dict[str, dict]] = defaultdict(dict)
    for r in rows:
        if r["knobs"] != "nominal":
            continue
        for prefix, scenario, noise, _ in HEADLINE_SETS:
            if base_set(r["scenario"]) == scenario and float(r["noise"]) == noise:
                # A set and its -200 extension in one folder: the larger sample is the row's.
                held = cells[(r["method"], r["filter"])].get(prefix)
                if held is None or int(r["n"]) > int(held["n"]):
                    cells[(r["method"], r["filter"])][prefix] = r
    out = []
    for method, flt in sorted(cells, key=lambda k: _headline_key(*k)):
        sets = cells[(method, flt)]
        row = {c: "" for c in HEADLINE_COLUMNS}
        row["method"], row["filter"] = method, flt
        for prefix, *_ in HEADLINE_SETS:
            if prefix in sets:
                r = sets[prefix]
                lo, hi = (float(x) for x in r["success_ci95"].strip("[]").split(","))
                row[f"{prefix}_n"] = str(int(r["n"]))
                row[f"{prefix}_success"] = f"{r['success_rate']:.2f}"
                row[f"{prefix}_ci_low"] = f"{lo:.2f}"
                row[f"{prefix}_ci_high"] = f"{hi:.2f}"
        if "test" in sets:
            t = sets["test"]
            row["dv_test_mean_m_s"] = f"{t['dv_mean_m_s']:.1f}"
            row["dv_test_std_m_s"] = f"{t['dv_std_m_s']:.1f}"
            row["dv_test_over_floor"] = f"{t['dv_over_bound']:.2f}"
            row["decision_p50_ms"] = f"{t['decision_p50_ms']:.2f}"
            row["keepout_test"] = str(int(t["keepout_violations"]))
        out.append(row)
    return out


def headline_csv(headline: Sequence[dict]) -> str:
    """The headline rows as CSV text (``HEADLINE_COLUMNS``)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=HEADLINE_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(headline)
    return buf.getvalue()


def write_headline_csv(headline: Sequence[dict], path: Path) -> Path:
    """Write the headline rows as CSV at ``path``, atomically."""
    return atomic_write_text(path, headline_csv(headline))


def _success_cell(row: dict, prefix: str) -> str:
    if not row[f"{prefix}_success"]:
        return "-"
    return f"{row[f'{prefix}_success']} [{row[f'{prefix}_ci_low']}, {row[f'{prefix}_ci_high']}]"


def _n_cell(row: dict) -> str:
    ns = [row[f"{prefix}_n"] or "-" for prefix, *_ in HEADLINE_SETS]
    flown = {n for n in ns if n != "-"}
    return flown.pop() if len(flown) == 1 else " / ".join(ns)


def headline_table(headline: Sequence[dict]) -> str:
    """The headline rows as the README's Markdown table."""
    head = [
        "method",
        "filter",
        "n",
        *(f"{title}" for *_, title in HEADLINE_SETS),
        "Delta-v on test [m/s] (x floor)",
        "decision p50 [ms]",
        "keep-out entries on test",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in headline:
        dv = "-"
        if row["dv_test_mean_m_s"]:
            dv = (
                f"{row['dv_test_mean_m_s']} +- {row['dv_test_std_m_s']} "
                f"({row['dv_test_over_floor']})"
            )
        cells = [
            row["method"],
            row["filter"],
            _n_cell(row),
            *(_success_cell(row, prefix) for prefix, *_ in HEADLINE_SETS),
            dv,
            row["decision_p50_ms"] or "-",
            row["keepout_test"] or "-",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _mcnemar_table(records: Sequence[dict]) -> str:
    """Exact McNemar of strict success for the `PAIRED_SUCCESS` pairs on the headline sets."""
    lines = []
    for a, b in PAIRED_SUCCESS:
        tests: dict[tuple[str, float], dict] = {}
        for t in paired_success_tests(records, a, b):
            key = (base_set(t["scenario"]), float(t["noise"]))
            if t["filter"] == "on" and t["knobs"] == "nominal":
                if key not in tests or t["n_pairs"] > tests[key]["n_pairs"]:
                    tests[key] = t
        cells = []
        for _, scenario, noise, _ in HEADLINE_SETS:
            found = tests.get((scenario, noise))
            cells.append(
                "-"
                if found is None
                else f"{found['a_only']} / {found['b_only']} of {found['n_pairs']}, "
                f"p = {found['p_two_sided']:.2g}"
            )
        if any(c != "-" for c in cells):
            lines.append(f"| {a} vs {b} | " + " | ".join(cells) + " |")
    if not lines:
        return ""
    head = ["exact McNemar on strict success: a only / b only, two-sided p"]
    head += [title for *_, title in HEADLINE_SETS]
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head), *lines])


def headline_markdown(records: Sequence[dict], command: str) -> str:
    """The README's results block, between `HEADLINE_BEGIN` and `HEADLINE_END`: the command
    that wrote it, the headline table and the paired success tests."""
    rows = summary_rows(records)
    parts = [
        HEADLINE_BEGIN,
        f"<!-- written by `{command}`; edit the run or the engine, not this block -->",
        "",
        f"    {command}",
        "",
        headline_table(headline_rows(rows)),
    ]
    mcnemar = _mcnemar_table(records)
    if mcnemar:
        parts += ["", mcnemar]
    parts.append(HEADLINE_END)
    return "\n".join(parts) + "\n"


def splice_block(
    text: str, block: str, begin: str = HEADLINE_BEGIN, end: str = HEADLINE_END
) -> str:
    """``text`` with the part from ``begin`` to ``end`` (and the newline after it) replaced by
    ``block``; ValueError when the markers are missing or out of order."""
    start = text.find(begin)
    stop = text.find(end)
    if start < 0 or stop < start:
        raise ValueError(f"no {begin} ... {end} block to replace")
    stop += len(end)
    if text[stop : stop + 1] == "\n":
        stop += 1
    return text[:start] + block + text[stop:]


def _write_block(path: Path, block: str, begin: str, end: str) -> Path:
    """Write ``block`` at ``path`` atomically: into the marked block of an existing file that
    has ``begin`` (README.md, docs/RESULTS.md), else as the whole file."""
    if path.exists() and begin in (old := path.read_text()):
        return atomic_write_text(path, splice_block(old, block, begin, end))
    return atomic_write_text(path, block)


def write_headline_markdown(records: Sequence[dict], path: Path, command: str) -> Path:
    """Write `headline_markdown` at ``path`` (into its headline block when it has one)."""
    return _write_block(path, headline_markdown(records, command), HEADLINE_BEGIN, HEADLINE_END)


TABLES_BEGIN = "<!-- tables:begin -->"
TABLES_END = "<!-- tables:end -->"


def block_markers(name: str) -> tuple[str, str]:
    """The begin and end markers of the block called ``name`` (``tables``: `TABLES_BEGIN`)."""
    if not name.replace("-", "").replace("_", "").isalnum():
        raise ValueError(f"block name {name!r}: letters, digits, '-' and '_' only")
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def tables_markdown(records: Sequence[dict], command: str, block: str = "tables") -> str:
    """Every table of `write_tables`' tables.md as a block for a document whose sections are
    "##" (so the tables' headings become "###"), between the markers of ``block``
    (`block_markers`), with the command that wrote it."""
    begin, end = block_markers(block)
    sections = _markdown_sections(summary_rows(records), records)
    parts = [
        begin,
        f"<!-- written by `{command}`; edit the run or the engine, not this block -->",
        "",
        f"    {command}",
        "",
        "\n\n".join("#" + s for s in sections),
        end,
    ]
    return "\n".join(parts) + "\n"


def write_tables_markdown(
    records: Sequence[dict], path: Path, command: str, block: str = "tables"
) -> Path:
    """Write `tables_markdown` at ``path`` (into its ``block`` when it has one)."""
    begin, end = block_markers(block)
    return _write_block(path, tables_markdown(records, command, block), begin, end)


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
