"""The run folder's CSV logs: fixed columns, appended row by row, truncated on resume; the
three logs of a curriculum run (episodes.csv, train.csv, eval.csv) and the recent-episode
statistics train.csv reports. Every learner writes through ``CsvLog``."""

from __future__ import annotations

import csv
import math
import os
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch


class CsvLog:
    """Append-only CSV with a fixed header; on resume, rows beyond the checkpoint are dropped.

    An existing file keeps its own header: a run resumed by a version that logs more columns
    goes on writing the columns it started with (the new ones are dropped), so no row is ever
    misaligned with its header."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        self.columns = list(columns)
        new = not path.exists() or path.stat().st_size == 0
        if not new:
            with open(path, newline="") as f:
                header = next(csv.reader(f), None)
            if header:
                self.columns = header
        self._f = open(path, "a", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=self.columns, extrasaction="ignore")
        if new:
            self._w.writeheader()
            self._f.flush()

    def write(self, row: dict[str, Any]) -> None:
        self._w.writerow({k: _fmt(v) for k, v in row.items()})

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()

    @staticmethod
    def truncate_after(path: Path, step: int, column: str = "step") -> None:
        """Keep the header and the rows whose ``column`` is <= ``step`` (rows logged after a
        checkpoint go)."""
        if not path.exists():
            return
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
        if not rows:
            return
        header, body = rows[0], rows[1:]
        col = header.index(column)
        keep = [r for r in body if r and int(float(r[col])) <= step]
        tmp = path.with_suffix(path.suffix + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(keep)
        os.replace(tmp, path)


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (np.floating, torch.Tensor)):
        return f"{float(v):.6g}"
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    return v


EPISODE_COLUMNS = (
    "step",
    "episode",
    "stage",
    "env",
    "return",
    "length",
    "dv",
    "success",
    "reason",
)
TRAIN_COLUMNS = (
    "step",
    "updates",
    "episodes",
    "stage",
    "critic_loss",
    "actor_loss",
    "alpha",
    "alpha_loss",
    "entropy",
    "q_mean",
    "bc_loss",
    "steps_per_s",
    "updates_per_s",
    "wall_s",
    "ret_recent",
    "succ_recent",
    "dv_recent",
)
EVAL_COLUMNS = (
    "step",
    "stage",
    "success_rate",
    "dv_mean",
    "return_mean",
    "steps_in_stage",
    "promoted",
    "new_stage",
    "reason",
)


RECENT_EPISODES = 50
"""Episodes behind train.csv's ``ret_recent``, ``succ_recent`` and ``dv_recent``."""


class RecentEpisodes:
    """(return, success, Delta-v [m/s]) of the latest ``RECENT_EPISODES`` episodes."""

    def __init__(self) -> None:
        self.rows: deque[tuple[float, float, float]] = deque(maxlen=RECENT_EPISODES)

    def add(self, episode_return: float, success: float, dv_mps: float) -> None:
        """One finished episode."""
        self.rows.append((float(episode_return), float(success), dv_mps))

    def stats(self) -> dict[str, float]:
        """Mean return, success rate and Delta-v [m/s] of the recent episodes (NaN if none)."""
        if not self.rows:
            return {"ret_recent": math.nan, "succ_recent": math.nan, "dv_recent": math.nan}
        arr = np.array(self.rows)
        return {
            "ret_recent": float(arr[:, 0].mean()),
            "succ_recent": float(arr[:, 1].mean()),
            "dv_recent": float(arr[:, 2].mean()),
        }


class RunLog:
    """The three logs of a curriculum run (episodes.csv, train.csv, eval.csv) and the rolling
    statistics that train.csv reports (``RecentEpisodes``; steps and updates per second since
    the previous row)."""

    NAMES = ("episodes.csv", "train.csv", "eval.csv")
    """The logs' file names (what a resume truncates)."""

    def __init__(
        self,
        run_dir: Path,
        steps: int,
        updates: int,
        t_start: float,
        train_columns: Sequence[str] = TRAIN_COLUMNS,
    ) -> None:
        """``train_columns``: train.csv's columns (a learner that records other losses, SB3,
        names its own)."""
        self.episodes = CsvLog(run_dir / "episodes.csv", EPISODE_COLUMNS)
        self.train = CsvLog(run_dir / "train.csv", train_columns)
        self.eval = CsvLog(run_dir / "eval.csv", EVAL_COLUMNS)
        self.recent = RecentEpisodes()
        self._t_row, self._steps_row, self._updates_row = t_start, steps, updates

    def episode(self, row: dict[str, Any]) -> None:
        """One finished episode (``EPISODE_COLUMNS``)."""
        self.episodes.write(row)
        self.recent.add(row["return"], row["success"], row["dv"])

    def progress(
        self, row: dict[str, Any], steps: int, updates: int, now: float
    ) -> dict[str, float]:
        """A train.csv row: ``row`` (counters, losses, wall_s) plus the rates since the previous
        row and the recent-episode statistics; flushes. Returns the recent statistics."""
        dt = max(now - self._t_row, 1e-9)
        recent = self.recent.stats()
        self.train.write(
            {
                **row,
                "steps_per_s": (steps - self._steps_row) / dt,
                "updates_per_s": (updates - self._updates_row) / dt,
                **recent,
            }
        )
        self.train.flush()
        self.episodes.flush()
        self._t_row, self._steps_row, self._updates_row = now, steps, updates
        return recent

    def flush(self) -> None:
        for log in (self.episodes, self.train, self.eval):
            log.flush()

    def close(self) -> None:
        for log in (self.episodes, self.train, self.eval):
            log.close()
