"""Figure 4.1: training curves (episode return and Delta-v per episode) with the fuel-decay fit.

The paper summarises fuel learning by fitting

    dV(n) = dV0 exp(-k n) + dV_inf                                   (paper section 4.1)

to the total Delta-v of episode n. ``k`` (per episode) says how fast the agent learns to save
fuel; the drop is reported as the relative gap between the fitted start dV(0) = dV0 + dV_inf and
the asymptote dV_inf, ``drop = dV0 / (dV0 + dV_inf)``.

With a curriculum the Delta-v per episode jumps when a stage adds transfers, so the fit is made on
the episodes of one stage (by default the last stage reached, counted from the stage's first
episode); the plot shows every episode and marks the stage changes.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DeltaVFit:
    """Least-squares fit of dV(n) = dV0 exp(-k n) + dV_inf."""

    dv0_mps: float
    """Amplitude dV0 of the decaying part [m/s]."""
    k_per_episode: float
    """Decay rate k [1/episode]."""
    dv_inf_mps: float
    """Asymptote dV_inf [m/s]."""
    drop_fraction: float
    """(dV(0) - dV_inf) / dV(0) = dV0 / (dV0 + dV_inf); nan if dV(0) <= 0."""
    n_episodes: int
    """Episodes used in the fit."""
    stage: int | None
    """Curriculum stage whose episodes were fitted (None: all episodes)."""
    converged: bool
    """False when curve_fit failed and the numbers are a flat fallback (k = 0)."""
    plateau_seen: bool = False
    """k n >= 2: the data cover most of the decay, so dV_inf is measured rather than
    extrapolated (with k n < 2 the asymptote, and the drop, are an extrapolation)."""


def dv_model(n: Array, dv0: float, k: float, dv_inf: float) -> Array:
    """dV(n) = dV0 exp(-k n) + dV_inf (vectorised over n)."""
    return dv0 * np.exp(-k * n) + dv_inf


def fit_dv_decay(dv_mps: Array, stage: int | None = None) -> DeltaVFit:
    """Fit ``dv_model`` to per-episode Delta-v (episode index n = 0, 1, ...) with scipy.

    :param dv_mps: total Delta-v of consecutive episodes [m/s], shape (n,), n >= 4.
    :param stage: recorded in the result (which stage the episodes belong to).
    """
    from scipy.optimize import curve_fit

    y = np.asarray(dv_mps, dtype=float).reshape(-1)
    y = y[np.isfinite(y)]
    n = np.arange(y.size, dtype=float)
    if y.size < 4:
        raise ValueError(f"dv_mps has {y.size} finite episodes; the fit needs >= 4")
    head = float(np.mean(y[: max(1, y.size // 10)]))
    tail = float(np.mean(y[-max(1, y.size // 10) :]))
    p0 = (head - tail, 3.0 / y.size, tail)
    # k >= 0 keeps the model a decay (or flat); dV0 may be negative if fuel use grows. The
    # amplitude and asymptote are kept within a few data ranges: on a nearly linear curve
    # (k n << 1) they would otherwise run off to +-infinity together.
    span = max(float(np.ptp(y)), 1e-6)
    lo, hi = float(np.min(y)), max(float(np.max(y)), 1e-6)
    # Delta-v is non-negative, so is its asymptote.
    bounds = ([-3.0 * span, 0.0, max(0.0, lo - 2.0 * span)], [3.0 * span, 10.0, hi + 2.0 * span])
    p0 = (
        float(np.clip(p0[0], bounds[0][0], bounds[1][0])),
        float(np.clip(p0[1], 1e-9, 10.0)),
        float(np.clip(p0[2], bounds[0][2], bounds[1][2])),
    )
    try:
        popt, _ = curve_fit(dv_model, n, y, p0=p0, bounds=bounds, maxfev=20_000)
        dv0, k, dv_inf = (float(p) for p in popt)
        converged = bool(np.all(np.isfinite(popt)))
    except (RuntimeError, ValueError) as exc:
        logger.warning("dV fit did not converge (%s); reporting a flat fit", exc)
        dv0, k, dv_inf, converged = 0.0, 0.0, float(np.mean(y)), False
    start = dv0 + dv_inf
    drop = dv0 / start if start > 0 else math.nan
    plateau = bool(converged and k * y.size >= 2.0)
    return DeltaVFit(dv0, k, dv_inf, drop, int(y.size), stage, converged, plateau)


def read_episode_log(path: str | os.PathLike[str]) -> dict[str, Array]:
    """Columns of the training CLI's ``episodes.csv`` as float arrays (reason dropped)."""
    cols: dict[str, list[float]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            for key, value in row.items():
                if key == "reason" or key is None:
                    continue
                try:
                    cols.setdefault(key, []).append(float(value))
                except (TypeError, ValueError):
                    cols.setdefault(key, []).append(math.nan)
    return {k: np.asarray(v, dtype=float) for k, v in cols.items()}


def _smooth(y: Array, width: int) -> Array:
    if y.size < width or width <= 1:
        return y
    kernel = np.ones(width) / width
    core = np.convolve(y, kernel, mode="valid")
    pad = np.full(width - 1, np.nan)
    return np.concatenate([pad, core])


def plot_training_curves(
    episodes_csv: str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    fit_stage: int | None = -1,
    title: str = "Training (figure 4.1)",
) -> DeltaVFit | None:
    """Write figure 4.1 (PNG/PDF by suffix) from an ``episodes.csv`` and return the dV fit.

    :param episodes_csv: the training CLI's per-episode log (columns step, stage, return, dv,
        success, ...).
    :param out_path: image file to write.
    :param fit_stage: stage whose episodes are fitted; -1 = the last stage reached; None = all.
    :return: the fit, or None when too few episodes were logged to fit.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = read_episode_log(episodes_csv)
    ret = cols.get("return", np.zeros(0))
    dv = cols.get("dv", np.zeros(0))
    stage = cols.get("stage", np.ones_like(ret))
    n = np.arange(ret.size)

    fit: DeltaVFit | None = None
    chosen: int | None = None
    mask = np.ones(ret.size, dtype=bool)
    if fit_stage is not None and stage.size:
        chosen = int(np.nanmax(stage)) if fit_stage == -1 else int(fit_stage)
        mask = stage == chosen
        if mask.sum() < 10:
            chosen, mask = None, np.ones(ret.size, dtype=bool)
    if mask.sum() >= 4:
        fit = fit_dv_decay(dv[mask], stage=chosen)

    fig, (ax_r, ax_v) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    width = max(1, ret.size // 50)
    ax_r.plot(n, ret, ".", ms=2, alpha=0.35, color="tab:blue", label="episode")
    ax_r.plot(n, _smooth(ret, width), "-", color="tab:blue", label=f"mean of {width}")
    ax_r.set_ylabel("episode return")
    ax_v.plot(n, dv, ".", ms=2, alpha=0.35, color="tab:orange", label="episode")
    ax_v.plot(n, _smooth(dv, width), "-", color="tab:orange", label=f"mean of {width}")
    if fit is not None:
        idx = n[mask]
        curve = dv_model(
            np.arange(idx.size, dtype=float), fit.dv0_mps, fit.k_per_episode, fit.dv_inf_mps
        )
        ax_v.plot(
            idx,
            curve,
            "k--",
            label=(
                f"fit dV0={fit.dv0_mps:.1f} m/s, k={fit.k_per_episode:.3g}/ep, "
                f"dV_inf={fit.dv_inf_mps:.1f} m/s, drop {100 * fit.drop_fraction:.0f}%"
                + ("" if fit.plateau_seen else " (extrapolated: no plateau yet)")
            ),
        )
    ax_v.set_ylabel("total Delta-v [m/s]")
    ax_v.set_xlabel("episode")
    changes = np.flatnonzero(np.diff(stage) != 0) + 1 if stage.size else np.zeros(0, np.int64)
    for c in changes.astype(int):
        for ax in (ax_r, ax_v):
            ax.axvline(c, color="grey", lw=0.8, ls=":")
        ax_r.annotate(
            f"stage {int(stage[c])}",
            (c, 1.0),
            xycoords=("data", "axes fraction"),
            fontsize=8,
            va="top",
        )
    ax_r.legend(loc="lower right", fontsize=8)
    ax_v.legend(loc="upper right", fontsize=8)
    ax_r.set_title(title)
    fig.tight_layout()
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return fit
