"""The sweep on a local Ray instance gives the same episode results as local processes."""

import json

import pytest

from hybridorbit.experiments.sweep import SweepConfig, run_sweep

TIMING = ("decision_p50_ms", "decision_p99_ms", "estimator_p50_ms", "estimator_p99_ms")


def _strip(records):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


@pytest.mark.slow
def test_ray_backend_matches_local(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, ignore_reinit_error=True, log_to_driver=False)
    try:
        common = dict(methods=("coast",), scenarios=("test",), max_episodes=2)
        local = run_sweep(SweepConfig(**common, out=tmp_path / "local", workers=1))
        remote = run_sweep(SweepConfig(**common, out=tmp_path / "ray", backend="ray"))
    finally:
        ray.shutdown()
    assert _strip(local) == _strip(remote)
    assert len(list((tmp_path / "ray" / "episodes").rglob("*.json"))) == 2
    json.dumps(remote)
