"""Truth dynamics: two-body + J2 + drag + thrust with mass flow, and a batched RK4 propagator.

State vectors are ``(N, 7)`` = r (3) m, v (3) m/s, mass kg, ECI (J2000 axes). Thrust is given per
state in the spacecraft's RTN frame in newtons and held constant in that frame over a step (the
attitude controller tracks the local frame), i.e. zero-order hold in RTN.

Every kernel is vectorised over the leading batch axis. Parameters may be floats or ``(N,)``
arrays, so a batch can carry one perturbation set per member (domain randomisation, sweeps).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hybridorbit.astro.atmosphere import _density_unchecked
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
        return replace(self, **scales)


@dataclass(frozen=True)
class Spacecraft:
    """Spacecraft physical parameters (DESIGN.md: 500 kg wet, 20 N per axis, Isp 220 s)."""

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


def state_derivative(
    state: Array, thrust_rtn_n: Array, force_model: ForceModel, spacecraft: Spacecraft
) -> Array:
    """d/dt of (N, 7) states under gravity, J2, drag and RTN thrust [N], with mass flow.

    Fused for speed (one pass over r, v): the separate ``accel_*`` kernels are the reference
    implementations and the tests check this sum against them. Mass flow is -|F| / (Isp g0):
    one vectored thruster whose per-axis components are bounded by f_max_n.
    """
    fm = force_model
    x, y, z = state[:, 0], state[:, 1], state[:, 2]
    vx, vy, vz = state[:, 3], state[:, 4], state[:, 5]
    m = state[:, 6]
    r2 = x * x + y * y + z * z
    r_norm = np.sqrt(r2)
    inv_r = 1.0 / r_norm
    inv_r3 = inv_r * inv_r * inv_r

    # Two-body + J2 (Vallado eq. 8-30) in one factorised expression.
    z2_r2 = z * z / r2
    j2_factor = -1.5 * fm.j2 * np.asarray(fm.j2_scale) * fm.mu * fm.r_body**2 * inv_r3 / r2
    common = -fm.mu * inv_r3 + j2_factor * (1.0 - 5.0 * z2_r2)
    ax = common * x
    ay = common * y
    az = (common + 2.0 * j2_factor) * z

    if fm.drag:
        vrx = vx + fm.omega_earth * y
        vry = vy - fm.omega_earth * x
        speed = np.sqrt(vrx * vrx + vry * vry + vz * vz)
        rho = _density_unchecked(r_norm - fm.r_body, fm.density_scale)
        drag = -0.5 * rho * np.asarray(spacecraft.cd) * spacecraft.area_m2 / m * speed
        ax = ax + drag * vrx
        ay = ay + drag * vry
        az = az + drag * vz

    out = np.empty_like(state)
    fr, ft, fn = thrust_rtn_n[:, 0], thrust_rtn_n[:, 1], thrust_rtn_n[:, 2]
    # RTN basis: R = r/|r|, N = h/|h|, T = N x R (rows of frames.rtn_basis).
    hx = y * vz - z * vy
    hy = z * vx - x * vz
    hz = x * vy - y * vx
    inv_h = 1.0 / np.sqrt(hx * hx + hy * hy + hz * hz)
    nx, ny, nz = hx * inv_h, hy * inv_h, hz * inv_h
    rx, ry, rz = x * inv_r, y * inv_r, z * inv_r
    tx = ny * rz - nz * ry
    ty = nz * rx - nx * rz
    tz = nx * ry - ny * rx
    inv_m = 1.0 / m
    out[:, 0] = vx
    out[:, 1] = vy
    out[:, 2] = vz
    out[:, 3] = ax + (fr * rx + ft * tx + fn * nx) * inv_m
    out[:, 4] = ay + (fr * ry + ft * ty + fn * ny) * inv_m
    out[:, 5] = az + (fr * rz + ft * tz + fn * nz) * inv_m
    out[:, 6] = -np.sqrt(fr * fr + ft * ft + fn * fn) / (spacecraft.isp_s * G0)
    return out


def rk4_step(
    state: Array, thrust_rtn_n: Array, h: float, force_model: ForceModel, spacecraft: Spacecraft
) -> Array:
    """One classical RK4 step of length h [s] (Butcher 2016, eq. 235a). Shapes: (N, 7) -> (N, 7)."""
    k1 = state_derivative(state, thrust_rtn_n, force_model, spacecraft)
    k2 = state_derivative(state + (0.5 * h) * k1, thrust_rtn_n, force_model, spacecraft)
    k3 = state_derivative(state + (0.5 * h) * k2, thrust_rtn_n, force_model, spacecraft)
    k4 = state_derivative(state + h * k3, thrust_rtn_n, force_model, spacecraft)
    return state + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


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
    check_altitude(np.linalg.norm(s[:, :3], axis=1))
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
    for _ in range(substeps):
        s = rk4_step(s, thrust, h, fm, sc)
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
