"""The training layer: one framework and three learners over it (docs/TRAIN_API.md, "The
training framework").

The framework: ``run_folder`` (the run folder, atomic checkpoints, the run record, the resume
compatibility check, the wall clock), ``cadence`` (checkpoints, log rows, validations at
multiples of their period), ``best_keeper`` (best.pt by one score), ``csv_log`` (the CSV
logs), ``validation`` (the validation driver and the curriculum validation), ``curriculum``,
``export`` (the policy card, the test-set evaluation), ``vector_env``, ``envs`` (env
providers) and ``presets``.

The learners' adapters: ``sac`` (SAC/DDPG end to end), ``hybrid`` (the hybrid's planner in
the closed loop) and ``sb3`` / ``sb3_parts`` (Stable-Baselines3's SAC).
"""
