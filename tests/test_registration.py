"""``import hybridorbit`` registers the Gymnasium env id, cheaply (no env module, no torch)."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _python(code: str) -> subprocess.CompletedProcess[str]:
    # A fresh interpreter: this test process has long imported hybridorbit.mission already.
    return subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120
    )


def test_import_hybridorbit_registers_the_env_without_heavy_imports():
    proc = _python(
        "import json, sys, hybridorbit, gymnasium\n"
        "loaded = sorted(m for m in sys.modules if m == 'torch' or m.startswith('hybridorbit.'))\n"
        "registered = 'hybridorbit/OrbitControl-v0' in gymnasium.registry\n"
        "print(json.dumps({'loaded': loaded, 'registered': registered}))\n"
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["registered"]
    # The entry point is a string: neither the env module nor torch is imported yet.
    assert out["loaded"] == [], out["loaded"]


def test_gymnasium_make_after_import_hybridorbit():
    proc = _python(
        "import gymnasium, hybridorbit\n"
        "env = gymnasium.make('hybridorbit/OrbitControl-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "print(type(env.unwrapped).__name__, obs.shape)\n"
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("OrbitControlEnv")


def test_importing_the_mission_package_again_does_not_reregister():
    proc = _python(
        "import warnings\n"
        "warnings.simplefilter('error')\n"
        "import hybridorbit, hybridorbit.mission, gymnasium\n"
        "spec = gymnasium.spec('hybridorbit/OrbitControl-v0')\n"
        "print(spec.entry_point)\n"
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "hybridorbit.mission.env:OrbitControlEnv"
