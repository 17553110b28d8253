"""The README's standalone example runs as written (numpy, scipy, osqp and safety only)."""

import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = Path(__file__).with_name("readme_example.py")
README = REPO / "README.md"


def _run(code: str, tmp_path: Path) -> str:
    script = tmp_path / "example.py"
    script.write_text(code)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_example_runs_and_intervenes(tmp_path):
    code = EXAMPLE.read_text()
    assert len(code.strip().splitlines()) <= 20
    stdout = _run(code, tmp_path)
    assert "active: True" in stdout and "proximity[0]" in stdout and "crossing[1]" in stdout


def test_readme_block_is_the_tested_example(tmp_path):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "no python block"
    assert blocks[0].strip() == EXAMPLE.read_text().strip()
    _run(blocks[0], tmp_path)
