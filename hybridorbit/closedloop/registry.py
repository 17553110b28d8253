"""The one registry of methods (controllers by name) and of scenario sets.

Every command line (``run --policy``, ``sweep --methods``), the sweeps and the trainers read
these; a method's factory imports its package lazily, so naming a classic controller loads no
torch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from hybridorbit.mission.scenarios import SCENARIO_SETS as _SCENARIO_SETS
from hybridorbit.policies.base import Policy


def _inference_torch() -> None:
    from hybridorbit.policies.learned.torch_utils import configure_torch

    # One intra-op thread: batch-1 inference gains nothing from more, and two threads on two
    # shared cores oversubscribe (benchmarks/results/sac.md).
    configure_torch(num_threads=1, flush_denormal=True)


def _learned(cls_name: str, checkpoint: str | None) -> Any:
    from hybridorbit.policies.learned.sac import policy as learned

    _inference_torch()
    return getattr(learned, cls_name).from_checkpoint(checkpoint)


def _sac(checkpoint: str | None) -> Any:
    return _learned("SACPolicy", checkpoint)


def _ddpg(checkpoint: str | None) -> Any:
    return _learned("DDPGPolicy", checkpoint)


def _sb3_sac(checkpoint: str | None) -> Any:
    from hybridorbit.policies.learned.sb3_sac import SB3SACPolicy

    _inference_torch()
    return SB3SACPolicy.from_checkpoint(checkpoint)


def _lqr(checkpoint: str | None) -> Any:
    from hybridorbit.policies.classic.lqr import LQRStationKeeper

    return LQRStationKeeper()


def _smc(checkpoint: str | None) -> Any:
    from hybridorbit.policies.classic.smc import SlidingModeKeeper

    return SlidingModeKeeper()


def _traditional(checkpoint: str | None) -> Any:
    from hybridorbit.policies.classic.pulse import TraditionalPulsePolicy

    return TraditionalPulsePolicy()


def _classic(checkpoint: str | None) -> Any:
    from hybridorbit.policies.classic.pulse import OptimisedClassicPolicy

    return OptimisedClassicPolicy()


def _mpc(checkpoint: str | None) -> Any:
    from hybridorbit.policies.classic.mpc import MPCPolicy

    return MPCPolicy()


def _hybrid(checkpoint: str | None) -> Any:
    from hybridorbit.policies.hybrid import HybridPolicy

    _inference_torch()
    return HybridPolicy.from_checkpoint(checkpoint)


def _traditional_smc(checkpoint: str | None) -> Any:
    # The hybrid with a zero planner: the traditional plan, kept by the sliding-mode tracker
    # (the ablation that shows the learned planner's own share).
    from hybridorbit.policies.hybrid import HybridConfig, HybridPolicy

    return HybridPolicy(None, HybridConfig(tracker="smc"), name="traditional_smc")


def _hybrid_zero(checkpoint: str | None) -> Any:
    # The shipped hybrid with its planner switched off: its own tracker flying the
    # traditional plan, so hybrid - hybrid_zero is exactly what the learned planner adds.
    from hybridorbit.policies.hybrid import HybridPolicy

    shipped = HybridPolicy.from_checkpoint(checkpoint)
    return HybridPolicy(None, shipped.config, name="hybrid_zero")


def _coast(checkpoint: str | None) -> Any:
    from hybridorbit.policies.coast import CoastPolicy

    return CoastPolicy()


@dataclass(frozen=True)
class Method:
    """One controller the closed loop can fly, by name."""

    build: Callable[[str | None], Policy]
    """Factory: checkpoint path (None = the shipped one; ignored by the classic methods) ->
    a fresh policy."""
    needs_checkpoint: bool
    """A learned method: building it loads a checkpoint (checked before a sweep starts)."""


METHODS: dict[str, Method] = {
    "sac": Method(_sac, True),
    "traditional": Method(_traditional, False),
    "classic": Method(_classic, False),
    "lqr": Method(_lqr, False),
    "smc": Method(_smc, False),
    "mpc": Method(_mpc, False),
    "ddpg": Method(_ddpg, True),
    "coast": Method(_coast, False),
    "hybrid": Method(_hybrid, True),
    "traditional_smc": Method(_traditional_smc, False),
    "hybrid_zero": Method(_hybrid_zero, True),
    "sb3_sac": Method(_sb3_sac, True),
}
"""The one registry of methods: the CLIs' choices, the sweeps and the trainers all read it."""

SCENARIO_SETS = _SCENARIO_SETS
"""The one registry of scenario sets (``hybridorbit.mission.scenarios``), re-exported here
beside the methods."""


def method(name: str) -> Method:
    """The registered method ``name``; ValueError naming the choices otherwise."""
    if name not in METHODS:
        raise ValueError(f"policy: unknown name {name!r}; choose from {sorted(METHODS)}")
    return METHODS[name]


def build_policy(name: str, checkpoint: str | None = None) -> Any:
    """The controller called ``name`` (``checkpoint`` only for the learned ones)."""
    return method(name).build(checkpoint)


def check_methods_available(methods: Sequence[str], checkpoint: str | None = None) -> None:
    """Fail fast (ValueError / FileNotFoundError) for unknown names or missing checkpoints."""
    for name in methods:
        if method(name).needs_checkpoint:
            build_policy(name, checkpoint)
