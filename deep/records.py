"""The records a learner passes around: the :class:`Decision` of one step, a :class:`TensorBatch` on the learner's
device, and the agents' :class:`NominalPlay` at a batch of observations (layout: :mod:`deep.learner`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

__all__ = ["Decision", "NominalPlay", "RolloutPerturbation", "TensorBatch"]


@dataclass(frozen=True)
class Decision:
    """What :meth:`MultiAgentLearner.act` decided for one step.

    Attributes
    ----------
    actions : per-agent actions for ``env.step`` (ints, or float32 arrays of shape (d_i,)).
    encoded : (N, act_max) float32 — one-hot or continuous actions, zero-padded.
    behaviour_dist : (N, act_max) float64 — discrete: the distribution each executed action was drawn from
        (π_i + δ_i mixed with ε-uniform); continuous: ones (unused).
    delta : (delta_dim,) float32 — the active nature's interaction perturbation (Alg. 1 line 12), else zeros.
    next_state_distribution : finite games: the environment adversary's P̄(· | s, a) (float64), else None.
    physical_delta : the environment adversary's physical-state shift (noise_dim,), else None.
    push : the Gaussian sample u (noise_dim,) whose ball map is ``physical_delta`` (Eq. 19's score function reads
        it), else None.
    push_mean : the mean of that Gaussian (the physical head's output) at this step, else None.
    push_agent : the agent k whose nature pushed (−1: none).
    """

    actions: list[Any]
    encoded: np.ndarray
    behaviour_dist: np.ndarray
    delta: np.ndarray
    next_state_distribution: np.ndarray | None = None
    physical_delta: np.ndarray | None = None
    push: np.ndarray | None = None
    push_mean: np.ndarray | None = None
    push_agent: int = -1


@dataclass
class TensorBatch:
    """A mini-batch on the learner's device, agent-major where per-agent (see the module docstring)."""

    obs: torch.Tensor  # (N, B, obs_max)
    state: torch.Tensor  # (B, S)
    actions: torch.Tensor  # (N, B, act_max)
    flat: torch.Tensor  # (B, F)
    behaviour: torch.Tensor  # (N, B)
    delta: torch.Tensor  # (B, delta_dim)
    rewards: torch.Tensor  # (N, B)
    next_obs: torch.Tensor  # (N, B, obs_max)
    next_state: torch.Tensor  # (B, S)
    not_done: torch.Tensor  # (B,)
    row: torch.Tensor  # (B, S) on finite games, else (B, 0)
    intended: torch.Tensor | None = None  # (N, B) long: discrete intended own actions (None: the executed ones)
    nominal_next: torch.Tensor | None = None  # (B, S): s' before the adversary's push (None: next_state)
    nominal_next_obs: torch.Tensor | None = None  # (N, B, obs_max): its observations (None: next_obs)
    push: torch.Tensor | None = None  # (B, noise_dim): the physical head's Gaussian sample u
    push_mean: torch.Tensor | None = None  # (B, noise_dim): its mean at rollout time
    push_agent: torch.Tensor | None = None  # (B,) long: the pushing nature k, −1 for none
    extras: dict[str, torch.Tensor] = field(default_factory=dict)


@dataclass
class NominalPlay:
    """The agents' nominal play at a batch of observations (from an actor network)."""

    logp: torch.Tensor | None  # discrete: (N, M, A_max) log π_i
    actions: torch.Tensor  # (N, M, act_max): probabilities (discrete) or actions (continuous)
    flat: torch.Tensor  # (M, F): the flat joint "action" (probabilities, or actions)
    log_nominal: torch.Tensor | None  # discrete: (N, M, O_max) log ν_i(b)


@dataclass(frozen=True)
class RolloutPerturbation:
    """The active nature's environment perturbation of one rollout step (Alg. 1 lines 8, 11).

    Attributes
    ----------
    row : finite games: P̄(· | s, a) (S,) float64, else None.
    physical_delta : the push δ (noise_dim,) float64 applied to the physical state, else None.
    push : the Gaussian sample u (noise_dim,) whose ball map is δ, else None.
    push_mean : the physical head's output, the mean of u (noise_dim,), else None.
    """

    row: np.ndarray | None = None
    physical_delta: np.ndarray | None = None
    push: np.ndarray | None = None
    push_mean: np.ndarray | None = None
