r"""The replay buffer 𝒟 of Alg. 1 (line 12): a fixed-capacity ring of transitions, sampled uniformly.

One stored transition is what Alg. 1 line 12 lists, :math:`(s^t, a, \delta_\omega, P_\xi, R^t, s^{t+1})`, laid out
for N agents with padded per-agent arrays:

============== ====================== ===========================================================================
field          shape (per transition)  meaning
============== ====================== ===========================================================================
obs            (N, obs_max)            o_i^t, zero-padded
state          (state_dim,)            s^t (the critics' and the dynamics model's input)
actions        (N, act_max)            executed a_i: one-hot (discrete) or the continuous action, zero-padded
behaviour      (N,)                    probability the behaviour policy gave the executed a_i (discrete; else 1):
                                       (π_i + δ_i)(a_i) of Eq. 17, the denominator of its ratio
delta          (delta_dim,)            the interaction perturbation applied at s^t (δ_ω, Alg. 1 line 12; 0 if none)
rewards        (N,)                    R_i^t
next_obs       (N, obs_max)            o_i^{t+1}
next_state     (state_dim,)            s^{t+1}
terminated     ()                      1.0 if the task ended at t+1 (no bootstrap), else 0.0
row            (row_dim,)              finite games: the nominal row P(· | s^t, a) (P_ξ's centre); else empty
============== ====================== ===========================================================================

The buffer owns no generator: :meth:`ReplayBuffer.sample` takes the learner's ``numpy.random.Generator`` so that
the learner's checkpoint holds every source of randomness. :meth:`state_dict` stores the filled part only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Batch", "ReplayBuffer"]

_FIELDS = ("obs", "state", "actions", "behaviour", "delta", "rewards", "next_obs", "next_state", "terminated", "row")


@dataclass(frozen=True)
class Batch:
    """A sampled mini-batch: the fields of the module docstring with a leading batch axis (float32 arrays)."""

    obs: np.ndarray
    state: np.ndarray
    actions: np.ndarray
    behaviour: np.ndarray
    delta: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    next_state: np.ndarray
    terminated: np.ndarray
    row: np.ndarray


class ReplayBuffer:
    """Fixed-capacity ring buffer of transitions (Table 2: memory length 1e5).

    Parameters
    ----------
    capacity : number of transitions kept (the oldest is overwritten).
    n_agents, obs_max, act_max, state_dim, delta_dim, row_dim : the per-transition shapes (module docstring).
    """

    def __init__(
        self,
        capacity: int,
        *,
        n_agents: int,
        obs_max: int,
        act_max: int,
        state_dim: int,
        delta_dim: int,
        row_dim: int,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        shapes = {
            "obs": (n_agents, obs_max),
            "state": (state_dim,),
            "actions": (n_agents, act_max),
            "behaviour": (n_agents,),
            "delta": (delta_dim,),
            "rewards": (n_agents,),
            "next_obs": (n_agents, obs_max),
            "next_state": (state_dim,),
            "terminated": (),
            "row": (row_dim,),
        }
        self._shapes = shapes
        self._data = {k: np.zeros((self.capacity, *s), dtype=np.float32) for k, s in shapes.items()}
        self.size = 0
        self.pos = 0

    def __len__(self) -> int:
        return self.size

    def add(self, **fields: Any) -> None:
        """Append one transition; every field of the module docstring must be given with its shape."""
        missing = set(_FIELDS) - set(fields)
        extra = set(fields) - set(_FIELDS)
        if missing or extra:
            raise ValueError(f"ReplayBuffer.add: missing fields {sorted(missing)}, unknown fields {sorted(extra)}")
        for key, value in fields.items():
            arr = np.asarray(value, dtype=np.float32)
            if arr.shape != self._shapes[key]:
                raise ValueError(f"ReplayBuffer.add: {key} must have shape {self._shapes[key]}, got {arr.shape}")
            self._data[key][self.pos] = arr
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """A uniform mini-batch (with replacement) of ``batch_size`` transitions."""
        if self.size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty")
        idx = rng.integers(0, self.size, size=batch_size)
        return Batch(**{k: self._data[k][idx] for k in _FIELDS})

    def all(self) -> Batch:
        """Every stored transition (in storage order)."""
        return Batch(**{k: self._data[k][: self.size].copy() for k in _FIELDS})

    def state_dict(self) -> dict[str, Any]:
        return {"size": self.size, "pos": self.pos, **{k: self._data[k][: self.size].copy() for k in _FIELDS}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"checkpointed buffer holds {size} transitions, more than the capacity {self.capacity}")
        for k in _FIELDS:
            arr = np.asarray(state[k], dtype=np.float32)
            if arr.shape[1:] != self._shapes[k]:
                raise ValueError(f"checkpointed buffer field {k} has shape {arr.shape[1:]}, expected {self._shapes[k]}")
            self._data[k][:size] = arr
        self.size, self.pos = size, int(state["pos"])
