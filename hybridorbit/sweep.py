"""Monte Carlo sweeps: methods x scenario sets x noise levels x perturbation knobs, resumable.

    python -m hybridorbit.sweep --methods sac traditional classic --scenarios test \
        high-perturbation new-threat --noise 1 2 4 --out runs/sweep

One JSON result file per episode, written atomically under ``OUT/episodes/``; a restarted sweep
skips every episode whose file exists, so an interrupted sweep resumes where it stopped and ends
with the same tables; a result file found empty or truncated is named in a warning and its
episode recomputed. Episodes run in local processes by default, or on Ray with
``--backend ray [--address ...]`` (optional extra ``hybridorbit[ray]``).

Flags are checked before anything is written (one line on stderr, exit code 2): noise scales in
[0, 100], seed in [0, 2**32 - 1], ``--max-episodes`` >= 1, ``--workers`` in [1, MAX_WORKERS]
(and never more processes than episodes left to run), every ``--knobs`` value within the
`Perturbation` range on every mission it will be applied to, and ``--backend ray`` only with
Ray installed. A value repeated in ``--methods``, ``--scenarios``, ``--noise``, ``--knobs`` or
``--filter`` runs once (each episode is one result file and counts once in the tables). Local
workers end within ``PARENT_POLL_S`` seconds when the sweep's main process dies, even by
SIGKILL.
"""

from __future__ import annotations

import argparse
import ctypes
import itertools
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tqdm import tqdm

from hybridorbit.cli_common import (
    OneLineParser,
    check_noise_scale,
    check_out_dir,
    check_seed,
    fail,
)
from hybridorbit.io import atomic_write_json
from hybridorbit.tables import read_result, write_tables

log = logging.getLogger(__name__)

METHODS = (
    "sac",
    "traditional",
    "classic",
    "lqr",
    "mpc",
    "ddpg",
    "coast",
    "smc",
    "hybrid",
    "traditional_smc",
    "hybrid_zero",
    "sb3_sac",
)
SCENARIOS = ("typical", "test", "high-perturbation", "new-threat")
MAX_WORKERS = min(64, 4 * (os.cpu_count() or 1))
"""Most local worker processes a sweep starts: episodes are CPU-bound, so more than a few per
core only adds memory and fork time (every worker forks up front)."""
PARENT_POLL_S = 0.5
"""How often a local worker checks that the sweep's main process is still alive [s]."""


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
    """Every episode of the sweep once, in a fixed order (the order does not affect the
    results); a value repeated in the config adds no job (its result file is the same one)."""
    jobs: dict[str, EpisodeJob] = {}
    for method, scenario, noise, knobs, flt in itertools.product(
        config.methods, config.scenarios, config.noise_scales, config.knob_sets, config.filter_modes
    ):
        n = set_sizes(scenario)
        if config.max_episodes is not None:
            n = min(n, config.max_episodes)
        for index in range(n):
            job = EpisodeJob(method, scenario, index, flt, noise, knobs, config.seed)
            jobs.setdefault(job.key, job)
    return list(jobs.values())


def result_path(out: Path, job: EpisodeJob) -> Path:
    """Where the job's result JSON lives."""
    return out / "episodes" / f"{job.key}.json"


def effective_workers(requested: int, n_jobs: int) -> int:
    """Worker processes to start: ``requested`` capped at MAX_WORKERS and at ``n_jobs``."""
    return max(1, min(requested, MAX_WORKERS, n_jobs))


def _parent_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _end_with_parent(parent_pid: int) -> None:
    """Worker initializer: end this worker when the sweep's main process ends.

    A SIGKILLed main process leaves its pool workers blocked on the task queue forever (they
    hold its pipe themselves, so they never see EOF). On Linux PR_SET_PDEATHSIG has the kernel
    kill the worker at once; everywhere, a daemon thread polls whether the parent changed
    (re-parenting happens at death, even while the dead parent is an unreaped zombie).
    """
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - exotic libc
            pass
    ppid = os.getppid()

    def watch() -> None:
        while True:
            if os.getppid() != ppid or not _parent_alive(parent_pid):
                os.kill(os.getpid(), signal.SIGKILL)
            time.sleep(PARENT_POLL_S)

    # The parent may have died before prctl ran: the first check in watch() catches that too.
    threading.Thread(target=watch, name="sweep-parent-watch", daemon=True).start()


def _run_and_store(job: EpisodeJob, out: Path) -> str:
    from hybridorbit.experiment import run_episode_job

    record = run_episode_job(job)
    record["job"] = asdict(job)
    atomic_write_json(result_path(out, job), record)
    return job.key


def _local_results(jobs: Sequence[EpisodeJob], out: Path, workers: int) -> Iterator[str]:
    workers = effective_workers(workers, len(jobs))
    if workers <= 1:
        for job in jobs:
            yield _run_and_store(job, out)
        return
    pool = ProcessPoolExecutor(
        max_workers=workers, initializer=_end_with_parent, initargs=(os.getpid(),)
    )
    try:
        pending: set[Future[str]] = {pool.submit(_run_and_store, job, out) for job in jobs}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut.result()
    finally:
        # On a failed episode (or Ctrl-C) drop the queued ones instead of running them all.
        pool.shutdown(wait=True, cancel_futures=True)


def check_backend(backend: str) -> None:
    """ImportError naming ``--backend`` unless the backend can run here (Ray is an extra)."""
    if backend != "ray":
        return
    try:
        import ray  # noqa: F401
    except ImportError:
        raise ImportError(
            "--backend ray: Ray is not installed (pip install 'hybridorbit[ray]', or use "
            "--backend local)"
        ) from None


def _ray_results(jobs: Sequence[EpisodeJob], out: Path, address: str | None) -> Iterator[str]:
    check_backend("ray")
    import ray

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
    todo = [job for job in jobs if read_result(result_path(config.out, job)) is None]
    log.info("sweep: %d episodes, %d already done", len(jobs), len(jobs) - len(todo))
    results = (
        _ray_results(todo, config.out, config.address)
        if config.backend == "ray"
        else _local_results(todo, config.out, config.workers)
    )
    for _ in tqdm(results, total=len(todo), desc="episodes", unit="ep", disable=not todo):
        pass
    records = []
    for job in jobs:
        path = result_path(config.out, job)
        record = read_result(path)
        if record is None:
            raise ValueError(f"sweep: result file {path} is missing or unreadable after its run")
        records.append(record)
    return records


def _parse_knob_set(text: str) -> tuple[tuple[str, float], ...]:
    """'density_scale=1.5,j2_scale=1.2' -> (("density_scale", 1.5), ("j2_scale", 1.2))."""
    if text in ("", "nominal"):
        return ()
    pairs = []
    for item in text.split(","):
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--knobs: expected name=value, got {item!r}")
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"--knobs: {item!r}: {value.strip()!r} is not a number") from None
        pairs.append((name.strip(), number))
    return tuple(pairs)


def check_knob_sets(
    knob_sets: Sequence[tuple[tuple[str, float], ...]],
    scenarios: Sequence[str],
    seed: int,
    max_episodes: int | None,
) -> None:
    """ValueError naming the knob unless every set applies to every mission it will meet.

    Scale knobs multiply the scenario's own value, so a value can be fine on "test" and out of
    range on "high-perturbation": the missions themselves are the only complete check.
    """
    from hybridorbit.experiment import apply_knobs
    from hybridorbit.mission.perturbations import Perturbation
    from hybridorbit.mission.scenarios import get_scenario_set

    fields = sorted(Perturbation.__dataclass_fields__)
    for knobs in knob_sets:
        text = ",".join(f"{k}={v:g}" for k, v in knobs)
        for name, _ in knobs:
            # Not hasattr: Perturbation has methods and properties that are no knobs.
            if name not in Perturbation.__dataclass_fields__:
                raise ValueError(f"--knobs {text}: unknown knob {name!r}; choose from {fields}")
        if not knobs:
            continue
        for scenario in scenarios:
            missions = get_scenario_set(scenario, seed=seed)[:max_episodes]
            for mission in missions:
                try:
                    apply_knobs(mission, knobs)
                except (ValueError, TypeError, OverflowError) as exc:
                    raise ValueError(f"--knobs {text} on {scenario!r}: {exc}") from None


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
    p.add_argument("--seed", type=int, default=0, help="scenario-set seed, [0, 2**32 - 1]")
    p.add_argument(
        "--max-episodes", type=int, default=None, help="first N (>= 1) missions of each set"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help=f"local worker processes, [1, {MAX_WORKERS}] (never more than episodes to run)",
    )
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"))
    return p


def _unique(values: Sequence) -> tuple:
    """The values once each, first occurrence order (a repeated flag value adds nothing)."""
    return tuple(dict.fromkeys(values))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_backend(args.backend)
        for noise in args.noise:
            check_noise_scale("--noise", noise)
        check_seed("--seed", args.seed)
        if args.max_episodes is not None and args.max_episodes < 1:
            raise ValueError(f"--max-episodes: got {args.max_episodes}, allowed integers >= 1")
        if not 1 <= args.workers <= MAX_WORKERS:
            raise ValueError(
                f"--workers: got {args.workers}, allowed integers in [1, {MAX_WORKERS}]"
            )
        check_out_dir("--out", args.out)
        config = SweepConfig(
            methods=_unique(args.methods),
            scenarios=_unique(args.scenarios),
            noise_scales=_unique(args.noise),
            knob_sets=_unique([_parse_knob_set(k) for k in args.knobs]),
            filter_modes=_unique([f == "on" for f in args.filter]),
            seed=args.seed,
            max_episodes=args.max_episodes,
            out=args.out,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
        )
        check_knob_sets(config.knob_sets, config.scenarios, config.seed, config.max_episodes)
        from hybridorbit.experiment import check_methods_available

        check_methods_available(config.methods)
    except (ValueError, FileNotFoundError, ImportError) as exc:
        return fail(str(exc))
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    log.setLevel(logging.INFO)
    try:
        atomic_write_json(config.out / "sweep_config.json", asdict(config))
    except OSError as exc:  # what check_out_dir cannot see (read-only mount, quota, ...)
        return fail(f"--out {config.out}: cannot write: {exc}")
    records = run_sweep(config)
    tables = write_tables(records, config.out)
    print(tables)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
