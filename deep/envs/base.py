"""The one environment interface every deep learner runs on.

All environments (tabular games, MPE, Multiwalker, multi-agent MuJoCo) are wrapped as a :class:`MultiAgentEnv`:
a parallel-step, fixed-agent-count interface with per-agent observations, a global state for centralised
critics and the dynamics model (Eq. 24), and a hook that moves the physical state, used by the environmental
noise of Appendix B.3 and by the environment adversary of Alg. 1 line 11.

Conventions
-----------
- Observations are float32 arrays of shape (obs_dims[i],); the global state a float32 array (state_dim,).
- Discrete environments take integer actions (a Python int or 0-d integer array per agent, in
  0..action_dims[i]−1); continuous ones float32 arrays of shape (action_dims[i],) within
  [action_low, action_high] (MPE: [0, 1]; MuJoCo: [−1, 1]). Out-of-range actions raise ValueError.
- Rewards come back as a float64 array of shape (n_agents,). An episode ends when ``terminated`` (the task
  ended) or ``truncated`` (``episode_length`` steps).
- ``reset(seed)`` with the same seed gives the same trajectory for the same actions (conformance-checked).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["StepResult", "MultiAgentEnv", "EnvSpec", "PerturbableEnv", "NOMINAL_NEXT_STATE", "NOMINAL_NEXT_OBS",
           "INTENDED_ACTIONS"]

NOMINAL_NEXT_STATE = "nominal_next_state"
"""``StepResult.info`` key: the global state reached by ``step`` before anything moved it afterwards (the environment
adversary's push of Alg. 1 line 11 comes after ``step``): s' under the nominal environment, which the nominal critic
of the ``sequential`` structure learns from. Recorded by every simulator wrapper and by ``NoisyEnv`` (after its
injected noise, which is part of the environment the agents train in)."""
NOMINAL_NEXT_OBS = "nominal_next_obs"
"""``StepResult.info`` key: the per-agent observations of that state (list of arrays)."""
INTENDED_ACTIONS = "intended_actions"
"""``StepResult.info`` key: the actions the agents chose, when the environment executed others (``NoisyEnv``)."""


@dataclass(frozen=True)
class EnvSpec:
    """Static description of an environment (what the learners size their networks from).

    Attributes
    ----------
    name : registry name, e.g. ``"simple_spread"`` or ``"tabular:matching_pennies"``.
    n_agents : number of learning agents N.
    obs_dims : per-agent observation sizes.
    state_dim : size of the global state (the critics' and the dynamics model's input).
    action_dims : per-agent number of discrete actions, or continuous action dimension.
    discrete : whether actions are discrete indices.
    action_low, action_high : bounds of continuous actions (ignored when discrete).
    episode_length : steps before truncation.
    noise_dim : size of the physical state the noise / environment adversary acts on (0 if none).
    """

    name: str
    n_agents: int
    obs_dims: tuple[int, ...]
    state_dim: int
    action_dims: tuple[int, ...]
    discrete: bool
    action_low: float
    action_high: float
    episode_length: int
    noise_dim: int


@dataclass(frozen=True)
class StepResult:
    """One parallel step: per-agent observations, rewards (n_agents,), and the end flags."""

    obs: list[np.ndarray]
    rewards: np.ndarray
    terminated: bool
    truncated: bool
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class MultiAgentEnv(Protocol):
    """The interface (see the module docstring for the conventions)."""

    spec: EnvSpec

    def reset(self, seed: int | None = None) -> list[np.ndarray]:
        """Start an episode; returns the per-agent observations."""
        ...

    def step(self, actions: list[Any]) -> StepResult:
        """Apply one joint action."""
        ...

    def state(self) -> np.ndarray:
        """The global state (state_dim,), float32."""
        ...

    def perturb_physical_state(self, delta: np.ndarray) -> None:
        """Add ``delta`` (noise_dim,) to the physical state (positions/velocities) after a transition.

        Used by the environmental noise of Appendix B.3 and by the environment adversary (Alg. 1 line 11).
        Environments with ``noise_dim == 0`` (tabular games perturb the kernel instead) raise ValueError.
        """
        ...

    def close(self) -> None:
        """Release simulator resources."""
        ...


@runtime_checkable
class PerturbableEnv(MultiAgentEnv, Protocol):
    """A :class:`MultiAgentEnv` with a physical state (``noise_dim > 0``) whose observations can be re-read.

    ``step`` returns the observations of the state it reached; after :meth:`perturb_physical_state` moves that
    state (Appendix B.3's environmental noise, Alg. 1 line 11's adversary), :meth:`observe` gives the observations
    of the perturbed state, which are the ones the agents act on next. Every simulator wrapper in ``deep.envs``
    (MPE, Multiwalker, MaMuJoCo) and :class:`deep.envs.noise.NoisyEnv` implement it; the tabular environment,
    which has no physical state, need not.
    """

    def observe(self) -> list[np.ndarray]:
        """The per-agent observations of the current (possibly perturbed) state, as ``reset``/``step`` give them."""
        ...


def step_decision(
    env: MultiAgentEnv,
    actions: list[Any],
    *,
    next_state_distribution: np.ndarray | None = None,
    physical_delta: np.ndarray | None = None,
) -> StepResult:
    """One step of ``env`` as a learner decided it (Alg. 1 lines 9–11): the joint action — on finite games under the
    environment adversary's ``next_state_distribution`` when there is one —, then the adversary's physical push
    ``physical_delta`` (``perturb_physical_state``), after which the observations are re-read (``observe()``, where
    the environment has it: :class:`PerturbableEnv`), so that the result holds the ones the agents act on next."""
    if next_state_distribution is not None:
        result = env.step(actions, next_state_distribution=next_state_distribution)  # type: ignore[call-arg]
    else:
        result = env.step(actions)
    if physical_delta is not None:
        env.perturb_physical_state(physical_delta)
        observe = getattr(env, "observe", None)
        if observe is not None:
            result = dataclasses.replace(result, obs=list(observe()))
    return result
