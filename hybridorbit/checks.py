"""Range checks that every entry point runs on its inputs before it writes anything; each
failure is a ValueError naming the field, its value and the allowed range.

Ranges (inclusive):

- sensor-noise scale ``--noise``: [0, 100] times the default sensor sigmas; 0 asks for the
  sensors' documented minimum noise floor (applied in ``estimation``), not for perfect sensors.
- seeds ``--seed``: integers in [0, 2**32 - 1] (what numpy's seed sequences accept).
- output folder ``--out``: a folder, or a path whose nearest existing parent is a writable
  folder.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

NOISE_SCALE_RANGE: tuple[float, float] = (0.0, 100.0)
"""Allowed multipliers on the default sensor noise (100x the 10 m GNSS sigma is 1 km)."""
SEED_RANGE: tuple[int, int] = (0, 2**32 - 1)
"""Allowed scenario-set / noise seeds."""
BATCH_RANGE: tuple[int, int] = (1, 4096)
"""Allowed lockstep batch sizes (``--batch``; 1 is the sequential loop)."""


def check_range(flag: str, value: float, lo: float, hi: float, note: str = "") -> None:
    """ValueError naming ``flag``, ``value`` and [lo, hi] unless ``value`` is finite and inside."""
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{flag}: got {value!r}, allowed range [{lo:g}, {hi:g}]{note}")


def check_noise_scale(flag: str, value: float) -> None:
    """A sensor-noise multiplier in NOISE_SCALE_RANGE."""
    check_range(flag, value, *NOISE_SCALE_RANGE, " (0 = the sensors' minimum noise floor)")


def check_seed(flag: str, value: int) -> None:
    """A seed in SEED_RANGE."""
    lo, hi = SEED_RANGE
    if not lo <= value <= hi:
        raise ValueError(f"{flag}: got {value}, allowed integers in [{lo}, {hi}]")


def check_out_dir(flag: str, path: Path) -> None:
    """ValueError unless ``path`` is a folder or can be created as one (no write happens here).

    The nearest existing ancestor must be a writable, searchable folder; a file anywhere on the
    way makes every later write fail, after the run has spent its time.
    """
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag}: {path} exists and is not a folder")
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{flag}: {path} lies below {probe}, which is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{flag}: {path} cannot be written ({probe} is not writable)")


def check_batch(flag: str, value: int) -> None:
    """A lockstep batch size in BATCH_RANGE."""
    lo, hi = BATCH_RANGE
    if not lo <= value <= hi:
        raise ValueError(f"{flag}: got {value}, allowed integers in [{lo}, {hi}]")
