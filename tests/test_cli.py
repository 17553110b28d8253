"""The run and sweep command lines: outputs, one-line errors with exit code 2, resumable sweeps."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.cli_helpers import REPO, assert_refused, refusals, run_module

# Figures of what every run writes (see TIMESERIES_CONTRACT / hybridorbit.experiments.figures).
FIGURES = ("trajectory_3d.png", "thrust_rtn.png", "element_errors.png", "distances.png")
TIMING = ("decision_p50_ms", "decision_p99_ms", "estimator_p50_ms", "estimator_p99_ms")


def test_run_writes_config_metrics_series_and_figures(tmp_path):
    out = tmp_path / "run"
    proc = run_module("hybridorbit.run", "--policy", "coast", "--compare", "lqr", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "success" in proc.stdout and "Delta-v" in proc.stdout
    config = json.loads((out / "config.json").read_text())
    assert config["setup"]["method"] == "coast" and config["setup"]["filter_on"] is True
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["episodes"] == 1 and len(metrics["per_episode"]) == 1
    assert (out / "ep000" / "timeseries.npz").stat().st_size > 0
    for name in FIGURES:
        assert (out / "ep000" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_shipped_sac_runs_closed_loop_and_writes_every_output(tmp_path):
    out = tmp_path / "sac"
    proc = run_module("hybridorbit.run", "--filter", "on", "--compare", "none", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["method"] == "sac" and metrics["scenario"] == "typical"
    episode = metrics["per_episode"][0]
    assert episode["steps"] > 100 and episode["dv_total_m_s"] > 0
    for name in (*FIGURES, "timeseries.npz", "metrics.json"):
        assert (out / "ep000" / name).stat().st_size > 0, name


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--policy", "nope"], "invalid choice"),
        (["--noise", "-1"], "--noise"),
        (["--policy", "sac", "--checkpoint", "/nonexistent/x.pt"], "does not exist"),
        (["--scenario", "mars"], "invalid choice"),
    ],
)
def test_run_bad_flags_give_one_line_and_exit_2(args, needle):
    proc = run_module("hybridorbit.run", *args, "--no-figures", timeout=120)
    assert_refused(proc.returncode, proc.stderr, needle)


def test_sweep_bad_flags_exit_2():
    proc = run_module("hybridorbit.sweep", "--noise", "-2", timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def _episode_records(out: Path) -> dict[str, dict]:
    records = {}
    for path in sorted((out / "episodes").rglob("*.json")):
        rec = json.loads(path.read_text())
        for key in TIMING:
            rec.pop(key)
        records[str(path.relative_to(out))] = rec
    return records


def test_sweep_killed_halfway_resumes_to_the_same_results(tmp_path):
    sweep = [
        "hybridorbit.sweep",
        "--methods",
        "coast",
        "lqr",
        "--scenarios",
        "test",
        "--max-episodes",
        "2",
        "--workers",
        "1",
    ]
    full = tmp_path / "full"
    assert run_module(*sweep, "--out", str(full)).returncode == 0

    cut = tmp_path / "cut"
    proc = subprocess.Popen(
        [sys.executable, "-m", *sweep, "--out", str(cut)],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 240
    while time.time() < deadline and len(list((cut / "episodes").rglob("*.json"))) < 1:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(list((cut / "episodes").rglob("*.json")))
    assert 1 <= done_before < 4
    resumed = run_module(*sweep, "--out", str(cut))
    assert resumed.returncode == 0, resumed.stderr
    assert _episode_records(cut) == _episode_records(full)
    assert (cut / "tables.md").read_text().count("|") > 10


def _refused_before_writing(out: Path, cli: str, *args: str, flag: str) -> str:
    """Every flag is checked before anything is written: a bad value leaves no run folder."""
    proc = run_module(cli, *args, "--out", str(out), timeout=120)
    line = assert_refused(proc.returncode, proc.stderr, flag)
    assert not out.exists()
    return line


RUN_REFUSALS = f"""
    --noise nan
    --noise inf
    --noise 1e300
    --seed -1
    --seed {2**32}
    --episodes 0
    --batch 0
    --batch 5000
    --filter-weights 1,0,1
    --filter-weights 1,10
    --filter-weights 1,nan,1
    --filter-weights a,b,c
    --filter-weights 1,1,1 --filter off
"""


@pytest.mark.parametrize("args, flag", refusals(RUN_REFUSALS))
def test_run_rejects_out_of_range_values_before_writing(tmp_path, args, flag):
    line = _refused_before_writing(
        tmp_path / "run", "hybridorbit.run", "--policy", "coast", *args, flag=flag
    )
    assert "allowed" in line or "must" in line, line


def _unwritable_dir(tmp_path: Path) -> Path:
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    return locked


@pytest.mark.parametrize("cli", ["hybridorbit.run", "hybridorbit.sweep"])
@pytest.mark.parametrize("where", ["file", "below-file", "unwritable"])
def test_out_that_cannot_be_a_folder_exits_2(tmp_path, cli, where):
    if where == "unwritable" and os.geteuid() == 0:
        pytest.skip("root writes into a read-only folder anyway")
    afile = tmp_path / "afile"
    afile.write_text("not a folder\n")
    out = {
        "file": afile,
        "below-file": afile / "sub",
        "unwritable": _unwritable_dir(tmp_path) / "sub",
    }[where]
    extra = ["--policy", "coast"] if cli == "hybridorbit.run" else ["--methods", "coast"]
    proc = run_module(cli, *extra, "--out", str(out), timeout=120)
    assert_refused(proc.returncode, proc.stderr, "--out")
    assert afile.read_text() == "not a folder\n"


SWEEP_REFUSALS = """
    --noise nan
    --noise 1 inf
    --noise 1e300
    --seed -1
    --knobs density_scale=nan
    --knobs density_scale=abc
    --knobs density_scale=100
    --knobs no_such_knob=1
    --knobs replace=1
    --knobs density_scale
    --max-episodes 0
    --max-episodes -1
    --workers 0
    --workers 100000
    --batch 0
    --batch 4097
    --batch 2.5
"""


@pytest.mark.parametrize("args, flag", refusals(SWEEP_REFUSALS))
def test_sweep_rejects_bad_values_before_writing(tmp_path, args, flag):
    _refused_before_writing(
        tmp_path / "sweep", "hybridorbit.sweep", "--methods", "coast", *args, flag=flag
    )


def test_run_write_failure_after_the_checks_is_one_line(tmp_path, monkeypatch, capsys):
    # What no pre-check sees (a read-only mount, a full disk): still one line and exit 2.
    from hybridorbit.cli import run

    def refuse(path, data):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(run, "atomic_write_json", refuse)
    assert run.main(["--policy", "coast", "--no-figures", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err and "Permission denied" in err, err


def test_run_in_lockstep_writes_what_one_at_a_time_writes(tmp_path: Path) -> None:
    """``run --batch 3`` flies the set's episodes together; each episode's metrics are those of
    ``--batch 1`` (success, end reason, steps; Delta-v to 1e-6)."""
    common = ["--policy", "traditional", "--scenario", "test", "--episodes", "3", "--no-figures"]
    common += ["--compare", "none"]
    for batch, folder in (("1", "one"), ("3", "three")):
        proc = run_module(
            "hybridorbit.run", *common, "--batch", batch, "--out", str(tmp_path / folder)
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
    for k in range(3):
        a = json.loads((tmp_path / "one" / f"ep{k:03d}" / "metrics.json").read_text())
        b = json.loads((tmp_path / "three" / f"ep{k:03d}" / "metrics.json").read_text())
        assert (a["success"], a["reason"], a["steps"]) == (b["success"], b["reason"], b["steps"])
        assert b["dv_total_m_s"] == pytest.approx(a["dv_total_m_s"], rel=1e-6)
