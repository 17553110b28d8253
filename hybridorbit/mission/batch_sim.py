"""Batched mission simulation shared by the single env (N = 1) and the vector env (N members).

Pure numpy over the batch: one RK4 call for all spacecraft, debris from precomputed ephemerides
(debris never thrust, so their trajectories do not depend on the controller), rewards and
observations as array expressions. Episode ends are masks; resets copy rows from a
`MissionPool`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import G0, R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.mission.encounters import build_ephemeris
from hybridorbit.mission.env_kernels import mean_elements_fast
from hybridorbit.mission.observation import (
    DEFAULT_LAYOUT,
    MissionTable,
    ObsLayout,
    compile_missions,
    encode_batch,
    task_indices,
)
from hybridorbit.mission.perturbations import apply_actuator
from hybridorbit.mission.reward import (
    TERMS,
    RewardConfig,
    adaptive_weights,
    dv_distance,
    reward_terms,
    total_reward,
)
from hybridorbit.mission.tasks import Mission

Array = NDArray[np.float64]

REASONS: tuple[str, ...] = (
    "",
    "collision",
    "altitude_floor",
    "propellant_exhausted",
    "complete",
    "deadline_missed",
    "time_limit",
)
"""info["reason"] values; index = reason code. Codes 1-5 terminate, 6 truncates."""
_REASON_ARR = np.array(REASONS)
N_WINDOWS_MAX = 4

BatchFilter = Callable[
    [Array, Array, Array, Array, NDArray[np.bool_], Array], tuple[Array, Mapping[str, Any]]
]
"""Batched safety-filter hook: (t (N,), state (N,7), debris_rel_pos (N,K,3) ECI,
debris_rel_vel (N,K,3), mask (N,K), command (N,3)) -> (filtered command (N,3), record)."""


@dataclass(frozen=True)
class EnvConfig:
    """Settings of the environments (single and vector)."""

    dt_s: float = 30.0
    """Decision period [s] (30 s for every shipped result and policy)."""
    substeps: int | None = None
    """RK4 substeps per decision; None: ceil(dt_s / 10 s) (10 s substeps)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Reward weights."""
    altitude_floor_m: float = 200e3
    """Episode ends (terminated) below this altitude [m]."""
    hard_body_m: float = 10.0
    """Collision (terminated) when an object comes closer than this within a step [m]."""
    n_debris_max: int = 5
    """Debris slots; missions with more objects are rejected (ValueError)."""
    spacecraft: Spacecraft = field(default_factory=Spacecraft)
    """Nominal spacecraft (truth applies the mission's Cd scale and mass error)."""
    force_model: ForceModel = field(default_factory=ForceModel)
    """Nominal force model (truth applies the mission's density and J2 scales)."""
    obs_pos_sigma_m: float = 0.0
    """Gaussian noise on observed positions (own and relative), 1 sigma per axis [m]."""
    obs_vel_sigma_m_s: float = 0.0
    """Gaussian noise on observed velocities, 1 sigma per axis [m/s]."""
    mission_sensor_noise: bool = True
    """Where obs_*_sigma is 0, use the mission's Perturbation.pos_sigma_m / vel_sigma_m_s (a
    sensor-noise sweep point then reaches the observations); the truth is never noisy."""

    def __post_init__(self) -> None:
        checks = {
            "dt_s": (self.dt_s > 0 and math.isfinite(self.dt_s), "> 0 s"),
            "altitude_floor_m": (self.altitude_floor_m >= 100e3, ">= 100e3 m"),
            "hard_body_m": (self.hard_body_m > 0, "> 0 m"),
            "n_debris_max": (0 <= self.n_debris_max <= 16, "[0, 16]"),
            "obs_pos_sigma_m": (self.obs_pos_sigma_m >= 0, ">= 0"),
            "obs_vel_sigma_m_s": (self.obs_vel_sigma_m_s >= 0, ">= 0"),
        }
        if self.substeps is not None:
            checks["substeps"] = (
                int(self.substeps) == self.substeps and self.substeps >= 1,
                "integer >= 1",
            )
        for name, (ok, allowed) in checks.items():
            if not ok:
                raise ValueError(f"EnvConfig.{name}: got {getattr(self, name)}, allowed {allowed}")

    @property
    def n_substeps(self) -> int:
        """RK4 substeps per decision."""
        return (
            int(self.substeps)
            if self.substeps is not None
            else max(1, math.ceil(self.dt_s / 10.0 - 1e-9))
        )

    def replace(self, **changes: Any) -> EnvConfig:
        """A validated copy with fields changed."""
        return replace(self, **changes)


@dataclass(frozen=True, eq=False)
class MissionPool:
    """Missions compiled for one env config: padded table plus debris ephemerides (M, K, W, 6)."""

    missions: tuple[Mission, ...]
    table: MissionTable
    eph_first: NDArray[np.int64]
    eph_last: NDArray[np.int64]
    eph_states: Array

    @property
    def size(self) -> int:
        """Number of missions."""
        return len(self.missions)

    @staticmethod
    def build(missions: Sequence[Mission], config: EnvConfig) -> MissionPool:
        """Compile ``missions`` and propagate their debris on the decision grid (batched)."""
        if len(missions) == 0:
            raise ValueError("missions: got an empty list, allowed >= 1 mission")
        k_n = config.n_debris_max
        table = compile_missions(missions, k_n)
        if table.windows.shape[1] > N_WINDOWS_MAX:
            raise ValueError(f"no_thrust_windows: at most {N_WINDOWS_MAX} per mission")
        pad = N_WINDOWS_MAX - table.windows.shape[1]
        table = replace(
            table, windows=np.pad(table.windows, ((0, 0), (0, pad), (0, 0)), constant_values=np.inf)
        )
        m = len(missions)
        rows = [(i, k) for i in range(m) for k in range(len(missions[i].debris))]
        first = np.full((m, k_n), 1 << 40, np.int64)
        last = np.full((m, k_n), -1, np.int64)
        if rows:
            deb = [missions[i].debris[k] for i, k in rows]
            fms = [missions[i].truth_force_model(config.force_model) for i, _ in rows]
            eph = build_ephemeris(deb, config.dt_s, config.n_substeps, fms)
            states = np.zeros((m, k_n, eph.states.shape[1], 6))
            for j, (i, k) in enumerate(rows):
                first[i, k], last[i, k] = eph.first[j], eph.last[j]
                states[i, k] = eph.states[j]
        else:
            states = np.zeros((m, k_n, 1, 6))
        return MissionPool(tuple(missions), table, first, last, states)


def _dot(a: Array, b: Array) -> Array:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def hermite_min_distance(p0: Array, v0: Array, p1: Array, v1: Array, h: float) -> Array:
    """Min |p(s)| over a step of the cubic Hermite interpolant of relative states.

    Shapes: (M, 3) -> (M,). Newton on g(s) = p.p' from the straight-line guess; exact for
    straight relative motion, and the cubic captures the curvature of fast crossings.
    """
    return _hermite_closest(p0, v0, p1, v1, h)[0]


def _hermite_closest(
    p0: Array, v0: Array, p1: Array, v1: Array, h: float
) -> tuple[Array, Array, Array]:
    """(min distance, time of it in the step [s], relative speed there) (M,) each."""
    c1 = h * v0
    c2 = -3.0 * p0 - 2.0 * c1 + 3.0 * p1 - h * v1
    c3 = 2.0 * p0 + c1 - 2.0 * p1 + h * v1
    dp = p1 - p0
    s = np.clip(-_dot(p0, dp) / np.maximum(_dot(dp, dp), 1e-12), 0.0, 1.0)
    for _ in range(4):
        ss = s[:, None]
        p = p0 + ss * (c1 + ss * (c2 + ss * c3))
        d1 = c1 + ss * (2.0 * c2 + ss * (3.0 * c3))
        d2 = 2.0 * c2 + 6.0 * ss * c3
        g = _dot(p, d1)
        dg = _dot(d1, d1) + _dot(p, d2)
        s = np.clip(s - g / np.where(np.abs(dg) > 1e-12, dg, 1e-12), 0.0, 1.0)
    ss = s[:, None]
    p = p0 + ss * (c1 + ss * (c2 + ss * c3))
    d1 = c1 + ss * (2.0 * c2 + ss * (3.0 * c3))
    d = np.sqrt(np.minimum(np.minimum(_dot(p, p), _dot(p0, p0)), _dot(p1, p1)))
    return d, s * h, np.sqrt(_dot(d1, d1)) / h


def _time_inside(d_min: Array, t_star: Array, speed: Array, d_safe: Array, h: float) -> Array:
    """Seconds of a step spent inside d_safe, straight-line passage through the closest point.

    A crossing object is inside a 1 km sphere for a fraction of a second; counting whole steps
    would make the collision term depend on where the step boundaries fall.
    """
    half = np.sqrt(np.maximum(d_safe**2 - d_min**2, 0.0)) / np.maximum(speed, 1e-9)
    return np.maximum(np.minimum(t_star + half, h) - np.maximum(t_star - half, 0.0), 0.0)


class BatchSim:
    """N missions stepped together. Not a gymnasium object: the envs wrap it."""

    def __init__(self, n: int, config: EnvConfig, layout: ObsLayout = DEFAULT_LAYOUT) -> None:
        if layout.n_debris_max != config.n_debris_max:
            raise ValueError(
                f"layout.n_debris_max: got {layout.n_debris_max}, must equal "
                f"EnvConfig.n_debris_max = {config.n_debris_max}"
            )
        self.n, self.cfg, self.layout = n, config, layout
        k_n = config.n_debris_max
        self.table: MissionTable | None = None
        self.t = np.zeros(n)
        self.k = np.zeros(n, np.int64)
        self.state = np.zeros((n, 7))
        self.prev_cmd = np.zeros((n, 3))
        self.d_prev = np.zeros(n)
        self.shaping_task = np.full(n, -1, np.int64)
        self.done_task: NDArray[np.bool_] = np.zeros((n, 1), bool)
        self.violated = np.zeros((n, k_n), bool)
        self.inside = np.zeros((n, k_n), bool)
        self.closed = np.zeros((n, k_n), bool)
        self.left_corridor = np.zeros(n, bool)
        self.was_outside = np.zeros(n, bool)
        self.tol_scale = np.ones(n)
        self.pos_sigma = np.zeros(n)
        self.vel_sigma = np.zeros(n)
        self._noisy = False
        """Curriculum loosening of the transfer tolerances per member (1 = the mission's own)."""
        self.last_reason = np.zeros(n, np.int64)
        self.ep_terms = np.zeros((n, len(TERMS)))
        self.ep_return = np.zeros(n)
        self.ep_dv = np.zeros(n)
        self.ep_steps = np.zeros(n, np.int64)
        self.eph_first = np.zeros((n, k_n), np.int64)
        self.eph_last = np.full((n, k_n), -1, np.int64)
        self.eph_states = np.zeros((n, k_n, 1, 6))
        self.rel_pos = np.zeros((n, k_n, 3))
        self.rel_vel = np.zeros((n, k_n, 3))
        self.vis = np.zeros((n, k_n), bool)
        self.mean = np.zeros((n, 6))
        self.mission_index = np.zeros(n, np.int64)
        self._indices: tuple[NDArray[np.int64], ...] | None = None
        self.pool_of: list[MissionPool | None] = [None] * n
        fm, sc = config.force_model, config.spacecraft
        self.dens = np.ones(n) * np.asarray(fm.density_scale)
        self.j2s = np.ones(n) * np.asarray(fm.j2_scale)
        self.cd = np.ones(n) * np.asarray(sc.cd)
        self._fm_base = fm
        self._cd_base = np.ones(n) * np.asarray(sc.cd)
        self._dens_base = self.dens.copy()
        self._j2_base = self.j2s.copy()
        # The frozen models hold references to these arrays, updated in place on resets.
        self.fm = replace(fm, density_scale=self.dens, j2_scale=self.j2s)
        self.sc = replace(sc, cd=self.cd)
        self.gain = np.ones(n)
        self.rot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()

    # ------------------------------------------------------------------ loading
    def load(self, idx: NDArray[np.int64], pool: MissionPool, rows: NDArray[np.int64]) -> None:
        """Start the missions ``pool.missions[rows]`` in members ``idx``."""
        src = pool.table
        if self.table is None:
            self.table = MissionTable(
                **{
                    f.name: np.zeros(
                        (self.n, *getattr(src, f.name).shape[1:]), dtype=getattr(src, f.name).dtype
                    )
                    for f in fields(MissionTable)
                }
            )
            self.done_task = np.zeros((self.n, src.mode.shape[1]), bool)
        tbl = self.table
        for f in fields(MissionTable):
            getattr(tbl, f.name)[idx] = getattr(src, f.name)[rows]
        width = pool.eph_states.shape[2]
        if width > self.eph_states.shape[2]:
            grow = width - self.eph_states.shape[2]
            self.eph_states = np.pad(self.eph_states, ((0, 0), (0, 0), (0, grow), (0, 0)))
        self.eph_states[idx] = 0.0
        self.eph_states[idx, :, :width] = pool.eph_states[rows]
        self.eph_first[idx] = pool.eph_first[rows]
        self.eph_last[idx] = pool.eph_last[rows]
        self.dens[idx] = self._dens_base[idx] * src.density_scale[rows]
        self.j2s[idx] = self._j2_base[idx] * src.j2_scale[rows]
        self.cd[idx] = self._cd_base[idx] * src.cd_scale[rows]
        self.gain[idx] = src.thrust_gain[rows]
        self.rot[idx] = src.thrust_rot[rows]
        self.state[idx] = src.initial_state[rows]
        self.t[idx] = 0.0
        self.k[idx] = 0
        self.prev_cmd[idx] = 0.0
        self.d_prev[idx] = 0.0
        self.shaping_task[idx] = -1
        self.done_task[idx] = False
        self.violated[idx] = False
        self.inside[idx] = False
        self.closed[idx] = False
        self.left_corridor[idx] = False
        self.was_outside[idx] = False
        cfg = self.cfg
        use = cfg.mission_sensor_noise
        self.pos_sigma[idx] = (
            cfg.obs_pos_sigma_m if cfg.obs_pos_sigma_m > 0 else src.pos_sigma[rows] * use
        )
        self.vel_sigma[idx] = (
            cfg.obs_vel_sigma_m_s if cfg.obs_vel_sigma_m_s > 0 else src.vel_sigma[rows] * use
        )
        self._noisy = bool(np.any(self.pos_sigma > 0) or np.any(self.vel_sigma > 0))
        self.last_reason[idx] = 0
        self.ep_terms[idx] = 0.0
        self.ep_return[idx] = 0.0
        self.ep_dv[idx] = 0.0
        self.ep_steps[idx] = 0
        self.mission_index[idx] = rows
        for i in idx.tolist():
            self.pool_of[i] = pool
        self._indices = None
        self._debris_now(idx)
        self.mean[idx] = self._truth_mean(self.state[idx], idx)

    def _truth_mean(self, state: Array, idx: NDArray[np.int64] | slice) -> Array:
        """Mean elements under each member's TRUTH J2: tolerances and corridors judge the real
        orbit (with J2 x 1.2 the nominal short-period terms would leave a +-1.9 km ripple in a)."""
        return mean_elements_fast(state, self._fm_base.mu, self._fm_base.j2 * self.j2s[idx])

    def mission(self, i: int) -> Mission:
        """The mission member i is running."""
        pool = self.pool_of[i]
        assert pool is not None
        return pool.missions[int(self.mission_index[i])]

    # ------------------------------------------------------------------ debris
    def _debris_at(
        self, idx: NDArray[np.int64] | slice, k: NDArray[np.int64]
    ) -> tuple[Array, NDArray[np.bool_]]:
        first = self.eph_first[idx]
        last = self.eph_last[idx]
        kk = k[:, None]
        vis = (first <= kk) & (kk <= last)
        w = np.clip(kk - first, 0, self.eph_states.shape[2] - 1)
        eph = self.eph_states[idx]
        n_i = eph.shape[0]
        deb = eph[np.arange(n_i)[:, None], np.arange(eph.shape[1])[None, :], w]
        return deb, vis

    def _debris_now(self, idx: NDArray[np.int64]) -> None:
        deb, vis = self._debris_at(idx, self.k[idx])
        self.rel_pos[idx] = np.where(
            vis[:, :, None], deb[:, :, :3] - self.state[idx, None, :3], 0.0
        )
        self.rel_vel[idx] = np.where(
            vis[:, :, None], deb[:, :, 3:] - self.state[idx, None, 3:6], 0.0
        )
        self.vis[idx] = vis

    # ------------------------------------------------------------------ observation
    def observe(
        self, rng: np.random.Generator | None = None, idx: NDArray[np.int64] | None = None
    ) -> NDArray[np.float32]:
        """Flat observations of the current states, all members or rows ``idx``.

        Gaussian noise (from ``rng``) is added to the observed own r, v and to the relative
        debris states where a member's sigma is > 0 (EnvConfig.obs_*_sigma, else the mission's
        sensor sigmas when EnvConfig.mission_sensor_noise); the truth is untouched.
        """
        tbl = self.table
        assert tbl is not None
        if idx is None:
            sel: NDArray[np.int64] | slice = slice(None)
            sub, indices, n = tbl, self._indices, self.n
        else:
            sel = idx
            sub = MissionTable(**{f.name: getattr(tbl, f.name)[idx] for f in fields(MissionTable)})
            indices, n = None, idx.size
        state, mean = self.state[sel], self.mean[sel]
        rel_pos, rel_vel, vis = self.rel_pos[sel], self.rel_vel[sel], self.vis[sel]
        if rng is not None and self._noisy:
            ps = self.pos_sigma[sel][:, None]
            vs = self.vel_sigma[sel][:, None]
            state = state.copy()
            state[:, :3] += ps * rng.standard_normal((n, 3))
            state[:, 3:6] += vs * rng.standard_normal((n, 3))
            mean = self._truth_mean(state, sel)
            m3 = vis[:, :, None]
            rel_pos = rel_pos + ps[:, :, None] * rng.standard_normal(rel_pos.shape) * m3
            rel_vel = rel_vel + vs[:, :, None] * rng.standard_normal(rel_vel.shape) * m3
        return encode_batch(
            sub,
            self.t[sel],
            state,
            mean,
            rel_pos,
            rel_vel,
            vis,
            self.prev_cmd[sel],
            self.cfg.spacecraft,
            self.layout,
            indices,  # type: ignore[arg-type]
        )

    # ------------------------------------------------------------------ step
    def step(
        self, action: Array, action_filter: BatchFilter | None = None
    ) -> tuple[Array, NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        """Advance every member one decision. Returns reward, terminated, truncated, info arrays."""
        tbl = self.table
        assert tbl is not None
        cfg, rc = self.cfg, self.cfg.reward
        dt = cfg.dt_s
        a_raw = np.asarray(action, dtype=np.float64).reshape(self.n, 3)
        if not np.all(np.isfinite(a_raw)):
            bad = np.flatnonzero(~np.isfinite(a_raw).all(axis=1))
            raise ValueError(f"action: must be finite, got non-finite rows {bad.tolist()}")
        excess2 = np.sum(np.maximum(np.abs(a_raw) - 1.0, 0.0) ** 2, axis=1)
        cmd = np.clip(a_raw, -1.0, 1.0)
        record: Mapping[str, Any] = {}
        if action_filter is not None:
            cmd, record = action_filter(
                self.t, self.state, self.rel_pos, self.rel_vel, self.vis, cmd
            )
            cmd = np.asarray(cmd, dtype=np.float64).reshape(self.n, 3)
            excess2 = excess2 + np.sum(np.maximum(np.abs(cmd) - 1.0, 0.0) ** 2, axis=1)
            cmd = np.clip(cmd, -1.0, 1.0)
        dcmd2 = np.sum((cmd - self.prev_cmd) ** 2, axis=1)
        sc = self.sc
        has_prop = self.state[:, 6] > sc.dry_mass_kg
        f_cmd = cmd * (sc.f_max_n * has_prop)[:, None]
        f_true = apply_actuator(f_cmd, self.gain, self.rot)
        t0 = self.t
        t1 = t0 + dt
        win = tbl.windows
        overlap = np.sum(
            np.maximum(
                np.minimum(win[:, :, 1], t1[:, None]) - np.maximum(win[:, :, 0], t0[:, None]), 0.0
            ),
            axis=1,
        )
        no_thrust = overlap * np.linalg.norm(cmd, axis=1) * has_prop

        s0 = self.state
        s1 = propagate(s0, f_true, dt, cfg.n_substeps, self.fm, sc, check=False)
        # Exact rocket equation on the mass actually spent (time-step invariant).
        dv = sc.isp_s * G0 * np.log(s0[:, 6] / s1[:, 6])

        k1 = self.k + 1
        deb, vis1 = self._debris_at(slice(None), k1)
        rel_p1 = deb[:, :, :3] - s1[:, None, :3]
        rel_v1 = deb[:, :, 3:] - s1[:, None, 3:6]
        rel_p1 = np.where(vis1[:, :, None], rel_p1, 0.0)
        rel_v1 = np.where(vis1[:, :, None], rel_v1, 0.0)
        d_end = np.where(vis1, np.sqrt(np.sum(rel_p1 * rel_p1, axis=2)), np.inf)
        both = self.vis & vis1
        d_min = d_end.copy()
        dsafe = tbl.deb_dsafe
        inside1 = vis1 & (d_end < dsafe)
        # Objects that just appeared: the end sample stands for the step.
        t_in = np.where(inside1 & ~both, dt, 0.0)
        if np.any(both):
            # Only the visible pairs (few per member): the Hermite search on compressed rows.
            ii, kk = np.nonzero(both)
            d_pair, t_star, speed = _hermite_closest(
                self.rel_pos[ii, kk], self.rel_vel[ii, kk], rel_p1[ii, kk], rel_v1[ii, kk], dt
            )
            d_min[ii, kk] = d_pair
            t_in[ii, kk] = _time_inside(d_pair, t_star, speed, dsafe[ii, kk], dt)
        seen = both | vis1
        breach = seen & (d_min < dsafe)
        n_enter = np.sum(breach & ~self.inside, axis=1)
        inside_time = np.sum(t_in, axis=1)
        self.violated |= breach
        closes = tbl.deb_exists & ~self.closed & (t1[:, None] >= tbl.deb_depart - 1e-9)
        n_passed = np.sum(closes & ~self.violated, axis=1)
        self.closed |= closes
        self.inside = inside1
        collision = np.any(seen & (d_min < cfg.hard_body_m), axis=1)

        mean1 = self._truth_mean(s1, slice(None))
        a, ex, ey, inc = mean1[:, 0], mean1[:, 1], mean1[:, 2], mean1[:, 3]
        ecc = np.hypot(ex, ey)
        orbit, current, nxt = task_indices(tbl, t1)
        rows = np.arange(self.n)
        oi = np.maximum(orbit, 0)
        o_mode = np.where(orbit >= 0, tbl.mode[rows, oi], 0)
        c_mode = np.where(current >= 0, tbl.mode[rows, np.maximum(current, 0)], 0)
        a_t, i_t, e_t = tbl.a[rows, oi], tbl.inc[rows, oi], tbl.ecc[rows, oi]
        tol_a, tol_i, tol_e = tbl.tol_a[rows, oi], tbl.tol_inc[rows, oi], tbl.tol_ecc[rows, oi]
        da, di, de = a - a_t, inc - i_t, ecc - e_t
        is_maint = o_mode == 1
        keep_err2 = np.where(
            is_maint,
            np.clip(da / tol_a, -3, 3) ** 2
            + np.clip(di / tol_i, -3, 3) ** 2
            + 0.5 * np.clip(de / 1e-3, -3, 3) ** 2,
            0.0,
        )
        outside = is_maint & ((np.abs(da) > tol_a) | (np.abs(di) > tol_i))
        corridor_exits = outside & ~self.was_outside  # also a maintain begun outside
        self.was_outside = outside
        self.left_corridor |= outside
        done_now = self.done_task[rows, oi]
        active_tr = (o_mode == 3) & ~done_now
        d_new = np.where(active_tr, dv_distance(a, ecc, inc, a_t, e_t, i_t), 0.0)
        shaping_active = active_tr & (self.shaping_task == orbit)
        ts = self.tol_scale
        reached = (
            active_tr
            & (np.abs(da) < tol_a * ts)
            & (np.abs(de) < tol_e * ts)
            & (np.abs(di) < tol_i * ts)
        )
        self.done_task[rows[reached], oi[reached]] = True
        self.shaping_task = np.where(active_tr & ~reached, orbit, -1)
        d_prev = self.d_prev
        self.d_prev = d_new

        is_tr = tbl.mode == 3
        has_tr = np.any(is_tr, axis=1)
        complete = has_tr & np.all(~is_tr | self.done_task, axis=1)
        missed = np.any(is_tr & ~self.done_task & (tbl.end <= t1[:, None] + 1e-9), axis=1)
        time_limit = t1 >= tbl.duration - 1e-9
        r1 = np.sqrt(s1[:, 0] ** 2 + s1[:, 1] ** 2 + s1[:, 2] ** 2)
        low = r1 - R_EARTH < cfg.altitude_floor_m
        empty = s1[:, 6] <= sc.dry_mass_kg + 1e-9
        reason = np.zeros(self.n, np.int64)
        for code, cond in (
            (6, time_limit),
            (5, missed),
            (4, complete),
            (3, empty),
            (2, low),
            (1, collision),
        ):
            reason = np.where(cond, code, reason)
        terminal_pen = np.select(
            [reason == 1, reason == 2, reason == 3, reason == 5],
            [
                rc.collision_terminal,
                rc.altitude_terminal,
                rc.propellant_terminal,
                rc.deadline_terminal,
            ],
            0.0,
        )

        tca = tbl.deb_tca
        risk = np.max(
            np.where(vis1, np.exp(-np.abs(t1[:, None] - tca) / rc.risk_tau_s), 0.0),
            axis=1,
            initial=0.0,
        )
        weights = adaptive_weights(rc, c_mode, risk, t1, tbl.duration)
        terms = reward_terms(
            rc,
            dt,
            weights,
            keep_err2,
            outside,
            corridor_exits.astype(np.float64),
            n_enter.astype(np.float64),
            inside_time,
            n_passed.astype(np.float64),
            d_prev,
            d_new,
            shaping_active,
            reached.astype(np.float64),
            dv,
            dcmd2,
            excess2,
            no_thrust,
            terminal_pen,
        )
        reward = total_reward(terms)

        self.state = s1
        self.t = t1
        self.k = k1
        self.prev_cmd = cmd
        self.rel_pos, self.rel_vel, self.vis = rel_p1, rel_v1, vis1
        self.mean = mean1
        self._indices = (orbit, current, nxt)
        self.ep_terms += np.stack([terms[k] for k in TERMS], axis=1)
        self.ep_return += reward
        self.ep_dv += dv
        self.ep_steps += 1
        self.last_reason = reason
        terminated = (reason >= 1) & (reason <= 5)
        truncated = reason == 6
        info: dict[str, Any] = {
            "reason_code": reason,
            "reason": _REASON_ARR[reason],
            "t_s": t1.copy(),
            "reward_terms": terms,
            "weights": weights,
            "dv_m_s": dv,
            "min_distance_m": np.min(d_min, axis=1, initial=np.inf),
            "command": cmd,
            "active_mode": c_mode,
            "filter": record,
        }
        return reward, terminated, truncated, info

    def episode_info(self, idx: NDArray[np.int64] | slice) -> dict[str, Any]:
        """Episode sums of the members ``idx`` (call before they are reset).

        ``success``: no entry into any object's d_safe, the maintain corridor never left (also
        before a transfer), no thrust inside a no-thrust window, and the mission complete (every
        transfer reached by its deadline) or, without a transfer, the time limit reached. The
        trainer's curriculum and best-policy choice use this flag, so it is the reports' strict
        success: a looser flag let the v3 policy promote while leaving the corridor every time.
        """
        tbl = self.table
        assert tbl is not None
        is_tr = tbl.mode[idx] == 3
        has_tr = is_tr.any(axis=1)
        reason = self.last_reason[idx]
        clean = ~self.violated[idx].any(axis=1)
        no_thrust_ok = self.ep_terms[idx, TERMS.index("pen_no_thrust")] == 0.0
        success = (
            clean
            & ~self.left_corridor[idx]
            & no_thrust_ok
            & ((reason == 4) | (~has_tr & (reason == 6)))
        )
        return {
            "episode_reward_terms": {k: self.ep_terms[idx, j].copy() for j, k in enumerate(TERMS)},
            "episode_return": self.ep_return[idx].copy(),
            "episode_dv_m_s": self.ep_dv[idx].copy(),
            "episode_steps": self.ep_steps[idx].copy(),
            "transfer_done": (self.done_task[idx] & is_tr).any(axis=1),
            "n_violations": self.violated[idx].sum(axis=1),
            "left_corridor": self.left_corridor[idx].copy(),
            "success": success,
        }
