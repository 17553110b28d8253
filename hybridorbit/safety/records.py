"""Records of single filter calls (SafetyRecord) and per-episode tallies (SafetyCounters)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

__all__ = ["STATUSES", "SafetyCounters", "SafetyRecord"]

STATUSES: tuple[str, ...] = (
    "nominal_safe",
    "solved",
    "solved_cold",
    "relaxed",
    "fallback",
    "nonfinite_nominal",
    "no_thrust",
    "pass_through",
)
"""Every value of ``SafetyRecord.status``; the meaning of each is in
:mod:`hybridorbit.safety.filter`."""


class SafetyRecord(NamedTuple):
    """Result of one :meth:`CBFSafetyFilter.filter` call (a NamedTuple: cheap to build)."""

    active: bool
    """The filter changed the (box-clipped) nominal command."""

    deviation: float
    """|u_safe - u_nominal| in normalised RTN units (times f_max gives newtons)."""

    deviation_n: float
    """|F_safe - F_nominal| [N]."""

    slack_proximity: float
    """Largest slack used by a proximity barrier (barrier units, m/s); 0 when none relaxed."""

    slack_crossing: float
    """Largest slack used by a crossing miss-distance barrier [m]."""

    slack_corridor: float
    """Largest slack used by an altitude-corridor barrier (m/s)."""

    relaxed: bool
    """Some barrier could not hold: relaxed through its penalised slack, violated without
    control authority (an object at 0 m), or a keep-out sphere entered within the period
    (``keep_out_deficit_m`` > 0)."""

    fallback: bool
    """The command did not come from a verified QP solution: a non-finite nominal, a failed
    check after warm and cold solves (closed-form fallback), or a solver error."""

    status: str
    """One of ``STATUSES``, by precedence: 'no_thrust', 'nonfinite_nominal', 'fallback',
    'relaxed', 'solved_cold', 'solved', 'nominal_safe' ('pass_through' for the null filter);
    the table is in :mod:`hybridorbit.safety.filter`."""

    iterations: int
    """Solver iterations (0 when no QP was solved)."""

    solve_time_s: float
    """Wall time of the whole call [s] (assembly, solve, checks)."""

    active_constraints: tuple[str, ...] = ()
    """Names of the binding constraints, e.g. ('proximity[0]', 'box_T')."""

    n_proximity: int = 0
    """Proximity barriers in force this call."""

    n_crossing: int = 0
    """Crossing barriers in force this call (ahead and within the horizon)."""

    keep_out_deficit_m: float = 0.0
    """Deepest predicted entry into a keep-out sphere during the hold interval [m]: the
    largest d_keep - min_t |rho(t)| over the objects, from the exact closest approach of the
    relative motion under the returned command; 0 when every sphere stays clear."""


@dataclass
class SafetyCounters:
    """Aggregates records over an episode: interventions, relaxations, fallbacks, timing."""

    calls: int = 0
    interventions: int = 0
    relaxations: int = 0
    fallbacks: int = 0
    solve_times_s: list[float] = field(default_factory=list)

    def update(self, record: SafetyRecord) -> None:
        """Add one call's record."""
        self.calls += 1
        self.interventions += int(record.active)
        self.relaxations += int(record.relaxed)
        self.fallbacks += int(record.fallback)
        self.solve_times_s.append(record.solve_time_s)

    def reset(self) -> None:
        """Start a new episode."""
        self.calls = self.interventions = self.relaxations = self.fallbacks = 0
        self.solve_times_s = []

    @property
    def solve_time_p50_s(self) -> float:
        """Median call time [s] (0 with no calls)."""
        return float(np.percentile(self.solve_times_s, 50)) if self.solve_times_s else 0.0

    @property
    def solve_time_p99_s(self) -> float:
        """99th-percentile call time [s] (0 with no calls)."""
        return float(np.percentile(self.solve_times_s, 99)) if self.solve_times_s else 0.0

    def as_dict(self) -> dict[str, float]:
        """Flat summary for reports."""
        return {
            "calls": float(self.calls),
            "interventions": float(self.interventions),
            "relaxations": float(self.relaxations),
            "fallbacks": float(self.fallbacks),
            "solve_time_p50_s": self.solve_time_p50_s,
            "solve_time_p99_s": self.solve_time_p99_s,
        }
