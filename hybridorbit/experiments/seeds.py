"""Learned controllers across training seeds (the engine of `python -m hybridorbit.seeds`):
per-seed Wilson intervals, a hierarchical bootstrap across seeds, the median seed to ship,
and the report in Markdown and JSON."""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hybridorbit.closedloop.loop import TRANSFER_ELEMENTS

BOOTSTRAP_RESAMPLES = 10_000
"""Resamples of the hierarchical bootstrap."""


@dataclass(frozen=True)
class SeedResult:
    """One seed's closed-loop episodes on one scenario set."""

    run: str
    success: np.ndarray
    """Strict success per episode (bool)."""
    dv_m_s: np.ndarray
    """Delta-v per episode [m/s]."""
    missed_transfers: list[dict[str, Any]] | None = None
    """``transfer_closest`` of every transfer not reached (`hybridorbit.closedloop.loop`), or None
    where the
    results predate that record."""
    dv_floor_m_s: np.ndarray | None = None
    """Each episode's own Delta-v lower bound [m/s] (``dv_lower_bound_m_s``), or None where a
    record lacks it."""
    dv_rtn_m_s: np.ndarray | None = None
    """(episodes, 2, 3): Delta-v commanded along R, T, N over the episode (row 0) and in its
    transfer windows (row 1) [m/s] (``dv_commanded_rtn_m_s``, ``..._transfer_m_s``), or None
    where a record lacks them."""


def _reached(closest: dict[str, Any], transfer_done: bool) -> bool:
    """Whether one transfer of an episode was reached: the environment's flag where the record
    has it; in records from before it, inferred (the episode's transfers all done, or the
    closest sample inside the tolerances; a reached transfer reads 1.0-1.1 there, so this
    inference is only right for one transfer per mission, as in every shipped set)."""
    if "reached" in closest:
        return bool(closest["reached"])
    return transfer_done or not closest["worst_ratio"] > 1.0


def read_seed(root: Path, scenario: str, run: str) -> SeedResult:
    """The episodes of ``ROOT/SCENARIO/RUN/metrics.json``; ValueError naming the file."""
    path = root / scenario / run / "metrics.json"
    try:
        per_episode = json.loads(path.read_text())["per_episode"]
        success = np.array([bool(e["success"]) for e in per_episode])
        dv = np.array([float(e["dv_total_m_s"]) for e in per_episode])
        missed = None
        floor = None
        if per_episode and all("dv_lower_bound_m_s" in e for e in per_episode):
            floor = np.array([float(e["dv_lower_bound_m_s"]) for e in per_episode])
        rtn = None
        keys = ("dv_commanded_rtn_m_s", "dv_commanded_rtn_transfer_m_s")
        if per_episode and all(k in e for e in per_episode for k in keys):
            rtn = np.array([[e[k] for k in keys] for e in per_episode], dtype=np.float64)
        if per_episode and all("transfer_closest" in e for e in per_episode):
            missed = [
                closest
                for e in per_episode
                for closest in e["transfer_closest"]
                if not _reached(closest, bool(e["transfer_done"]))
            ]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a readable run result ({exc})") from None
    if success.size == 0:
        raise ValueError(f"{path}: no episodes")
    return SeedResult(run, success, dv, missed, floor, rtn)


def missed_transfer_summary(missed: list[dict[str, Any]] | None) -> dict[str, Any] | None:
    """Count, median closest worst ratio and the binding element's counts of missed transfers."""
    if missed is None:
        return None
    binding = {name: sum(m["binding"] == name for m in missed) for name in TRANSFER_ELEMENTS}
    # A transfer whose window never opened (the episode ended first) has no closest sample.
    worst = [m["worst_ratio"] for m in missed if np.isfinite(m["worst_ratio"])]
    return {
        "missed": len(missed),
        "median_worst_ratio": float(np.median(worst)) if worst else float("nan"),
        "binding": binding,
    }


def floor_summary(result: SeedResult) -> dict[str, float] | None:
    """Delta-v against each episode's own floor: the mean ratio, the standard deviation of the
    excess (Delta-v - floor) and of the floors themselves [m/s]. A set whose floors spread by
    sigma_f caps how small the Delta-v spread can be; the excess's spread is the controller's
    own. None without the floors."""
    floor = result.dv_floor_m_s
    if floor is None or floor.size < 2 or not np.all(floor > 0):
        return None
    return {
        "dv_ratio_mean": float(np.mean(result.dv_m_s / floor)),
        "dv_excess_std_m_s": float(np.std(result.dv_m_s - floor, ddof=1)),
        "floor_std_m_s": float(np.std(floor, ddof=1)),
    }


def axis_summary(result: SeedResult) -> dict[str, list[float]] | None:
    """Mean Delta-v commanded along R, T, N per episode, over the episode and in its transfer
    windows [m/s]; None without the records."""
    if result.dv_rtn_m_s is None:
        return None
    mean = result.dv_rtn_m_s.mean(axis=0)
    return {"episode": mean[0].tolist(), "transfer": mean[1].tolist()}


def hierarchical_bootstrap(
    samples: Sequence[np.ndarray], rng: np.random.Generator, n_resamples: int = BOOTSTRAP_RESAMPLES
) -> tuple[float, float]:
    """95 % interval of the mean over seeds of the per-seed mean: seeds resampled with
    replacement, then each drawn seed's values resampled with replacement."""
    n_seeds = len(samples)
    n_draws = n_resamples * n_seeds
    # Row s: n_draws independent within-seed resample means of seed s; draw j of resample b
    # uses column b * n_seeds + j, so a seed drawn twice gets two independent resamples.
    within = np.stack([x[rng.integers(0, x.size, (n_draws, x.size))].mean(axis=1) for x in samples])
    drawn = rng.integers(0, n_seeds, n_draws)
    means = within[drawn, np.arange(n_draws)].reshape(n_resamples, n_seeds).mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def interval_rng(seed: int, runs: Sequence[str], scenario: str, metric: str) -> np.random.Generator:
    """The random stream of one interval: a function of its own cell only (crc32 is stable
    across processes, unlike ``hash``)."""
    key = "\x1f".join([*runs, scenario, metric]).encode()
    return np.random.default_rng([seed, zlib.crc32(key)])


def median_seed(test_results: Sequence[SeedResult]) -> str:
    """The run in the middle by (test success, then lower Delta-v); the lower middle of an even
    count."""
    ranked = sorted(test_results, key=lambda r: (r.success.mean(), -r.dv_m_s.mean()))
    return ranked[(len(ranked) - 1) // 2].run


def training_totals(train_root: Path | None, run: str) -> dict[str, float] | None:
    """wall_s, steps and updates from ``TRAIN_ROOT/RUN/summary.json`` (the SAC, SB3 and hybrid
    trainers write it), and best_steps / best_updates, when best.pt was taken, where the summary
    says (the SAC trainer's, since v13); None without a root or a summary, a key left out where
    it is null."""
    if train_root is None:
        return None
    path = train_root / run / "summary.json"
    if not path.is_file():
        return None
    summary = json.loads(path.read_text())
    keys = ("wall_s", "steps", "updates")
    totals = {k: float(summary[k]) for k in keys if isinstance(summary.get(k), int | float)}
    best = summary.get("best") or {}
    for key, name in (("step", "best_steps"), ("updates", "best_updates")):
        if isinstance(best.get(key), int | float):
            totals[name] = float(best[key])
    return totals


def summarise(
    root: Path,
    groups: dict[str, list[str]],
    scenarios: Sequence[str],
    train_root: Path | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Per-seed and across-seed statistics of every group on every scenario set."""
    from hybridorbit.closedloop.metrics import success_interval

    report: dict[str, Any] = {"scenarios": list(scenarios), "groups": {}}
    for name, runs in groups.items():
        group: dict[str, Any] = {"runs": runs, "per_seed": {}, "across_seeds": {}}
        for scenario in scenarios:
            results = [read_seed(root, scenario, run) for run in runs]
            group["per_seed"][scenario] = [
                {
                    "run": r.run,
                    "episodes": int(r.success.size),
                    "success": float(r.success.mean()),
                    "success_ci95": success_interval(r.success.tolist()),
                    "dv_mean_m_s": float(r.dv_m_s.mean()),
                    "dv_std_m_s": float(np.std(r.dv_m_s, ddof=1)) if r.dv_m_s.size > 1 else 0.0,
                    "missed_transfers": missed_transfer_summary(r.missed_transfers),
                    "dv_against_floor": floor_summary(r),
                    "dv_commanded_rtn": axis_summary(r),
                }
                for r in results
            ]
            group["across_seeds"][scenario] = {
                "success_mean": float(np.mean([r.success.mean() for r in results])),
                "success_ci95": hierarchical_bootstrap(
                    [r.success.astype(float) for r in results],
                    interval_rng(seed, runs, scenario, "success"),
                ),
                "dv_mean_m_s": float(np.mean([r.dv_m_s.mean() for r in results])),
                "dv_ci95_m_s": hierarchical_bootstrap(
                    [r.dv_m_s for r in results], interval_rng(seed, runs, scenario, "dv")
                ),
            }
            if scenario == "test":
                group["median_seed"] = median_seed(results)
        group["training"] = {run: training_totals(train_root, run) for run in runs}
        report["groups"][name] = group
    return report


def read_included(
    paths: Sequence[Path], scenarios: Sequence[str], names: Collection[str]
) -> dict[str, dict[str, Any]]:
    """The groups of the earlier reports ``paths`` (JSON twins), unchanged, each marked with the
    file and the command that made it; read before the new groups are summarised, so a bad file
    is refused before the bootstrap runs. ValueError names the file when it is missing, is not a
    report, covers other scenario sets than ``scenarios`` or repeats a group's name (one of
    ``names``, the new groups, or of an earlier file)."""
    included: dict[str, dict[str, Any]] = {}
    for path in paths:
        if not path.is_file():
            raise ValueError(f"--include {path}: no such file")
        try:
            earlier = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"--include {path}: not JSON ({exc.msg})") from None
        if not isinstance(earlier, dict) or not isinstance(earlier.get("groups"), dict):
            raise ValueError(f"--include {path}: not a seeds report (no groups)")
        if earlier.get("scenarios") != list(scenarios):
            raise ValueError(
                f"--include {path}: its scenarios {earlier.get('scenarios')} differ from "
                f"--scenarios {list(scenarios)}"
            )
        for name, group in earlier["groups"].items():
            if name in names or name in included:
                raise ValueError(f"--include {path}: group {name!r} is already in the report")
            included[name] = {
                **group,
                "included_from": str(path),
                "included_command": earlier.get("command", ""),
            }
    return included


def _fmt_ci(ci: Sequence[float], digits: int) -> str:
    return f"[{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def to_markdown(report: dict[str, Any]) -> str:
    """The report as markdown tables, one row per seed and one across seeds per group."""
    scenarios = report["scenarios"]
    preamble = [f"Generated by `{report['command']}`.", ""] if report.get("command") else []
    head = "| controller | seed | " + " | ".join(
        f"{s}: strict success [95 % CI] | {s}: Delta-v mean +- std [m/s]" for s in scenarios
    )
    lines = [*preamble, head + " |", "|---|---|" + "---|---|" * len(scenarios)]
    for name, group in report["groups"].items():
        for i, run in enumerate(group["runs"]):
            cells = []
            for s in scenarios:
                row = group["per_seed"][s][i]
                cells.append(f"{row['success']:.2f} {_fmt_ci(row['success_ci95'], 2)}")
                cells.append(f"{row['dv_mean_m_s']:.1f} +- {row['dv_std_m_s']:.1f}")
            mark = " (median seed)" if group.get("median_seed") == run else ""
            lines.append(f"| {name} | {run}{mark} | " + " | ".join(cells) + " |")
        cells = []
        for s in scenarios:
            across = group["across_seeds"][s]
            cells.append(f"**{across['success_mean']:.2f}** {_fmt_ci(across['success_ci95'], 2)}")
            cells.append(f"{across['dv_mean_m_s']:.1f} {_fmt_ci(across['dv_ci95_m_s'], 1)}")
        n_runs = len(group["runs"])
        label = f"across {n_runs} seeds" if n_runs > 1 else "1 seed (episodes only)"
        lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
    included = [(n, g) for n, g in report["groups"].items() if g.get("included_from")]
    if included:
        lines += ["", "Rows copied unchanged from earlier reports:", ""]
        lines += [f"- {n}: `{g['included_from']}` (`{g['included_command']}`)" for n, g in included]
    lines += _missed_transfer_lines(report)
    lines += _floor_lines(report)
    lines += _axis_lines(report)
    training = [
        (name, run, t)
        for name, group in report["groups"].items()
        for run, t in group["training"].items()
        if t
    ]
    if training:
        # best.pt's own counters: in a warm start the first validation scores the parent, so
        # a best.pt taken after a handful of updates is the parent, not the fine-tune.
        lines += [
            "",
            "| controller | seed | training wall time [s] | env steps | updates "
            "| best.pt at: env steps / updates |",
        ]
        lines.append("|---|---|---|---|---|---|")
        for name, run, t in training:
            steps, updates = (f"{t[k]:,.0f}" if k in t else "-" for k in ("steps", "updates"))
            best = (
                f"{t['best_steps']:,.0f} / {t['best_updates']:,.0f}"
                if "best_steps" in t and "best_updates" in t
                else "-"
            )
            lines.append(
                f"| {name} | {run} | {t.get('wall_s', math.nan):,.0f} | {steps} | {updates} "
                f"| {best} |"
            )
    return "\n".join(lines) + "\n"


def _per_seed_records(
    report: dict[str, Any], key: str
) -> list[tuple[str, dict[str, Any], str, Any]]:
    """(group name, per-seed row, set, row[key]) for every per-seed row that holds ``key`` (rows
    from reports made before a record existed hold None or lack it, and are left out)."""
    return [
        (name, row, s, row[key])
        for name, group in report["groups"].items()
        for s in report["scenarios"]
        for row in group["per_seed"][s]
        if row.get(key) is not None
    ]


def _missed_transfer_lines(report: dict[str, Any]) -> list[str]:
    """Per seed and set: the transfers missed, how near they came and what held them back."""
    rows = []
    for name, row, s, m in _per_seed_records(report, "missed_transfers"):
        binding = " / ".join(str(m["binding"][k]) for k in TRANSFER_ELEMENTS)
        worst = f"{m['median_worst_ratio']:.1f}" if m["missed"] else "-"
        rows.append(f"| {name} | {row['run']} | {s} | {m['missed']} | {worst} | {binding} |")
    if not rows:
        return []
    return [
        "",
        "Missed transfers: at the decision where the transfer came nearest its target, each "
        "element's error in units of its tolerance; the worst of the three (median over the "
        "missed transfers) and which element it was (a / e / i).",
        "",
        "| controller | seed | set | transfers missed | median worst error [x tol] "
        "| binding a / e / i |",
        "|---|---|---|---|---|---|",
        *rows,
    ]


def _floor_lines(report: dict[str, Any]) -> list[str]:
    """Per seed and set: Delta-v against each episode's own floor (rows from reports made before
    the floors were read are left out)."""
    rows = [
        f"| {name} | {row['run']} | {s} | {f['dv_ratio_mean']:.2f} | {row['dv_std_m_s']:.1f} | "
        f"{f['dv_excess_std_m_s']:.1f} | {f['floor_std_m_s']:.1f} |"
        for name, row, s, f in _per_seed_records(report, "dv_against_floor")
    ]
    if not rows:
        return []
    return [
        "",
        "Delta-v against each sequence's own floor (impulsive optimal-split transfer + drag "
        "make-up + smallest avoidance impulse): the mean ratio, the spread of Delta-v, of its "
        "excess over the floor, and of the floors themselves (the set's own spread).",
        "",
        "| controller | seed | set | Delta-v / floor, mean | Delta-v std [m/s] "
        "| excess std [m/s] | floor std [m/s] |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]


def _axis_lines(report: dict[str, Any]) -> list[str]:
    """Per seed and set: where the Delta-v goes, by thrust axis (rows from reports made before
    the records are left out)."""
    rows = []
    for name, row, s, axes in _per_seed_records(report, "dv_commanded_rtn"):
        cells = [" / ".join(f"{v:.1f}" for v in axes[k]) for k in ("episode", "transfer")]
        rows.append(f"| {name} | {row['run']} | {s} | {cells[0]} | {cells[1]} |")
    if not rows:
        return []
    return [
        "",
        "Delta-v commanded along each thrust axis, mean per sequence (sum of |u_i| F_max / m dt; "
        "a burn's Delta-v is the norm, so the three add up to more than the total): over the "
        "sequence and in its transfer windows. Radial thrust barely changes a or i and changes "
        "e at half the along-track rate: an efficient transfer has little of it.",
        "",
        "| controller | seed | set | R / T / N [m/s] | in transfers R / T / N [m/s] |",
        "|---|---|---|---|---|",
        *rows,
    ]
