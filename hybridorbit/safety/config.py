"""Configuration of the CBF-QP safety filter (one frozen dataclass, SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["SafetyConfig"]

_BACKENDS_HINT = "'osqp' or 'qpsolvers:<solver>'"


def _check_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"SafetyConfig.{name} = {value!r}; must be finite and > 0")


def _check_nonneg(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"SafetyConfig.{name} = {value!r}; must be finite and >= 0")


def _check_unit_interval(name: str, value: float) -> None:
    if not (math.isfinite(value) and 0.0 < value <= 1.0):
        raise ValueError(f"SafetyConfig.{name} = {value!r}; allowed range is (0, 1]")


@dataclass(frozen=True)
class SafetyConfig:
    """Settings of :class:`hybridorbit.safety.CBFSafetyFilter`. SI units throughout."""

    f_max_n: float = 20.0
    """Thrust limit per RTN axis [N]; the command is F = a * f_max_n with a in [-1, 1]^3."""

    norm_limit_n: float | None = None
    """Optional limit on |F| [N], enforced through a polyhedral inner approximation of the ball
    (see ``norm_facets``); ``None`` keeps only the per-axis box."""

    norm_facets: int = 64
    """Number of facet normals (Fibonacci sphere) of the polyhedral norm approximation, >= 8.
    The polytope is scaled to lie inside the ball; its worst-case loss of radius is reported
    by ``CBFSafetyFilter.norm_conservatism``: 22 % for 16 facets, 11 % for 32, 5.8 % for 64,
    2.9 % for 128 (vertex enumeration with Qhull)."""

    dt_s: float = 30.0
    """Control period [s]: the command is held for this long (zero-order hold). The barriers
    are discrete-time (Agrawal & Sreenath 2017) over this period; override per call."""

    gamma_proximity: float = 0.3
    """Discrete class-K gain of the proximity braking barrier, in (0, 1]: each period the
    barrier value may shrink by at most this fraction, h(k+1) >= (1 - gamma) h(k)."""

    gamma_crossing: float = 0.5
    """Class-K gain of the crossing-conjunction miss-distance barrier, in (0, 1]: the fraction
    of the current miss-distance deficit that must be removed within one period."""

    gamma_corridor: float = 0.3
    """Discrete class-K gain of the altitude-corridor braking barriers, in (0, 1]."""

    braking_fraction: float = 0.5
    """Fraction, in (0, 1], of the guaranteed thrust acceleration (f_max or the inner norm
    radius over the mass) that the braking-distance barriers assume is available to brake.
    Less than 1 leaves authority for linearisation error and for other constraints."""

    braking_v0_mps: float = 0.05
    """Regularising speed [m/s] of the braking barrier sqrt(2 a D + v0^2) - v0, which keeps
    its gradient bounded (by a / v0) at the keep-out boundary."""

    d_safe_crossing_m: float = 1000.0
    """Required miss distance of crossing conjunctions [m] (docs/ARCHITECTURE.md: 1 km)."""

    d_safe_proximity_m: float = 200.0
    """Keep-out radius around proximity objects [m] (docs/ARCHITECTURE.md: 200 m)."""

    proximity_buffer_m: float = 1.0
    """Extra keep-out radius [m] on top of d_safe_proximity_m: a nominal controller that pushes
    into the sphere holds the state on the barrier's boundary, where first-order linearisation
    errors of a few millimetres would otherwise cross d_safe itself."""

    crossing_buffer_m: float = 50.0
    """Extra target distance [m] added to the crossing requirement: with gamma < 1 the miss
    converges geometrically to the target, so the target sits this far beyond d_safe."""

    k_sigma: float = 3.0
    """Margin multiplier on position uncertainty: the required distance grows by
    k_sigma * sqrt(e^T P e) with P the object's relative-position covariance and e the
    barrier direction (line of sight or miss direction)."""

    crossing_speed_threshold_mps: float = 10.0
    """Objects whose relative speed exceeds this [m/s] are treated as crossing conjunctions
    (miss-distance barrier); slower ones as proximity objects (keep-out sphere). A braking
    barrier at 10 m/s with 0.02 m/s^2 would already start braking 2.5 km out, so faster
    objects are better handled through their miss distance. The measured speed decides: an
    object's 'crossing' label can add the crossing barrier to a slow object, a 'proximity'
    label cannot take it from a fast one."""

    crossing_horizon_s: float = 6000.0
    """Crossing barriers act only while 0 < t_go < horizon [s] (about one LEO orbit)."""

    crossing_prediction: str = "straight"
    """How crossing barriers predict the closest approach when the caller gives no
    ``time_to_ca``/``miss_vector``: 'straight' (linearised relative motion, cheap, right in the
    last minutes) or 'propagated' (spacecraft and objects on their own point-mass + J2 orbits,
    RK4 at ``prediction_step_s``, with the Clohessy-Wiltshire thrust lever; about 1 ms per
    call with crossings, and the right choice when objects are tracked half an orbit ahead)."""

    prediction_step_s: float = 30.0
    """RK4 step [s] of the 'propagated' prediction (RK4 at 30 s: metres per orbit in LEO)."""

    j2: float = 1.08262668e-3
    """Earth's J2 for the 'propagated' prediction (0 for point-mass gravity)."""

    corridor_alt_min_m: float | None = None
    """Optional lower altitude bound [m] above the spherical Earth radius ``r_earth_m``."""

    corridor_alt_max_m: float | None = None
    """Optional upper altitude bound [m] above the spherical Earth radius ``r_earth_m``."""

    r_earth_m: float = 6378137.0
    """Earth radius used by the altitude corridor [m] (WGS-84 equatorial)."""

    mu_m3ps2: float = 3.986004418e14
    """Gravitational parameter [m^3/s^2] of the default spacecraft drift (point mass), used by
    the corridor when the caller gives no drift acceleration."""

    slack_penalty_linear: float = 10.0
    """Linear (exact-penalty) weight on each barrier slack; above the Lagrange multipliers of
    the unit-norm barrier rows (at most a few in normalised units for a nominal in the box), so
    a feasible QP uses no slack. Much larger values slow OSQP's ADMM down (badly scaled duals)."""

    slack_penalty_quadratic: float = 1.0
    """Quadratic weight on each barrier slack; keeps the QP strictly convex."""

    deviation_weights_rtn: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Weights of the deviation cost sum_i w_i (a_i - a_nom_i)^2 on the normalised RTN axes."""

    max_obstacles: int = 8
    """Obstacle rows reserved in the fixed QP pattern; more obstacles rebuild it larger."""

    backend: str = "osqp"
    """QP backend: 'osqp' (direct, built once and updated) or 'qpsolvers:<solver>'."""

    eps_abs: float = 1.0e-4
    """OSQP absolute tolerance of the ADMM phase. Polishing (an equality-constrained solve on
    the identified active set) then makes the solution exact to ~1e-9; when polishing fails
    the QP is re-solved warm with tolerances 1000x tighter."""

    eps_rel: float = 1.0e-4
    """OSQP relative tolerance."""

    max_iter: int = 10000
    """OSQP iteration limit."""

    polish: bool = True
    """Run OSQP's solution polishing (active-set refinement to near machine precision)."""

    check_tol: float = 1.0e-6
    """Tolerance of the post-solve check on the (row-normalised) constraints; a solution that
    violates it is re-solved cold and then replaced by the closed-form fallback."""

    relax_tol: float = 1.0e-7
    """Slack (normalised units) above which a constraint counts as relaxed."""

    def __post_init__(self) -> None:
        _check_positive("f_max_n", self.f_max_n)
        if self.norm_limit_n is not None:
            _check_positive("norm_limit_n", self.norm_limit_n)
        if self.norm_facets < 8:
            raise ValueError(f"SafetyConfig.norm_facets = {self.norm_facets!r}; must be >= 8")
        _check_positive("dt_s", self.dt_s)
        _check_unit_interval("gamma_proximity", self.gamma_proximity)
        _check_unit_interval("gamma_crossing", self.gamma_crossing)
        _check_unit_interval("gamma_corridor", self.gamma_corridor)
        _check_unit_interval("braking_fraction", self.braking_fraction)
        _check_positive("braking_v0_mps", self.braking_v0_mps)
        _check_positive("d_safe_crossing_m", self.d_safe_crossing_m)
        _check_positive("d_safe_proximity_m", self.d_safe_proximity_m)
        _check_nonneg("crossing_buffer_m", self.crossing_buffer_m)
        _check_nonneg("proximity_buffer_m", self.proximity_buffer_m)
        _check_nonneg("k_sigma", self.k_sigma)
        _check_positive("crossing_speed_threshold_mps", self.crossing_speed_threshold_mps)
        _check_positive("crossing_horizon_s", self.crossing_horizon_s)
        _check_positive("r_earth_m", self.r_earth_m)
        if self.crossing_prediction not in ("straight", "propagated"):
            raise ValueError(
                f"SafetyConfig.crossing_prediction = {self.crossing_prediction!r}; "
                "allowed: 'straight', 'propagated'"
            )
        _check_positive("prediction_step_s", self.prediction_step_s)
        _check_nonneg("j2", self.j2)
        _check_positive("mu_m3ps2", self.mu_m3ps2)
        lo, hi = self.corridor_alt_min_m, self.corridor_alt_max_m
        if lo is not None and not math.isfinite(lo):
            raise ValueError(f"SafetyConfig.corridor_alt_min_m = {lo!r}; must be finite")
        if hi is not None and not math.isfinite(hi):
            raise ValueError(f"SafetyConfig.corridor_alt_max_m = {hi!r}; must be finite")
        if lo is not None and hi is not None and not lo < hi:
            raise ValueError(
                f"SafetyConfig.corridor_alt_min_m = {lo!r} must be < corridor_alt_max_m = {hi!r}"
            )
        _check_positive("slack_penalty_linear", self.slack_penalty_linear)
        _check_positive("slack_penalty_quadratic", self.slack_penalty_quadratic)
        w = self.deviation_weights_rtn
        if len(w) != 3 or not all(math.isfinite(x) and x > 0 for x in w):
            raise ValueError(
                f"SafetyConfig.deviation_weights_rtn = {w!r}; must be 3 finite values > 0"
            )
        if self.max_obstacles < 1:
            raise ValueError(f"SafetyConfig.max_obstacles = {self.max_obstacles!r}; must be >= 1")
        if not (self.backend == "osqp" or self.backend.startswith("qpsolvers:")):
            raise ValueError(f"SafetyConfig.backend = {self.backend!r}; allowed: {_BACKENDS_HINT}")
        _check_positive("eps_abs", self.eps_abs)
        _check_positive("eps_rel", self.eps_rel)
        if self.max_iter < 1:
            raise ValueError(f"SafetyConfig.max_iter = {self.max_iter!r}; must be >= 1")
        _check_positive("check_tol", self.check_tol)
        _check_positive("relax_tol", self.relax_tol)
