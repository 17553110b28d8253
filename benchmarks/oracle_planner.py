"""The hybrid planner's ceiling: a hindsight oracle over constant plan offsets.

    python benchmarks/oracle_planner.py --scenarios high-perturbation new-threat \
        --noise 1 --episodes 20 [--out runs/oracle_planner]
    python benchmarks/oracle_planner.py --failures-of runs/sweep_m200 \
        --scenarios high-perturbation-200 new-threat-200 test-200 --noise 1

The hybrid's planner picks four plan offsets (`hybridorbit.policies.hybrid.ACTION_NAMES`) over
the classic plan. How much can any such choice gain? For each mission this flies the hybrid's
structure (same tracker, navigator, filter and sensor noise as ``hybrid_zero``) once per
constant action of a small set (`ACTIONS`: the zero action and one step each way on every
axis), and counts the mission a success for the oracle when ANY action succeeds on it: an
upper bound for a planner that holds one action per episode, chosen knowing the truth
(perturbation, noise draw and all). If this ceiling is close to the zero action's rate, the
action space, not the learning, is what limits the hybrid.

Printed per set: the zero action's success, each action's success, the oracle's, with Wilson
95 % intervals, and how many missions only a non-zero action saves.

``--failures-of RUN`` flies only the missions ``hybrid_zero`` failed in a sweep folder (its
per-episode records, filter on, no knobs): the zero action is in the set, so the oracle
succeeds wherever it did, and the ceiling over the whole set is (successes + missions some
action saves) / n. The zero action is flown again on those missions as a check that today's
code reproduces the run's failures. ``--setting FIELD=VALUE ...`` also flies the zero action with
those `AvoidanceConfig` fields changed: one candidate setting of the classic plan, paired against
the zero action on the same missions and noise draws. ``--reference RUN`` takes the zero
action's episodes from hybrid_zero's records in a sweep folder instead of flying them again
(the sweep flew the same missions, parts and noise draws). With ``--out`` each
action's per-episode records go to ``OUT/<scenario>-x<noise>.json`` (written atomically).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import stats

from hybridorbit.closedloop.loop import LoopConfig, run_episodes
from hybridorbit.closedloop.metrics import success_interval
from hybridorbit.closedloop.parts import (
    EpisodeSetup,
    _missions,
    build_parts,
    episode_seed,
)
from hybridorbit.estimation import BatchNavigator, NavigatorConfig
from hybridorbit.experiments.tables import mcnemar_exact
from hybridorbit.mission import EnvConfig
from hybridorbit.policies.classic.avoidance import AvoidanceConfig
from hybridorbit.policies.hybrid import ACTION_NAMES, HybridPolicy

ACTIONS: dict[str, tuple[float, ...]] = {
    "zero": (0.0, 0.0, 0.0, 0.0),
    "keep_da+": (0.5, 0.0, 0.0, 0.0),
    "keep_da-": (-0.5, 0.0, 0.0, 0.0),
    "keep_di+": (0.0, 0.5, 0.0, 0.0),
    "keep_di-": (0.0, -0.5, 0.0, 0.0),
    "margin x2": (0.0, 0.0, 1.0, 0.0),
    "margin x0.5": (0.0, 0.0, -1.0, 0.0),
    "delay +600 s": (0.0, 0.0, 0.0, 0.5),
    "delay -600 s": (0.0, 0.0, 0.0, -0.5),
}
"""Constant actions flown (4 axes in [-1, 1], `ACTION_NAMES` order)."""


def _constant(action: tuple[float, ...]):
    a = np.asarray(action, dtype=np.float64)
    return lambda obs: a


def fly(
    scenario: str,
    noise: float,
    indices: list[int],
    action: tuple[float, ...],
    seed: int = 0,
    avoidance: dict[str, object] | None = None,
) -> list[dict]:
    """Per-episode metrics of ``indices`` of ``scenario`` (set seed ``seed``) with the hybrid
    held at ``action``, its avoidance planner's settings replaced by ``avoidance``
    (`AvoidanceConfig` fields) where given."""
    setup = EpisodeSetup(method="hybrid_zero", noise_scale=noise, seed=seed)
    missions = _missions(setup, scenario, indices, ())
    shipped = HybridPolicy.from_checkpoint()
    # The shipped hybrid's config and observation layout, its planner replaced by a constant
    # (the zero action is hybrid_zero's plan exactly).
    # The setting goes in at construction: the hybrid scales the miss margin it was built with
    # at every decision, so a margin set on its avoider afterwards would be overwritten.
    settings = replace(AvoidanceConfig(), **(avoidance or {}))
    policies = [
        HybridPolicy(_constant(action), shipped.config, shipped.layout, avoidance=settings)
        for _ in missions
    ]
    parts = [
        replace(build_parts(setup, m), policy=policy)
        for m, policy in zip(missions, policies, strict=True)
    ]
    results = run_episodes(
        missions,
        parts,
        [episode_seed(setup, scenario, i) for i in indices],
        LoopConfig(env=EnvConfig(dt_s=setup.dt_s)),
        batch_navigator=BatchNavigator(len(missions), NavigatorConfig()),
    )
    return [r.metrics for r in results]


def _rate(flags: np.ndarray) -> str:
    k, n = int(flags.sum()), flags.size
    lo, hi = success_interval(list(flags))
    lo, hi = max(lo, 0.0), min(hi, 1.0)  # round-off at 0/n and n/n
    return f"{k / n:.2f} [{lo:.2f}, {hi:.2f}] ({k}/{n})"


def _write_atomic(path: Path, obj: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(obj, fh, indent=1, default=float)
    os.replace(tmp, path)


def _recorded(run: Path, scenario: str, noise: float, flag: str) -> dict[int, dict]:
    """hybrid_zero's per-episode records by mission index in a sweep folder (filter on, nominal
    knobs, set seed 0); ``flag`` names the option in the error."""
    folder = run / "episodes" / "hybrid_zero" / scenario / "filter-on" / f"noise={noise:g}"
    files = sorted((folder / "nominal").glob("seed0_ep*.json"))
    if not files:
        raise SystemExit(f"{flag}: no hybrid_zero records in {folder / 'nominal'}")
    return {int(f.stem.split("_ep")[1]): json.loads(f.read_text()) for f in files}


def _setting(text: str) -> tuple[str, object]:
    """``FIELD=VALUE`` of `AvoidanceConfig` -> (field, value of the field's type)."""
    from dataclasses import fields

    name, _, value = text.partition("=")
    types = {f.name: type(getattr(AvoidanceConfig(), f.name)) for f in fields(AvoidanceConfig)}
    if name not in types or not value:
        raise SystemExit(
            f"--setting: {text!r} is not FIELD=VALUE of AvoidanceConfig ({', '.join(types)})"
        )
    kind = types[name]
    if kind is bool:
        if value.lower() not in ("true", "false"):
            raise SystemExit(f"--setting {name}: true or false, got {value!r}")
        return name, value.lower() == "true"
    try:
        return name, kind(value)
    except ValueError:
        raise SystemExit(f"--setting {name}: not a {kind.__name__}: {value!r}") from None


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=["high-perturbation", "new-threat"])
    p.add_argument("--noise", type=float, default=1.0, help="sensor noise scale (>= 0)")
    p.add_argument("--episodes", type=int, default=20, help="first N missions of each set")
    p.add_argument(
        "--seed", type=int, default=0, help="scenario-set seed (another seed: unseen missions)"
    )
    p.add_argument("--out", type=Path, default=None, help="folder for per-episode records")
    p.add_argument(
        "--failures-of", type=Path, default=None, help="sweep folder: fly hybrid_zero's failures"
    )
    p.add_argument(
        "--actions",
        nargs="+",
        default=list(ACTIONS),
        help=f"constant actions to fly (the zero action always): {', '.join(ACTIONS)}",
    )
    p.add_argument(
        "--setting",
        nargs="+",
        default=[],
        metavar="FIELD=VALUE",
        help="also fly the zero action with these AvoidanceConfig fields changed (one "
        "candidate setting of the classic plan, e.g. filter_aware=true)",
    )
    p.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="sweep folder: take the zero action's episodes from its hybrid_zero records "
        "instead of flying them (set seed 0)",
    )
    args = p.parse_args()
    bad = [a for a in args.actions if a not in ACTIONS]
    if bad:
        p.error(f"--actions: unknown {bad} (allowed: {', '.join(ACTIONS)})")
    chosen = {"zero": ACTIONS["zero"], **{a: ACTIONS[a] for a in args.actions}}
    settings = dict(_setting(text) for text in args.setting)
    variant = "zero, " + ", ".join(f"{k}={v}" for k, v in settings.items()) if settings else None
    if (args.failures_of is not None or args.reference is not None) and args.seed != 0:
        p.error("--failures-of, --reference: the sweep records are of set seed 0 (drop --seed)")
    if not args.noise >= 0:
        p.error(f"--noise: must be >= 0, got {args.noise}")
    if not 1 <= args.episodes <= 200:
        p.error(f"--episodes: must lie in [1, 200], got {args.episodes}")
    assert len(next(iter(ACTIONS.values()))) == len(ACTION_NAMES)
    for scenario in args.scenarios:
        n_set, n_ok_before = args.episodes, 0
        indices = list(range(args.episodes))
        if args.failures_of is not None:
            recorded = _recorded(args.failures_of, scenario, args.noise, "--failures-of")
            flags = {i: bool(r["success"]) for i, r in recorded.items()}
            n_set, n_ok_before = len(flags), sum(flags.values())
            indices = sorted(i for i, ok in flags.items() if not ok)
            print(f"\n{scenario}: hybrid_zero {n_ok_before}/{n_set} in {args.failures_of}")
            if not indices:
                continue
        records = {
            name: fly(scenario, args.noise, indices, a, args.seed)
            for name, a in chosen.items()
            if not (name == "zero" and args.reference is not None)
        }
        if args.reference is not None:
            reference = _recorded(args.reference, scenario, args.noise, "--reference")
            missing = [i for i in indices if i not in reference]
            if missing:
                raise SystemExit(f"--reference: no hybrid_zero record of {scenario} #{missing[0]}")
            records = {"zero": [reference[i] for i in indices], **records}
        if variant is not None:
            records[variant] = fly(
                scenario, args.noise, indices, ACTIONS["zero"], args.seed, settings
            )
        ok = {name: np.array([bool(m["success"]) for m in r]) for name, r in records.items()}
        oracle = np.any(np.stack(list(ok.values())), axis=0)
        print(f"\n{scenario} at noise x{args.noise:g}, {len(indices)} missions")
        dv = {name: np.array([m["dv_total_m_s"] for m in r]) for name, r in records.items()}
        for name, flags in ok.items():
            only, lost_ = int((flags & ~ok["zero"]).sum()), int((~flags & ok["zero"]).sum())
            p_mc = mcnemar_exact(only, lost_)
            d = dv[name] - dv["zero"]
            p_dv = float(stats.wilcoxon(dv[name], dv["zero"]).pvalue) if np.any(d) else 1.0
            print(
                f"  {name:<13} {_rate(flags)}  vs zero: +{only} -{lost_} McNemar p={p_mc:.3g};"
                f" Delta-v {dv[name].mean():.2f} m/s ({d.mean():+.2f}, Wilcoxon p={p_dv:.3g})"
            )
        print(f"  {'oracle':<13} {_rate(oracle)}")
        saved = int((oracle & ~ok["zero"]).sum())
        lost = int((~ok["zero"]).sum())
        print(f"  missions the zero action fails: {lost}; a non-zero constant saves {saved}")
        if args.failures_of is not None:
            ceiling = [True] * (n_ok_before + saved) + [False] * (n_set - n_ok_before - saved)
            print(f"  ceiling over the set: {_rate(np.array(ceiling))}")
        if args.out is not None:
            _write_atomic(args.out / f"{scenario}-x{args.noise:g}.json", records)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
