"""The public API: names, result fields, CDM entry point, batch = loop."""

from __future__ import annotations

import numpy as np
import pytest

from hybridorbit.conjunction import (
    METHODS,
    collision_probability,
    collision_probability_batch,
    collision_probability_from_cdm,
)
from tests.cdm_data import LOCAL_CDM_DIR

CDM = LOCAL_CDM_DIR / "000020580_conj_000022015_20210315_212955_20210313_065123.cdm"


def test_method_names() -> None:
    assert set(METHODS) == {
        "foster",
        "circle",
        "elrod",
        "nc3d",
        "nc2d",
        "mc",
        "maxpc_dilution",
        "maxpc",
        "auto",
    }


@pytest.mark.parametrize("method", ["foster", "circle", "elrod", "nc3d", "auto", "maxpc_dilution"])
def test_from_cdm_result_fields(method: str) -> None:
    res = collision_probability_from_cdm(CDM, method)
    assert 0.0 < res.pc < 1.0
    assert res.method in METHODS and res.reason
    assert res.interval is None
    # HST vs DELTA 2 R/B: CARA Pc2D_NoAdj 6.1148e-4, Nc3D 6.1263e-4.
    if method in ("foster", "circle", "elrod", "auto"):
        assert res.pc == pytest.approx(6.1148e-4, rel=1e-4)
    if method == "nc3d":
        assert res.pc == pytest.approx(6.1263e-4, rel=1e-3)


def test_mc_has_interval() -> None:
    res = collision_probability_from_cdm(CDM, "mc", confidence=0.9)
    assert res.interval is not None and res.confidence == 0.9
    assert res.interval[0] <= res.pc <= res.interval[1]


def test_batch_equals_single() -> None:
    from hybridorbit.conjunction import conjunction_arrays, read_cdm_any

    recs = [read_cdm_any(p) for p in sorted(LOCAL_CDM_DIR.glob("*.cdm"))]
    arrays = [np.stack(x) for x in zip(*[conjunction_arrays(r) for r in recs], strict=True)]
    hbr = np.array([r.hbr_m for r in recs])
    for method in ("auto", "nc3d", "foster"):
        batch = collision_probability_batch(*arrays, hbr, method)
        for i, rec in enumerate(recs):
            one = collision_probability(*conjunction_arrays(rec), rec.hbr_m, method)
            assert one.pc == pytest.approx(batch[i].pc, rel=1e-9)
            assert one.method == batch[i].method
