"""The SAC trainer's named presets (``python -m hybridorbit.train --preset NAME``) and the
fields a resumed run may change."""

from __future__ import annotations

from typing import Any

PRESETS: dict[str, dict[str, Any]] = {
    # Under 2 minutes on the 2-core machine: exercises every part (curriculum validation,
    # checkpoints, resume, figure), learns nothing useful.
    "smoke": {
        "total_steps": 2_000,
        "n_envs": 4,
        "learning_starts": 400,
        "utd_ratio": 0.25,
        "replay_capacity": 20_000,
        "d_model": 16,
        "n_heads": 2,
        "hidden": 64,
        "n_res_blocks": 1,
        "min_steps_per_stage": 500,
        "eval_every_steps": 1_000,
        "eval_episodes": 2,
        "checkpoint_every_steps": 1_000,
        "log_every_steps": 500,
        "test_eval": False,
    },
    # The shipped policy: sized for 100 minutes on 2 cores shared by three seeds
    # (docs/TRAIN_API.md). The actor shares the critic's encoder (1.4x the steps per wall
    # second) and stages 1-2 train with the transfer tolerances x3 and x2 (stage 3 and the
    # test: x1). It trains behind the closed loop's safety filter, with domain randomisation
    # and on obs-v3 (the v9/v10 runs).
    "paper": {
        "filter": True,
        "domain_randomisation": True,
        "obs_version": "obs-v3",
        "total_steps": 740_000,
        "max_wall_s": 6_000.0,
        "share_encoder": True,
        "tolerance_scales": (3.0, 2.0, 1.0),
        "n_envs": 16,
        "learning_starts": 10_000,
        "utd_ratio": 0.25,
        "replay_capacity": 400_000,
        "d_model": 32,
        "n_heads": 4,
        "hidden": 128,
        "n_res_blocks": 1,
        "promote_success": 0.7,
        "min_steps_per_stage": 30_000,
        "max_steps_per_stage": 200_000,
        "eval_every_steps": 20_000,
        "eval_episodes": 16,
        "checkpoint_every_steps": 100_000,
        "log_every_steps": 5_000,
        "action_deadband": 0.25,
    },
}

# Fields that may change when a run is resumed (they do not change the trajectory so far);
# keys as --set takes them (``hybridorbit.training.sac.run_config.resolve_key``).
RESUMABLE_OVERRIDES = {
    "total_steps",
    "max_wall_s",
    "progress",
    "test_eval",
    "figure",
    "checkpoint_every_steps",
    "log_every_steps",
    "num_threads",
    "max_steps_per_stage",
}
