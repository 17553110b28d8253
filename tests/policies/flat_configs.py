"""Training configs as files written before ``TrainConfig`` had sections held them (flat)."""

# hybridorbit/policies/checkpoints/sac_paper.json's train_config, as its card holds it: flat, with
# the
# string forms of tolerance_scales and reward of that time.
OLD_FLAT = {
    "algo": "sac", "seed": 0, "total_steps": 1200000, "max_wall_s": 6300.0, "n_envs": 16,
    "utd_ratio": 0.25, "batch_size": 256, "learning_starts": 10000, "replay_capacity": 400000,
    "gamma": 0.995, "tau": 0.005, "actor_lr": 0.0003, "critic_lr": 0.0003, "alpha_lr": 0.0003,
    "init_alpha": 0.2, "target_entropy": -3.0, "exploration_noise": 0.2,
    "network": "attention", "d_model": 32, "n_heads": 4, "hidden": 128, "n_res_blocks": 1,
    "share_encoder": True, "curriculum": True, "start_stage": 1, "n_stages": 3,
    "promote_success": 0.7, "min_steps_per_stage": 30000, "max_steps_per_stage": 250000,
    "eval_every_steps": 20000, "eval_episodes": 16, "eval_seed": 900000, "dt_s": 0.0,
    "reward_scale": 1.0, "init_from": "", "filter": False, "intervention_penalty": 0.0,
    "checkpoint_every_steps": 100000, "save_replay": True, "log_every_steps": 5000,
    "num_threads": 1, "progress": False, "test_eval": True, "figure": True,
    "tolerance_scales": "3,2,1", "reward": "", "action_deadband": 0.25, "demo_policy": "",
    "demo_steps": 0, "demo_fraction": 0.25, "bc_weight": 0.0, "bc_decay_steps": 0,
    "bc_pretrain_updates": 0,
}  # fmt: skip

# config.json of a run folder made just before the sections (the v7 runs): the same run with
# v6's recipe and budget, and the typed tolerance_scales / reward of that time.
OLD_FLAT_RUN_CONFIG = {
    **OLD_FLAT,
    "total_steps": 740000,
    "max_steps_per_stage": 200000,
    "filter": True,
    "domain_randomisation": True,
    "tolerance_scales": [3.0, 2.0, 1.0],
    "reward": {},
}
