"""``TrainConfig``: every setting of one curriculum training run
(``hybridorbit.training.sac.trainer``).

The run-level settings are flat fields; the rest sit in typed sections, each the frozen config
of the part that uses it, so that every knob is declared (with its default and its docstring)
once:

- ``agent``: ``SACConfig`` (with ``agent.net``: ``NetworkConfig``); a DDPG run builds its
  ``DDPGConfig`` from the same section (``TrainConfig.agent_config``),
- ``curriculum``: ``CurriculumConfig``,
- ``loop``: ``TrainLoopConfig`` (the run's own defaults, see the field),
- ``demo``: ``DemoConfig``.

Keys. ``resolve_key`` maps a key to a field path: a dotted path (``agent.net.d_model``,
``loop.utd_ratio``), or a name that ends exactly one path of the tree (``d_model``,
``net.d_model``, ``utd_ratio``); anything else raises ValueError naming the candidates or the
allowed keys. ``TrainConfig.from_mapping`` builds a config from a flat, nested or mixed mapping
(``--set``, ``--config FILE.toml``, the presets, a run folder's config.json, a card's
``train_config``), converting values to the fields' types (``coerce_value``). config.json is
written nested (``dataclasses.asdict``); the flat files written before the sections load too,
with ``curriculum`` (a bool there) meaning ``use_curriculum`` (``LEGACY_KEYS``)."""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from hybridorbit.policies.learned.sac.config import (
    EXPLORATION_NOISE_RANGE,
    DDPGConfig,
    DemoConfig,
    SACConfig,
    TrainLoopConfig,
    check_int,
)
from hybridorbit.training.curriculum import EVAL_SEED_RANGE, CurriculumConfig

__all__ = [
    "EVAL_SEED_RANGE",
    "LEGACY_KEYS",
    "SEED_RANGE",
    "TrainConfig",
    "coerce_value",
    "config_value",
    "field_paths",
    "resolve_key",
    "resolve_mapping",
]

SEED_RANGE: tuple[int, int] = (0, 2**32 - 1)
"""Allowed master seeds (numpy seed sequences take non-negative integers)."""

DDPG_SHARED_FIELDS = ("net", "gamma", "tau", "actor_lr", "critic_lr", "action_deadband")
"""The agent section's fields a DDPG run takes (``TrainConfig.agent_config``): the run's DDPG
differs from its SAC in the algorithm only."""


@dataclass(frozen=True)
class TrainConfig:
    """Every setting of a training run: run-level fields, and the sections ``agent``,
    ``curriculum``, ``loop`` and ``demo`` (see the module docstring for the keys that reach them).

    Defaults that changed when the sections came: ``agent.net.n_res_blocks`` is
    ``NetworkConfig``'s 1 (the flat config had 2; both presets set 1, so only a preset-less
    ``TrainConfig()`` differs), and ``agent.target_entropy`` is ``SACConfig``'s None, which means
    -|A| = -3 for the 3-axis thrust (the flat config wrote -3.0: the same behaviour)."""

    algo: Literal["sac", "ddpg"] = "sac"
    """Learning algorithm: "sac" (the paper's agent) or "ddpg" (its learned baseline)."""
    seed: int = 0
    """Master seed: network init, env resets, replay sampling, warm-up actions; [0, 2**32 - 1]."""
    max_wall_s: float = 0.0
    """Stop (with a checkpoint) after this much wall time in seconds; 0 = no limit."""
    n_envs: int = 8
    """Sub-envs of the batched vector env (one numpy call steps all of them)."""
    dt_s: float = 0.0
    """Decision period of the env [s]; 0 = the env's default (EnvConfig.dt_s)."""
    reward_scale: float = 1.0
    """Factor on every reward before it is stored (SAC's Q scale vs the entropy term)."""
    init_from: str = ""
    """Start the networks from this checkpoint's weights (a warm start, not a resume); a new run
    checks that the file exists (``check_init_from``) before it writes anything."""
    filter: bool = False
    """Train behind the safety filter (the filtered action is stored in the replay)."""
    domain_randomisation: bool = False
    """Draw every training-pool mission's truth model, actuator errors, observation noise and
    debris count (``hybridorbit.mission.randomisation``); validation missions stay nominal."""
    obs_version: str = "obs-v1"
    """Observation layout of the mission env ("obs-v1" or "obs-v2", see
    ``hybridorbit.mission.observation``); stored in the checkpoint, which the loader then
    encodes with."""
    intervention_penalty: float = 0.0
    """Reward penalty per unit |a_filtered - a|^2 of the filter's intervention, >= 0."""
    checkpoint_every_steps: int = 50_000
    """Transitions between checkpoints (each one is a sync point: see
    ``hybridorbit.training.sac.trainer``)."""
    save_replay: bool = True
    """Store the replay buffer in the checkpoint (needed for an exact resume)."""
    test_eval: bool = True
    """Evaluate the final weights and best.pt on the scenario set ``test`` through the training
    env and write eval_test.json."""
    figure: bool = True
    """Write figure 4.1 (fig_training.png) into the run folder at the end."""
    tolerance_scales: tuple[float, ...] = ()
    """Transfer-tolerance factors per curriculum stage, each in [1, 100] (missing stages 1):
    stage k trains and validates with every transfer tolerance (a, e, i) times s_k, so a
    learner that cannot yet circularise still earns the bonus; the test-set evaluation always
    uses the true tolerances. () = 1 everywhere. Needs an env with ``set_tolerance_scale``."""
    reward: dict[str, float] = field(default_factory=dict)
    """Reward weight overrides of the mission env, ``hybridorbit.mission.RewardConfig`` field ->
    value (e.g. {"fuel_eta": 0.25}); {} = the defaults. The env checks names and ranges."""
    exploration_noise: float = 0.2
    """Gaussian exploration noise std on the normalised action, [0, 10] (DDPG only: SAC
    explores through its entropy)."""
    use_curriculum: bool = True
    """Train through the curriculum's stages; False trains on ``curriculum.start_stage`` only
    (written ``curriculum`` in config files from before the sections)."""
    agent: SACConfig = field(default_factory=SACConfig)
    """The agent: network, discount, Polyak factor, learning rates, entropy, deadband (the
    deadband is stored in the agent's checkpoint, so deployment applies the same map). A DDPG
    run takes net, gamma, tau, actor_lr, critic_lr and action_deadband from here on purpose (so
    that the two algorithms differ in the algorithm only); ``DDPGConfig``'s own defaults
    (Lillicrap et al.'s, for direct use) do not apply to a run."""
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    """Stages, promotion threshold, per-stage step bounds, validation schedule and seeds."""
    loop: TrainLoopConfig = field(
        # A curriculum run is longer and wider than a generic loop's default: a larger buffer,
        # half an update per transition, a longer warm-up, and the tqdm bar on.
        default_factory=lambda: TrainLoopConfig(
            total_steps=200_000,
            learning_starts=5_000,
            utd_ratio=0.5,
            replay_capacity=500_000,
            progress=True,
        )
    )
    """Data budget and updates: total_steps, learning_starts, utd_ratio, batch_size,
    replay_capacity, num_threads, flush_denormal, progress (the tqdm bar with episode return,
    success, Delta-v, stage) and log_every_steps (rows of train.csv)."""
    demo: DemoConfig = field(default_factory=DemoConfig)
    """Expert demonstrations and behaviour cloning (SAC only; none by default)."""

    def __post_init__(self) -> None:
        # The sections validated themselves; here: this class's own fields and the cross-field
        # rules.
        if self.algo not in ("sac", "ddpg"):
            raise ValueError(f"algo={self.algo!r} must be 'sac' or 'ddpg'")
        for name, cls in _SECTION_TYPES.items():
            value = getattr(self, name)
            if not isinstance(value, cls):
                raise ValueError(f"{name}={value!r} must be a {cls.__name__}")
        for name in ("n_envs", "checkpoint_every_steps"):
            check_int(name, getattr(self, name), 1)
        # NaN and inf first: every range test below is a comparison, and NaN passes "not < 0".
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type == "float" and not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"{f.name}={value!r} must be a finite number")
        check_int("seed", self.seed, *SEED_RANGE)
        if self.max_wall_s < 0:
            raise ValueError(f"max_wall_s={self.max_wall_s!r} must be >= 0 (0 = no limit)")
        if not self.reward_scale > 0:
            raise ValueError(f"reward_scale={self.reward_scale!r} must be > 0")
        if self.dt_s < 0:
            raise ValueError(f"dt_s={self.dt_s!r} must be >= 0 (0 = env default)")
        from hybridorbit.mission.observation import check_obs_version

        check_obs_version("obs_version", self.obs_version)
        if self.intervention_penalty < 0:
            raise ValueError(f"intervention_penalty={self.intervention_penalty!r} must be >= 0")
        # Checked whichever algo runs: a bad value must not wait for the day someone switches.
        lo_n, hi_n = EXPLORATION_NOISE_RANGE
        if not lo_n <= self.exploration_noise <= hi_n:
            raise ValueError(
                f"exploration_noise={self.exploration_noise!r} must lie in [{lo_n:g}, {hi_n:g}]"
            )
        if self.demo.enabled and self.algo != "sac":
            raise ValueError(
                f"demo.demo_steps={self.demo.demo_steps}: demonstrations need algo='sac' "
                f"(got algo={self.algo!r})"
            )
        self._check_tolerance_scales()
        if not isinstance(self.reward, dict) or not all(
            isinstance(k, str) and isinstance(v, float) for k, v in self.reward.items()
        ):
            raise ValueError(f"reward={self.reward!r} must map RewardConfig field names to floats")

    def _check_tolerance_scales(self) -> None:
        scales = self.tolerance_scales
        if not isinstance(scales, tuple) or not all(isinstance(v, float) for v in scales):
            raise ValueError(f"tolerance_scales={scales!r} must be a tuple of floats in [1, 100]")
        for value in scales:
            if not 1.0 <= value <= 100.0:  # also refuses NaN
                raise ValueError(f"tolerance_scales={scales!r}: {value!r} must lie in [1, 100]")
        n_stages = self.curriculum.n_stages
        if len(scales) > n_stages:
            raise ValueError(
                f"tolerance_scales={scales!r}: at most curriculum.n_stages={n_stages} values"
            )

    @classmethod
    def from_mapping(
        cls, mapping: Mapping[str, Any], base: TrainConfig | None = None
    ) -> TrainConfig:
        """The config of ``base`` (default: ``TrainConfig()``) with the values of ``mapping``.

        :param mapping: keys as ``resolve_key`` takes them (dotted paths or bare names; a
            section's key may also hold a mapping of that section's fields, as config.json
            does), values as ``coerce_value`` takes them (typed, or strings / lists / tables
            from the command line, TOML and JSON).
        :raises ValueError: an unknown or ambiguous key, a value of the wrong type, or one that a
            section or this class refuses (a section's message is prefixed by its path, e.g.
            ``agent.gamma=2.0 must lie in (0.0, 1.0]``).
        """
        return _replace_paths(base if base is not None else cls(), resolve_mapping(mapping), "")

    def tolerance_scale(self, stage: int) -> float:
        """The transfer-tolerance factor of curriculum ``stage`` (``tolerance_scales``)."""
        return self.tolerance_scales[stage - 1] if stage <= len(self.tolerance_scales) else 1.0

    def agent_config(self) -> SACConfig | DDPGConfig:
        """The agent's hyperparameters for ``algo``: ``agent`` itself for SAC; for DDPG its
        shared knobs plus ``exploration_noise`` (see ``agent``)."""
        if self.algo == "ddpg":
            shared = {name: getattr(self.agent, name) for name in DDPG_SHARED_FIELDS}
            return DDPGConfig(**shared, exploration_noise=self.exploration_noise)
        return self.agent

    def check_init_from(self) -> None:
        """A new run's warm start must exist: checked by the CLI before the run folder is
        written. Not in ``__post_init__``: a config read back from a card or a run folder
        records where its weights came from, and that file need not be on this machine (the
        shipped ``sac_paper.json`` names its parent's path on the machine that trained it).

        :raises ValueError: naming init_from.
        """
        if self.init_from and not Path(self.init_from).is_file():
            raise ValueError(f"init_from={self.init_from!r}: no such checkpoint file")

    def curriculum_config(self) -> CurriculumConfig:
        """The curriculum the trainer runs: ``curriculum``, or its start stage alone when
        ``use_curriculum`` is False."""
        if self.use_curriculum:
            return self.curriculum
        return dataclasses.replace(self.curriculum, n_stages=self.curriculum.start_stage)


_SECTION_TYPES: dict[str, type] = {
    "agent": SACConfig,
    "curriculum": CurriculumConfig,
    "loop": TrainLoopConfig,
    "demo": DemoConfig,
}
"""TrainConfig's sections (checked in ``__post_init__``: a dict there is a caller's mistake)."""

LEGACY_KEYS: dict[str, str] = {"curriculum": "use_curriculum"}
"""Flat names of config files from before the sections that mean another field now (``curriculum``
with a value that is not a mapping: the switch ``use_curriculum``)."""


@functools.cache
def _tree() -> tuple[dict[str, Any], frozenset[str]]:
    """(every leaf field's dotted path -> type, every section's dotted path)."""
    leaves: dict[str, Any] = {}
    sections: set[str] = set()

    def walk(cls: type, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp, path = hints[f.name], prefix + f.name
            if isinstance(tp, type) and dataclasses.is_dataclass(tp):
                sections.add(path)
                walk(tp, path + ".")
            else:
                leaves[path] = tp

    walk(TrainConfig, "")
    return leaves, frozenset(sections)


def field_paths() -> list[str]:
    """Every leaf field of ``TrainConfig`` as a dotted path, in declaration order."""
    return list(_tree()[0])


def _match(key: str, paths: typing.Iterable[str]) -> list[str]:
    """The paths that are ``key`` or end with ``.key``."""
    return [p for p in paths if p == key or p.endswith("." + key)]


def resolve_key(key: str) -> str:
    """The dotted path of the leaf field that ``key`` names.

    ``key`` is a dotted path, or a name (or dotted tail, ``net.d_model``) that ends exactly one
    path; ``LEGACY_KEYS`` maps the old flat names that mean another field now.

    :raises ValueError: ``key`` is ambiguous (naming the candidates) or unknown (naming the
        allowed keys).
    """
    key = key.strip()
    leaves, _ = _tree()
    if key in leaves:
        return key
    if key in LEGACY_KEYS:
        return LEGACY_KEYS[key]
    found = _match(key, leaves)
    if len(found) == 1:
        return found[0]
    if found:
        raise ValueError(f"config key {key!r} is ambiguous: it may be {', '.join(found)}")
    raise ValueError(
        f"unknown config key {key!r}; allowed: a dotted path or the last part of one of "
        f"{', '.join(leaves)}"
    )


def _section(key: str) -> str | None:
    """The section that ``key`` names (a path or its unique tail), else None."""
    _, sections = _tree()
    found = _match(key, sections)
    return found[0] if len(found) == 1 else None


def resolve_mapping(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``mapping`` (flat, nested or mixed) as {dotted path: typed value}.

    A key whose value is a mapping and that names a section (``agent``, ``agent.net``, ``net``,
    ``curriculum``, ...) holds that section's fields (relative keys); every other key goes
    through ``resolve_key`` and its value through ``coerce_value``.
    """
    out: dict[str, Any] = {}
    for raw_key, value in mapping.items():
        key = prefix + str(raw_key).strip()
        section = _section(key) if isinstance(value, Mapping) else None
        if section is not None:
            out.update(resolve_mapping(value, section + "."))
            continue
        path = resolve_key(key)
        out[path] = coerce_value(path, value)
    return out


def config_value(cfg: Any, path: str) -> Any:
    """The value of the field at dotted ``path`` of ``cfg`` (``resolve_key``'s paths)."""
    return functools.reduce(getattr, path.split("."), cfg)


def _replace_paths(obj: Any, values: dict[str, Any], prefix: str) -> Any:
    """``obj`` with the fields at the (relative) dotted paths of ``values`` replaced; each
    section is built once, with all its new values (its checks see them together)."""
    own: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for path, value in values.items():
        head, dot, rest = path.partition(".")
        if dot:
            nested.setdefault(head, {})[rest] = value
        else:
            own[head] = value
    for head, sub in nested.items():
        own[head] = _replace_paths(getattr(obj, head), sub, f"{prefix}{head}.")
    try:
        return dataclasses.replace(obj, **own)
    except ValueError as exc:
        if not prefix:
            raise
        # The section's message starts with its field's name: prefix the section's path.
        raise ValueError(f"{prefix}{exc}") from None


# -- values from the command line, TOML and JSON -------------------------------------------------
def coerce_value(path: str, raw: Any) -> Any:
    """Convert a --set / TOML / config.json value to the type of the field at ``path``;
    ValueError naming the field otherwise. Tuples come as "a,b,c" or a list, mappings as
    "k=v,k=v" or a table, an optional float as a number or None / "none" / ""."""
    tp = _tree()[0][path]
    try:
        return _coerce(path, raw, tp)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, _NamedError):
            raise ValueError(str(exc)) from None
        name = getattr(tp, "__name__", str(tp))
        raise ValueError(f"{path}={raw!r} is not a valid {name}") from None


class _NamedError(ValueError):
    """A conversion error whose message already names the field."""


def _coerce(path: str, raw: Any, tp: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):  # float | None
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if raw is None or (isinstance(raw, str) and raw.strip().lower() in ("", "none", "null")):
            return None
        return _coerce(path, raw, args[0])
    if tp is bool:
        if isinstance(raw, bool):
            return raw
        text = str(raw).strip().lower()
        if text in ("1", "true", "yes", "on"):
            return True
        if text in ("0", "false", "no", "off"):
            return False
        raise ValueError(raw)
    if tp is int:
        if isinstance(raw, bool) or (isinstance(raw, float) and not raw.is_integer()):
            raise ValueError(raw)
        return int(float(raw)) if isinstance(raw, str) and "e" in raw.lower() else int(raw)
    if tp is float:
        if isinstance(raw, bool):
            raise ValueError(raw)
        return float(raw)
    if origin is Literal:
        allowed = typing.get_args(tp)
        if raw not in allowed:
            raise _NamedError(f"{path}={raw!r} must be one of {', '.join(map(str, allowed))}")
        return raw
    if origin is tuple:  # tuple[float, ...]
        items = _split(raw) if isinstance(raw, str) else raw
        if not isinstance(items, (list, tuple)):
            raise ValueError(raw)
        return tuple(_number(path, raw, item) for item in items)
    if origin is dict:  # dict[str, float]
        if isinstance(raw, Mapping):
            return {str(k): _number(path, raw, v) for k, v in raw.items()}
        if not isinstance(raw, str):
            raise ValueError(raw)
        out: dict[str, float] = {}
        for item in _split(raw):
            key, sep, value = item.partition("=")
            if not sep:
                raise _NamedError(f"{path}={raw!r}: {item!r} must look like name=number")
            out[key.strip()] = _number(path, raw, value)
        return out
    if tp is str:
        if not isinstance(raw, (str, int, float)) or isinstance(raw, bool):
            raise ValueError(raw)
        return str(raw)
    raise ValueError(raw)


def _split(text: str) -> list[str]:
    """The non-empty comma-separated items of ``text`` ("" = none)."""
    return [part.strip() for part in text.split(",") if part.strip()]


def _number(path: str, raw: Any, item: Any) -> float:
    """``item`` of field ``path`` as a float; ValueError naming the field otherwise."""
    try:
        if isinstance(item, bool):  # float(True) would pass a TOML true as 1.0
            raise TypeError(item)
        return float(item)
    except (TypeError, ValueError):
        raise _NamedError(f"{path}={raw!r}: {item!r} must be a number") from None
