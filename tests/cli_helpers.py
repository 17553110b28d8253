"""What the command-line tests share: a module run in a fresh interpreter, and the refusal
contract of every CLI (exit code 2, one stderr line naming the flag, no traceback)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run_module(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """``python -m ARGS...`` from the repository root, stdout and stderr captured as text."""
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def refusals(table: str) -> list[tuple[list[str], str]]:
    """Parametrize rows ``(argv, flag)``, one refused command line per line of ``table``; the
    flag the error must name is each line's first word."""
    rows = [line.split() for line in table.splitlines() if line.strip()]
    return [(argv, argv[0]) for argv in rows]


def assert_refused(returncode: int, stderr: str, flag: str) -> str:
    """Exit code 2 and exactly one stderr line that names ``flag``, no traceback; that line."""
    assert returncode == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and "Traceback" not in stderr, stderr
    return lines[0]
