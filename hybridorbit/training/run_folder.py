"""The run folder: what every learner's run writes and how a resume reads it back.

One folder per run holds its record (config.json: the settings, the command and the code's
commit, with every resume's command appended), its checkpoints (written atomically: a killed
run leaves the previous file whole), its CSV logs (rows logged after the checkpoint a resume
starts from are dropped, so a resumed run's logs equal the uninterrupted run's) and its
summary. A resume is refused when the command line would change a field that shapes the
trajectory so far (``check_resume_compatible``), naming the field.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from hybridorbit.checks import check_out_dir
from hybridorbit.io import atomic_write, atomic_write_json
from hybridorbit.training.csv_log import CsvLog


def git_commit() -> str:
    """The repository's HEAD commit (plus '-dirty' with uncommitted tracked changes), or ''."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()

    try:
        head = git("rev-parse", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no", "--", "hybridorbit")
        top = git("rev-parse", "--show-toplevel")
    except (OSError, subprocess.CalledProcessError):
        return ""
    if Path(top).resolve() != root:
        # Running from a copy of the tree inside the repository (a frozen snapshot of the
        # working tree): HEAD alone does not identify the code.
        return f"{head}+snapshot:{root.relative_to(Path(top).resolve())}"
    return head + ("-dirty" if dirty else "")


def utc_now() -> str:
    """The time now, ISO 8601 UTC to the second (the record's ``started_utc``)."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def run_record(
    meta: Mapping[str, Any], command: str, previous: Mapping[str, Any] | None
) -> dict[str, Any]:
    """config.json: ``meta`` (the learner's settings) with the command, commit and start time;
    on a resume (``previous``: the folder's config.json so far) the first command is kept and
    the previous session's command, commit and start time join ``resume_history``."""
    record = {**meta, "command": command, "git_commit": git_commit(), "started_utc": utc_now()}
    if previous is not None:
        record["first_command"] = previous.get("first_command", previous.get("command", ""))
        record["resume_history"] = [
            *previous.get("resume_history", []),
            {k: previous.get(k) for k in ("command", "git_commit", "started_utc")},
        ]
    return record


def run_commands(record: Mapping[str, Any]) -> dict[str, Any]:
    """What a policy card copies from its run's config.json: the command that started the run,
    those of its resumes and the commit it started on."""
    return {
        "train_command": record.get("first_command", record.get("command", "")),
        "resume_commands": [h.get("command") for h in record.get("resume_history", [])],
        "git_commit": record.get("git_commit", ""),
    }


def check_resume_compatible(
    stored: Mapping[str, Any], requested: Mapping[str, Any], resumable: Iterable[str]
) -> None:
    """Refuse a resume whose ``requested`` settings change a stored one outside ``resumable``.

    :param stored: the run's settings as its folder holds them ({field: value}).
    :param requested: the settings the command line sets explicitly ({field: value}).
    :param resumable: fields a resume may change (budgets, cadences, progress: they do not
        change the trajectory so far).
    :raises ValueError: "--resume cannot change FIELD[, FIELD] (trajectory fields)".
    """
    allowed = set(resumable)
    changed = sorted(
        k for k, v in requested.items() if k not in allowed and k in stored and stored[k] != v
    )
    if changed:
        raise ValueError(f"--resume cannot change {', '.join(changed)} (trajectory fields)")


class RunFolder:
    """A run's folder.

    :param path: the folder (created by ``claim``).
    :param marker: the checkpoint whose presence means "a run lives here" (checkpoint.pt,
        last.pt, state.json).
    """

    def __init__(self, path: str | os.PathLike[str], marker: str) -> None:
        self.path = Path(path)
        self.marker = marker

    def check(self, resume: bool, needs: Iterable[str] = ()) -> None:
        """Refuse (ValueError, one line) a folder that cannot take a new run (``resume``
        False: it must not hold ``marker``) or be resumed (True: it must hold ``marker`` and
        ``needs``), and an ``--out`` that cannot become a folder. Writes nothing."""
        check_out_dir("--out", self.path)
        if resume:
            wanted = dict.fromkeys((self.marker, *needs))  # the marker once, first
            missing = [n for n in wanted if not (self.path / n).is_file()]
            if missing:
                raise ValueError(f"--resume: {self.path} lacks {', '.join(missing)}")
        elif (self.path / self.marker).exists():
            raise ValueError(
                f"--out: {self.path} already holds a run ({self.marker}); "
                "use --resume or another --out"
            )

    def claim(self) -> None:
        """Create the folder (and its parents) for the run."""
        self.path.mkdir(parents=True, exist_ok=True)

    def read_json(self, name: str) -> dict[str, Any]:
        """The JSON file ``name`` of the folder ({} when there is none)."""
        path = self.path / name
        return json.loads(path.read_text()) if path.is_file() else {}

    def write_json(self, name: str, data: Any) -> Path:
        """Write ``data`` to ``name`` atomically (indented JSON)."""
        return atomic_write_json(self.path / name, data)

    def write_record(self, meta: Mapping[str, Any], command: str, resume: bool) -> Path:
        """config.json (``run_record``; a resume appends to the folder's history)."""
        previous = self.read_json("config.json") if resume else None
        return self.write_json("config.json", run_record(meta, command, previous))

    def write_checkpoint(self, name: str, write: Callable[[io.BufferedWriter], object]) -> Path:
        """``write(fileobj)`` into ``name`` atomically: a crash mid-write leaves the previous
        file intact (``hybridorbit.io.atomic_write``)."""
        return atomic_write(self.path / name, write)

    def truncate_logs(self, after: int, names: Iterable[str], column: str = "step") -> None:
        """Drop the rows of the CSV logs ``names`` whose ``column`` exceeds ``after`` (what the
        run logged after the checkpoint it resumes from)."""
        for name in names:
            CsvLog.truncate_after(self.path / name, after, column=column)


class RunClock:
    """The run's training wall time across resumes.

    :param before_s: the wall time of the sessions before this one [s] (0 for a new run).
    """

    def __init__(self, before_s: float = 0.0) -> None:
        self.before_s = float(before_s)
        self.t0 = time.perf_counter()

    def elapsed_s(self) -> float:
        """Wall time of the run so far [s], earlier sessions included."""
        return self.before_s + time.perf_counter() - self.t0

    def session_s(self) -> float:
        """Wall time of this session [s] (> 0: rates divide by it)."""
        return max(time.perf_counter() - self.t0, 1e-9)

    def out_of(self, limit_s: float) -> bool:
        """True once the run's wall time reached ``limit_s`` [s] (``limit_s`` <= 0: never)."""
        return limit_s > 0 and self.elapsed_s() >= limit_s
