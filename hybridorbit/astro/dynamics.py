"""Truth dynamics: two-body + J2 + drag + thrust with mass flow, and a batched RK4 propagator.

State vectors are ``(N, 7)`` = r (3) m, v (3) m/s, mass kg, ECI (J2000 axes). Thrust is given per
state in the spacecraft's RTN frame in newtons and held constant in that frame over a step (the
attitude controller tracks the local frame), i.e. zero-order hold in RTN.

Every kernel is vectorised over the leading batch axis. Parameters may be floats or ``(N,)``
arrays, so a batch can carry one perturbation set per member (domain randomisation, sweeps).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hybridorbit.astro.atmosphere import (
    BASE_ALTITUDE_M,
    NOMINAL_DENSITY_KG_M3,
    SCALE_HEIGHT_M,
    _density_unchecked,
)
from hybridorbit.astro.constants import G0, J2_EARTH, MU_EARTH, OMEGA_EARTH, R_EARTH
from hybridorbit.astro.validation import check_altitude, check_finite

Array = NDArray[np.float64]
Scalar = float | Array


@dataclass(frozen=True)
class ForceModel:
    """Gravity and atmosphere of a run; the scale factors are what robustness sweeps vary."""

    mu: float = MU_EARTH
    """Gravitational parameter [m^3/s^2]."""
    r_body: float = R_EARTH
    """Reference radius of the J2 term and of altitude [m]."""
    j2: float = J2_EARTH
    """Nominal second zonal harmonic [-]."""
    j2_scale: Scalar = 1.0
    """Multiplier on J2 (1.2 in the high-perturbation set); float or (N,) per batch member."""
    density_scale: Scalar = 1.0
    """Multiplier on the atmospheric density (1.5 in the high-perturbation set)."""
    drag: bool = True
    """Whether atmospheric drag acts at all."""
    omega_earth: float = OMEGA_EARTH
    """Rotation rate of the co-rotating atmosphere [rad/s]."""

    def scaled(self, **scales: Scalar) -> ForceModel:
        """A copy with other scale factors, e.g. ``fm.scaled(density_scale=1.5)``."""
        fields: dict[str, Any] = dict(scales)
        return replace(self, **fields)


@dataclass(frozen=True)
class Spacecraft:
    """Spacecraft physical parameters (500 kg wet, 400 kg dry, 20 N per axis, Isp 220 s)."""

    wet_mass_kg: float = 500.0
    """Initial mass including propellant [kg]."""
    dry_mass_kg: float = 400.0
    """Mass without propellant [kg]; thrust stops there (about 481 m/s of Delta-v)."""
    f_max_n: float = 20.0
    """Maximum thrust per RTN axis [N]; a command a in [-1, 1]^3 gives F = a * f_max_n."""
    isp_s: float = 220.0
    """Specific impulse [s]; mass flow |F| / (isp_s * G0)."""
    cd: Scalar = 2.2
    """Drag coefficient [-] (Cd scale dispersions multiply this)."""
    area_m2: float = 2.0
    """Drag reference area [m^2]; Cd*A/m = 0.0088 m^2/kg at the wet mass."""

    def __post_init__(self) -> None:
        if not self.wet_mass_kg > self.dry_mass_kg > 0:
            raise ValueError(
                f"Spacecraft: need wet_mass_kg > dry_mass_kg > 0, got {self.wet_mass_kg}, "
                f"{self.dry_mass_kg}"
            )
        for name in ("f_max_n", "isp_s", "area_m2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Spacecraft.{name}: must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Propagator:
    """Fixed-step RK4 settings: one control step of ``dt_s`` split into ``substeps``."""

    dt_s: float = 30.0
    """Control period [s]."""
    substeps: int = 3
    """RK4 substeps per control period (10 s substeps keep ~2 cm per orbit at 500 km)."""
    force_model: ForceModel = field(default_factory=ForceModel)
    spacecraft: Spacecraft = field(default_factory=Spacecraft)


def accel_two_body(r: Array, mu: float = MU_EARTH) -> Array:
    """Point-mass gravity -mu r / |r|^3. Shapes: r (..., 3) m -> (..., 3) m/s^2."""
    r_norm = np.sqrt(np.einsum("...i,...i->...", r, r))
    return -mu * r / (r_norm**3)[..., None]


def accel_j2(
    r: Array, mu: float = MU_EARTH, j2: Scalar = J2_EARTH, r_body: float = R_EARTH
) -> Array:
    """J2 zonal acceleration (Vallado 2013 eq. 8-30, Curtis eq. 12.30).

    a = -3/2 J2 mu R^2 / r^5 [x (1 - 5 z^2/r^2), y (1 - 5 z^2/r^2), z (3 - 5 z^2/r^2)].
    Shapes: r (..., 3) m -> (..., 3) m/s^2; j2 may be (...,) per batch member.
    """
    r2 = np.einsum("...i,...i->...", r, r)
    z2_r2 = r[..., 2] ** 2 / r2
    factor = -1.5 * np.asarray(j2) * mu * r_body**2 / (r2**2 * np.sqrt(r2))
    out = np.empty_like(r)
    out[..., 0] = factor * r[..., 0] * (1.0 - 5.0 * z2_r2)
    out[..., 1] = factor * r[..., 1] * (1.0 - 5.0 * z2_r2)
    out[..., 2] = factor * r[..., 2] * (3.0 - 5.0 * z2_r2)
    return out


def accel_drag(
    r: Array,
    v: Array,
    ballistic_m2_kg: Scalar,
    density_scale: Scalar = 1.0,
    r_body: float = R_EARTH,
    omega_earth: float = OMEGA_EARTH,
) -> Array:
    """Drag -1/2 rho (Cd A / m) |v_rel| v_rel in a co-rotating atmosphere (Vallado eq. 8-28).

    Shapes: r, v (..., 3); ballistic_m2_kg = Cd*A/m, float or (...,) -> (..., 3) m/s^2.
    """
    r_norm = np.sqrt(np.einsum("...i,...i->...", r, r))
    rho = _density_unchecked(r_norm - r_body, density_scale)
    v_rel = v.copy()
    v_rel[..., 0] += omega_earth * r[..., 1]
    v_rel[..., 1] -= omega_earth * r[..., 0]
    speed = np.sqrt(np.einsum("...i,...i->...", v_rel, v_rel))
    return (-0.5 * rho * np.asarray(ballistic_m2_kg) * speed)[..., None] * v_rel


_LOG_RHO0: Array = np.log(NOMINAL_DENSITY_KG_M3)
_INV_SCALE_HEIGHT: Array = 1.0 / SCALE_HEIGHT_M


class _Kernel:
    """Per-call constants of the fused derivative, folded once (not once per RK4 stage).

    The propagator works on the transposed layout (7, N): each of x, y, z, vx, ... is then a
    contiguous row, and every NumPy operation below runs on contiguous memory.
    """

    __slots__ = (
        "dragc",
        "edges_r",
        "fn",
        "fr",
        "ft",
        "has_drag",
        "has_thrust",
        "inv_scale_height",
        "j2c",
        "log_a",
        "mdot",
        "mu",
        "omega",
    )

    def __init__(self, thrust_t: Array, force_model: ForceModel, spacecraft: Spacecraft) -> None:
        fm = force_model
        self.mu = fm.mu
        # -3/2 J2 mu R^2: the J2 factor of Vallado eq. 8-30 without its 1/r^5.
        self.j2c = -1.5 * fm.j2 * np.asarray(fm.j2_scale, dtype=np.float64) * fm.mu * fm.r_body**2
        self.has_drag = bool(fm.drag)
        self.omega = fm.omega_earth
        # rho = rho0 exp(-(r - R - h0) / H) = exp(log_a - r / H), log_a = ln rho0 + (h0 + R) / H:
        # one gather fewer per stage than the table form. Bands are looked up on the radius.
        self.edges_r = BASE_ALTITUDE_M[1:] + fm.r_body
        self.log_a = _LOG_RHO0 + (BASE_ALTITUDE_M + fm.r_body) * _INV_SCALE_HEIGHT
        self.inv_scale_height = _INV_SCALE_HEIGHT
        # -1/2 Cd A * density scale (the 1/m is applied per stage: mass changes).
        self.dragc = (
            -0.5
            * np.asarray(spacecraft.cd, dtype=np.float64)
            * spacecraft.area_m2
            * np.asarray(fm.density_scale, dtype=np.float64)
        )
        self.has_thrust = bool(np.any(thrust_t != 0.0))
        self.fr, self.ft, self.fn = thrust_t[0], thrust_t[1], thrust_t[2]
        # Thrust is constant in RTN over a step, so |F| and the mass flow are too.
        self.mdot = -np.sqrt(np.einsum("ij,ij->j", thrust_t, thrust_t)) / (spacecraft.isp_s * G0)


def _derivative_t(
    s: Array, k: _Kernel, out: Array, work: Array, band_cache: Array, new_band: bool = True
) -> Array:
    """Fused derivative on the transposed layout: s (7, N) -> out (7, N); work is (6, N) scratch.

    band_cache (2, N) holds the density band's log_a and 1/H; with ``new_band=False`` the band of
    the last call is reused. RK4 looks the band up at the start of each step and keeps it for
    the step's other stages: the right-hand side is then smooth within a step (RK4's order
    assumes that), and three of four table look-ups are saved. The state's band only changes at
    the table's 28 base altitudes, where Vallado's model is discontinuous anyway.

    Acceleration = kr r + kv v + kh h + drag, with
      gravity + J2 (Vallado eq. 8-30): kr = -mu/r^3 + j2c/r^5 (1 - 5 z^2/r^2), and 2 j2c z/r^5 on z;
      thrust in RTN: R = r/|r|, T = (h x r)/(|h||r|) = (r^2 v - (r.v) r)/(|h||r|), N = h/|h|, so
      F.RTN/m = [fr/|r| - ft (r.v)/(|h||r|)] r/m + ft |r|/|h| v/m + fn/|h| h/m;
      drag (Vallado eq. 8-28): -1/2 rho (Cd A/m) |v_rel| v_rel with v_rel = v - omega x r.
    """
    x, y, z = s[0], s[1], s[2]
    r = s[0:3]
    v = s[3:6]
    r2 = np.einsum("ij,ij->j", r, r)
    inv_r = 1.0 / np.sqrt(r2)
    inv_r2 = inv_r * inv_r
    inv_r3 = inv_r2 * inv_r
    j2r5 = k.j2c * (inv_r3 * inv_r2)
    kr = j2r5 * (1.0 - 5.0 * (z * z) * inv_r2)
    kr -= k.mu * inv_r3
    acc = out[3:6]
    out[0:3] = v
    out[6] = k.mdot
    if k.has_thrust or k.has_drag:
        inv_m = 1.0 / s[6]
    if k.has_thrust:
        h = work[0:3]
        vx, vy, vz = s[3], s[4], s[5]
        np.multiply(y, vz, out=h[0])
        h[0] -= z * vy
        np.multiply(z, vx, out=h[1])
        h[1] -= x * vz
        np.multiply(x, vy, out=h[2])
        h[2] -= y * vx
        inv_h = 1.0 / np.sqrt(np.einsum("ij,ij->j", h, h))
        rv = np.einsum("ij,ij->j", r, v)
        g = inv_h * inv_m
        kr += inv_r * (k.fr * inv_m - (k.ft * rv) * g)
        np.multiply(r, kr, out=acc)
        acc += (k.ft * (r2 * inv_r) * g) * v
        acc += (k.fn * g) * h
    else:
        np.multiply(r, kr, out=acc)
    acc[2] += (2.0 * j2r5) * z
    if k.has_drag:
        v_rel = work[3:6]
        v_rel[...] = v
        v_rel[0] += k.omega * y
        v_rel[1] -= k.omega * x
        speed = np.sqrt(np.einsum("ij,ij->j", v_rel, v_rel))
        r_norm = r2 * inv_r
        if new_band:
            band = np.searchsorted(k.edges_r, r_norm, side="right")
            np.take(k.log_a, band, out=band_cache[0])
            np.take(k.inv_scale_height, band, out=band_cache[1])
        rho = np.exp(band_cache[0] - r_norm * band_cache[1])
        acc += (k.dragc * rho * speed * inv_m) * v_rel
    return out


def _as_batch(state: Array, thrust_rtn_n: Array) -> tuple[Array, Array]:
    s = np.asarray(state, dtype=np.float64)
    th = np.broadcast_to(np.asarray(thrust_rtn_n, dtype=np.float64), (s.shape[0], 3))
    return s, th


def state_derivative(
    state: Array, thrust_rtn_n: Array, force_model: ForceModel, spacecraft: Spacecraft
) -> Array:
    """d/dt of (N, 7) states under gravity, J2, drag and RTN thrust [N], with mass flow.

    Fused for speed (one pass over r, v): the separate ``accel_*`` kernels are the reference
    implementations and the tests check this sum against them. Mass flow is -|F| / (Isp g0):
    one vectored thruster whose per-axis components are bounded by f_max_n.
    """
    s, th = _as_batch(state, thrust_rtn_n)
    s_t = np.ascontiguousarray(s.T)
    k = _Kernel(np.ascontiguousarray(th.T), force_model, spacecraft)
    out = np.empty_like(s_t)
    n = s_t.shape[1]
    _derivative_t(s_t, k, out, np.empty((6, n)), np.empty((2, n)))
    return np.ascontiguousarray(out.T)


def _rk4_t(s: Array, h: float, k: _Kernel, steps: int) -> Array:
    """``steps`` classical RK4 steps (Butcher 2016, eq. 235a) on the (7, N) layout, in place.

    All stage arrays are allocated once per call and reused across steps.
    """
    k1, k2, k3, k4 = (np.empty_like(s) for _ in range(4))
    stage = np.empty_like(s)
    work = np.empty((6, s.shape[1]))
    band = np.empty((2, s.shape[1]))
    half = 0.5 * h
    sixth = h / 6.0
    for _ in range(steps):
        _derivative_t(s, k, k1, work, band)
        np.multiply(k1, half, out=stage)
        stage += s
        _derivative_t(stage, k, k2, work, band, False)
        np.multiply(k2, half, out=stage)
        stage += s
        _derivative_t(stage, k, k3, work, band, False)
        np.multiply(k3, h, out=stage)
        stage += s
        _derivative_t(stage, k, k4, work, band, False)
        # s += h/6 (k1 + 2 (k2 + k3) + k4)
        k2 += k3
        k2 *= 2.0
        k2 += k1
        k2 += k4
        k2 *= sixth
        s += k2
    return s


def rk4_step(
    state: Array, thrust_rtn_n: Array, h: float, force_model: ForceModel, spacecraft: Spacecraft
) -> Array:
    """One classical RK4 step of length h [s] (Butcher 2016, eq. 235a). Shapes: (N, 7) -> (N, 7)."""
    s, th = _as_batch(state, thrust_rtn_n)
    return _rk4_steps(s, th, h, 1, force_model, spacecraft)


def _scalar_or_none(x: Scalar) -> float | None:
    arr = np.asarray(x, dtype=np.float64)
    return float(arr.reshape(-1)[0]) if arr.size == 1 else None


def _rk4_steps(
    s: Array, thrust: Array, h: float, steps: int, fm: ForceModel, sc: Spacecraft
) -> Array:
    """``steps`` RK4 steps of (N, 7) states; a single state takes the scalar path."""
    if s.shape[0] == 1:
        scalars = [_scalar_or_none(x) for x in (fm.j2_scale, fm.density_scale, sc.cd)]
        if all(x is not None for x in scalars):
            j2_scale, density_scale, cd = (float(x) for x in scalars if x is not None)
            y = _rk4_single(
                [float(c) for c in s[0]],
                [float(c) for c in thrust[0]],
                h,
                steps,
                fm,
                sc,
                j2_scale,
                density_scale * cd,
            )
            return np.array([y])
    s_t = np.array(s.T, order="C")
    kernel = _Kernel(np.ascontiguousarray(thrust.T), fm, sc)
    return np.ascontiguousarray(_rk4_t(s_t, h, kernel, steps).T)


_EDGES_ALT: list[float] = [float(x) for x in BASE_ALTITUDE_M[1:]]
_LOG_RHO0_LIST: list[float] = [float(x) for x in np.log(NOMINAL_DENSITY_KG_M3)]
_BASE_LIST: list[float] = [float(x) for x in BASE_ALTITUDE_M]
_INV_H_LIST: list[float] = [float(x) for x in 1.0 / SCALE_HEIGHT_M]


def _rk4_single(
    y: list[float],
    thrust: list[float],
    h: float,
    steps: int,
    fm: ForceModel,
    sc: Spacecraft,
    j2_scale: float,
    cd_density_scale: float,
) -> list[float]:
    """The same RK4 and the same fused derivative as ``_rk4_t``, for ONE state in plain floats.

    Why: at N = 1 every NumPy call costs about a microsecond whatever its size, so the vector
    kernel spends ~50 us per derivative on call overhead; plain float arithmetic is ~10x faster.
    The equations are those of ``_derivative_t`` term by term (tests check the two paths agree);
    the density band is likewise looked up once per step.
    """
    mu = fm.mu
    j2c = -1.5 * fm.j2 * j2_scale * mu * fm.r_body**2
    omega = fm.omega_earth
    has_drag = bool(fm.drag)
    dragc = -0.5 * cd_density_scale * sc.area_m2
    r_body = fm.r_body
    fr, ft, fn = thrust
    has_thrust = fr != 0.0 or ft != 0.0 or fn != 0.0
    mdot = -math.sqrt(fr * fr + ft * ft + fn * fn) / (sc.isp_s * G0)
    sqrt, exp = math.sqrt, math.exp
    band_la = 0.0
    band_ih = 0.0

    def deriv(
        x: float, yy: float, z: float, vx: float, vy: float, vz: float, m: float
    ) -> tuple[float, float, float]:
        r2 = x * x + yy * yy + z * z
        inv_r = 1.0 / sqrt(r2)
        inv_r2 = inv_r * inv_r
        inv_r3 = inv_r2 * inv_r
        j2r5 = j2c * (inv_r3 * inv_r2)
        kr = j2r5 * (1.0 - 5.0 * (z * z) * inv_r2) - mu * inv_r3
        kv = 0.0
        ax = ay = 0.0
        az = 2.0 * j2r5 * z
        inv_m = 1.0 / m
        if has_thrust:
            hx = yy * vz - z * vy
            hy = z * vx - x * vz
            hz = x * vy - yy * vx
            g = inv_m / sqrt(hx * hx + hy * hy + hz * hz)
            rv = x * vx + yy * vy + z * vz
            kr += inv_r * (fr * inv_m - (ft * rv) * g)
            kv = ft * (r2 * inv_r) * g
            kh = fn * g
            ax += kh * hx
            ay += kh * hy
            az += kh * hz
        ax += kr * x + kv * vx
        ay += kr * yy + kv * vy
        az += kr * z + kv * vz
        if has_drag:
            vrx = vx + omega * yy
            vry = vy - omega * x
            speed = sqrt(vrx * vrx + vry * vry + vz * vz)
            r_norm = r2 * inv_r
            d = dragc * exp(band_la - r_norm * band_ih) * speed * inv_m
            ax += d * vrx
            ay += d * vry
            az += d * vz
        return ax, ay, az

    x, yy, z, vx, vy, vz, m = y
    for _ in range(steps):
        if has_drag:
            alt = sqrt(x * x + yy * yy + z * z) - r_body
            b = bisect.bisect_right(_EDGES_ALT, alt)
            band_ih = _INV_H_LIST[b]
            # log rho = ln rho0 - (r - R - h0) / H, written on r as in the vector kernel.
            band_la = _LOG_RHO0_LIST[b] + (_BASE_LIST[b] + r_body) * band_ih
        a1x, a1y, a1z = deriv(x, yy, z, vx, vy, vz, m)
        hh = 0.5 * h
        m2 = m + hh * mdot
        x2, y2, z2 = x + hh * vx, yy + hh * vy, z + hh * vz
        v2x, v2y, v2z = vx + hh * a1x, vy + hh * a1y, vz + hh * a1z
        a2x, a2y, a2z = deriv(x2, y2, z2, v2x, v2y, v2z, m2)
        x3, y3, z3 = x + hh * v2x, yy + hh * v2y, z + hh * v2z
        v3x, v3y, v3z = vx + hh * a2x, vy + hh * a2y, vz + hh * a2z
        a3x, a3y, a3z = deriv(x3, y3, z3, v3x, v3y, v3z, m2)
        m4 = m + h * mdot
        x4, y4, z4 = x + h * v3x, yy + h * v3y, z + h * v3z
        v4x, v4y, v4z = vx + h * a3x, vy + h * a3y, vz + h * a3z
        a4x, a4y, a4z = deriv(x4, y4, z4, v4x, v4y, v4z, m4)
        w = h / 6.0
        x += w * (vx + 2.0 * (v2x + v3x) + v4x)
        yy += w * (vy + 2.0 * (v2y + v3y) + v4y)
        z += w * (vz + 2.0 * (v2z + v3z) + v4z)
        vx += w * (a1x + 2.0 * (a2x + a3x) + a4x)
        vy += w * (a1y + 2.0 * (a2y + a3y) + a4y)
        vz += w * (a1z + 2.0 * (a2z + a3z) + a4z)
        m += w * (6.0 * mdot)
    return [x, yy, z, vx, vy, vz, m]


def validate_states(state: ArrayLike) -> Array:
    """States as (N, 7) float64; ValueError for NaN/inf, mass <= 0 or altitude < 100 km."""
    s = np.asarray(state, dtype=np.float64)
    if s.ndim == 1:
        s = s[None, :]
    if s.ndim != 2 or s.shape[1] != 7:
        raise ValueError(f"state: expected shape (N, 7) = r, v, mass, got {np.shape(state)}")
    check_finite("state", s)
    if np.any(s[:, 6] <= 0):
        raise ValueError(f"state mass: must be > 0 kg, got {np.min(s[:, 6])}")
    r = s[:, :3]
    check_altitude(np.sqrt(np.einsum("ij,ij->i", r, r)))  # 5x faster than linalg.norm here
    return s


def propagate(
    state: ArrayLike,
    thrust_rtn_n: ArrayLike | None,
    duration_s: float,
    substeps: int = 1,
    force_model: ForceModel | None = None,
    spacecraft: Spacecraft | None = None,
    check: bool = True,
) -> Array:
    """Propagate (N, 7) states over ``duration_s`` with ``substeps`` RK4 steps, thrust held in RTN.

    Thrust stops for members at or below the dry mass (propellant exhausted). With
    ``check=True`` the input and output are validated (finite, mass > 0, altitude >= 100 km).
    """
    fm = force_model or ForceModel()
    sc = spacecraft or Spacecraft()
    s = validate_states(state) if check else np.asarray(state, dtype=np.float64)
    if not duration_s > 0 or substeps < 1:
        raise ValueError(f"duration_s must be > 0 and substeps >= 1, got {duration_s}, {substeps}")
    if thrust_rtn_n is None:
        thrust = np.zeros((s.shape[0], 3))
    else:
        thrust = np.broadcast_to(np.asarray(thrust_rtn_n, dtype=np.float64), (s.shape[0], 3))
        empty = s[:, 6] <= sc.dry_mass_kg
        if np.any(empty):
            thrust = np.where(empty[:, None], 0.0, thrust)
    h = duration_s / substeps
    s = _rk4_steps(s, thrust, h, substeps, fm, sc)
    if check:
        validate_states(s)
    return s


def thrust_rtn_newtons(command: ArrayLike, spacecraft: Spacecraft | None = None) -> Array:
    """Normalised RTN command a in [-1, 1]^3 to newtons, F = a * f_max_n (paper eq. 3).

    Raises ValueError for commands outside [-1, 1] (by more than rounding) or non-finite ones.
    """
    sc = spacecraft or Spacecraft()
    a = np.asarray(command, dtype=np.float64)
    check_finite("command", a)
    if np.any(np.abs(a) > 1.0 + 1e-9):
        raise ValueError(f"command: each axis must lie in [-1, 1], got {a[np.abs(a) > 1][0]}")
    return np.clip(a, -1.0, 1.0) * sc.f_max_n
