"""Physical constants, SI units (docs/ARCHITECTURE.md, physics defaults).

Values: EGM-96/WGS-84 gravity parameter and radius, J2 from EGM-2008 (Vallado 2013,
table D-1), IERS mean Earth rotation rate, standard gravity (CGPM 1901).
"""

from __future__ import annotations

import math

MU_EARTH: float = 3.986004418e14
"""Earth's gravitational parameter GM [m^3/s^2]."""

R_EARTH: float = 6378137.0
"""Earth's equatorial radius [m]."""

J2_EARTH: float = 1.08262668e-3
"""Second zonal harmonic of Earth's gravity field [-]."""

OMEGA_EARTH: float = 7.292115e-5
"""Earth's rotation rate about the ECI z axis [rad/s] (co-rotating atmosphere)."""

G0: float = 9.80665
"""Standard gravity [m/s^2] (rocket-equation mass flow F / (Isp g0))."""

SECONDS_PER_DAY: float = 86400.0
"""Length of a day [s]."""

DEG: float = math.pi / 180.0
"""One degree [rad] (multiply a value in degrees by it)."""
