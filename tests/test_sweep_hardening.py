"""Sweep robustness: workers die with their parent, bad result files are recomputed, the worker
count is capped."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import Future
from dataclasses import asdict
from pathlib import Path
from typing import ClassVar

import pytest

from hybridorbit.cli import sweep as sweep_cli
from hybridorbit.experiments import sweep
from hybridorbit.io import atomic_write_json

REPO = Path(__file__).resolve().parents[1]


def _children(pid: int) -> list[int]:
    """Live (non-zombie) processes whose parent is ``pid``, from /proc."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        # "pid (comm) state ppid ...": comm may hold spaces, so split after its last ')'.
        state, ppid = text.rsplit(")", 1)[1].split()[:2]
        if int(ppid) == pid and state != "Z":
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_workers_end_when_the_sweep_is_killed(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "hybridorbit.sweep", "--methods", "coast", "lqr",
           "--scenarios", "test", "--max-episodes", "4", "--workers", "2",
           "--out", str(tmp_path / "sweep")]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        deadline = time.time() + 120
        while time.time() < deadline and len(workers) < 2 and proc.poll() is None:
            time.sleep(0.2)
            workers = _children(proc.pid)
        assert len(workers) >= 2, "the sweep never started its workers"
        os.kill(proc.pid, signal.SIGKILL)  # the main process only, not its process group
        proc.wait()
        deadline = time.time() + 5.0
        while time.time() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.1)
        left = [w for w in workers if _alive(w)]
        assert not left, f"workers {left} outlived the killed sweep"
    finally:
        for pid in [proc.pid, *workers]:
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        proc.wait()


def _fake_run_and_store(calls: list[str]):
    def run_and_store(jobs: tuple[sweep.EpisodeJob, ...], out: Path) -> list[str]:
        for job in jobs:
            calls.append(job.key)
            record = {"success": True, "dv_total_m_s": float(job.index), "job": asdict(job)}
            atomic_write_json(sweep.result_path(out, job), record)
        return [job.key for job in jobs]

    return run_and_store


@pytest.mark.parametrize("content", ["", '{"success": tr', "[1, 2]", "\x00\x00"])
def test_resume_recomputes_a_truncated_result_and_names_it(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    content: str,
) -> None:
    calls: list[str] = []
    monkeypatch.setattr(sweep, "_run_and_store", _fake_run_and_store(calls))
    config = sweep.SweepConfig(methods=("coast",), out=tmp_path, workers=1)
    first = sweep.run_sweep(config, set_sizes=lambda name: 3)
    assert len(calls) == 3
    job = sweep.enumerate_jobs(config, lambda name: 3)[1]
    bad = sweep.result_path(tmp_path, job)
    bad.write_text(content)
    calls.clear()
    with caplog.at_level(logging.WARNING, logger="hybridorbit.experiments.sweep"):
        again = sweep.run_sweep(config, set_sizes=lambda name: 3)
    assert calls == [job.key]  # only the bad episode runs again
    assert again == first
    assert str(bad) in caplog.text


def test_a_result_that_stays_unreadable_raises_naming_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(jobs: tuple[sweep.EpisodeJob, ...], out: Path) -> list[str]:
        for job in jobs:
            path = sweep.result_path(out, job)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text("{")
        return [job.key for job in jobs]

    monkeypatch.setattr(sweep, "_run_and_store", broken)
    config = sweep.SweepConfig(methods=("coast",), out=tmp_path, workers=1)
    with pytest.raises(ValueError, match=r"seed0_ep000\.json"):
        sweep.run_sweep(config, set_sizes=lambda name: 1)


def test_effective_workers_is_capped_by_jobs_and_maximum() -> None:
    assert sweep.effective_workers(64, 1) == 1
    assert sweep.effective_workers(100_000, 10_000) == sweep.MAX_WORKERS
    assert sweep.effective_workers(2, 0) == 1
    assert 1 <= sweep.MAX_WORKERS <= 64


class _RecordingPool:
    """Stands in for ProcessPoolExecutor: runs jobs inline, records the worker count."""

    seen: ClassVar[list[int]] = []

    def __init__(self, max_workers: int, **kwargs: object) -> None:
        self.seen.append(max_workers)

    def submit(self, fn, *args):  # type: ignore[no-untyped-def]
        fut: Future[str] = Future()
        fut.set_result(fn(*args))
        return fut

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        return None


def test_sweep_never_starts_more_workers_than_episodes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[str] = []
    monkeypatch.setattr(sweep, "_run_and_store", _fake_run_and_store(calls))
    monkeypatch.setattr(sweep, "ProcessPoolExecutor", _RecordingPool)
    _RecordingPool.seen = []
    config = sweep.SweepConfig(methods=("coast",), out=tmp_path / "a", workers=64)
    sweep.run_sweep(config, set_sizes=lambda name: 1)
    assert calls and _RecordingPool.seen == []  # one job: no pool at all, no fork
    sweep.run_sweep(
        sweep.SweepConfig(methods=("coast",), out=tmp_path / "b", workers=64),
        set_sizes=lambda name: 3,
    )
    assert _RecordingPool.seen == [3]


def test_end_with_parent_is_a_picklable_initializer() -> None:
    import pickle

    assert pickle.loads(pickle.dumps(sweep._end_with_parent)) is sweep._end_with_parent


def test_sweep_config_json_is_valid_json(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    monkeypatch.setattr(sweep, "_run_and_store", _fake_run_and_store(calls))
    monkeypatch.setattr(sweep_cli, "write_tables", lambda records, out: "tables")
    out = tmp_path / "s"
    code = sweep_cli.main(["--methods", "coast", "--scenarios", "typical", "--out", str(out)])
    assert code == 0 and calls
    json.loads((out / "sweep_config.json").read_text(), parse_constant=pytest.fail)


def test_ray_backend_without_ray_is_refused_before_the_out_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError: not installed
    out = tmp_path / "s"
    argv = ["--backend", "ray", "--methods", "coast", "--scenarios", "typical", "--out", str(out)]
    assert sweep_cli.main(argv) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "--backend" in line and "ray" in line
    assert not out.exists()


def test_repeated_flag_values_run_and_count_each_episode_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from hybridorbit.closedloop.parts import scenario_size

    calls: list[str] = []
    seen: list[list[dict]] = []
    monkeypatch.setattr(sweep, "_run_and_store", _fake_run_and_store(calls))
    monkeypatch.setattr(sweep_cli, "write_tables", lambda records, out: seen.append(records) or "")
    out = tmp_path / "s"
    argv = ["--methods", "coast", "coast", "--scenarios", "typical", "typical", "--noise", "1",
            "1.0", "--filter", "on", "on", "--workers", "1", "--out", str(out)]  # fmt: skip
    assert sweep_cli.main(argv) == 0
    n = scenario_size("typical")
    assert len(calls) == n and len(set(calls)) == n
    (records,) = seen
    assert len(records) == n  # the tables see each episode once: n is the set's size
    config = json.loads((out / "sweep_config.json").read_text())
    assert config["methods"] == ["coast"] and config["scenarios"] == ["typical"]
    assert config["noise_scales"] == [1.0] and config["filter_modes"] == [True]


def test_enumerate_jobs_has_no_duplicate_result_files() -> None:
    config = sweep.SweepConfig(methods=("coast", "coast"), noise_scales=(1.0, 1))
    jobs = sweep.enumerate_jobs(config, lambda name: 2)
    assert len(jobs) == 2 == len({sweep.result_path(Path("x"), j) for j in jobs})


def test_lockstep_units_group_one_setting_and_feed_every_worker() -> None:
    config = sweep.SweepConfig(methods=("coast", "lqr"), scenarios=("test",), noise_scales=(1, 2))
    jobs = sweep.enumerate_jobs(config, lambda name: 20)
    units = sweep.batch_jobs(jobs, batch=8, workers=2)
    assert sorted(j.key for u in units for j in u) == sorted(j.key for j in jobs)
    for unit in units:
        assert len(unit) <= 8
        assert len({(j.method, j.noise_scale) for j in unit}) == 1
    # 20 episodes of a group on 2 workers and batch 8: units of 8, 8, 4
    assert [len(u) for u in units[:3]] == [8, 8, 4]
    assert [len(u) for u in sweep.batch_jobs(jobs[:3], batch=20, workers=3)] == [1, 1, 1]
