"""Trained SAC / DDPG agents behind the ``hybridorbit.policies.base.Policy`` protocol (the closed
loop's view).

A learned policy sees what every controller sees: the navigation estimate. Each decision it
encodes the estimate, the mission plan and its previous command with the env package's own
encoder (``hybridorbit.mission.observation.encode_observation``, so training and deployment
share one definition of the observation) and returns the actor's deterministic action
``tanh(mean)`` (SAC) or the deterministic head (DDPG).

Loading checks the observation layout: the checkpoint stores the five ``ObsLayout`` integers and
its version string; without a layout from the caller the policy encodes with the checkpoint's
own (obs-v1 or obs-v2), and with one a checkpoint trained on another layout is refused with a
``ValueError`` that names the differing fields. Checkpoints are read with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np
import torch
from numpy.typing import NDArray

from hybridorbit.mission.estimate import NavigationEstimate
from hybridorbit.policies.learned.ddpg import DDPG
from hybridorbit.policies.learned.sac.agent import SAC, OffPolicyAgent
from hybridorbit.policies.learned.sac.networks import LayoutLike, describe_layout, layout_record

PACKAGE_CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"
"""Folder of the shipped policies (``sac_paper.pt``, ``ddpg_paper.pt`` and their JSON cards)."""


def checkpoint_layout(path: str | os.PathLike[str], record: dict[str, Any]) -> LayoutLike:
    """The env package's ``ObsLayout`` of a checkpoint's stored layout record: the canonical
    layout of its version and debris slots. An unknown version, or sizes other than that
    version's, raise ValueError naming the fields."""
    from hybridorbit.mission.observation import LAYOUT_VERSIONS, ObsLayout

    if record.get("version") not in LAYOUT_VERSIONS:
        raise ValueError(
            f"{path}: observation layout version {record.get('version')!r} is not one the "
            f"encoder knows, allowed {list(LAYOUT_VERSIONS)}"
        )
    layout = ObsLayout(n_debris_max=int(record["n_debris_max"]), version=str(record["version"]))
    canonical = layout_record(layout)
    diff = {k: (record.get(k), v) for k, v in canonical.items() if record.get(k) != v}
    if diff:
        raise ValueError(
            f"{path}: observation layout mismatch: (checkpoint) {describe_layout(record)} vs "
            f"(env) {describe_layout(canonical)}; differing (checkpoint, env): {diff}; "
            "the policy was trained on another observation layout"
        )
    return layout


class LearnedPolicy:
    """Common part of ``SACPolicy`` and ``DDPGPolicy``.

    :param agent: a trained agent (``SAC`` or ``DDPG``).
    :param source: where it was loaded from (for reports).
    :param extra: the checkpoint's ``extra`` record (training counters, ...).
    """

    name: str = "learned"
    agent_cls: ClassVar[type[OffPolicyAgent]] = SAC
    default_checkpoint: ClassVar[str] = "sac_paper.pt"

    def __init__(
        self, agent: OffPolicyAgent, source: str = "", extra: dict[str, Any] | None = None
    ) -> None:
        self.agent = agent
        self.source = source
        self.extra = extra or {}
        self._mission: Any = None
        self._table: Any = None
        self._prev = np.zeros(agent.act_dim, dtype=np.float64)
        self._orbit_average: Any = None
        self._orbit_t_s: float | None = None

    @classmethod
    def from_checkpoint(
        cls, path: str | os.PathLike[str] | None = None, layout: LayoutLike | None = None
    ) -> Self:
        """Load a checkpoint written by the trainer (or a shipped one).

        :param path: checkpoint file; None = the shipped
        ``hybridorbit/policies/checkpoints/<algo>_paper.pt``.
        :param layout: the observation layout the caller's encoder produces; a different layout
            in the checkpoint raises ValueError. None = the checkpoint's own layout (any version
            the env package's encoder knows), which the policy then encodes with.
        """
        path = Path(path) if path is not None else PACKAGE_CHECKPOINTS / cls.default_checkpoint
        if not path.is_file():
            raise FileNotFoundError(f"policy checkpoint {path} does not exist")
        try:
            agent, extra = cls.agent_cls.load(path, layout=layout)
            if layout is None:
                agent.layout = checkpoint_layout(path, dict(agent.layout_info))
        except ValueError:
            raise
        except Exception as exc:  # a foreign or corrupt file: say which, as a ValueError
            raise ValueError(
                f"{path}: not a loadable {cls.agent_cls.algo} checkpoint: {exc}"
            ) from exc
        getattr(agent, "actor").eval()  # noqa: B009 (every learned agent has an actor)
        return cls(agent, source=str(path), extra=extra)

    def reset(self, mission: object, seed: int | None = None) -> None:
        """Start an episode of ``mission``; the previous command starts at zero thrust."""
        from hybridorbit.mission.observation import compile_missions

        self._mission = mission
        # Compiled once per episode: the per-decision encode then skips the mission parsing.
        self._table = compile_missions([mission], int(self.agent.layout.n_debris_max))  # type: ignore[list-item]
        self._prev = np.zeros(self.agent.act_dim, dtype=np.float64)
        if getattr(self.agent.layout, "uses_orbit_average", False):
            from hybridorbit.mission.orbit_average import OrbitAverage

            self._orbit_average = OrbitAverage(1)
        self._orbit_t_s = None

    def observe_applied(self, command: NDArray[np.float64]) -> None:
        """Tell the policy what reached the thrusters (after the safety filter), so that its
        'previous command' feature matches what the env showed during training."""
        self._prev = np.clip(np.asarray(command, dtype=np.float64).reshape(-1), -1.0, 1.0)

    def encode(self, estimate: NavigationEstimate) -> NDArray[np.float32]:
        """The flat observation (layout.dim,) for ``estimate`` (the env's encoder)."""
        from hybridorbit.mission.env_kernels import mean_elements_fast
        from hybridorbit.mission.observation import encode_observation

        if self._mission is None:
            raise ValueError("mission=None: call reset(mission) before act(estimate)")
        # One mean-element conversion per decision, shared by the orbit average and the encoder.
        mean = mean_elements_fast(np.asarray(estimate.state, dtype=np.float64)[None, :])
        flat = encode_observation(
            estimate,
            self._mission,
            self._prev,
            layout=self.agent.layout,  # type: ignore[arg-type]
            table=self._table,
            orbit_average=self._orbit_feature(float(estimate.t_s), float(mean[0, 0])),
            mean=mean,
        )
        return np.asarray(flat, dtype=np.float32)

    def _orbit_feature(self, t_s: float, a_mean_m: float) -> tuple[float, float] | None:
        """obs-v3's (period-averaged mean a [m], fill) of the estimates seen this episode, one
        sample (time [s], mean a [m]) per decision time, as the env keeps it; None for the other
        layouts."""
        if self._orbit_average is None:
            return None
        t = np.array([t_s])
        a = np.array([a_mean_m])
        if self._orbit_t_s is None:
            self._orbit_average.reset(slice(None), t, a)
        elif t[0] > self._orbit_t_s:
            self._orbit_average.push(slice(None), t, a)
        self._orbit_t_s = float(t[0])
        avg, fill = self._orbit_average.average(slice(None), t, a)
        return float(avg[0]), float(fill[0])

    @property
    def batch_key(self) -> tuple[Any, ...]:
        """Policies with equal keys run one network (same class, same checkpoint file): a
        closed loop in lockstep may act for all of them in one forward (`act_batch`)."""
        return (type(self), self.source or id(self.agent))

    @staticmethod
    def act_batch(
        policies: Sequence[LearnedPolicy], estimates: Sequence[NavigationEstimate]
    ) -> list[NDArray[np.float64]]:
        """``[p.act(e) for p, e in zip(policies, estimates)]`` in one forward of the first
        policy's actor (the policies share a `batch_key`): each encodes its own observation and
        keeps its own previous command."""
        obs = np.stack([p.encode(e) for p, e in zip(policies, estimates, strict=True)])
        with torch.inference_mode():
            actions = policies[0].agent.act(obs, deterministic=True)
        out = []
        for p, a in zip(policies, np.asarray(actions, dtype=np.float64), strict=True):
            p._prev = np.clip(a.reshape(-1), -1.0, 1.0)
            out.append(p._prev)
        return out

    def act(self, estimate: NavigationEstimate) -> NDArray[np.float64]:
        """Deterministic normalised RTN command (3,) in [-1, 1] for this decision."""
        obs = self.encode(estimate)
        with torch.inference_mode():
            a = self.agent.act(obs, deterministic=True)
        command = np.clip(np.asarray(a, dtype=np.float64).reshape(-1), -1.0, 1.0)
        self._prev = command
        return command


class SACPolicy(LearnedPolicy):
    """The trained Soft Actor-Critic controller (the paper's agent)."""

    name = "sac"
    agent_cls = SAC
    default_checkpoint = "sac_paper.pt"


class DDPGPolicy(LearnedPolicy):
    """The trained DDPG controller (the paper's second learned baseline)."""

    name = "ddpg"
    agent_cls = DDPG
    default_checkpoint = "ddpg_paper.pt"
