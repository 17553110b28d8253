"""NASA CARA's 27 CDMs and their Pc values (``../shared/data/cara_cdm``), stacked."""

from __future__ import annotations

import csv
from dataclasses import dataclass

import numpy as np
import pytest

from hybridorbit.conjunction import conjunction_arrays
from hybridorbit.conjunction.cdm import Conjunction, read_cdm
from tests.cdm_data import shared_cdm_dir


@dataclass(frozen=True)
class CaraSet:
    rows: list[dict[str, str]]
    records: list[Conjunction]
    arrays: tuple[np.ndarray, ...]
    hbr: np.ndarray

    def col(self, name: str) -> np.ndarray:
        return np.array([float(r[name]) for r in self.rows])

    @property
    def cara_2d_valid(self) -> np.ndarray:
        """CARA's classification: "No 2D-Pc method usage violation ..." rows."""
        return np.array(
            [r["Comment"].startswith("No 2D-Pc method usage violation") for r in self.rows]
        )


def load_cara() -> CaraSet:
    folder = shared_cdm_dir()
    if folder is None:
        pytest.skip("NASA CARA CDM set (../shared/data/cara_cdm) not present")
    with (folder / "expected_pc.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    records = [read_cdm(folder / f"{r['Conjunction_ID']}.cdm") for r in rows]
    arrays = tuple(np.stack(x) for x in zip(*[conjunction_arrays(c) for c in records], strict=True))
    return CaraSet(rows, records, arrays, np.array([c.hbr_m for c in records]))
