"""Small torch helpers shared by the learned policies: process setup, atomic checkpoints."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import nn

M = TypeVar("M", bound=nn.Module)


def configure_torch(num_threads: int = 1, flush_denormal: bool = True) -> None:
    """Set torch's process-wide CPU knobs deliberately (call once, from the CLI or loop).

    :param num_threads: intra-op threads. 1 measured fastest for the batch-256 SAC step on the
        shared 2-core machine (benchmarks/results/sac.md); more threads only add sync overhead
        at these matrix sizes.
    :param flush_denormal: flush subnormal floats to zero; late in training, small weights and
        Adam moments can go subnormal and cost ~100x per op on x86.
    """
    if num_threads < 1:
        raise ValueError(f"num_threads={num_threads} must be >= 1")
    torch.set_num_threads(num_threads)
    torch.set_flush_denormal(flush_denormal)


def atomic_save(obj: Any, path: str | os.PathLike[str]) -> Path:
    """``torch.save`` to a temp file in the same directory, fsync, then ``os.replace``.

    A crash mid-write leaves the previous checkpoint intact (rename is atomic on POSIX within one
    filesystem, hence the temp file in the target's own directory).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def safe_load(path: str | os.PathLike[str]) -> Any:
    """``torch.load(path, weights_only=True)``: tensors, primitives and containers only.

    :raises FileNotFoundError: no such file.
    :raises ValueError: naming the file, for anything torch cannot read as a weights-only
        checkpoint (truncated, foreign pickle, not a checkpoint at all).
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except (FileNotFoundError, IsADirectoryError):
        raise
    except Exception as exc:  # UnpicklingError, RuntimeError, EOFError, ...: torch varies
        # torch's weights-only refusal runs to a page of advice; keep one line that names the file
        text = str(exc).strip()
        why = text if text and "\n" not in text else type(exc).__name__
        raise ValueError(f"{path}: not a loadable checkpoint ({why})") from exc


def checkpoint_dict(ckpt: Any, path: str | os.PathLike[str]) -> dict[str, Any]:
    """``ckpt`` (what ``safe_load`` read from ``path``) as the dict every checkpoint here is.

    :raises ValueError: naming the file and what it holds instead (a list, a tensor, ...).
    """
    if not isinstance(ckpt, dict):
        raise ValueError(f"{path}: holds a {type(ckpt).__name__}, not an agent checkpoint")
    return ckpt


def first_non_finite(state: Any, prefix: str = "") -> tuple[str, int, int] | None:
    """(dotted name, non-finite count, size) of the first floating tensor in ``state`` (nested
    dicts, lists and tuples, in their order) that holds NaN or inf; None when all are finite."""
    if isinstance(state, torch.Tensor):
        if state.is_floating_point() or state.is_complex():
            bad = int((~torch.isfinite(state)).sum())
            if bad:
                return prefix or "<tensor>", bad, state.numel()
        return None
    if isinstance(state, dict):
        items: Any = state.items()
    elif isinstance(state, list | tuple):
        items = enumerate(state)
    else:
        return None
    for key, value in items:
        found = first_non_finite(value, f"{prefix}.{key}" if prefix else str(key))
        if found is not None:
            return found
    return None


def check_finite_state(state: Any, path: str | os.PathLike[str], prefix: str = "") -> None:
    """ValueError naming ``path`` and the first tensor of ``state`` with NaN or inf values.

    A diverged run saves NaN weights without complaint; loaded, every command is NaN, the
    safety filter zeroes it and the run "succeeds" at coasting. Refusing at load says why.
    """
    found = first_non_finite(state, prefix)
    if found is not None:
        name, bad, size = found
        raise ValueError(
            f"{path}: non-finite weights: tensor {name} holds {bad} NaN/inf value(s) of {size}; "
            "refusing the checkpoint (did the run diverge?)"
        )


def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """theta_targ <- (1 - tau) theta_targ + tau theta, in place for parameters and buffers
    (Lillicrap et al. 2015 section 3; one fused ``_foreach_lerp_``)."""
    with torch.no_grad():
        t_params: list[torch.Tensor] = list(target.parameters())
        s_params: list[torch.Tensor] = list(source.parameters())
        torch._foreach_lerp_(t_params, s_params, tau)


def freeze(module: M) -> M:
    """Turn off gradients of every parameter (target networks)."""
    for p in module.parameters():
        p.requires_grad_(False)
    return module
