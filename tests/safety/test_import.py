"""The safety filter stands alone: numpy, scipy, osqp only, and nothing else of ours."""

import os
import subprocess
import sys
from pathlib import Path

import hybridorbit.safety

REPO = Path(__file__).resolve().parents[2]


def test_safety_is_ours():
    assert Path(hybridorbit.safety.__file__).resolve().is_relative_to(REPO)
    assert hasattr(hybridorbit.safety, "CBFSafetyFilter")


def test_import_pulls_no_torch_and_no_other_subpackage():
    code = (
        "import sys, json; from hybridorbit.safety import CBFSafetyFilter; "
        "print(json.dumps(sorted(sys.modules)))"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    import json

    loaded = json.loads(out.stdout)
    ours = {m for m in loaded if m.startswith("hybridorbit.")}
    assert ours and all(m.startswith("hybridorbit.safety") for m in ours), sorted(ours)
    assert not {m for m in loaded if m.split(".")[0] in ("torch", "cvxpy", "qpsolvers", "filterpy")}
