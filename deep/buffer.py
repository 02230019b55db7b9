r"""The replay buffer 𝒟 of Alg. 1 (line 12): a fixed-capacity ring of transitions, sampled uniformly.

One stored transition is what Alg. 1 line 12 lists, :math:`(s^t, a, \delta_\omega, P_\xi, R^t, s^{t+1})`, laid out
for N agents with padded per-agent arrays:

============== ====================== ===========================================================================
field          shape (per transition)  meaning
============== ====================== ===========================================================================
obs            (N, obs_max)            o_i^t, zero-padded
state          (state_dim,)            s^t (the critics' and the dynamics model's input)
actions        (N, act_max)            executed a_i: one-hot (discrete) or the continuous action, zero-padded
behaviour      (N,)                    probability the behaviour policy gave the intended a_i (discrete; else 1):
                                       (π_i + δ_i)(a_i) of Eq. 17, the denominator of its ratio
delta          (delta_dim,)            the interaction perturbation applied at s^t (δ_ω, Alg. 1 line 12; 0 if none)
rewards        (N,)                    R_i^t
next_obs       (N, obs_max)            o_i^{t+1}
next_state     (state_dim,)            s^{t+1}
terminated     ()                      1.0 if the task ended at t+1 (no bootstrap), else 0.0
row            (row_dim,)              finite games: the nominal row P(· | s^t, a) (P_ξ's centre); else empty
intended       (N,)                    discrete: the intended own action index of each agent (the one its
                                       behaviour policy drew; ``NoisyEnv`` may have executed another), else 0
nominal_next   (state_dim,)            s^{t+1} before the environment adversary's push (the nominal environment's
                                       next state, for Q_nom of the ``sequential`` structure); = next_state if none
nominal_next_obs (N, obs_max)          the observations of that state; = next_obs if none
push           (push_dim,)             the Gaussian sample u of the active nature's physical head (its push is the
                                       ball map of u; Eq. 19's score-function gradient reads u); 0 if none
push_mean      (push_dim,)             the mean of that Gaussian at rollout time (importance ratio); 0 if none
push_agent     ()                      which agent's nature pushed (k of Alg. 1 line 11), −1 if none
============== ====================== ===========================================================================

The last six fields are optional in :meth:`ReplayBuffer.add` (defaults: the executed one-hot's index,
``next_state``, no push); a buffer built with ``push_dim=0`` keeps no pushes (the fields given are dropped).

The buffer owns no generator: :meth:`ReplayBuffer.sample` takes the learner's ``numpy.random.Generator`` so that
the learner's checkpoint holds every source of randomness. :meth:`state_dict` stores the filled part only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Batch", "ReplayBuffer"]

_REQUIRED = ("obs", "state", "actions", "behaviour", "delta", "rewards", "next_obs", "next_state", "terminated",
             "row")
_OPTIONAL = ("intended", "nominal_next", "nominal_next_obs", "push", "push_mean", "push_agent")
_FIELDS = _REQUIRED + _OPTIONAL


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
    intended: np.ndarray
    nominal_next: np.ndarray
    nominal_next_obs: np.ndarray
    push: np.ndarray
    push_mean: np.ndarray
    push_agent: np.ndarray


class ReplayBuffer:
    """Fixed-capacity ring buffer of transitions (Table 2: memory length 1e5).

    Parameters
    ----------
    capacity : number of transitions kept (the oldest is overwritten).
    n_agents, obs_max, act_max, state_dim, delta_dim, row_dim, push_dim : the per-transition shapes (module
        docstring).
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
        push_dim: int = 0,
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
            "intended": (n_agents,),
            "nominal_next": (state_dim,),
            "nominal_next_obs": (n_agents, obs_max),
            "push": (push_dim,),
            "push_mean": (push_dim,),
            "push_agent": (),
        }
        self.push_dim = int(push_dim)
        self._shapes = shapes
        self._data = {k: np.zeros((self.capacity, *s), dtype=np.float32) for k, s in shapes.items()}
        self.size = 0
        self.pos = 0

    def __len__(self) -> int:
        return self.size

    def add(self, **fields: Any) -> None:
        """Append one transition; every required field of the module docstring must be given with its shape (the
        optional ones default as the module docstring says)."""
        missing = set(_REQUIRED) - set(fields)
        extra = set(fields) - set(_FIELDS)
        if missing or extra:
            raise ValueError(f"ReplayBuffer.add: missing fields {sorted(missing)}, unknown fields {sorted(extra)}")
        fields = dict(fields)
        if "intended" not in fields:
            acts = np.asarray(fields["actions"], dtype=np.float32)
            fields["intended"] = acts.argmax(axis=-1) if acts.ndim == 2 and acts.shape[-1] else np.zeros(acts.shape[0])
        fields.setdefault("nominal_next", fields["next_state"])
        fields.setdefault("nominal_next_obs", fields["next_obs"])
        if self.push_dim == 0:
            for key in ("push", "push_mean"):
                fields[key] = np.zeros(0)
        fields.setdefault("push", np.zeros(self.push_dim))
        fields.setdefault("push_mean", np.zeros(self.push_dim))
        fields.setdefault("push_agent", -1.0)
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
            if k not in state and k in _OPTIONAL:  # a checkpoint written before the field existed
                default = {"nominal_next": state.get("next_state"), "nominal_next_obs": state.get("next_obs"),
                           "push_agent": -np.ones(size)}.get(k)
                if k == "intended":
                    default = np.asarray(state["actions"]).argmax(axis=-1) if self._shapes["actions"][-1] else None
                self._data[k][:size] = 0.0 if default is None else np.asarray(default, dtype=np.float32)
                continue
            arr = np.asarray(state[k], dtype=np.float32)
            if arr.shape[1:] != self._shapes[k]:
                raise ValueError(f"checkpointed buffer field {k} has shape {arr.shape[1:]}, expected {self._shapes[k]}")
            self._data[k][:size] = arr
        self.size, self.pos = size, int(state["pos"])
