"""What the safety tests share: the 500 km reference orbit (r along x, v along y, so RTN is the
ECI axes there) and the hypothesis settings of the slow property tests."""

import numpy as np
from hypothesis import HealthCheck, Phase, settings

MU = 3.986004418e14
A_REF = 6878.0e3
R_REF = np.array([A_REF, 0.0, 0.0])
V_REF = np.array([0.0, np.sqrt(MU / A_REF), 0.0])


def property_settings(max_examples: int) -> settings:
    """Deterministic examples, no shrinking (it takes minutes on these geometries)."""
    return settings(
        max_examples=max_examples,
        deadline=None,
        derandomize=True,
        phases=[Phase.explicit, Phase.reuse, Phase.generate],
        suppress_health_check=[HealthCheck.too_slow],
    )
