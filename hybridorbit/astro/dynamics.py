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
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import lru_cache, partial
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hybridorbit.astro.atmosphere import (
    BASE_ALTITUDE_M,
    NOMINAL_DENSITY_KG_M3,
    SCALE_HEIGHT_M,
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


# --- the one force-model kernel --------------------------------------------------------------
#
# Written once in components with plain arithmetic, so the same code runs on Python floats (one
# state: at N = 1 every NumPy call costs about a microsecond whatever its size, and floats are
# ~5x faster) and on (N,) rows of a batch. Only sqrt, exp and the density table differ: _ops.


@dataclass(frozen=True)
class _Ops:
    """What the kernel does other than arithmetic, for floats or for arrays."""

    sqrt: Callable[[Any], Any]
    exp: Callable[[Any], Any]
    band_of: Callable[[Any], Any]
    """Altitude [m] -> index of its density band (Vallado table 8-4, last band above 1000 km)."""
    log_a: Any
    """Per band, log_a = ln rho0 + (h0 + R) / H, so that rho = exp(log_a - |r| / H) [kg/m^3]:
    rho0 exp(-(|r| - R - h0) / H) written on the radius. A list (floats) or an array."""
    inv_h: Any
    """Per band, 1 / H [1/m]."""


@lru_cache(maxsize=16)
def _ops(on_floats: bool, r_body: float) -> _Ops:
    """The operations for Python floats (one state) or for (N,) arrays; tables on r_body [m]."""
    inv_h = 1.0 / SCALE_HEIGHT_M
    log_a = np.log(NOMINAL_DENSITY_KG_M3) + (BASE_ALTITUDE_M + r_body) * inv_h
    edges = BASE_ALTITUDE_M[1:]
    if on_floats:
        band_of = partial(bisect.bisect_right, edges.tolist())
        return _Ops(math.sqrt, math.exp, band_of, log_a.tolist(), inv_h.tolist())
    return _Ops(np.sqrt, np.exp, partial(np.searchsorted, edges, side="right"), log_a, inv_h)


@dataclass(slots=True)
class _Kernel:
    """Constants of the derivative for one call; each a float (one state) or an (N,) array."""

    ops: _Ops
    mu: float
    """Point-mass term [m^3/s^2]."""
    j2c: Any
    """-3/2 J2 mu R^2: the J2 factor of Vallado eq. 8-30 without its 1/r^5 [m^5/s^2]."""
    omega: float
    """Rotation rate of the co-rotating atmosphere [rad/s]."""
    r_body: float
    """Radius that altitude is measured from [m]."""
    dragc: Any | None
    """-1/2 density_scale Cd A [m^2] (the 1/m is applied per stage: mass changes); None: no drag."""
    thrust: tuple[Any, Any, Any] | None
    """Thrust (fr, ft, fn) in RTN [N], constant over the call; None when all zero."""
    mdot: Any
    """Mass flow -|F| / (Isp g0) [kg/s]; constant with the thrust."""


def _kernel(
    thrust: tuple[Any, Any, Any],
    has_thrust: bool,
    fm: ForceModel,
    sc: Spacecraft,
    scales: tuple[Any, Any, Any],
    ops: _Ops,
) -> _Kernel:
    """The kernel of one call; thrust rows and ``scales`` (j2_scale, density_scale, Cd) are
    floats or (N,) arrays."""
    fr, ft, fn = thrust
    j2_scale, density_scale, cd = scales
    return _Kernel(
        ops=ops,
        mu=fm.mu,
        j2c=-1.5 * fm.j2 * j2_scale * fm.mu * fm.r_body**2,
        omega=fm.omega_earth,
        r_body=fm.r_body,
        dragc=-0.5 * (density_scale * cd) * sc.area_m2 if fm.drag else None,
        thrust=thrust if has_thrust else None,
        mdot=-ops.sqrt(fr * fr + ft * ft + fn * fn) / (sc.isp_s * G0),
    )


def _density_band(k: _Kernel, x: Any, y: Any, z: Any) -> tuple[Any, Any]:
    """(log_a, 1/H [1/m]) of the density band at (x, y, z) [m]; (None, None) without drag.

    RK4 looks the band up at the start of each step and keeps it for the step's other stages:
    the right-hand side is then smooth within a step (RK4's order assumes that), and three of
    four table look-ups are saved. The band only changes at the table's 28 base altitudes,
    where Vallado's model is discontinuous anyway.
    """
    if k.dragc is None:
        return None, None
    ops = k.ops
    band = ops.band_of(ops.sqrt(x * x + y * y + z * z) - k.r_body)
    return ops.log_a[band], ops.inv_h[band]


def _acceleration(
    k: _Kernel, band: tuple[Any, Any], x: Any, y: Any, z: Any, vx: Any, vy: Any, vz: Any, m: Any
) -> tuple[Any, Any, Any]:
    """Gravity + J2 + thrust + drag [m/s^2] at (r, v, m): floats, or (N,) rows of a batch.

    Acceleration = kr r + kv v + kh h + drag, with
      gravity + J2 (Vallado eq. 8-30): kr = -mu/r^3 + j2c/r^5 (1 - 5 z^2/r^2), and 2 j2c z/r^5 on z;
      thrust in RTN: R = r/|r|, T = (h x r)/(|h||r|) = (r^2 v - (r.v) r)/(|h||r|), N = h/|h|, so
      F.RTN/m = [fr/|r| - ft (r.v)/(|h||r|)] r/m + ft |r|/|h| v/m + fn/|h| h/m.
    """
    sqrt = k.ops.sqrt
    r2 = x * x + y * y + z * z
    inv_r = 1.0 / sqrt(r2)
    inv_r2 = inv_r * inv_r
    inv_r3 = inv_r2 * inv_r
    j2r5 = k.j2c * (inv_r3 * inv_r2)
    kr = j2r5 * (1.0 - 5.0 * (z * z) * inv_r2) - k.mu * inv_r3
    inv_m = 1.0 / m
    if k.thrust is None:
        ax, ay, az = kr * x, kr * y, 2.0 * j2r5 * z + kr * z
    else:
        fr, ft, fn = k.thrust
        hx, hy, hz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
        g = inv_m / sqrt(hx * hx + hy * hy + hz * hz)
        kr += inv_r * (fr * inv_m - (ft * (x * vx + y * vy + z * vz)) * g)
        kv = ft * (r2 * inv_r) * g
        kh = fn * g
        ax = kh * hx + (kr * x + kv * vx)
        ay = kh * hy + (kr * y + kv * vy)
        az = (2.0 * j2r5 * z + kh * hz) + (kr * z + kv * vz)
    if k.dragc is not None:  # Vallado eq. 8-28: -1/2 rho (Cd A/m) |v_rel| v_rel, v_rel = v - w x r
        log_a, inv_h = band
        vrx = vx + k.omega * y
        vry = vy - k.omega * x
        speed = sqrt(vrx * vrx + vry * vry + vz * vz)
        d = k.dragc * k.ops.exp(log_a - (r2 * inv_r) * inv_h) * speed * inv_m
        ax += d * vrx
        ay += d * vry
        az += d * vz
    return ax, ay, az


def _rk4_step(k: _Kernel, h: float, s: tuple[Any, ...]) -> tuple[Any, ...]:
    """One classical RK4 step (Butcher 2016, eq. 235a) of s = (x, y, z, vx, vy, vz, m)."""
    x, y, z, vx, vy, vz, m = s
    band = _density_band(k, x, y, z)
    a1x, a1y, a1z = _acceleration(k, band, x, y, z, vx, vy, vz, m)
    hh = 0.5 * h
    m2 = m + hh * k.mdot
    x2, y2, z2 = x + hh * vx, y + hh * vy, z + hh * vz
    v2x, v2y, v2z = vx + hh * a1x, vy + hh * a1y, vz + hh * a1z
    a2x, a2y, a2z = _acceleration(k, band, x2, y2, z2, v2x, v2y, v2z, m2)
    x3, y3, z3 = x + hh * v2x, y + hh * v2y, z + hh * v2z
    v3x, v3y, v3z = vx + hh * a2x, vy + hh * a2y, vz + hh * a2z
    a3x, a3y, a3z = _acceleration(k, band, x3, y3, z3, v3x, v3y, v3z, m2)
    m4 = m + h * k.mdot
    x4, y4, z4 = x + h * v3x, y + h * v3y, z + h * v3z
    v4x, v4y, v4z = vx + h * a3x, vy + h * a3y, vz + h * a3z
    a4x, a4y, a4z = _acceleration(k, band, x4, y4, z4, v4x, v4y, v4z, m4)
    w = h / 6.0
    return (
        x + w * (vx + 2.0 * (v2x + v3x) + v4x),
        y + w * (vy + 2.0 * (v2y + v3y) + v4y),
        z + w * (vz + 2.0 * (v2z + v3z) + v4z),
        vx + w * (a1x + 2.0 * (a2x + a3x) + a4x),
        vy + w * (a1y + 2.0 * (a2y + a3y) + a4y),
        vz + w * (a1z + 2.0 * (a2z + a3z) + a4z),
        m + w * (6.0 * k.mdot),
    )


def _scalar_or_none(x: Scalar) -> float | None:
    if isinstance(x, float):
        return x
    arr = np.asarray(x, dtype=np.float64)
    return float(arr.reshape(-1)[0]) if arr.size == 1 else None


def _kernel_and_components(
    s: Array, thrust: Array, fm: ForceModel, sc: Spacecraft
) -> tuple[_Kernel, tuple[Any, ...]]:
    """Kernel and the 7 state components: floats for one state with scalar parameters (the
    fast path), else (N,) rows of the transposed batch."""
    scales = (fm.j2_scale, fm.density_scale, sc.cd)
    if s.shape[0] == 1:
        j2_scale, density_scale, cd = (_scalar_or_none(x) for x in scales)
        if j2_scale is not None and density_scale is not None and cd is not None:
            fr, ft, fn = thrust[0].tolist()
            th = (fr, ft, fn)
            has_thrust = fr != 0.0 or ft != 0.0 or fn != 0.0
            k = _kernel(
                th, has_thrust, fm, sc, (j2_scale, density_scale, cd), _ops(True, fm.r_body)
            )
            return k, tuple(s[0].tolist())
    rows = np.ascontiguousarray(thrust.T)
    j2_arr, density_arr, cd_arr = (np.asarray(x, dtype=np.float64) for x in scales)
    has_thrust = bool(np.any(rows != 0.0))
    arrays = (j2_arr, density_arr, cd_arr)
    k = _kernel((rows[0], rows[1], rows[2]), has_thrust, fm, sc, arrays, _ops(False, fm.r_body))
    return k, tuple(np.ascontiguousarray(s.T))


def _rk4_steps(
    s: Array, thrust: Array, h: float, steps: int, fm: ForceModel, sc: Spacecraft
) -> Array:
    """``steps`` RK4 steps of (N, 7) states under RTN thrust [N] held constant."""
    k, comps = _kernel_and_components(s, thrust, fm, sc)
    for _ in range(steps):
        comps = _rk4_step(k, h, comps)
    return _states(comps, s.shape)


def _states(comps: tuple[Any, ...], shape: tuple[int, ...]) -> Array:
    """The 7 components (floats or (N,) rows) back as contiguous (N, 7) states."""
    return np.ascontiguousarray(np.array(comps, dtype=np.float64).T).reshape(shape)


def _as_batch(state: Array, thrust_rtn_n: Array) -> tuple[Array, Array]:
    s = np.asarray(state, dtype=np.float64)
    th = np.broadcast_to(np.asarray(thrust_rtn_n, dtype=np.float64), (s.shape[0], 3))
    return s, th


def state_derivative(
    state: Array, thrust_rtn_n: Array, force_model: ForceModel, spacecraft: Spacecraft
) -> Array:
    """d/dt of (N, 7) states under gravity, J2, drag and RTN thrust [N], with mass flow.

    Mass flow is -|F| / (Isp g0): one vectored thruster whose per-axis components are bounded by
    f_max_n. The density band is that of the state itself.
    """
    s, th = _as_batch(state, thrust_rtn_n)
    k, (x, y, z, vx, vy, vz, m) = _kernel_and_components(s, th, force_model, spacecraft)
    band = _density_band(k, x, y, z)
    acc = _acceleration(k, band, x, y, z, vx, vy, vz, m)
    return _states((vx, vy, vz, *acc, k.mdot), s.shape)


def accel_two_body(r: Array, mu: float = MU_EARTH) -> Array:
    """Point-mass gravity -mu r / |r|^3 [m/s^2], the kernel's term. Shapes: (..., 3) -> (..., 3)."""
    return _terms(_Kernel(_ops(False, R_EARTH), mu, 0.0, 0.0, R_EARTH, None, None, 0.0), r, 0.0)


def accel_j2(
    r: Array, mu: float = MU_EARTH, j2: Scalar = J2_EARTH, r_body: float = R_EARTH
) -> Array:
    """J2 zonal acceleration [m/s^2] (Vallado 2013 eq. 8-30), the kernel's term.

    Shapes: r (..., 3) m -> (..., 3) m/s^2; j2 may be (...,) per batch member.
    """
    j2c = -1.5 * np.asarray(j2) * mu * r_body**2
    return _terms(_Kernel(_ops(False, r_body), 0.0, j2c, 0.0, r_body, None, None, 0.0), r, 0.0)


def _terms(k: _Kernel, r: Array, v: Array | float) -> Array:
    """The kernel's acceleration [m/s^2] at unit mass with the terms ``k`` keeps. (..., 3)."""
    r = np.asarray(r, dtype=np.float64)
    v = np.broadcast_to(np.asarray(v, dtype=np.float64), r.shape)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    acc = _acceleration(k, _density_band(k, x, y, z), x, y, z, vx, vy, vz, 1.0)
    return np.stack(np.broadcast_arrays(*acc), axis=-1)


def accel_drag(
    r: Array,
    v: Array,
    ballistic_m2_kg: Scalar,
    density_scale: Scalar = 1.0,
    r_body: float = R_EARTH,
    omega_earth: float = OMEGA_EARTH,
) -> Array:
    """Drag -1/2 rho (Cd A / m) |v_rel| v_rel in a co-rotating atmosphere (Vallado eq. 8-28),
    by the propagator's own drag term.

    Shapes: r, v (..., 3); ballistic_m2_kg = Cd*A/m, float or (...,) -> (..., 3) m/s^2.
    """
    dragc = -0.5 * (np.asarray(density_scale) * np.asarray(ballistic_m2_kg))
    k = _Kernel(_ops(False, r_body), 0.0, 0.0, omega_earth, r_body, dragc, None, 0.0)
    return _terms(k, r, v)


def rk4_step(
    state: Array, thrust_rtn_n: Array, h: float, force_model: ForceModel, spacecraft: Spacecraft
) -> Array:
    """One classical RK4 step of length h [s] (Butcher 2016, eq. 235a). Shapes: (N, 7) -> (N, 7)."""
    s, th = _as_batch(state, thrust_rtn_n)
    return _rk4_steps(s, th, h, 1, force_model, spacecraft)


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
