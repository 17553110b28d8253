"""CBF-QP safety filter for spacecraft thrust commands (numpy, scipy, osqp only).

    from hybridorbit.safety import CBFSafetyFilter, Obstacles, SafetyConfig
    flt = CBFSafetyFilter(SafetyConfig())
    u_safe, record = flt.filter(u_nominal_rtn, r, v, mass, obstacles)

Barriers: a braking-distance keep-out sphere for proximity objects, a predicted-miss-distance
barrier for crossing conjunctions, the keep-out sphere over the whole control period (exact
closest-approach check), an optional altitude corridor, thrust box and optional norm limit;
see :mod:`hybridorbit.safety.barriers` and :mod:`hybridorbit.safety.filter`. Ames et al. 2019
(CBFs),
Agrawal & Sreenath 2017 (discrete-time CBFs), Xiao & Belta 2019 / Nguyen & Sreenath 2016
(high-order CBFs).
"""

from .barriers import rtn_basis
from .config import SafetyConfig
from .filter import CBFSafetyFilter, PassThroughFilter, QPData
from .obstacles import KIND_AUTO, KIND_CROSSING, KIND_PROXIMITY, Obstacles
from .records import STATUSES, SafetyCounters, SafetyRecord

__all__ = [
    "KIND_AUTO",
    "KIND_CROSSING",
    "KIND_PROXIMITY",
    "STATUSES",
    "CBFSafetyFilter",
    "Obstacles",
    "PassThroughFilter",
    "QPData",
    "SafetyConfig",
    "SafetyCounters",
    "SafetyRecord",
    "rtn_basis",
]
