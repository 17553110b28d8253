"""Fly a run's episodes and write what each produced (the engine of `python -m hybridorbit.run`):
time series, metrics, figures, and the run's aggregate."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from hybridorbit.closedloop.metrics import aggregate
from hybridorbit.io import atomic_write_json, atomic_write_npz

SUMMARY_KEYS = (
    "dv_total_m_s",
    "dv_lower_bound_m_s",
    "dv_ratio_to_bound",
    "e_pos_m",
    "e_vel_m_s",
    "decision_p50_ms",
    "decision_p99_ms",
    "estimator_p50_ms",
    "smoothness_tv",
    "filter_interventions",
    "keepout_violations",
    "nav_position_error_rms_m",
)


def _add_cdm_metrics(metrics: dict, record: Any, series: dict) -> None:
    """Miss and Pc before (the CDM as written) and after (the flown trajectory).

    ``pc_before``/``pc_after`` use one method, the one "auto" picks for the CDM (Foster where
    the 2D assumptions hold, else 3D-Nc), both on the CDM's covariances at TCA; ``pc_cdm_geometry``
    and ``pc_flown`` stay Foster's.
    """
    from hybridorbit.conjunction import collision_probability, conjunction_arrays
    from hybridorbit.conjunction.probability import foster_pc
    from hybridorbit.mission.from_cdm import flown_encounter, flown_states

    flown = flown_encounter(record, series)
    before = collision_probability(*conjunction_arrays(record), record.hbr_m, "auto")
    if before.method == "foster":
        pc_after = flown["pc"]
    else:
        p, s = flown_states(series, flown["t_ca_s"])
        after = collision_probability(
            p[:3],
            p[3:],
            record.primary.cov_eci,
            s[:3],
            s[3:],
            record.secondary.cov_eci,
            record.hbr_m,
            before.method,
        )
        pc_after = after.pc
    metrics["cdm"] = {
        "message_id": record.message_id,
        "miss_cdm_m": float(np.linalg.norm(record.r_rel_m)),
        "pc_cdm_geometry": float(
            foster_pc(record.r_rel_m, record.v_rel_m_s, record.cov_pos_combined_eci, record.hbr_m)
        ),
        "pc_cdm_file": record.pc_cdm,
        "miss_flown_m": flown["miss_m"],
        "pc_flown": flown["pc"],
        "t_ca_flown_s": flown["t_ca_s"],
        "pc_method": before.method,
        "pc_method_reason": before.reason,
        "pc_before": before.pc,
        "pc_after": float(pc_after),
    }


def episode_flier(scenario_set: str, scenario: str, cdm_mission: Any) -> Callable[..., Any]:
    """``fly(setup, indices) -> [EpisodeResult]``: the set's missions ``indices`` (several in
    lockstep, one alone: the sequential loop), or the CDM mission once per index."""
    from hybridorbit.closedloop import parts as experiment

    def fly(episode_setup: experiment.EpisodeSetup, indices: Sequence[int]) -> list[Any]:
        if cdm_mission is None:
            if len(indices) > 1:
                return experiment.run_named_episodes(episode_setup, scenario_set, indices)
            return [experiment.run_named_episode(episode_setup, scenario_set, i) for i in indices]
        return [
            experiment.run_mission(
                episode_setup, cdm_mission, experiment.episode_seed(episode_setup, scenario, i)
            )
            for i in indices
        ]

    return fly


def _write_episode_figures(
    result: Any, ep_dir: Path, fly: Callable, index: int, compare_setup: Any | None
) -> None:
    """The episode's figures; with a comparison method, that method's series flown and kept too."""
    from hybridorbit.experiments.figures import write_episode_figures

    comparison = None
    if compare_setup is not None:
        (other,) = fly(compare_setup, [index])
        atomic_write_npz(ep_dir / f"timeseries_{compare_setup.method}.npz", **other.series)
        comparison = other.series
    write_episode_figures(result.series, ep_dir, comparison=comparison)


def fly_and_write_episodes(
    fly: Callable,
    setup: Any,
    n: int,
    out: Path,
    *,
    record: Any | None,
    figures: bool,
    compare_setup: Any | None,
    desc: str,
    batch: int = 1,
) -> list[dict]:
    """Fly episodes 0..n-1 in lockstep units of ``batch``, writing each one's series, metrics
    and figures as its unit ends; their metrics.

    :param record: the CDM conjunction (its before/after numbers join the metrics), or None.
    """
    episodes = []
    with tqdm(total=n, desc=desc, unit="ep") as bar:
        for start in range(0, n, batch):
            indices = list(range(start, min(start + batch, n)))
            for index, result in zip(indices, fly(setup, indices), strict=True):
                if record is not None:
                    _add_cdm_metrics(result.metrics, record, result.series)
                ep_dir = out / f"ep{index:03d}"
                atomic_write_npz(ep_dir / "timeseries.npz", **result.series)
                atomic_write_json(ep_dir / "metrics.json", result.metrics)
                episodes.append(result.metrics)
                if figures:
                    _write_episode_figures(result, ep_dir, fly, index, compare_setup)
                bar.update(1)
    return episodes


def write_run_metrics(
    out: Path, args: Any, scenario: str, episodes: list[dict], wall_time_s: float
) -> None:
    """metrics.json: the run's aggregate over its episodes and every episode's metrics."""
    summary = {
        "method": args.policy,
        "scenario": scenario,
        "filter": args.filter,
        "episodes": len(episodes),
        "success_rate": float(np.mean([e["success"] for e in episodes])),
        "aggregate": aggregate(episodes, SUMMARY_KEYS),
        "wall_time_s": wall_time_s,
        "per_episode": episodes,
    }
    atomic_write_json(out / "metrics.json", summary)
