"""Atomic writes leave the old file intact when the writer fails."""

import json

import numpy as np
import pytest

from hybridorbit.io import atomic_write, atomic_write_json, atomic_write_npz


def test_failed_write_keeps_previous_file(tmp_path):
    target = tmp_path / "result.json"
    atomic_write_json(target, {"dv": 1.5})

    def broken(handle):
        handle.write(b"{partial")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        atomic_write(target, broken)
    assert json.loads(target.read_text()) == {"dv": 1.5}
    assert list(tmp_path.iterdir()) == [target]


def test_numpy_values_round_trip(tmp_path):
    atomic_write_json(tmp_path / "a.json", {"x": np.arange(3), "y": np.float32(2.5)})
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": [0, 1, 2], "y": 2.5}
    atomic_write_npz(tmp_path / "b.npz", t=np.linspace(0, 1, 5))
    assert np.allclose(np.load(tmp_path / "b.npz")["t"], np.linspace(0, 1, 5))
