"""Where the tests find CDMs: a few shipped in tests/data/cdm, NASA CARA's full set when present.

The full set (27 CDMs and CARA's Pc values, ``expected_pc.csv``) lives beside the repository in
``../shared/data/cara_cdm`` on the project's machines; tests that need it skip without it.
"""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LOCAL_CDM_DIR = REPO / "tests" / "data" / "cdm"


def shared_cdm_dir() -> Path | None:
    """The full CARA set, or None when this checkout has no ``../shared/data/cara_cdm``."""
    folder = REPO.parent / "shared" / "data" / "cara_cdm"
    if folder.is_dir() and (folder / "expected_pc.csv").is_file() and any(folder.glob("*.cdm")):
        return folder
    return None
