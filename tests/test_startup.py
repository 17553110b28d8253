"""A fast start: ``python -m hybridorbit.run --help`` loads neither scipy.stats nor torch.

scipy.stats alone took about 0.5 s of the 0.9 s that ``run --help`` used to cost; torch takes
longer still. Both are imported inside the functions that need them.
"""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("scipy.stats", "torch", "matplotlib")


def _python(*args: str) -> subprocess.CompletedProcess[str]:
    # A fresh interpreter: this test process may have imported all of them already.
    return subprocess.run(
        [sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=120
    )


def _imported(importtime_stderr: str) -> set[str]:
    # Lines read "import time: self [us] | cumulative | <indent>module".
    names = set()
    for line in importtime_stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            names.add(line.rsplit("|", 1)[1].strip())
    return names


def test_run_help_imports_no_heavy_module():
    proc = _python("-X", "importtime", "-m", "hybridorbit.run", "--help")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "usage" in proc.stdout
    imported = _imported(proc.stderr)
    assert (
        "hybridorbit.closedloop.metrics" in imported
    )  # the output was read (run itself is __main__)
    assert not {name for name in imported if name.split(".")[0] == "torch"}
    assert "scipy.stats" not in imported


def test_run_parser_and_metrics_leave_heavy_modules_unloaded():
    proc = _python(
        "-c",
        "import json, sys\n"
        "import hybridorbit.closedloop.metrics, hybridorbit.cli.tables, hybridorbit.io\n"
        "from hybridorbit.cli.run import build_parser\n"
        "build_parser().format_help()\n"
        f"heavy = {HEAVY!r}\n"
        "print(json.dumps(sorted(m for m in sys.modules if m in heavy)))\n",
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout) == []


def test_metrics_still_compute_with_the_lazy_import():
    proc = _python(
        "-c",
        "from hybridorbit.closedloop.metrics import paired_one_tailed_t, success_interval\n"
        "from hybridorbit.closedloop.metrics import summarize\n"
        "lo, hi = success_interval([True] * 17 + [False] * 3)\n"
        "s = summarize([1.0, 2.0, 3.0])\n"
        "t, p = paired_one_tailed_t([1.0, 2.0, 3.5], [2.0, 3.0, 4.0])\n"
        "print(round(lo, 2), round(hi, 2), round(s.ci_high, 3), p < 0.05)\n",
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    # Wilson interval of 17/20 and the t-interval of (1, 2, 3): 2 + 4.303 / sqrt(3) = 4.484.
    assert proc.stdout.split() == ["0.64", "0.95", "4.484", "True"]
