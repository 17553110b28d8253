"""The SAC/DDPG learner on the training framework (``hybridorbit.training``): the off-policy
step and the plain loop (``loop``), the run's configuration (``run_config``), expert
demonstrations (``demonstrations``) and the curriculum trainer (``trainer``), the adapter that
wires the step into the framework's run folder, cadence, best-keeper, logs and validation.

The agent, networks, replay and inference policy stay in ``hybridorbit.policies.learned.sac``:
flying a shipped checkpoint needs none of this package.
"""

from hybridorbit.training.sac.loop import EpisodeEnd, TrainResult, evaluate, train_off_policy

__all__ = ["EpisodeEnd", "TrainResult", "evaluate", "train_off_policy"]
