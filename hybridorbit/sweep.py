"""Monte Carlo sweeps: methods x scenario sets x noise levels x perturbation knobs, resumable.

    python -m hybridorbit.sweep --methods sac traditional classic --scenarios test \
        high-perturbation new-threat --noise 1 2 4 --out runs/sweep

One JSON result file per episode, written atomically under ``OUT/episodes/``; a restarted sweep
skips every episode whose file exists, so an interrupted sweep resumes where it stopped and ends
with the same tables. Episodes run in local processes by default, or on Ray with
``--backend ray [--address ...]`` (optional extra ``hybridorbit[ray]``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tqdm import tqdm

from hybridorbit.cli_common import OneLineParser, fail
from hybridorbit.io import atomic_write_json
from hybridorbit.tables import write_tables

log = logging.getLogger(__name__)

METHODS = ("sac", "traditional", "classic", "lqr", "mpc", "ddpg", "coast")
SCENARIOS = ("typical", "test", "high-perturbation", "new-threat")


@dataclass(frozen=True)
class EpisodeJob:
    """One closed-loop episode of a sweep; its ``key`` names its result file."""

    method: str
    """Policy name (one of METHODS)."""
    scenario: str
    """Scenario set name (one of SCENARIOS)."""
    index: int
    """Mission index inside the scenario set."""
    filter_on: bool = True
    """Whether the CBF safety filter runs behind the policy."""
    noise_scale: float = 1.0
    """Multiplier on the default sensor noise sigmas."""
    knobs: tuple[tuple[str, float], ...] = ()
    """Extra truth perturbations, e.g. (("density_scale", 1.5),)."""
    seed: int = 0
    """Scenario-set seed and base of the episode's sensor-noise seed."""

    @property
    def key(self) -> str:
        knob_text = "_".join(f"{k}={v:g}" for k, v in self.knobs) or "nominal"
        flt = "filter-on" if self.filter_on else "filter-off"
        return (
            f"{self.method}/{self.scenario}/{flt}/noise={self.noise_scale:g}/{knob_text}/"
            f"seed{self.seed}_ep{self.index:03d}"
        )


@dataclass(frozen=True)
class SweepConfig:
    """What a sweep runs and where its results go."""

    methods: tuple[str, ...] = ("sac", "traditional", "classic")
    scenarios: tuple[str, ...] = ("test",)
    noise_scales: tuple[float, ...] = (1.0,)
    knob_sets: tuple[tuple[tuple[str, float], ...], ...] = ((),)
    filter_modes: tuple[bool, ...] = (True,)
    seed: int = 0
    max_episodes: int | None = None
    """Run only the first N missions of each set (quick looks); None runs them all."""
    out: Path = field(default_factory=lambda: Path("runs/sweep"))
    workers: int = 2
    backend: str = "local"
    address: str | None = None


def enumerate_jobs(config: SweepConfig, set_sizes: Callable[[str], int]) -> list[EpisodeJob]:
    """Every episode of the sweep, in a fixed order (the order does not affect the results)."""
    jobs = []
    for method, scenario, noise, knobs, flt in itertools.product(
        config.methods, config.scenarios, config.noise_scales, config.knob_sets, config.filter_modes
    ):
        n = set_sizes(scenario)
        if config.max_episodes is not None:
            n = min(n, config.max_episodes)
        for index in range(n):
            jobs.append(EpisodeJob(method, scenario, index, flt, noise, knobs, config.seed))
    return jobs


def result_path(out: Path, job: EpisodeJob) -> Path:
    """Where the job's result JSON lives."""
    return out / "episodes" / f"{job.key}.json"


def _run_and_store(job: EpisodeJob, out: Path) -> str:
    from hybridorbit.experiment import run_episode_job

    record = run_episode_job(job)
    record["job"] = asdict(job)
    atomic_write_json(result_path(out, job), record)
    return job.key


def _local_results(jobs: Sequence[EpisodeJob], out: Path, workers: int) -> Iterator[str]:
    if workers <= 1:
        for job in jobs:
            yield _run_and_store(job, out)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        pending: set[Future[str]] = {pool.submit(_run_and_store, job, out) for job in jobs}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()


def _ray_results(jobs: Sequence[EpisodeJob], out: Path, address: str | None) -> Iterator[str]:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - depends on the optional extra
        raise SystemExit(
            "error: --backend ray needs the extra: pip install 'hybridorbit[ray]'"
        ) from exc
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(_run_and_store)
    pending = [remote.remote(job, out) for job in jobs]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield ray.get(done[0])


def run_sweep(config: SweepConfig, set_sizes: Callable[[str], int] | None = None) -> list[dict]:
    """Run every missing episode of the sweep, then return all episode records."""
    if set_sizes is None:
        from hybridorbit.experiment import scenario_size

        set_sizes = scenario_size
    jobs = enumerate_jobs(config, set_sizes)
    todo = [job for job in jobs if not result_path(config.out, job).exists()]
    log.info("sweep: %d episodes, %d already done", len(jobs), len(jobs) - len(todo))
    results = (
        _ray_results(todo, config.out, config.address)
        if config.backend == "ray"
        else _local_results(todo, config.out, config.workers)
    )
    for _ in tqdm(results, total=len(todo), desc="episodes", unit="ep", disable=not todo):
        pass
    return [json.loads(result_path(config.out, job).read_text()) for job in jobs]


def _parse_knob_set(text: str) -> tuple[tuple[str, float], ...]:
    """'density_scale=1.5,j2_scale=1.2' -> (("density_scale", 1.5), ("j2_scale", 1.2))."""
    if text in ("", "nominal"):
        return ()
    pairs = []
    for item in text.split(","):
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--knobs: expected name=value, got {item!r}")
        pairs.append((name.strip(), float(value)))
    return tuple(pairs)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m hybridorbit.sweep", description=__doc__.split("\n")[0])
    p.add_argument(
        "--methods", nargs="+", default=["sac", "traditional", "classic"], choices=METHODS
    )
    p.add_argument("--scenarios", nargs="+", default=["test"], choices=SCENARIOS)
    p.add_argument(
        "--noise",
        nargs="+",
        type=float,
        default=[1.0],
        help="multipliers on the default sensor noise (10 m, 0.05 m/s)",
    )
    p.add_argument(
        "--knobs",
        nargs="+",
        default=["nominal"],
        help="perturbation sets, each 'name=value,...' (e.g. density_scale=1.5)",
    )
    p.add_argument("--filter", nargs="+", default=["on"], choices=["on", "off"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-episodes", type=int, default=None)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if any(n < 0 for n in args.noise):
            raise ValueError(f"--noise: multipliers must be >= 0, got {args.noise}")
        if args.workers < 1:
            raise ValueError(f"--workers: must be >= 1, got {args.workers}")
        config = SweepConfig(
            methods=tuple(args.methods),
            scenarios=tuple(args.scenarios),
            noise_scales=tuple(args.noise),
            knob_sets=tuple(_parse_knob_set(k) for k in args.knobs),
            filter_modes=tuple(f == "on" for f in args.filter),
            seed=args.seed,
            max_episodes=args.max_episodes,
            out=args.out,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
        )
        from hybridorbit.experiment import check_methods_available

        check_methods_available(config.methods)
    except (ValueError, FileNotFoundError) as exc:
        return fail(str(exc))
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    log.setLevel(logging.INFO)
    atomic_write_json(config.out / "sweep_config.json", asdict(config))
    records = run_sweep(config)
    tables = write_tables(records, config.out)
    print(tables)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
