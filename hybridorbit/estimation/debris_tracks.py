"""Debris tracks: one light Kalman filter per object on its relative state (object minus own).

Prediction is nonlinear in the mean and linear in the covariance (an extended Kalman filter):
the own estimate and the objects (own + rho) go through one batched call of the nominal
two-body + J2 dynamics, the own member with the applied thrust, and rho is their difference; so
the own spacecraft's thrust shows up as an apparent acceleration of every object, and the
differential gravity is exact rather than linearised. The covariance uses the transition matrix
of the linearised relative motion, rho'' = G(r) rho with the gravity gradient
G = mu / r^3 (3 r_hat r_hat^T - I) (the partials of the two-body acceleration, Montenbruck &
Gill 2000 sec. 7.2),
Phi = exp(A dt) to second order (G dt^2 ~ 1e-3 at 30 s, so the truncation is ~1e-7), plus
a random acceleration held over each step for the objects' unmodelled forces (their unknown
drag, higher harmonics): discrete white-noise acceleration, Bar-Shalom et al. 2001 eq. 6.3.2-4.

Updates are the linear Kalman update with H = I (the feed measures rho and rho_dot directly) in
Joseph form, vectorised over the objects measured at an epoch. Malformed measurements are
rejected and counted; measurements outside the chi-square gate are not used (counted), and a
track gated ``reinit_after_gated`` times in a row restarts from the measurement. Tracks not
measured for ``max_coast_s`` are dropped.

The reported covariance adds the own-state covariance to the relative-track covariance: the
feed's relative states are formed against the own estimate in operations, and the cross
correlation is not tracked, so the sum is the conservative choice for collision probability.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import chi2

from hybridorbit.astro.dynamics import ForceModel, Spacecraft, propagate
from hybridorbit.estimation.sensors import DebrisMeasurement
from hybridorbit.estimation.ukf import EventCounts, validate_measurement

Array = NDArray[np.float64]

log = logging.getLogger(__name__)

__all__ = ["DebrisTrackConfig", "DebrisTrackCounters", "DebrisTracks"]


@dataclass(frozen=True)
class DebrisTrackConfig:
    """Tuning of the per-object relative-state filters."""

    accel_sigma_mps2: float = 1e-4
    """RMS unmodelled acceleration of an object per axis [m/s^2], held over a step (DWNA)."""
    gate_probability: float = 1e-6
    """False-alarm probability of the chi-square gate (6 dof)."""
    reinit_after_gated: int = 3
    """Consecutive gated measurements after which a track restarts from the measurement."""
    max_coast_s: float = 900.0
    """A track not measured for this long is dropped [s]."""
    max_substep_s: float = 30.0
    """Longest RK4 substep of the relative prediction [s] (one 30 s step: see UKFConfig)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.accel_sigma_mps2) and self.accel_sigma_mps2 >= 0):
            raise ValueError(
                f"DebrisTrackConfig.accel_sigma_mps2: must be finite and >= 0, got "
                f"{self.accel_sigma_mps2}"
            )
        for name in ("max_coast_s", "max_substep_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"DebrisTrackConfig.{name}: must be finite and > 0, got {value}")
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(
                f"DebrisTrackConfig.gate_probability: must lie in (0, 1), got "
                f"{self.gate_probability}"
            )
        if not (isinstance(self.reinit_after_gated, int) and self.reinit_after_gated >= 1):
            raise ValueError(
                f"DebrisTrackConfig.reinit_after_gated: must be an integer >= 1, got "
                f"{self.reinit_after_gated}"
            )


@dataclass
class DebrisTrackCounters(EventCounts):
    """Event counts of the debris tracks."""

    updates: int = 0
    """Measurements folded into tracks."""
    new_tracks: int = 0
    """Tracks started."""
    dropped_tracks: int = 0
    """Tracks dropped after coasting too long."""
    rejected_measurements: int = 0
    """Malformed measurements skipped."""
    gated_measurements: int = 0
    """Measurements outside the gate, not folded in."""
    reinitialisations: int = 0
    """Tracks restarted from a measurement after repeated gating."""


class DebrisTracks:
    """The set of relative-state tracks, keyed by mission object id, vectorised over objects."""

    def __init__(
        self,
        config: DebrisTrackConfig | None = None,
        force_model: ForceModel | None = None,
        spacecraft: Spacecraft | None = None,
    ) -> None:
        self.config = config or DebrisTrackConfig()
        # Drag is left out of the relative prediction: the objects' ballistic coefficients are
        # unknown and the differential drag over a step is far below the tracking noise.
        fm = force_model or ForceModel()
        self.force_model = fm.scaled(drag=False)
        self.spacecraft = spacecraft or Spacecraft()
        self.gate = float(chi2.ppf(1.0 - self.config.gate_probability, 6))
        self.reset()

    def reset(self) -> None:
        """Drop every track."""
        self.ids = np.zeros(0, dtype=np.int64)
        self.x = np.zeros((0, 6))
        self.P = np.zeros((0, 6, 6))
        self.last_seen_s = np.zeros(0)
        self._gated_run = np.zeros(0, dtype=np.int64)
        self.counters = DebrisTrackCounters()

    @property
    def n_tracks(self) -> int:
        """Number of live tracks."""
        return int(self.ids.shape[0])

    def predict(self, own_state: ArrayLike, thrust_rtn_n: ArrayLike, dt_s: float) -> None:
        """Propagate every track over ``dt_s`` given the own estimate (7,) at the step start."""
        k = self.n_tracks
        if k == 0:
            return
        own = np.asarray(own_state, dtype=np.float64).reshape(7)
        batch = np.empty((k + 1, 7))
        batch[0] = own
        batch[1:, :6] = own[:6] + self.x
        batch[1:, 6] = own[6]
        thrust = np.zeros((k + 1, 3))
        thrust[0] = np.asarray(thrust_rtn_n, dtype=np.float64).reshape(3)
        substeps = max(1, math.ceil(dt_s / self.config.max_substep_s - 1e-9))
        out = propagate(batch, thrust, dt_s, substeps, self.force_model, self.spacecraft, False)
        self.x = out[1:, :6] - out[0, :6]

        r = own[:3]
        rn = float(np.linalg.norm(r))
        rh = r / rn
        g = self.force_model.mu / rn**3 * (3.0 * np.outer(rh, rh) - np.eye(3))
        eye = np.eye(3)
        phi = np.empty((6, 6))
        phi[:3, :3] = eye + 0.5 * g * dt_s**2
        phi[:3, 3:] = eye * dt_s + g * dt_s**3 / 6.0
        phi[3:, :3] = g * dt_s
        phi[3:, 3:] = eye + 0.5 * g * dt_s**2
        # DWNA (Bar-Shalom eq. 6.3.2-4): a random acceleration held over the step.
        sig2 = self.config.accel_sigma_mps2**2
        q = np.zeros((6, 6))
        for i in range(3):
            q[i, i] = sig2 * dt_s**4 / 4.0
            q[i, i + 3] = q[i + 3, i] = sig2 * dt_s**3 / 2.0
            q[i + 3, i + 3] = sig2 * dt_s**2
        self.P = phi @ self.P @ phi.T + q
        self.P = 0.5 * (self.P + np.swapaxes(self.P, 1, 2))

    def update(self, t_s: float, measurements: list[DebrisMeasurement]) -> None:
        """Fold in the epoch's measurements; start tracks for new ids; drop stale tracks."""
        rows: list[int] = []
        zs: list[Array] = []
        rs: list[Array] = []
        new_ids: list[int] = []
        new_z: list[Array] = []
        new_r: list[Array] = []
        index = {int(i): j for j, i in enumerate(self.ids)}
        for meas in measurements:
            try:
                # floored: a noise-free tracker reports R = 0 (module docstring of
                # hybridorbit.estimation.ukf)
                checked = validate_measurement(meas.z, meas.covariance, floor=True)
                oid = int(meas.object_id)
            except (AttributeError, TypeError, ValueError) as exc:
                checked = f"malformed record ({exc})"
                oid = -1
            if isinstance(checked, str):
                self.counters.rejected_measurements += 1
                log.warning("DebrisTracks: measurement of object %s rejected: %s", oid, checked)
                continue
            if oid in index:
                rows.append(index[oid])
                zs.append(checked[0])
                rs.append(checked[1])
            elif oid not in new_ids:
                new_ids.append(oid)
                new_z.append(checked[0])
                new_r.append(checked[1])
        if rows:
            self._update_rows(t_s, np.array(rows), np.array(zs), np.array(rs))
        if new_ids:
            self.ids = np.concatenate([self.ids, np.array(new_ids, dtype=np.int64)])
            self.x = np.concatenate([self.x, np.array(new_z)])
            self.P = np.concatenate([self.P, np.array(new_r)])
            self.last_seen_s = np.concatenate([self.last_seen_s, np.full(len(new_ids), t_s)])
            self._gated_run = np.concatenate([self._gated_run, np.zeros(len(new_ids), np.int64)])
            self.counters.new_tracks += len(new_ids)
            order = np.argsort(self.ids, kind="stable")
            self._take(order)
        stale = t_s - self.last_seen_s > self.config.max_coast_s
        if np.any(stale):
            self.counters.dropped_tracks += int(np.sum(stale))
            self._take(np.flatnonzero(~stale))

    def _take(self, keep: NDArray[np.int64]) -> None:
        self.ids = self.ids[keep]
        self.x = self.x[keep]
        self.P = self.P[keep]
        self.last_seen_s = self.last_seen_s[keep]
        self._gated_run = self._gated_run[keep]

    def _update_rows(self, t_s: float, rows: NDArray[np.int64], z: Array, r: Array) -> None:
        x, p = self.x[rows], self.P[rows]
        y = z - x
        s = p + r
        s_inv = np.linalg.inv(s)
        nis = np.einsum("ki,kij,kj->k", y, s_inv, y)
        ok = nis <= self.gate
        gated = ~ok
        if np.any(gated):
            self.counters.gated_measurements += int(np.sum(gated))
            self._gated_run[rows[gated]] += 1
            restart = gated & (self._gated_run[rows] >= self.config.reinit_after_gated)
            if np.any(restart):
                self.counters.reinitialisations += int(np.sum(restart))
                log.info("DebrisTracks: restarting %d track(s) from measurements", restart.sum())
                self.x[rows[restart]] = z[restart]
                self.P[rows[restart]] = r[restart]
                self.last_seen_s[rows[restart]] = t_s
                self._gated_run[rows[restart]] = 0
        if not np.any(ok):
            return
        rows, x, p, y, r, s_inv = rows[ok], x[ok], p[ok], y[ok], r[ok], s_inv[ok]
        gain = p @ s_inv
        x_new = x + np.einsum("kij,kj->ki", gain, y)
        i_k = np.eye(6) - gain
        # Joseph form keeps P symmetric PD under rounding (Bar-Shalom eq. 5.2.3-18).
        p_new = i_k @ p @ np.swapaxes(i_k, 1, 2) + gain @ r @ np.swapaxes(gain, 1, 2)
        self.x[rows] = x_new
        self.P[rows] = 0.5 * (p_new + np.swapaxes(p_new, 1, 2))
        self.last_seen_s[rows] = t_s
        self._gated_run[rows] = 0
        self.counters.updates += int(rows.shape[0])

    def report(self, own_covariance: ArrayLike) -> tuple[NDArray[np.int64], Array, Array, Array]:
        """(ids (K,), rel_position (K, 3), rel_velocity (K, 3), covariance (K, 6, 6)).

        The covariance includes the own-state covariance (see the module docstring).
        """
        own_p = np.asarray(own_covariance, dtype=np.float64).reshape(6, 6)
        return (
            self.ids.copy(),
            self.x[:, :3].copy(),
            self.x[:, 3:].copy(),
            self.P + own_p,
        )
