"""Scenario sets (fixed seeds, the same for every method) and the training distribution.

Sets (paper sec. 4.2 and tables 1-2; docs/ARCHITECTURE.md):

* ``typical``: mean a0 = 6878 km, i0 = 98 deg, e = 0, station keeping from t = 0; a crossing
  object appears at t = 2000 s with planned TCA 4000 s and miss 500 m (predicted approach under
  1 km, so avoidance is needed); at t = 5000 s the command to transfer to a = 7078 km,
  i = 98.5 deg. Deadline: 3.5 orbits of the initial orbit after the command (5000 + 19870 s).
  The impulsive bound is ~127 m/s; 20 N on 500 kg gives 0.04 m/s^2 per axis, i.e. ~3200 s of
  full single-axis thrust or ~0.6 orbit with T and N together, so 3.5 orbits leave room for
  thrusting near the nodes and apsides only, as an efficient controller does.
* ``test``: 20 random multi-task sequences, each maintain -> avoid (1-3 objects) -> transfer.
* ``high-perturbation``: the same 20 sequences with density x1.5 and J2 x1.2 in the TRUTH
  force model (the encounters are placed with that truth, so they still happen).
* ``new-threat``: 20 sequences with 5 objects each and another geometry (near head-on fast
  crossings with off-horizontal velocities, clustered TCAs, radially approaching proximity
  objects); training sees at most 3 objects.
* ``test-200``, ``high-perturbation-200``, ``new-threat-200``: the same generators run to 200
  sequences (the first 20 are the 20-sequence set), for intervals that can tell methods apart.
* training (`sample_training_mission`): curriculum stage 1 maintain only (with initial offsets
  to correct), stage 2 adds transfers (|da| 5-200 km, |di| up to 0.5 deg), stage 3 adds
  avoidance with up to 3 objects.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from hybridorbit.astro.constants import MU_EARTH, R_EARTH
from hybridorbit.astro.dynamics import ForceModel, Spacecraft
from hybridorbit.astro.elements import mean_to_rv
from hybridorbit.mission.distances import D_SAFE_CROSSING_M, D_SAFE_PROXIMITY_M
from hybridorbit.mission.encounters import GEN_STEP_S, EncounterSpec, generate_debris
from hybridorbit.mission.perturbations import Perturbation
from hybridorbit.mission.tasks import DEG, Avoid, Debris, Maintain, Mission, Task, Transfer

Array = NDArray[np.float64]

SEQUENCES_PER_SET: int = 20
"""Sequences of the paper-sized sets (test, high-perturbation, new-threat)."""
LARGE_SET_SEQUENCES: int = 200
"""Sequences of the ``-200`` sets: at n = 20 a 95 % interval on a success rate of 0.85 is
[0.64, 0.95] and no two good methods can be told apart; at 200 it is [0.79, 0.89]. The first
20 sequences of a ``-200`` set are its 20-sequence set (same generators)."""
SCENARIO_SETS: tuple[str, ...] = (
    "typical",
    "test",
    "high-perturbation",
    "new-threat",
    "test-200",
    "high-perturbation-200",
    "new-threat-200",
)
"""Valid names for `get_scenario_set`."""
STAGES: tuple[int, ...] = (1, 2, 3)
"""Curriculum stages of the training distribution (paper eq. 8)."""
TRANSFER_DEADLINE_ORBITS: float = 3.5
"""Deadline of every transfer, in periods of the initial orbit after the command."""
TYPICAL_A0_M = 6878e3
TYPICAL_I0_RAD = 98.0 * DEG
TYPICAL_A_TARGET_M = 7078e3
TYPICAL_I_TARGET_RAD = 98.5 * DEG
TYPICAL_DEBRIS_APPEAR_S = 2000.0
TYPICAL_DEBRIS_TCA_S = 4000.0
TYPICAL_DEBRIS_MISS_M = 500.0
TYPICAL_DEBRIS_SPEED_M_S = 7000.0
TYPICAL_TRANSFER_S = 5000.0


def orbit_period_s(a_m: float) -> float:
    """Keplerian period 2 pi sqrt(a^3 / mu) [s]."""
    return 2.0 * math.pi * math.sqrt(a_m**3 / MU_EARTH)


def _r10(t: float) -> float:
    """Round a time to the encounter-generation grid."""
    return GEN_STEP_S * round(t / GEN_STEP_S)


@dataclass
class _MissionSpec:
    """Everything a mission needs before physics (sampled from the RNG only)."""

    name: str
    seed: int
    a0: float
    i0: float
    raan0: float
    u0: float
    offset_a: float = 0.0
    offset_i: float = 0.0
    encounters: list[EncounterSpec] = field(default_factory=list)
    transfer: tuple[float, float, float, float] | None = None  # start, a_t, i_t, deadline
    duration: float = 0.0
    windows: tuple[tuple[float, float], ...] = ()


def _build(
    specs: Sequence[_MissionSpec], pert: Perturbation, base_fm: ForceModel, base_sc: Spacecraft
) -> list[Mission]:
    """Physics for a batch of specs: initial states from mean elements, encounters placed."""
    if not specs:
        return []
    mean = np.array(
        [[s.a0 + s.offset_a, 0.0, 0.0, s.i0 + s.offset_i, s.raan0, s.u0] for s in specs]
    )
    # Mean elements under the TRUTH J2 (x pert.j2_scale): "a0 = 6878 km" is a statement about
    # the real orbit, and with J2 x 1.2 the nominal-J2 short-period terms are 20 % off (+-1.9 km).
    j2_truth = base_fm.j2 * float(np.asarray(base_fm.j2_scale)) * pert.j2_scale
    r, v = mean_to_rv(mean, base_fm.mu, j2_truth, base_fm.r_body)
    mass = base_sc.wet_mass_kg * (1.0 + pert.mass_error)
    states = np.concatenate([r, v, np.full((len(specs), 1), mass)], axis=1)
    fm = Mission(
        name="_", tasks=(), duration_s=1.0, initial_state=states[0], perturbation=pert
    ).truth_force_model(base_fm)
    sc = Mission(
        name="_", tasks=(), duration_s=1.0, initial_state=states[0], perturbation=pert
    ).truth_spacecraft(base_sc)
    debris_kw = generate_debris(
        states, [s.encounters for s in specs], [fm] * len(specs), [sc] * len(specs)
    )
    missions = []
    for m, s in enumerate(specs):
        debris = tuple(Debris(**kw) for kw in debris_kw[m])  # type: ignore[arg-type]
        tasks: list[Task] = [Maintain(0.0, s.a0, s.i0)]
        for k, d in enumerate(debris):
            tasks.append(Avoid(d.appear_s, d.depart_s, (k,), d.d_safe_m))
        if s.transfer is not None:
            t0, a_t, i_t, deadline = s.transfer
            tasks.append(Transfer(t0, a_t, i_t, deadline))
        tasks.sort(key=lambda t: t.start_s)
        missions.append(
            Mission(
                name=s.name,
                tasks=tuple(tasks),
                duration_s=s.duration,
                initial_state=states[m],
                debris=debris,
                perturbation=pert,
                seed=s.seed,
                no_thrust_windows=s.windows,
            )
        )
    return missions


def _typical_spec() -> _MissionSpec:
    t0 = TYPICAL_TRANSFER_S
    deadline = _r10(t0 + TRANSFER_DEADLINE_ORBITS * orbit_period_s(TYPICAL_A0_M))
    enc = EncounterSpec(
        kind="crossing",
        appear_s=TYPICAL_DEBRIS_APPEAR_S,
        tca_s=TYPICAL_DEBRIS_TCA_S,
        miss_m=TYPICAL_DEBRIS_MISS_M,
        rel_speed_m_s=TYPICAL_DEBRIS_SPEED_M_S,
        miss_angle_rad=0.0,
        ballistic_m2_kg=0.01,
        d_safe_m=D_SAFE_CROSSING_M,
    )
    return _MissionSpec(
        name="typical",
        seed=0,
        a0=TYPICAL_A0_M,
        i0=TYPICAL_I0_RAD,
        raan0=0.0,
        u0=0.0,
        encounters=[enc],
        transfer=(t0, TYPICAL_A_TARGET_M, TYPICAL_I_TARGET_RAD, deadline),
        duration=deadline,
    )


def _encounter(
    rng: np.random.Generator, appear: float, tca: float, geometry: str, kind: str
) -> EncounterSpec:
    """One encounter of the training/test geometry ("train") or the new-threat one ("new")."""
    if kind == "crossing":
        if geometry == "new":
            speed = rng.uniform(10_000.0, 14_000.0)
            # Clipped: |v| = circular speed with flight-path angle g gives e = |sin g|, so beyond
            # ~1.5 deg the object's perigee from 400-500 km dips under 250 km (into the dense
            # atmosphere, where its backward propagation blew up to 1e12 m).
            fpa = float(np.clip(rng.normal(0.0, 3.0 * DEG), -1.0 * DEG, 1.0 * DEG))
            miss_angle = rng.choice([-0.5 * math.pi, 0.5 * math.pi]) + rng.normal(0.0, 0.2)
        else:
            slow = rng.random() < 0.1
            speed = rng.uniform(100.0, 1000.0) if slow else rng.uniform(1000.0, 10_000.0)
            fpa = 0.0
            miss_angle = rng.uniform(0.0, 2.0 * math.pi)
        return EncounterSpec(
            kind="crossing",
            appear_s=_r10(appear),
            tca_s=_r10(tca),
            miss_m=rng.uniform(100.0, 800.0),
            rel_speed_m_s=speed,
            miss_angle_rad=miss_angle,
            crossing_angle_sign=float(rng.choice([-1.0, 1.0])),
            flight_path_rad=fpa,
            ballistic_m2_kg=10 ** rng.uniform(-3, -1),
            d_safe_m=D_SAFE_CROSSING_M,
        )
    if geometry == "new":
        direction = np.array([rng.choice([-1.0, 1.0]), *rng.normal(0.0, 0.2, 2)])
    else:
        direction = rng.normal(size=3)
    return EncounterSpec(
        kind="proximity",
        appear_s=_r10(appear),
        tca_s=_r10(tca),
        miss_m=rng.uniform(30.0, 150.0),
        rel_speed_m_s=rng.uniform(0.5, 5.0),
        miss_angle_rad=rng.uniform(0.0, 2.0 * math.pi),
        rel_direction_rtn=(float(direction[0]), float(direction[1]), float(direction[2])),
        ballistic_m2_kg=10 ** rng.uniform(-3, -1),
        d_safe_m=D_SAFE_PROXIMITY_M,
    )


def _transfer(
    rng: np.random.Generator, a0: float, i0: float, start: float, da_range: tuple[float, float]
) -> tuple[float, float, float, float]:
    da = rng.uniform(*da_range) * rng.choice([-1.0, 1.0])
    a_t = float(np.clip(a0 + da, R_EARTH + 350e3, R_EARTH + 900e3))
    if abs(a_t - a0) < da_range[0]:  # clipped onto a too-small change: go the other way
        a_t = a0 - da
    i_t = i0 + rng.uniform(0.0, 0.5) * DEG * rng.choice([-1.0, 1.0])
    start = _r10(start)
    return start, a_t, i_t, _r10(start + TRANSFER_DEADLINE_ORBITS * orbit_period_s(a0))


def _multi_task_spec(
    rng: np.random.Generator,
    name: str,
    seed: int,
    n_debris: int,
    geometry: str,
    with_transfer: bool = True,
    da_range: tuple[float, float] = (20e3, 200e3),
) -> _MissionSpec:
    """maintain -> avoid (n_debris objects) -> transfer, times sampled."""
    spec = _random_orbit(rng, name, seed)
    a0, i0 = spec.a0, spec.i0
    appear0 = rng.uniform(500.0, 2500.0)
    end = appear0
    for k in range(n_debris):
        if geometry == "new":
            # Clustered threats: TCAs 150-400 s apart, all within one window.
            appear = appear0 + 60.0 * k
            tca = appear0 + 1800.0 + k * rng.uniform(150.0, 400.0)
            kind = "proximity" if k in (1, 3) else "crossing"
        else:
            appear = appear0 + k * rng.uniform(0.0, 600.0)
            tca = appear + rng.uniform(1200.0, 2400.0)
            kind = "crossing" if rng.random() < 0.7 else "proximity"
        enc = _encounter(rng, appear, tca, geometry, kind)
        spec.encounters.append(enc)
        end = max(end, enc.depart_s)
    if with_transfer:
        spec.transfer = _transfer(rng, a0, i0, end + rng.uniform(0.0, 1200.0), da_range)
        spec.duration = spec.transfer[3]
    else:
        spec.duration = _r10(end + 1200.0)
    spec.windows = _random_windows(rng, spec.duration)
    return spec


def _random_orbit(rng: np.random.Generator, name: str, seed: int) -> _MissionSpec:
    """A spec on a random LEO orbit: mean a 400-700 km altitude, i 50-100 deg, any RAAN/phase."""
    a0 = rng.uniform(R_EARTH + 400e3, R_EARTH + 700e3)
    i0 = rng.uniform(50.0, 100.0) * DEG
    return _MissionSpec(
        name=name,
        seed=seed,
        a0=a0,
        i0=i0,
        raan0=rng.uniform(0, 2 * math.pi),
        u0=rng.uniform(0, 2 * math.pi),
    )


def _random_windows(rng: np.random.Generator, duration_s: float) -> tuple[tuple[float, float], ...]:
    """With probability 0.3, one 600 s no-thrust window in the first 60 % of the mission."""
    if rng.random() < 0.3:
        t0 = _r10(rng.uniform(0.0, 0.6 * duration_s))
        return ((t0, t0 + 600.0),)
    return ()


def _set_specs(name: str, seed: int, pert: Perturbation, n_sequences: int) -> list[_MissionSpec]:
    if name == "typical":
        return [_typical_spec()]
    geometry = "new" if name == "new-threat" else "train"
    # high-perturbation shares the test set's seeds: the same sequences.
    set_id = 2 if name == "new-threat" else 1
    specs = []
    for k in range(n_sequences):
        rng = np.random.default_rng([seed, set_id, k])
        if pert.n_debris is not None:
            n = pert.n_debris
        else:
            n = 5 if geometry == "new" else int(rng.integers(1, 4))
        specs.append(_multi_task_spec(rng, f"{name}-{k:02d}", 1000 * set_id + k, n, geometry))
    return specs


def base_set(name: str) -> str:
    """The paper-sized set a ``-200`` set extends (``test-200`` -> ``test``); other names
    unchanged."""
    return name.removesuffix("-200")


def get_scenario_set(
    name: str,
    seed: int = 0,
    perturbation: Perturbation | None = None,
    force_model: ForceModel | None = None,
    spacecraft: Spacecraft | None = None,
) -> list[Mission]:
    """The named scenario set, deterministic from ``seed`` (same for every method).

    ``perturbation`` overrides the set's dispersions (a robustness sweep point); the
    high-perturbation set defaults to density x1.5, J2 x1.2. Raises ValueError for unknown names.
    """
    if name not in SCENARIO_SETS:
        raise ValueError(f"scenario set: unknown name {name!r}; valid names: {list(SCENARIO_SETS)}")
    base = base_set(name)
    n = LARGE_SET_SEQUENCES if base != name else SEQUENCES_PER_SET
    if perturbation is None:
        perturbation = (
            Perturbation(density_scale=1.5, j2_scale=1.2)
            if base == "high-perturbation"
            else Perturbation()
        )
    return _build(
        _set_specs(base, seed, perturbation, n),
        perturbation,
        force_model or ForceModel(),
        spacecraft or Spacecraft(),
    )


def _training_spec(
    rng: np.random.Generator, stage: int, k: int, pert: Perturbation
) -> _MissionSpec:
    seed = int(rng.integers(0, 2**31 - 1))
    name = f"train-s{stage}-{k}"
    if stage == 1:
        spec = _random_orbit(rng, name, seed)
        spec.offset_a = rng.uniform(-800.0, 800.0)
        spec.offset_i = rng.uniform(-0.008, 0.008) * DEG
        spec.duration = _r10(rng.uniform(3000.0, 9000.0))
        spec.windows = _random_windows(rng, spec.duration)
        return spec
    if stage == 2:
        spec = _multi_task_spec(rng, name, seed, 0, "train", da_range=(5e3, 200e3))
        # Without encounters the transfer command comes early.
        assert spec.transfer is not None
        start, a_t, i_t, _ = spec.transfer
        start = _r10(rng.uniform(0.0, 3000.0))
        spec.transfer = (
            start,
            a_t,
            i_t,
            _r10(start + TRANSFER_DEADLINE_ORBITS * orbit_period_s(spec.a0)),
        )
        spec.duration = spec.transfer[3]
        spec.windows = ()
        return spec
    n = pert.n_debris if pert.n_debris is not None else int(rng.integers(1, 4))
    return _multi_task_spec(
        rng, name, seed, n, "train", with_transfer=rng.random() < 0.8, da_range=(5e3, 200e3)
    )


def sample_training_missions(
    rng: np.random.Generator,
    stage: int,
    n: int,
    perturbation: Perturbation | None = None,
    force_model: ForceModel | None = None,
    spacecraft: Spacecraft | None = None,
) -> list[Mission]:
    """``n`` training missions of a curriculum stage (1, 2 or 3), physics batched over them."""
    if stage not in STAGES:
        raise ValueError(f"stage: got {stage}, allowed {list(STAGES)}")
    if n < 0:
        raise ValueError(f"n: got {n}, allowed >= 0")
    pert = perturbation or Perturbation()
    specs = [_training_spec(rng, stage, k, pert) for k in range(n)]
    return _build(specs, pert, force_model or ForceModel(), spacecraft or Spacecraft())


def sample_training_mission(
    rng: np.random.Generator, stage: int, perturbation: Perturbation | None = None
) -> Mission:
    """One training mission of a curriculum stage, drawn from ``rng``."""
    return sample_training_missions(rng, stage, 1, perturbation)[0]
