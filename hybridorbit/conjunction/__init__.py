"""hybridorbit/conjunction: CDM reading (KVN and XML) and collision probability methods.

``collision_probability`` (one event), ``collision_probability_batch`` (many, for the
avoidance planner) and ``collision_probability_from_cdm`` are the entry points; the method
names are in ``METHODS``.
"""

from hybridorbit.conjunction.api import (
    METHODS,
    PcResult,
    collision_probability,
    collision_probability_batch,
    collision_probability_from_cdm,
    conjunction_arrays,
)
from hybridorbit.conjunction.cdm_xml import parse_cdm_xml, read_cdm_any, read_cdm_xml

__all__ = [
    "METHODS",
    "PcResult",
    "collision_probability",
    "collision_probability_batch",
    "collision_probability_from_cdm",
    "conjunction_arrays",
    "parse_cdm_xml",
    "read_cdm_any",
    "read_cdm_xml",
]
