r"""Shared plumbing of the deep learners: seeding and RNG state, devices, atomic files, divergence checks,
exploration schedules, target-network updates and the run's provenance.

Nothing here is specific to one algorithm; each function is small and documented with what it guarantees.

- :func:`seed_everything` / :func:`rng_state` / :func:`set_rng_state`: the global Python, numpy and torch
  generators (saved in checkpoints so that a resumed run continues exactly).
- :func:`resolve_device`: "cpu" | "cuda" | "auto" to a :class:`torch.device`, with a clear error.
- :func:`atomic_torch_save`: ``torch.save`` through the project's one atomic writer
  (:func:`are_ref.io.write_atomic`, which text files use directly) — a crash leaves the previous file intact.
- :class:`DivergenceError` and :func:`check_finite_losses` / :func:`check_finite_parameters`: a NaN or inf stops
  the run with the network's name and the step.
- :func:`exploration_scale`: ε(t) = ε_end + (ε_start − ε_end) e^{−t/τ} with τ the "epsilon decay" of Table 2.
- :func:`soft_update`: θ' ← τ θ + (1 − τ) θ' (Table 2: τ = 0.001).
- :func:`versions`: python, torch, numpy and package versions and the git commit, for ``config.json``.
"""

from __future__ import annotations

import io
import math
import os
import platform
import random
import subprocess
from collections.abc import Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch

from are_ref.io import write_atomic

__all__ = [
    "DivergenceError",
    "atomic_torch_save",
    "check_finite_losses",
    "check_finite_parameters",
    "exploration_scale",
    "resolve_device",
    "rng_state",
    "seed_everything",
    "set_rng_state",
    "soft_update",
    "versions",
]


class DivergenceError(RuntimeError):
    """A loss or a parameter became NaN or infinite.

    Attributes
    ----------
    network : the network (or loss) that diverged, e.g. ``"critic"`` or ``"losses/critic_0"``.
    step : the environment step at which it was detected.
    """

    def __init__(self, network: str, step: int, detail: str) -> None:
        super().__init__(f"divergence in {network} at step {step}: {detail}")
        self.network = network
        self.step = step


def seed_everything(seed: int, *, deterministic: bool = True) -> None:
    """Seed Python's, numpy's and torch's global generators; ask torch for deterministic kernels.

    ``torch.use_deterministic_algorithms(True, warn_only=True)``: on CPU every kernel the learners use is
    deterministic; on CUDA the cuBLAS workspace is pinned (``CUBLAS_WORKSPACE_CONFIG``) and any kernel without a
    deterministic version warns instead of failing.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    random.seed(int(seed))
    np.random.seed(int(seed) % 2**32)  # noqa: NPY002 — the global generator is what third-party code may use
    torch.manual_seed(int(seed))
    if deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)


def rng_state() -> dict[str, Any]:
    """The global generators' states (python, numpy, torch CPU and CUDA if initialised)."""
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002 — saved so that a resume restores it
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["torch_cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002 — restores what rng_state saved
    torch.set_rng_state(torch.as_tensor(state["torch"]).cpu())  # a map_location may have moved it
    if "torch_cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([torch.as_tensor(s).cpu() for s in state["torch_cuda"]])


def resolve_device(device: str | torch.device) -> torch.device:
    """``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"auto"`` (cuda when available) as a device; ValueError otherwise."""
    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cpu":
        return torch.device("cpu")
    if isinstance(device, str) and device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} requested but CUDA is not available (torch {torch.__version__})")
        return torch.device(device)
    raise ValueError(f"unknown device {device!r}: expected 'cpu', 'cuda', 'cuda:N' or 'auto'")


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> None:
    """``torch.save(obj, path)`` that never leaves a half-written file: serialised in memory, then written by
    :func:`are_ref.io.write_atomic` (temporary file, fsync, ``os.replace``)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    write_atomic(path, buf.getvalue())


def check_finite_losses(losses: Mapping[str, float], step: int) -> None:
    """Raise :class:`DivergenceError` naming the first non-finite loss."""
    for key, value in losses.items():
        if not math.isfinite(value):
            raise DivergenceError(key, step, f"{key} = {value!r}")


def check_finite_parameters(networks: Mapping[str, torch.nn.Module], step: int) -> None:
    """Raise :class:`DivergenceError` naming the first network with a NaN or inf parameter.

    Fast path: one sum per parameter tensor (a NaN or inf entry makes the sum non-finite); only when a sum is not
    finite are the entries themselves inspected, so that a finite tensor whose sum overflows is not reported.
    """
    for name, net in networks.items():
        params = list(net.named_parameters())
        if not params:
            continue
        sums = torch.stack([p.detach().sum() for _, p in params])
        if bool(torch.isfinite(sums).all()):
            continue
        for pname, p in params:
            if not bool(torch.isfinite(p).all()):
                raise DivergenceError(name, step, f"parameter {pname} has non-finite entries")


def exploration_scale(step: int, start: float, end: float, decay: float) -> float:
    r"""ε(t) = end + (start − end) · exp(−t / decay): Table 2's "epsilon decay" read as the e-folding time in steps."""
    if decay <= 0:
        raise ValueError(f"epsilon decay must be > 0 steps, got {decay!r}")
    return float(end + (start - end) * math.exp(-step / decay))


@torch.no_grad()
def soft_update(target: torch.nn.Module, online: torch.nn.Module, tau: float) -> None:
    r"""Polyak averaging θ' ← τ θ + (1 − τ) θ' over matching parameters (Table 2: τ = 0.001)."""
    targets: list[torch.Tensor] = list(target.parameters())
    onlines: list[torch.Tensor] = list(online.parameters())
    if len(targets) != len(onlines):
        raise ValueError(f"soft_update: {len(targets)} target parameters but {len(onlines)} online ones")
    torch._foreach_lerp_(targets, onlines, tau)


def _package_versions(names: Iterable[str]) -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def versions() -> dict[str, Any]:
    """Provenance of a run: interpreter, platform, key package versions and the git commit (None outside git)."""
    commit: str | None
    try:
        root = Path(__file__).resolve().parent.parent
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip() or None
        dirty = subprocess.run(
            ["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit, dirty = None, ""
    import are_ref

    return {
        "are_ref": are_ref.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "packages": _package_versions(
            ["are-ref", "pettingzoo", "mpe2", "mujoco", "gymnasium", "gymnasium-robotics", "tensorboard", "tqdm"]
        ),
        "git_commit": commit,
        "git_dirty": bool(dirty),
    }
