"""Monte Carlo sweeps (the engine of `python -m hybridorbit.sweep`): methods x scenario sets x
noise levels x perturbation knobs, one atomic result file per episode, resumable, on local
processes or Ray."""

from __future__ import annotations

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

from hybridorbit.experiments.tables import read_result
from hybridorbit.io import atomic_write_json

log = logging.getLogger(__name__)


MAX_WORKERS = min(64, 4 * (os.cpu_count() or 1))
"""Most local worker processes a sweep starts: episodes are CPU-bound, so more than a few per
core only adds memory and fork time (every worker forks up front)."""


PARENT_POLL_S = 0.5
"""How often a local worker checks that the sweep's main process is still alive [s]."""


@dataclass(frozen=True)
class EpisodeJob:
    """One closed-loop episode of a sweep; its ``key`` names its result file."""

    method: str
    """Method name (a key of ``hybridorbit.closedloop.registry.METHODS``)."""
    scenario: str
    """Scenario set name (one of ``hybridorbit.closedloop.registry.SCENARIO_SETS``)."""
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
    def setting(self) -> tuple:
        """What a lockstep unit's jobs share: all but the mission index."""
        return (self.method, self.scenario, self.filter_on, self.noise_scale, self.knobs, self.seed)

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
    batch: int = 20
    """Most episodes one work unit flies in lockstep (`hybridorbit.closedloop.loop.run_episodes`);
    a unit holds episodes of one method, set, noise, knobs and filter setting, and units are
    kept small enough that every worker gets one."""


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


def batch_jobs(
    jobs: Sequence[EpisodeJob], batch: int, workers: int
) -> list[tuple[EpisodeJob, ...]]:
    """The jobs as lockstep work units: consecutive jobs of one (method, set, filter, noise,
    knobs, seed) group, at most ``batch`` per unit and no more than a group's share of the
    ``workers`` (a group of 3 episodes on 3 workers is 3 units: batching must not idle a
    core)."""
    units: list[tuple[EpisodeJob, ...]] = []
    for _, group_iter in itertools.groupby(jobs, key=lambda j: j.setting):
        group = list(group_iter)
        size = max(1, min(batch, -(-len(group) // max(1, workers))))
        units.extend(tuple(group[k : k + size]) for k in range(0, len(group), size))
    return units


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


def _run_and_store(jobs: tuple[EpisodeJob, ...], out: Path) -> list[str]:
    """Fly one work unit in lockstep and write each episode's record atomically; their keys."""
    from hybridorbit.closedloop.parts import run_episode_jobs

    keys = []
    for job, record in zip(jobs, run_episode_jobs(jobs), strict=True):
        record["job"] = asdict(job)
        atomic_write_json(result_path(out, job), record)
        keys.append(job.key)
    return keys


def _local_results(
    units: Sequence[tuple[EpisodeJob, ...]], out: Path, workers: int
) -> Iterator[list[str]]:
    workers = effective_workers(workers, len(units))
    if workers <= 1:
        for unit in units:
            yield _run_and_store(unit, out)
        return
    pool = ProcessPoolExecutor(
        max_workers=workers, initializer=_end_with_parent, initargs=(os.getpid(),)
    )
    try:
        pending: set[Future[list[str]]] = {pool.submit(_run_and_store, u, out) for u in units}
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


def _ray_results(
    units: Sequence[tuple[EpisodeJob, ...]], out: Path, address: str | None
) -> Iterator[list[str]]:
    check_backend("ray")
    import ray

    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(_run_and_store)
    pending = [remote.remote(unit, out) for unit in units]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield ray.get(done[0])


def run_sweep(config: SweepConfig, set_sizes: Callable[[str], int] | None = None) -> list[dict]:
    """Run every missing episode of the sweep, then return all episode records."""
    if set_sizes is None:
        from hybridorbit.closedloop.parts import scenario_size

        set_sizes = scenario_size
    jobs = enumerate_jobs(config, set_sizes)
    todo = [job for job in jobs if read_result(result_path(config.out, job)) is None]
    log.info("sweep: %d episodes, %d already done", len(jobs), len(jobs) - len(todo))
    units = batch_jobs(todo, config.batch, config.workers)
    results = (
        _ray_results(units, config.out, config.address)
        if config.backend == "ray"
        else _local_results(units, config.out, config.workers)
    )
    with tqdm(total=len(todo), desc="episodes", unit="ep", disable=not todo) as bar:
        for keys in results:
            bar.update(len(keys))
    records = []
    for job in jobs:
        path = result_path(config.out, job)
        record = read_result(path)
        if record is None:
            raise ValueError(f"sweep: result file {path} is missing or unreadable after its run")
        records.append(record)
    return records
