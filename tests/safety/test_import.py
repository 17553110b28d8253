"""The safety package stands alone: numpy, scipy, osqp only (issue 4)."""

import os
import subprocess
import sys
from pathlib import Path

import safety

REPO = Path(__file__).resolve().parents[2]


def test_safety_is_ours_not_the_pypi_package():
    # A PyPI distribution named "safety" exists; ours must be the one imported.
    assert Path(safety.__file__).resolve().is_relative_to(REPO)
    assert hasattr(safety, "CBFSafetyFilter")


def test_import_pulls_no_torch_and_nothing_of_hybridorbit():
    code = (
        "import safety, sys; "
        "assert 'torch' not in sys.modules; "
        "assert not any(m.startswith('hybridorbit') for m in sys.modules); "
        "assert not any(m.split('.')[0] in ('cvxpy', 'qpsolvers', 'policies', 'estimation') "
        "for m in sys.modules); "
        "print(safety.__file__)"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()).resolve().is_relative_to(REPO)
