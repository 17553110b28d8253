"""Stable-Baselines3's SAC on our env, reward, curriculum and filter (the engine of `python -m
hybridorbit.train_sb3`): its configuration, seeds, run records and the exported card; the SB3
pieces themselves are in `hybridorbit.training.sb3_parts`."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

SEED_RANGE = (0, 2**31 - 1)
"""SB3 seeds numpy's legacy generator (< 2**32) with seed + sub-env index."""


TOTAL_STEPS_RANGE = (1, 100_000_000)


CHECKPOINT_RANGE = (1_000, 10_000_000)


MAX_PER_STAGE_RANGE = (30_000, 100_000_000)
"""Forced promotion: at least the paper preset's min_steps_per_stage."""


SB3_DEFAULT_NET_ARCH = (256, 256)
"""SB3's SAC ``MlpPolicy`` default (kept; ``--test-tiny`` shrinks it for the unit tests)."""


STATE_FORMAT = "hybridorbit-sb3-trainer-v1"


SEGMENT_SEED_TAG = 2
"""``derived_seed`` tag of the env reset after a promotion."""


RESUME_SEED_TAG = 3
"""``derived_seed`` tag of the env reset of a resume."""


RESUME_FILES = ("checkpoint.zip", "replay.pkl", "state.json", "config.json")
"""What ``--resume`` needs in the run folder."""


# The unit tests' run: every part (validation, promotion, checkpoints, resume) in seconds.
TINY: dict[str, Any] = {
    "n_envs": 4,
    "learning_starts": 200,
    "replay_capacity": 5_000,
    "min_steps_per_stage": 200,
    "max_steps_per_stage": 400,
    "eval_every_steps": 400,
    "eval_episodes": 2,
    "log_every_steps": 200,
}


TINY_NET_ARCH = (32, 32)


TINY_POOL_SIZE = 8


# ---------------------------------------------------------------------------------------------
# the run's settings
# ---------------------------------------------------------------------------------------------
def preset_total_steps() -> int:
    from hybridorbit.training.presets import PRESETS

    return int(PRESETS["paper"]["total_steps"])


def paper_config(
    seed: int, total_steps: int, tiny: bool = False, max_steps_per_stage: int | None = None
) -> Any:
    """Our paper preset's ``TrainConfig`` (what the SB3 run must match), for this seed/budget
    (and a forced-promotion length other than the preset's, as our runs may set)."""
    from hybridorbit.training.presets import PRESETS
    from hybridorbit.training.sac.run_config import TrainConfig

    values = {**PRESETS["paper"], "seed": seed, "total_steps": total_steps, "max_wall_s": 0.0}
    if tiny:
        values.update(TINY)
    if max_steps_per_stage is not None:
        values["max_steps_per_stage"] = max_steps_per_stage
    values.update(progress=False, test_eval=False, figure=False)
    return TrainConfig.from_mapping(values)


def sb3_kwargs(cfg: Any, net_arch: Sequence[int]) -> dict[str, Any]:
    """SB3 SAC constructor arguments: SB3 defaults except the data budget and task fields."""
    loop = cfg.loop
    gradient_steps = loop.utd_ratio * cfg.n_envs
    if not float(gradient_steps).is_integer() or gradient_steps < 1:
        raise ValueError(
            f"utd_ratio x n_envs = {gradient_steps} must be a whole number of gradient steps"
        )
    return {
        "buffer_size": int(loop.replay_capacity),
        "learning_starts": int(loop.learning_starts),
        "batch_size": int(loop.batch_size),
        "gamma": float(cfg.agent.gamma),
        "train_freq": 1,
        "gradient_steps": int(gradient_steps),
        "seed": int(cfg.seed),
        "policy_kwargs": {"net_arch": [int(h) for h in net_arch]},
        "device": "cpu",
        "verbose": 0,
    }


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """What a new or resumed run trains with."""

    cfg: Any
    """The run's ``TrainConfig`` (``paper_config`` with the command line's progress/checkpoints)."""
    net_arch: tuple[int, ...]
    """Hidden widths of SB3's actor and critics."""
    tiny: bool
    """The unit tests' run (``TINY``)."""
    state: dict[str, Any]
    """The resumed run's state.json ({} for a new run)."""


def make_provider(cfg: Any, tiny: bool = False) -> Any:
    """Our trainer's mission provider for ``cfg`` (filter, randomisation, reward, pools of
    256 missions per stage; ``tiny``: 8, for the unit tests)."""
    from hybridorbit.training.envs import make_provider as train_provider

    provider = train_provider("mission", cfg)
    if tiny:
        provider.pool_size = TINY_POOL_SIZE
    return provider


def derived_seed(seed: int, tag: int, segment: int) -> int:
    """The env reset seed of ``segment`` for the purpose ``tag`` (``SEGMENT_SEED_TAG``,
    ``RESUME_SEED_TAG``), in ``SEED_RANGE``."""
    seq = np.random.SeedSequence([seed, tag, segment])
    return int(seq.generate_state(1)[0] % SEED_RANGE[1])


def run_meta(settings: RunSettings) -> dict[str, Any]:
    """config.json's settings (``RunFolder.write_record`` adds the command, commit and resume
    history)."""
    cfg = settings.cfg
    return {
        "seed": int(cfg.seed),
        "total_steps": int(cfg.loop.total_steps),
        "tiny": settings.tiny,
        "net_arch": list(settings.net_arch),
        "sb3_kwargs": sb3_kwargs(cfg, settings.net_arch),
        "train_config": dataclasses.asdict(cfg),
    }


def run_summary(
    model: Any, callback: Any, steps0: int, updates0: int, run_s: float
) -> dict[str, Any]:
    """summary.json: the run's counters, rates of this invocation (``run_s`` [s] since
    ``steps0`` / ``updates0``), last validation and curriculum history."""
    steps, updates = int(model.num_timesteps), int(model._n_updates)
    return {
        "steps": steps,
        "updates": updates,
        "episodes": callback.episodes,
        "stage": callback.curriculum.stage,
        "wall_s": callback.wall_s(),
        "steps_per_s": (steps - steps0) / run_s,
        "updates_per_s": (updates - updates0) / run_s,
        "validation": callback.last_validation,
        "history": callback.curriculum.state_dict()["history"],
    }


# ---------------------------------------------------------------------------------------------
# export
# ---------------------------------------------------------------------------------------------
RUN_SUMMARY_KEYS = (
    "steps",
    "updates",
    "wall_s",
    "steps_per_s",
    "updates_per_s",
    "stage",
    "history",
)
"""The whole run's counters a card copies from summary.json."""


def export(src: Path, dst: Path, reference: Path | None, command: str) -> dict[str, Any]:
    """Ship ``src`` (best.pt / final.pt of a run): evaluate it on the "test" set through the
    env as our export does, copy the actor file to ``dst`` and write its card ``dst.json``
    (``shipping_card``; with ``reference``, one of our run folders, the wall-time ratio)."""
    from hybridorbit.policies.learned.sac.networks import layout_record
    from hybridorbit.policies.learned.sb3_sac import load_actor, save_actor
    from hybridorbit.policies.learned.torch_utils import configure_torch, safe_load
    from hybridorbit.training.export import evaluate_scenario_set, judging_provider, write_card

    configure_torch(1)
    agent, extra = load_actor(src)  # its own layout, checked against its version's sizes
    # The env encodes with the observation version the actor was trained on.
    version = str(layout_record(agent.layout)["version"])
    trained = read_json(src.parent / "config.json").get("train_config", {})
    provider = judging_provider(
        bool(trained.get("filter", False)), float(trained.get("dt_s", 0.0)), version
    )
    evaluation = evaluate_scenario_set(agent, provider, "test")
    run = read_json(src.parent / "summary.json")
    card = shipping_card(src, dst, extra, evaluation, command, provider.filter_on)
    if reference is not None:
        card["reference"] = _wall_ratio(run, reference)
    raw = safe_load(src)
    net_arch, action_deadband = raw["net_arch"], float(raw["action_deadband"])
    save_actor(dst, raw["state_dict"], net_arch, provider.layout, action_deadband, extra)
    return write_card(dst, card)


def shipping_card(
    src: Path,
    dst: Path,
    extra: dict[str, Any],
    evaluation: dict[str, Any],
    command: str,
    filter_on: bool,
) -> dict[str, Any]:
    """The card of a shipped actor: the best policy's counters (``extra``: steps, updates,
    wall_s at its validation), the whole run's (summary.json), the training command and
    commit, the validation and the test-set ``evaluation`` (flown behind the training filter
    when ``filter_on``)."""
    from hybridorbit.training.export import test_env_note
    from hybridorbit.training.run_folder import git_commit, run_commands, utc_now

    meta = read_json(src.parent / "config.json")
    run = read_json(src.parent / "summary.json")
    return {
        "policy": "sb3_sac",
        "file": dst.name,
        "trained_from": str(src),
        "algorithm": "stable_baselines3.SAC('MlpPolicy') + FilteredActionSAC replay semantics",
        "sb3_kwargs": meta.get("sb3_kwargs", {}),
        **run_commands(meta),
        "export_command": command,
        "export_git_commit": git_commit(),
        "exported_utc": utc_now(),
        "seed": extra.get("seed", meta.get("seed")),
        "steps": extra.get("steps"),
        "updates": extra.get("updates"),
        "wall_s": extra.get("wall_s"),
        "stage_reached": extra.get("stage"),
        "validation": extra.get("last_validation", {}),
        "run": {k: run.get(k) for k in RUN_SUMMARY_KEYS},
        "evaluation": {
            "test_env": evaluation,
            "note": test_env_note(filter_on, "hybridorbit.cli.run --policy sb3_sac"),
        },
    }


def read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text()) if path.is_file() else {}


def reference_counters(reference: Path) -> dict[str, Any]:
    """Env steps and wall time [s] of our trainer's run: ``reference`` is its run folder
    (summary.json) or a shipped card (``hybridorbit/policies/checkpoints/sac_paper.json``: the
    counters at
    the shipped checkpoint), for when the run folder is gone."""
    ref = read_json(reference if reference.suffix == ".json" else reference / "summary.json")
    if not all(isinstance(ref.get(k), int | float) and ref[k] > 0 for k in ("steps", "wall_s")):
        raise ValueError(
            f"--reference {reference}: needs a run folder with summary.json or a card .json, "
            "with steps and wall_s > 0"
        )
    return {"steps": int(ref["steps"]), "wall_s": float(ref["wall_s"])}


def _wall_ratio(run: dict[str, Any], reference: Path) -> dict[str, Any]:
    """This run's wall time over ``reference``'s (``reference_counters``), per env step."""
    ref = reference_counters(reference)
    if not run:
        raise ValueError(f"--reference {reference}: the SB3 run has no summary.json")
    ours_s_per_step = ref["wall_s"] / ref["steps"]
    sb3_s_per_step = float(run["wall_s"]) / int(run["steps"])
    return {
        "run": str(reference),
        **ref,
        "sb3_over_ours_wall_per_step": sb3_s_per_step / ours_s_per_step,
    }
