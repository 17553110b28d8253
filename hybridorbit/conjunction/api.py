"""One entry point for every Pc method: ``collision_probability`` and its CDM and batch forms.

Inputs are both objects' ECI states at the nominal TCA [m, m/s] and 6x6 ECI covariances
[m^2, m^2/s, m^2/s^2]; the result names the method used and why, and carries a confidence
interval where the method is statistical (Monte Carlo).

Methods (``METHODS``):

- ``"foster"``: Foster & Estes (1992) 2D Pc from the states as given, the whole miss
  |r2 - r1| in the encounter plane as CARA takes it at a CDM's TCA (`miss_at_nominal_tca`)
  (:func:`hybridorbit.conjunction.probability.foster_pc`).
- ``"circle"``: the same PcCircle-grade 2D integral after moving both states and covariances
  to the exact two-body TCA (:mod:`hybridorbit.conjunction.tca`), as NASA CARA's "Pc2D".
- ``"elrod"``: Elrod's (2019) error-function form of the 2D Pc by Gauss-Chebyshev quadrature
  (:mod:`hybridorbit.conjunction.elrod`), states as given.
- ``"nc3d"``: Hall (2021) 3D-Nc (:mod:`hybridorbit.conjunction.nc3d`).
- ``"nc2d"``: Hall, Baars & Casali (2023) 2D-Nc, the 3D-Nc with the time integral done by
  Laplace's method about the Q0 minimum (:mod:`hybridorbit.conjunction.nc2d`).
- ``"mc"``: Monte Carlo with importance sampling (:mod:`hybridorbit.conjunction.monte_carlo`).
- ``"maxpc_dilution"``: the largest Foster Pc over a scale factor k on both covariances
  (k^2 C), the covariance-dilution bound of Alfano (2005, "Relating position uncertainty to
  maximum conjunction probability", J. Astronaut. Sci. 53(2))
  (:mod:`hybridorbit.conjunction.maxpc`).
- ``"maxpc"``: Frisbee's (2015, AAS 15-717) maximum Pc when one object's covariance is
  unknown (an all-zero position block marks it; with both given, each is treated as unknown
  in turn and the larger bound returned) (:mod:`hybridorbit.conjunction.maxpc`).
- ``"auto"``: Foster where the 2D assumptions are shown to hold for the event, 3D-Nc
  otherwise (:mod:`hybridorbit.conjunction.choice`).

Bad input raises ValueError with one line naming the field and its allowed range. A
covariance is symmetrised; eigenvalues of the 6x6 that are negative by less than
``COV_NEG_TOL_REL`` of the largest (round-off of upstream transforms) are clipped to zero and
the repair is reported in ``PcResult.repairs`` (CARA's eigenvalue-clipping practice, Hall et
al. 2017, AAS 17-567); a clearly indefinite covariance is refused.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hybridorbit.conjunction.cdm import Conjunction
from hybridorbit.conjunction.cdm_xml import read_cdm_any
from hybridorbit.conjunction.choice import choose_method
from hybridorbit.conjunction.elrod import pc_elrod
from hybridorbit.conjunction.equinoctial import cartesian_to_equinoctial, reorient_retrograde
from hybridorbit.conjunction.maxpc import (
    FrisbeeBound,
    maxpc_dilution,
    maxpc_frisbee,
    unknown_covariance,
)
from hybridorbit.conjunction.monte_carlo import MC_MAX_SAMPLES, Propagator, pc_monte_carlo
from hybridorbit.conjunction.nc2d import nc2d_batch
from hybridorbit.conjunction.nc3d import equinoctial_gaussians, nc3d_batch
from hybridorbit.conjunction.probability import (
    COV_NEG_TOL_REL,
    encounter_frame,
    foster_at_tca,
    miss_at_nominal_tca,
    remediate_covariance,
)
from hybridorbit.conjunction.tca import refine_tca

__all__ = [
    "METHODS",
    "PcResult",
    "collision_probability",
    "collision_probability_batch",
    "collision_probability_from_cdm",
    "conjunction_arrays",
]

Array = NDArray[Any]
Method = Literal[
    "foster", "circle", "elrod", "nc3d", "nc2d", "mc", "maxpc_dilution", "maxpc", "auto"
]

METHODS: tuple[str, ...] = (
    "foster",
    "circle",
    "elrod",
    "nc3d",
    "nc2d",
    "mc",
    "maxpc_dilution",
    "maxpc",
    "auto",
)
"""Method names accepted by :func:`collision_probability`."""

_REASONS = {
    "foster": "requested: Foster 2D at the given states",
    "circle": "requested: 2D at the refined two-body TCA",
    "elrod": "requested: Elrod 2D (Gauss-Chebyshev error-function form)",
    "nc3d": "requested: Hall 3D-Nc",
    "nc2d": "requested: Hall 2D-Nc (Laplace time integral of the 3D-Nc)",
    "mc": "requested: Monte Carlo",
    "maxpc_dilution": "requested: maximum Pc over the covariance scale",
    "maxpc": "requested: Frisbee maximum Pc, one covariance unknown",
}


@dataclass(frozen=True)
class PcResult:
    """Collision probability of one event."""

    pc: float
    """Probability of collision (3D-Nc: expected number of collisions, = Pc when isolated)."""
    method: str
    """The method that produced ``pc`` (for "auto": "foster" or "nc3d")."""
    reason: str
    """Why that method (for "auto": the 2D-validity indicators and their cut-offs)."""
    interval: tuple[float, float] | None = None
    """(lo, hi) at ``confidence`` for Monte Carlo, None otherwise."""
    confidence: float | None = None
    repairs: tuple[str, ...] = ()
    """Covariance repairs applied, e.g. "cov1: clipped 1 eigenvalue ..."."""
    converged: bool = True
    """False when the method's iteration or integral missed its tolerance."""
    n_samples: int | None = None
    """Monte Carlo draws used."""
    detail: str = ""
    """Method-specific note (maximum-Pc scale factor, TCA shift, MC hits)."""


def _fail(field: str, msg: str) -> ValueError:
    return ValueError(f"{field}: {msg}")


def _vec(name: str, x: ArrayLike, batch: bool) -> Array:
    a = np.asarray(x, dtype=np.float64)
    want = "(B, 3)" if batch else "(3,)"
    if (batch and (a.ndim != 2 or a.shape[1] != 3)) or (not batch and a.shape != (3,)):
        raise _fail(name, f"shape {a.shape} (allowed {want})")
    if not np.all(np.isfinite(a)):
        raise _fail(name, "must be finite (found NaN or inf)")
    return a if batch else a[None]


def _cov(name: str, c: ArrayLike, nb: int, allow_zero: bool = False) -> tuple[Array, list[str]]:
    """Checked (B, 6, 6) covariance; ``allow_zero`` ("maxpc"): an all-zero position block
    (the unknown covariance) passes unchecked."""
    a = np.asarray(c, dtype=np.float64)
    if a.shape == (6, 6):
        a = a[None]
    if a.shape != (nb, 6, 6):
        raise _fail(name, f"shape {a.shape} (allowed (6, 6) or (B, 6, 6))")
    if not np.all(np.isfinite(a)):
        raise _fail(name, "must be finite (found NaN or inf)")
    a = 0.5 * (a + np.swapaxes(a, 1, 2))
    w, q = np.linalg.eigh(a)
    wmax = w[:, -1]
    if allow_zero:
        wmax = np.where(unknown_covariance(a) & (wmax <= 0.0), 1.0, wmax)
    if np.any(wmax <= 0.0):
        raise _fail(name, "largest eigenvalue <= 0 (allowed: positive semi-definite, > 0)")
    ratio = w[:, 0] / wmax
    if np.any(ratio < -COV_NEG_TOL_REL):
        raise _fail(
            name,
            f"not positive semi-definite: lambda_min/lambda_max={float(np.min(ratio)):.3g} "
            f"(allowed >= -{COV_NEG_TOL_REL:g})",
        )
    repairs = [""] * nb
    neg = w < 0.0
    if np.any(neg):
        for b in np.nonzero(neg.any(axis=1))[0]:
            repairs[b] = (
                f"{name}: clipped {int(neg[b].sum())} round-off negative eigenvalue(s) to 0"
            )
        w = np.maximum(w, 0.0)
        a = (q * w[:, None, :]) @ np.swapaxes(q, 1, 2)
    return a, repairs


def _validate(
    r1: ArrayLike,
    v1: ArrayLike,
    cov1: ArrayLike,
    r2: ArrayLike,
    v2: ArrayLike,
    cov2: ArrayLike,
    hbr_m: ArrayLike,
    batch: bool,
    allow_zero_cov: bool = False,
) -> tuple[Array, Array, Array, Array, Array, Array, Array, list[tuple[str, ...]]]:
    r1, v1 = _vec("r1", r1, batch), _vec("v1", v1, batch)
    r2, v2 = _vec("r2", r2, batch), _vec("v2", v2, batch)
    nb = r1.shape[0]
    if not (v1.shape[0] == r2.shape[0] == v2.shape[0] == nb):
        raise _fail("r1, v1, r2, v2", "batch sizes differ")
    hbr = np.broadcast_to(np.asarray(hbr_m, dtype=np.float64), (nb,)).copy()
    if not np.all(np.isfinite(hbr)) or np.any(hbr <= 0.0):
        raise _fail("hbr_m", f"{np.asarray(hbr_m)!s} (allowed: finite, > 0 m)")
    miss = np.linalg.norm(r2 - r1, axis=1)
    if np.any(~(miss > 0.0)):
        raise _fail("miss distance |r2 - r1|", "0 m (allowed: > 0 m)")
    vrel = np.linalg.norm(v2 - v1, axis=1)
    if np.any(~(vrel > 0.0)):
        raise _fail("relative velocity |v2 - v1|", "0 m/s (allowed: > 0 m/s)")
    c1, rep1 = _cov("cov1", cov1, nb, allow_zero_cov)
    c2, rep2 = _cov("cov2", cov2, nb, allow_zero_cov)
    if allow_zero_cov and np.any(unknown_covariance(c1) & unknown_covariance(c2)):
        raise _fail("cov1, cov2", "both all zero (allowed: at most one unknown covariance)")
    repairs = [tuple(x for x in (a, b) if x) for a, b in zip(rep1, rep2, strict=True)]
    return r1, v1, c1, r2, v2, c2, hbr, repairs


def _frisbee_detail(fb: FrisbeeBound, b: int) -> str:
    k = int(fb.unknown[b])
    out = (
        f"cov{k} treated as unknown: V={fb.v[b]:.6g} m^2 along the miss "
        f"(small-HBR V_c={fb.v_c[b]:.6g} m^2, Ka={fb.ka[b]:.4g})"
    )
    if not np.isnan(fb.pc_other[b]):
        out += f"; with cov{3 - k} unknown instead: Pc={fb.pc_other[b]:.6g}"
    return out


_EQUINOCTIAL_METHODS = ("circle", "nc3d", "nc2d", "mc", "auto")


def _check_elements(r1: Array, v1: Array, c1: Array, r2: Array, v2: Array, c2: Array) -> None:
    """Every event's two orbits must have equinoctial elements (after the retrograde frame
    reorientation): an unbound or degenerate state is refused here, by name, rather than
    reaching an eigen-solver as NaN."""
    rr1, vv1, _, rr2, vv2, _, _ = reorient_retrograde(r1, v1, c1, r2, v2, c2)
    for name, r, v in (("r1, v1", rr1, vv1), ("r2, v2", rr2, vv2)):
        e = cartesian_to_equinoctial(np.concatenate([r, v], axis=1))
        bad = ~np.isfinite(e).all(axis=1)
        if bad.any():
            b = int(np.nonzero(bad)[0][0])
            raise _fail(
                name,
                f"event {b}: no equinoctial elements (needs a bound orbit, a > 0 and e < 1; "
                "the methods circle, nc3d, nc2d, mc and auto propagate in them)",
            )


def _batch(
    method: str,
    r1: Array,
    v1: Array,
    c1: Array,
    r2: Array,
    v2: Array,
    c2: Array,
    hbr: Array,
    repairs: list[tuple[str, ...]],
    confidence: float,
    rng: np.random.Generator,
    mc_samples_max: int,
    mc_rel_goal: float,
    propagator: Propagator,
    mc_importance: bool = True,
) -> list[PcResult]:
    nb = r1.shape[0]
    if method in _EQUINOCTIAL_METHODS:
        _check_elements(r1, v1, c1, r2, v2, c2)
    if method == "foster":
        pc = foster_at_tca(r1, v1, c1, r2, v2, c2, hbr)
        return [
            PcResult(float(pc[b]), "foster", _REASONS["foster"], repairs=repairs[b])
            for b in range(nb)
        ]
    if method == "circle":
        rt = refine_tca(r1, v1, c1, r2, v2, c2)
        pc = foster_at_tca(
            rt.x1[:, :3], rt.x1[:, 3:], rt.cov1, rt.x2[:, :3], rt.x2[:, 3:], rt.cov2, hbr
        )
        return [
            PcResult(
                float(pc[b]),
                "circle",
                _REASONS["circle"],
                repairs=repairs[b],
                detail=f"TCA moved by {rt.dt_s[b]:+.6f} s",
            )
            for b in range(nb)
        ]
    if method == "elrod":
        cov = remediate_covariance(c1[:, :3, :3] + c2[:, :3, :3])
        frame = encounter_frame(r2 - r1, v2 - v1)
        miss2 = np.einsum("bij,bj->bi", frame, miss_at_nominal_tca(r2 - r1, v2 - v1))
        pc = pc_elrod(miss2, frame @ cov @ np.swapaxes(frame, 1, 2), hbr)
        return [
            PcResult(float(pc[b]), "elrod", _REASONS["elrod"], repairs=repairs[b])
            for b in range(nb)
        ]
    if method == "maxpc_dilution":
        pc, k = maxpc_dilution(r1, v1, c1, r2, v2, c2, hbr)
        return [
            PcResult(
                float(pc[b]),
                "maxpc_dilution",
                _REASONS["maxpc_dilution"],
                repairs=repairs[b],
                detail=f"at covariance scale k={k[b]:.4g}",
            )
            for b in range(nb)
        ]
    if method == "maxpc":
        fb = maxpc_frisbee(r1, v1, c1, r2, v2, c2, hbr)
        return [
            PcResult(
                float(fb.pc[b]),
                "maxpc",
                _REASONS["maxpc"],
                repairs=repairs[b],
                detail=_frisbee_detail(fb, b),
            )
            for b in range(nb)
        ]
    if method == "auto":
        ch = choose_method(r1, v1, c1, r2, v2, c2, hbr)
        out: list[PcResult | None] = [None] * nb
        idx2 = np.nonzero(ch.use_2d)[0]
        idx3 = np.nonzero(~ch.use_2d)[0]
        if idx2.size:
            pc2 = foster_at_tca(
                r1[idx2], v1[idx2], c1[idx2], r2[idx2], v2[idx2], c2[idx2], hbr[idx2]
            )
            for j, b in enumerate(idx2):
                out[b] = PcResult(float(pc2[j]), "foster", ch.reasons[b], repairs=repairs[b])
        if idx3.size:
            res = nc3d_batch(r1[idx3], v1[idx3], c1[idx3], r2[idx3], v2[idx3], c2[idx3], hbr[idx3])
            for j, b in enumerate(idx3):
                out[b] = PcResult(
                    float(res.pc[j]),
                    "nc3d",
                    ch.reasons[b],
                    repairs=repairs[b],
                    converged=bool(res.converged[j]),
                )
        return [o for o in out if o is not None]
    if method == "nc2d":
        res2 = nc2d_batch(r1, v1, c1, r2, v2, c2, hbr)
        return [
            PcResult(
                float(res2.pc[b]),
                "nc2d",
                _REASONS["nc2d"],
                repairs=repairs[b],
                converged=bool(res2.converged[b]),
                detail=f"t_min {res2.t_min_s[b]:+.4g} s, sigma {res2.sigma_s[b]:.4g} s, "
                f"{int(res2.n_negative_curvature[b])} sphere points with Q'' <= 0",
            )
            for b in range(nb)
        ]
    res3 = nc3d_batch(r1, v1, c1, r2, v2, c2, hbr)
    if method == "nc3d":
        return [
            PcResult(
                float(res3.pc[b]),
                "nc3d",
                _REASONS["nc3d"],
                repairs=repairs[b],
                converged=bool(res3.converged[b]),
                detail=f"{int(res3.n_times[b])} time points over "
                f"[{res3.t_lo_s[b]:.4g}, {res3.t_hi_s[b]:.4g}] s",
            )
            for b in range(nb)
        ]
    if method != "mc":
        raise _fail("method", f"{method!r} (allowed: {', '.join(METHODS)})")
    e1, q1, e2, q2 = equinoctial_gaussians(r1, v1, c1, r2, v2, c2)
    results = []
    # One independent child stream per event (SeedSequence spawning), so that events' errors
    # are independent and a batch's estimate of an event does not depend on its neighbours.
    streams = rng.spawn(nb)
    for i in range(nb):
        lo, hi = float(res3.t_lo_s[i]), float(res3.t_hi_s[i])
        pad = 0.25 * (hi - lo)
        mc = pc_monte_carlo(
            e1[i],
            q1[i],
            e2[i],
            q2[i],
            float(hbr[i]),
            (lo - pad, hi + pad),
            res3.t_quantiles_s[i],
            streams[i],
            confidence=confidence,
            rel_goal=mc_rel_goal,
            n_max=mc_samples_max,
            propagator=propagator,
            importance=mc_importance,
        )
        results.append(
            PcResult(
                mc.pc,
                "mc",
                f"{_REASONS['mc']} ({propagator}, "
                + ("importance sampling)" if mc_importance else "plain draws, Clopper-Pearson)"),
                mc.interval,
                confidence,
                repairs[i],
                mc.n_hits > 0,
                mc.n_samples,
                f"{mc.n_hits} hits in {mc.n_samples} draws",
            )
        )
    return results


def _common(method: str, confidence: float, rng, mc_samples_max: int, mc_rel_goal: float):
    if method not in METHODS:
        raise _fail("method", f"{method!r} (allowed: {', '.join(METHODS)})")
    if not (0.0 < confidence < 1.0):
        raise _fail("confidence", f"{confidence} (allowed: 0 < confidence < 1)")
    if not (1 <= int(mc_samples_max) <= MC_MAX_SAMPLES):
        raise _fail("mc_samples_max", f"{mc_samples_max} (allowed: 1 ... {MC_MAX_SAMPLES})")
    if not (0.0 < mc_rel_goal < 1.0):
        raise _fail("mc_rel_goal", f"{mc_rel_goal} (allowed: 0 < goal < 1)")
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def collision_probability_batch(
    r1: ArrayLike,
    v1: ArrayLike,
    cov1: ArrayLike,
    r2: ArrayLike,
    v2: ArrayLike,
    cov2: ArrayLike,
    hbr_m: ArrayLike,
    method: Method | str = "auto",
    confidence: float = 0.95,
    *,
    rng: np.random.Generator | int | None = 0,
    mc_samples_max: int = 200_000,
    mc_rel_goal: float = 0.1,
    propagator: Propagator = "twobody",
    mc_importance: bool = True,
) -> list[PcResult]:
    """Pc of B events at once: r*, v* (B, 3), cov* (B, 6, 6), hbr_m scalar or (B,).

    The avoidance planner's entry point: "auto" evaluates the choice indicators for all
    events together and runs 3D-Nc batched over the events that need it.
    """
    gen = _common(str(method), confidence, rng, mc_samples_max, mc_rel_goal)
    args = _validate(r1, v1, cov1, r2, v2, cov2, hbr_m, True, str(method) == "maxpc")
    return _batch(
        str(method),
        *args,
        confidence,
        gen,
        int(mc_samples_max),
        mc_rel_goal,
        propagator,
        mc_importance,
    )


def collision_probability(
    r1: ArrayLike,
    v1: ArrayLike,
    cov1: ArrayLike,
    r2: ArrayLike,
    v2: ArrayLike,
    cov2: ArrayLike,
    hbr_m: float,
    method: Method | str = "auto",
    confidence: float = 0.95,
    *,
    rng: np.random.Generator | int | None = 0,
    mc_samples_max: int = 200_000,
    mc_rel_goal: float = 0.1,
    propagator: Propagator = "twobody",
    mc_importance: bool = True,
) -> PcResult:
    """Probability of collision of one event by ``method`` (see the module docstring).

    :param r1, v1: primary ECI position [m] and velocity [m/s] at the nominal TCA, (3,).
    :param cov1: primary 6x6 ECI covariance [m^2, m^2/s, m^2/s^2].
    :param r2, v2, cov2: the same for the secondary.
    :param hbr_m: combined hard-body radius [m], > 0.
    :param method: one of ``METHODS``.
    :param confidence: level of the Monte Carlo interval, in (0, 1).
    :param rng: Monte Carlo generator or seed (default 0: reproducible).
    :param mc_samples_max: Monte Carlo draws at most (1 ... MC_MAX_SAMPLES).
    :param mc_rel_goal: Monte Carlo stops when the interval half-width is below this
        fraction of Pc.
    :param propagator: Monte Carlo motion model, "twobody" or "j2".
    :param mc_importance: importance sampling (default); False: plain draws with a
        Clopper-Pearson interval.
    :raises ValueError: one line naming the bad field and its allowed range.
    """
    gen = _common(str(method), confidence, rng, mc_samples_max, mc_rel_goal)
    args = _validate(r1, v1, cov1, r2, v2, cov2, hbr_m, False, str(method) == "maxpc")
    return _batch(
        str(method),
        *args,
        confidence,
        gen,
        int(mc_samples_max),
        mc_rel_goal,
        propagator,
        mc_importance,
    )[0]


def conjunction_arrays(conj: Conjunction) -> tuple[Array, Array, Array, Array, Array, Array]:
    """(r1, v1, cov1, r2, v2, cov2) of a parsed CDM, ECI SI."""
    p, s = conj.primary, conj.secondary
    return p.r_m, p.v_m_s, p.cov_eci, s.r_m, s.v_m_s, s.cov_eci


def collision_probability_from_cdm(
    path: str | Path,
    method: Method | str = "auto",
    confidence: float = 0.95,
    *,
    hbr_m: float | None = None,
    **kwargs,
) -> PcResult:
    """:func:`collision_probability` of the event in a CDM file, KVN or XML.

    States and covariances are used at the message's TCA as written (each object's RTN
    covariance rotated to ECI with its own state, as CARA reads it); the hard-body radius is
    the message's ``COMMENT HBR`` unless ``hbr_m`` overrides it.
    """
    conj = read_cdm_any(path, hbr_m=hbr_m)
    return collision_probability(
        *conjunction_arrays(conj), conj.hbr_m, method, confidence, **kwargs
    )
