"""The distribution installs one top-level package, ``hybridorbit`` (the names ``safety`` and
``policies`` belong to other projects on the package index), with the shipped checkpoints."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_wheel_holds_hybridorbit_alone(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    shutil.copytree(
        REPO / "hybridorbit", src / "hybridorbit", ignore=shutil.ignore_patterns("__pycache__")
    )
    # pip builds it as a user's install would (isolated build with the declared backend), from
    # a copy: the repository is left untouched
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            ".",
        ],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    (wheel,) = (tmp_path / "dist").glob("hybridorbit-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"hybridorbit"}
    for shipped in ("sac_paper.pt", "hybrid.pt", "sb3_sac.pt", "ddpg_paper.pt"):
        assert f"hybridorbit/policies/checkpoints/{shipped}" in names
    top_level = [n for n in names if n.endswith(".dist-info/top_level.txt")]
    if top_level:
        text = zipfile.ZipFile(wheel).read(top_level[0]).decode()
        assert text.split() == ["hybridorbit"]
