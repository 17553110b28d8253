"""What a trained checkpoint is judged and shipped by: the scenario-set evaluation (test set,
decision time), the fixed-validation check of ``--validate``, and the exporter: the policy card
every learner's ``--export`` writes beside its shipped file (``write_card``: size, sha256) and
the SAC/DDPG checkpoint's export (``export_policy``)."""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hybridorbit.io import atomic_write_json
from hybridorbit.training.envs import MissionProvider
from hybridorbit.training.run_folder import RunFolder, git_commit, run_commands, utc_now

__all__ = [
    "evaluate_scenario_set",
    "evaluate_test_set",
    "export_policy",
    "git_commit",
    "judging_provider",
    "test_env_note",
    "validate_checkpoint",
    "write_card",
]


def write_card(dst: Path, card: dict[str, Any]) -> dict[str, Any]:
    """Finish shipping the policy file ``dst`` (already written): make it readable by all,
    add its size and sha256 to ``card`` and write the card, atomically, beside it as
    ``dst`` with the suffix .json. Every learner's exporter ends here. Returns the card."""
    data = dst.read_bytes()
    card["size_bytes"] = len(data)
    card["sha256"] = hashlib.sha256(data).hexdigest()
    dst.chmod(0o644)  # the atomic temp file is created 0600
    atomic_write_json(dst.with_suffix(".json"), card)
    return card


def judging_provider(filter_on: bool, dt_s: float, obs_version: str) -> MissionProvider:
    """The env a checkpoint is judged through outside its run (``--validate``, ``--export``):
    the training env's filter (on or off, as the run's config says), decision period and
    observation version, no domain randomisation. So a card's test number and a validation are
    the ones the run itself measured (eval.csv, eval_test.json), not a filter-off variant."""
    return MissionProvider(filter_on=filter_on, seed=0, dt_s=dt_s, obs_version=obs_version)


def test_env_note(filter_on: bool, closed_loop: str) -> str:
    """A card's words for where its ``test_env`` number was flown; ``closed_loop`` names the
    command of the closed-loop evaluation."""
    flt = "the training safety filter" if filter_on else "no safety filter"
    return (
        f"through the env (truth observations, no UKF, {flt}); the closed-loop evaluation "
        f"(UKF + CBF filter) is {closed_loop}"
    )


def evaluate_scenario_set(agent: Any, provider: Any, scenario: str = "test") -> dict[str, Any]:
    """The agent's deterministic policy on a scenario set, through the env (no estimator, no
    filter unless the provider has one), plus the actor's decision time per step.

    :return: success rate, mean/std total Delta-v (all and successful missions), per-mission
        records, and the decision time (encode + actor, batch 1) p50/p95 in ms.
    """
    import torch

    from hybridorbit.mission import NavigationEstimate, get_scenario_set
    from hybridorbit.policies.learned.sac.policy import LearnedPolicy
    from hybridorbit.training.validation import run_episodes, summarise

    # The env's members take the set's missions in order, so record k is mission k.
    missions = get_scenario_set(scenario)
    env = provider.make_env(scenario, 0, train=False)
    try:
        records = run_episodes(env, provider, lambda o: agent.act(o, deterministic=True), None)
    finally:
        env.close()
    result: dict[str, Any] = {"scenario": scenario, **summarise(records)}
    result["missions"] = [
        {
            "mission": missions[k].name if k < len(missions) else str(k),
            "success": r.success,
            "reason": r.reason,
            "dv_mps": round(r.dv_mps, 3),
            "return": round(r.episode_return, 3),
            "steps": r.length,
        }
        for k, r in enumerate(records)
    ]
    # Decision time: what the closed loop pays per decision (the policy wrapper's encoder, its
    # obs-v3 history included, + actor), one decision period apart.
    if missions:
        mission = missions[0]
        policy = LearnedPolicy(agent)
        policy.reset(mission)
        state = np.asarray(mission.initial_state, float)
        times = np.zeros((300, 2))
        with torch.inference_mode():
            for k in range(times.shape[0]):
                est = NavigationEstimate(t_s=30.0 * k, state=state, covariance=np.eye(6))
                t0 = time.perf_counter()
                obs = policy.encode(est)
                t1 = time.perf_counter()
                policy.observe_applied(agent.act(obs, deterministic=True))
                times[k] = (t1 - t0, time.perf_counter() - t1)
        ms = 1e3 * times[50:]
        total = ms.sum(axis=1)
        result["decision_ms_p50"] = float(np.percentile(total, 50))
        result["decision_ms_p95"] = float(np.percentile(total, 95))
        result["encode_ms_p50"] = float(np.percentile(ms[:, 0], 50))
        result["actor_ms_p50"] = float(np.percentile(ms[:, 1], 50))
        result["torch_threads"] = torch.get_num_threads()
    return result


def validate_checkpoint(path: Path, cfg: Any, ckpt: Any = None) -> dict[str, Any]:
    """Deterministic policy of ``path`` on stage ``cfg.curriculum.start_stage``'s fixed
    validation missions (``curriculum.eval_episodes`` of them from ``curriculum.eval_seed``): the
    model-selection measure, kept apart from the test set. The transfer tolerances are those of
    ``cfg.tolerance_scales`` for that stage (true ones by default) and the filter is
    ``cfg.filter``'s, as in training. ``ckpt``: the file as ``safe_load`` read it, if the caller
    has it (None reads it)."""
    from hybridorbit.policies.learned.torch_utils import checkpoint_dict, configure_torch, safe_load
    from hybridorbit.training.sac.trainer import agent_class
    from hybridorbit.training.validation import validate_on_stage

    configure_torch(1)
    raw = checkpoint_dict(safe_load(path) if ckpt is None else ckpt, path)
    provider = judging_provider(bool(cfg.filter), float(cfg.dt_s), str(cfg.obs_version))
    agent, _ = agent_class(str(raw.get("algo", ""))).from_checkpoint(raw, path, provider.layout)
    stage = cfg.curriculum.start_stage
    scale = cfg.tolerance_scale(stage)
    stats = validate_on_stage(provider, cfg.curriculum, stage, scale,
                              lambda o: agent.act(o, deterministic=True))  # fmt: skip
    return {"checkpoint": str(path), "stage": stage, "tolerance_scale": scale, **stats}


def export_policy(src: Path, dst: Path, argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Ship a trained checkpoint: evaluate it on the "test" set through the env (behind the
    filter it trained behind, ``judging_provider``), drop the
    optimiser moments and replay (a small file), write ``dst`` atomically and its JSON card.

    The card holds the training command and commit (from the run's config.json), the step and
    update counters, wall time, the curriculum stage reached, the observation layout, the env
    decision period and the evaluation.
    """
    from hybridorbit.policies.learned.sac.networks import layout_record
    from hybridorbit.policies.learned.torch_utils import configure_torch, safe_load
    from hybridorbit.training.sac.trainer import agent_class

    configure_torch(1)  # as in training and in the loop: 1 thread is fastest at batch 1
    raw = safe_load(src)
    algo = str(raw.get("algo", ""))
    trainer_state = raw.get("extra", {}).get("trainer", {})
    # TrainConfig as the checkpoint stored it: nested (dataclasses.asdict), or flat in runs made
    # before its sections. dt_s is a run-level field, at the top in both; the card copies it as
    # stored (``TrainConfig.from_mapping`` reads either).
    tcfg = trainer_state.get("train_config", {})
    provider = judging_provider(
        bool(tcfg.get("filter", False)),
        float(tcfg.get("dt_s", 0.0)),
        str(tcfg.get("obs_version", "obs-v1")),
    )
    agent, _ = agent_class(algo).from_checkpoint(raw, src, provider.layout)
    del raw
    evaluation = evaluate_scenario_set(agent, provider, "test")
    for name in ("actor_opt", "critic_opt", "alpha_opt"):
        opt = getattr(agent, name, None)
        if opt is not None:
            opt.state.clear()  # Adam moments: not needed to act, half the file size
    meta = RunFolder(src.parent, marker="checkpoint.pt").read_json("config.json")
    cur = trainer_state.get("curriculum", {})
    card: dict[str, Any] = {
        "policy": algo,
        "file": dst.name,
        "trained_from": str(src),
        **run_commands(meta),
        "last_command": meta.get("command", ""),
        "export_command": " ".join(["python -m hybridorbit.train", *(argv or [])]),
        "export_git_commit": git_commit(),
        "exported_utc": utc_now(),
        "steps": int(trainer_state.get("steps", 0)),
        "updates": int(trainer_state.get("updates", 0)),
        "episodes": int(trainer_state.get("episodes", 0)),
        "wall_s": float(trainer_state.get("wall_s", 0.0)),
        "stage_reached": int(cur.get("stage", 0)),
        "curriculum_history": cur.get("history", []),
        "last_validation": trainer_state.get("last_validation", {}),
        "obs_layout": layout_record(provider.layout),
        "env": {"dt_s": provider.env_config.dt_s, "n_substeps": provider.env_config.n_substeps},
        "train_config": tcfg,
        "evaluation": {
            "test_env": {k: v for k, v in evaluation.items()},
            "note": test_env_note(provider.filter_on, "hybridorbit.cli.run"),
        },
    }
    agent.save(dst, extra={"card": {k: card[k] for k in ("steps", "updates", "stage_reached")}})
    return write_card(dst, card)


def evaluate_test_set(trainer: Any, path: Path, scenario: str = "test") -> dict[str, Any]:
    """The end-of-run evaluation on ``scenario`` through the training env (truth observations,
    the training filter), written as JSON to ``path``: the final weights and, when the run
    folder has one, best.pt (the checkpoint that is shipped), so the run's printed number is
    the shipped policy's. Returns ``{"scenario", "final", "best" (None without best.pt),
    "note"}``."""
    from hybridorbit.training.sac.trainer import agent_class

    result: dict[str, Any] = {
        "scenario": scenario,
        "final": evaluate_scenario_set(trainer.agent, trainer.provider, scenario),
        "best": None,
        "note": "through the training env (truth observations, no UKF, the training filter); "
        "the closed-loop evaluation (UKF + CBF filter) is hybridorbit.cli.run",
    }
    best_path = path.parent / "best.pt"
    if best_path.is_file():
        best, _ = agent_class(trainer.agent.algo).load(best_path, layout=trainer.provider.layout)
        result["best"] = evaluate_scenario_set(best, trainer.provider, scenario)
    atomic_write_json(path, result)
    return result
