"""Run controllers closed loop on a scenario set and write every result.

    python -m hybridorbit.run --filter on                      # shipped SAC, typical scenario
    python -m hybridorbit.run --policy traditional --scenario test --out runs/trad-test

Each episode goes truth -> sensors -> UKF -> policy -> CBF safety filter -> thrusters. Writes
``config.json`` (resolved), ``metrics.json`` (per episode and aggregate), per-episode
``epNNN/timeseries.npz`` and figures (3D trajectory, RTN thrust with the task timeline beside
the comparison method, element errors, distances, navigation errors).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from hybridorbit.checks import (
    BATCH_RANGE,
    check_batch,
    check_noise_scale,
    check_out_dir,
    check_seed,
)
from hybridorbit.cli.common import OneLineParser, fail
from hybridorbit.closedloop.metrics import success_interval
from hybridorbit.closedloop.registry import METHODS, SCENARIO_SETS, check_methods_available
from hybridorbit.experiments.episodes import (
    episode_flier,
    fly_and_write_episodes,
    write_run_metrics,
)
from hybridorbit.io import atomic_write_json


def build_parser() -> OneLineParser:
    p = OneLineParser(prog="python -m hybridorbit.run", description=__doc__.split("\n")[0])
    p.add_argument("--filter", choices=["on", "off"], default="on", help="CBF safety filter")
    p.add_argument(
        "--filter-weights",
        type=parse_filter_weights,
        default=None,
        metavar="R,T,N",
        help="the filter's deviation weights on the radial, along-track and normal command, "
        "three numbers > 0 (default 1,10,1, what training uses; other values judge a policy "
        "behind a filter it was not trained with)",
    )
    p.add_argument("--policy", choices=list(METHODS), default="sac")
    p.add_argument("--scenario", choices=SCENARIO_SETS, default="typical")
    p.add_argument(
        "--cdm",
        type=Path,
        default=None,
        metavar="FILE",
        help="fly one real conjunction from a CCSDS CDM instead of --scenario",
    )
    p.add_argument(
        "--lead-orbits",
        type=float,
        default=1.0,
        help="with --cdm: start this many orbits before TCA, (0, 10]",
    )
    p.add_argument("--episodes", type=int, default=None, help="first N missions of the set")
    p.add_argument(
        "--batch",
        type=int,
        default=1,
        help=f"most episodes flown at once in lockstep, {list(BATCH_RANGE)} (1: one at a time)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="scenario-set and sensor-noise seed, [0, 2**32 - 1]"
    )
    p.add_argument(
        "--noise",
        type=float,
        default=1.0,
        help="x default sensor noise, [0, 100] (0: the sensors' minimum noise floor)",
    )
    p.add_argument("--checkpoint", default=None, help="learned policy file (default: shipped)")
    p.add_argument(
        "--compare",
        default="traditional",
        help="method drawn beside this one in the thrust figure ('none' to skip)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--out", type=Path, default=None, help="output folder")
    return p


def _print_summary(method: str, scenario: str, episodes: list[dict], flt: str) -> None:
    succ = [e["success"] for e in episodes]
    lo, hi = success_interval(succ)
    print(f"\n{method} on {scenario} (filter {flt}): {len(episodes)} episode(s)")
    print(f"  success            {np.mean(succ) * 100:6.1f} %   (95% CI {lo:.2f}-{hi:.2f})")
    dv = np.array([e["dv_total_m_s"] for e in episodes])
    lb = np.array([e["dv_lower_bound_m_s"] for e in episodes])
    print(
        f"  Delta-v            {dv.mean():7.1f} +- {dv.std(ddof=1) if dv.size > 1 else 0:.1f} m/s"
    )
    print(f"  lower bound        {lb.mean():7.1f} m/s   (ratio {np.mean(dv / lb):.2f})")
    for key, label, unit in (
        ("e_pos_m", "E_pos", "m"),
        ("e_vel_m_s", "E_vel", "m/s"),
        ("decision_p50_ms", "decision p50", "ms"),
        ("decision_p99_ms", "decision p99", "ms"),
        ("estimator_p50_ms", "estimator p50", "ms"),
    ):
        vals = np.array([e[key] for e in episodes], dtype=float)
        print(f"  {label:<18} {np.nanmean(vals):9.3g} {unit}")
    print(f"  keep-out breaches  {sum(e['keepout_violations'] for e in episodes)}")
    print(f"  filter active      {sum(e['filter_interventions'] for e in episodes)} decisions")
    reasons: dict[str, int] = {}
    for e in episodes:
        reasons[e["reason"]] = reasons.get(e["reason"], 0) + 1
    print(f"  end reasons        {reasons}")


def parse_filter_weights(text: str) -> tuple[float, float, float]:
    """--filter-weights "R,T,N" as three floats (argparse's ``type``: parsed once, at the edge).

    :raises argparse.ArgumentTypeError: not three finite numbers > 0.
    """
    allowed = "allowed: three comma-separated numbers > 0, e.g. 1,10,1"
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"got {text!r}; {allowed}") from None
    if len(values) != 3 or not all(math.isfinite(v) and v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"got {text!r}; {allowed}")
    return values[0], values[1], values[2]


def filter_weights(args: Any) -> tuple[float, float, float]:
    """The filter's (R, T, N) deviation weights: --filter-weights, or the default.

    :raises ValueError: --filter-weights given with --filter off.
    """
    from hybridorbit.closedloop.parts import AVOIDANCE_WEIGHTS_RTN

    if args.filter_weights is None:
        return AVOIDANCE_WEIGHTS_RTN
    if args.filter == "off":
        raise ValueError("--filter-weights: must come with --filter on (no filter to weight)")
    return args.filter_weights


def _check_flags(args: Any, compare: str | None, out: Path) -> tuple[Any, Any]:
    """Every flag checked before the first write (a bad value must not leave a config.json or a
    half-made run folder behind); returns the CDM record and its mission with --cdm, else Nones.

    :raises ValueError, FileNotFoundError, ImportError: the one-line reason.
    """

    check_noise_scale("--noise", args.noise)
    check_seed("--seed", args.seed)
    filter_weights(args)
    if args.episodes is not None and args.episodes < 1:
        raise ValueError(f"--episodes: got {args.episodes}, allowed integers >= 1")
    check_batch("--batch", args.batch)
    if compare is not None and compare not in METHODS:
        raise ValueError(f"--compare: unknown policy {compare!r}")
    check_out_dir("--out", out)
    check_methods_available([args.policy], args.checkpoint)
    if compare is not None:
        check_methods_available([compare])
    if args.cdm is None:
        return None, None
    from hybridorbit.conjunction.cdm import read_cdm
    from hybridorbit.mission.from_cdm import mission_from_cdm

    if not 0.0 < args.lead_orbits <= 10.0:
        raise ValueError(f"--lead-orbits: got {args.lead_orbits}, allowed (0, 10]")
    record = read_cdm(args.cdm)
    return record, mission_from_cdm(record, lead_orbits=args.lead_orbits)


def _episode_setups(args: Any, compare: str | None) -> tuple[Any, Any | None]:
    """This run's episode setup and the comparison method's (same filter, noise and seed)."""
    from hybridorbit.closedloop import parts as experiment

    setup = experiment.EpisodeSetup(
        method=args.policy,
        filter_on=args.filter == "on",
        noise_scale=args.noise,
        seed=args.seed,
        checkpoint=args.checkpoint,
        filter_weights_rtn=filter_weights(args),
    )
    if compare is None:
        return setup, None
    return setup, experiment.EpisodeSetup(
        method=compare,
        filter_on=setup.filter_on,
        noise_scale=args.noise,
        seed=args.seed,
        filter_weights_rtn=setup.filter_weights_rtn,
    )


def _print_cdm_outcome(record: Any, episode: dict) -> None:
    c = episode["cdm"]
    print(
        f"  conjunction {record.message_id}: miss {c['miss_cdm_m']:.1f} m -> "
        f"{c['miss_flown_m']:.1f} m, Pc {c['pc_cdm_geometry']:.3g} -> {c['pc_flown']:.3g} "
        f"(the CDM's covariances at TCA)"
    )
    if "pc_method" in c:
        print(
            f"  Pc by {c['pc_method']} (the auto choice): {c['pc_before']:.3g} -> "
            f"{c['pc_after']:.3g}; {c['pc_method_reason']}"
        )


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from hybridorbit.closedloop import parts as experiment

    compare = None if args.compare in ("none", args.policy) else args.compare
    scenario = args.scenario if args.cdm is None else f"cdm-{args.cdm.stem}"
    out = args.out or experiment.default_out_dir(args.policy, scenario, args.seed)
    # Before the checks: the CDM reader logs values it reads although odd (one line each).
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        record, cdm_mission = _check_flags(args, compare, out)
    except (ValueError, FileNotFoundError, ImportError) as exc:
        return fail(str(exc))

    setup, compare_setup = _episode_setups(args, compare)
    n_total = 1 if cdm_mission is not None else experiment.scenario_size(args.scenario, args.seed)
    n = min(args.episodes or n_total, n_total)
    config = {
        "setup": asdict(setup),
        "scenario": scenario,
        "cdm": None if args.cdm is None else str(args.cdm),
        "episodes": n,
        "compare": compare,
        "command": " ".join(["python -m hybridorbit.run", *(argv or sys.argv[1:])]),
    }
    try:
        atomic_write_json(out / "config.json", config)
    except OSError as exc:  # what check_out_dir cannot see (read-only mount, quota, ...)
        return fail(f"--out {out}: cannot write: {exc}")
    t_start = time.perf_counter()
    episodes = fly_and_write_episodes(
        episode_flier(args.scenario, scenario, cdm_mission),
        setup,
        n,
        out,
        record=record,
        figures=not args.no_figures,
        compare_setup=compare_setup,
        desc=f"{args.policy} {scenario}",
        batch=args.batch,
    )
    write_run_metrics(out, args, scenario, episodes, time.perf_counter() - t_start)
    _print_summary(args.policy, scenario, episodes, args.filter)
    if record is not None:
        _print_cdm_outcome(record, episodes[0])
    print(f"\nresults in {out}/ (config.json, metrics.json, ep*/timeseries.npz, ep*/*.png)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
