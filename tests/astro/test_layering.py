"""Layering (docs/ARCHITECTURE.md): hybridorbit.astro imports no torch, osqp or filterpy and
nothing of the layers above it.

Gymnasium is loaded by the parent package's ``__init__`` (it registers the env id on
``import hybridorbit``); that no astro module imports it itself is checked on the source by
tests/test_layering_ast.py."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FORBIDDEN = ("torch", "osqp", "filterpy")
pkg_prefix = "hybridorbit.astro"

_PROBE = """
import importlib, json, pkgutil, sys
import hybridorbit.astro as pkg
names = sorted(m.name for m in pkgutil.walk_packages(pkg.__path__, "hybridorbit.astro."))
for name in names:
    importlib.import_module(name)
print(json.dumps({"modules": names, "loaded": sorted(sys.modules)}))
"""


def _run_fresh(code: str) -> dict[str, list[str]]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    result: dict[str, list[str]] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def test_astro_imports_no_heavy_or_foreign_layers() -> None:
    result = _run_fresh(_PROBE)
    # The walk really saw the package (guards against an empty walk passing vacuously).
    for expected in ("elements", "dynamics", "frames", "atmosphere", "maneuvers"):
        assert f"hybridorbit.astro.{expected}" in result["modules"]
    loaded = set(result["loaded"])
    leaked = [
        name for name in loaded if any(name == f or name.startswith(f + ".") for f in FORBIDDEN)
    ]
    assert leaked == [], f"hybridorbit.astro pulled in {sorted(leaked)}"
    # and nothing of the other layers of this project
    above = [m for m in loaded if m.startswith("hybridorbit.") and not m.startswith(pkg_prefix)]
    assert above == [], f"hybridorbit.astro pulled in {sorted(above)}"
