"""Building blocks shared by the simulator wrappers: action validation and the episode bookkeeping.

:func:`validate_actions` enforces the action conventions of :mod:`deep.envs.base` (ValueError on anything else);
:class:`SimulatorEnv` holds what every wrapper does the same way (the step counter, truncation at
``spec.episode_length``, the first-reset seed, the delta check of ``perturb_physical_state``, and the cache of the
current observations and state), so that the MPE, Multiwalker and MaMuJoCo wrappers only say how to reset, step,
observe and perturb their simulator.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from deep.envs.base import NOMINAL_NEXT_OBS, NOMINAL_NEXT_STATE, EnvSpec, StepResult

__all__ = ["validate_actions", "validate_delta", "SimulatorEnv"]

_FLOAT32 = np.dtype(np.float32)


def _is_integer_action(action: Any) -> bool:
    if isinstance(action, bool | np.bool_):
        return False
    if isinstance(action, int | np.integer):
        return True
    return isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer)


def validate_actions(spec: EnvSpec, actions: Sequence[Any]) -> list[Any]:
    """Check one joint action against ``spec`` and return it in canonical form.

    Discrete: each action an ``int`` (or 0-d integer array) in 0..action_dims[i]−1, returned as ``int``.
    Continuous: each an array of shape (action_dims[i],), finite, within [action_low, action_high], returned as a
    float32 copy. Raises ValueError naming the agent and the problem otherwise (the conventions of
    :mod:`deep.envs.base`; nothing is clipped silently).
    """
    if not isinstance(actions, (list, tuple)) and (  # noqa: UP038 — the tuple form is the faster isinstance
        isinstance(actions, str | bytes) or not isinstance(actions, Sequence | np.ndarray)
    ):
        raise ValueError(f"{spec.name}: actions must be a list of {spec.n_agents} per-agent actions, got {actions!r}")
    if len(actions) != spec.n_agents:
        raise ValueError(f"{spec.name}: expected {spec.n_agents} actions (one per agent), got {len(actions)}")
    if spec.discrete:
        return [_discrete_action(spec, i, action) for i, action in enumerate(actions)]
    arrays: list[np.ndarray] = []
    dims = spec.action_dims
    for i, action in enumerate(actions):
        if type(action) is np.ndarray and action.dtype is _FLOAT32 and action.shape == (dims[i],):
            arrays.append(action)  # float32 → float64 is exact: the bounds test below reads the same numbers
            continue
        try:
            array = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{spec.name}: agent {i}'s action is not numeric: {action!r}") from error
        if array.shape != (dims[i],):
            raise ValueError(
                f"{spec.name}: agent {i}'s action must have shape ({spec.action_dims[i]},), got {array.shape}"
            )
        arrays.append(array)
    # One comparison chain per entry, in Python (actions have a handful of entries, where numpy's reductions
    # cost more than the loop): a NaN fails it like an out-of-range entry; the agent and message are found after.
    low, high = spec.action_low, spec.action_high
    if not all(low <= x <= high for array in arrays for x in array.tolist()):
        for i, array in enumerate(arrays):
            if not np.all(np.isfinite(array)):
                raise ValueError(f"{spec.name}: agent {i}'s action has a non-finite entry: {array}")
            if np.any(array < spec.action_low) or np.any(array > spec.action_high):
                raise ValueError(
                    f"{spec.name}: agent {i}'s action {array} is outside the bounds "
                    f"[{spec.action_low}, {spec.action_high}]"
                )
    return [array.copy() if array.dtype is _FLOAT32 else array.astype(np.float32) for array in arrays]


def _discrete_action(spec: EnvSpec, i: int, action: Any) -> int:
    """Agent ``i``'s discrete action as an ``int`` in 0..action_dims[i]−1 (ValueError otherwise)."""
    if not _is_integer_action(action):
        raise ValueError(
            f"{spec.name}: agent {i}'s discrete action must be an int in 0..{spec.action_dims[i] - 1}, "
            f"got {action!r}"
        )
    index = int(action)
    if not 0 <= index < spec.action_dims[i]:
        raise ValueError(f"{spec.name}: agent {i}'s action {index} is out of range 0..{spec.action_dims[i] - 1}")
    return index


def validate_delta(spec: EnvSpec, delta: Any) -> np.ndarray:
    """Check a physical-state perturbation: finite, shape (noise_dim,); returned as float64. ValueError otherwise."""
    if spec.noise_dim == 0:
        raise ValueError(f"{spec.name} has no physical state to perturb (noise_dim == 0)")
    array = np.asarray(delta, dtype=np.float64)
    if array.shape != (spec.noise_dim,):
        raise ValueError(f"{spec.name}: delta must have shape ({spec.noise_dim},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{spec.name}: delta has a non-finite entry")
    return array


class SimulatorEnv:
    """Common part of the simulator wrappers (a :class:`deep.envs.base.PerturbableEnv` once subclassed).

    Subclasses set ``spec`` and ``noise_scale`` and implement ``_reset(seed) -> obs``,
    ``_step(actions) -> (rewards, terminated, info)``, ``_observe()``, ``_state()``, ``_perturb(delta)`` and
    ``close()``. This class validates actions and deltas, counts steps, sets ``truncated`` at
    ``spec.episode_length`` and refuses to step before ``reset`` or after the episode ended (RuntimeError).

    ``observe()`` and ``state()`` are computed once per simulator state and cached until the next ``reset``,
    ``step`` or ``perturb_physical_state`` (:meth:`_invalidate`); each call returns fresh copies, so a caller may
    keep or change what it got. The training loop reads both several times per step (the step's observations,
    the nominal next state, the state after the noise, the next step's input), which on Multiwalker meant as
    many lidar ray casts per walker.

    The ``seed`` given at construction is used by the first ``reset()`` called without one, so that
    ``make_env(name, seed=s).reset()`` is reproducible; later ``reset()`` calls without a seed continue the
    simulator's own random stream.
    """

    spec: EnvSpec
    noise_scale: np.ndarray
    """Reference standard deviation σ_ref per physical-state coordinate (noise_dim,), see :mod:`deep.envs.noise`."""

    def __init__(self, seed: int | None) -> None:
        self._first_seed = seed
        self._t = 0
        self._started = False
        self._done = True
        self._obs_cache: list[np.ndarray] | None = None
        self._state_cache: np.ndarray | None = None

    def reset(self, seed: int | None = None) -> list[np.ndarray]:
        """Start an episode; ``seed`` (else the construction seed, the first time) seeds the simulator."""
        if seed is None and not self._started:
            seed = self._first_seed
        self._invalidate()
        obs = self._reset(seed)
        self._t = 0
        self._started = True
        self._done = False
        return obs

    def step(self, actions: list[Any]) -> StepResult:
        """Apply one validated joint action; ``truncated`` once ``spec.episode_length`` steps are done."""
        if self._done:
            raise RuntimeError(
                f"{self.spec.name}: step() called before reset() or after the episode ended; call reset() first"
            )
        checked = validate_actions(self.spec, actions)
        self._invalidate()  # before the step, so that _step may fill the cache with what the simulator returned
        rewards, terminated, info = self._step(checked)
        self._t += 1
        truncated = self._t >= self.spec.episode_length
        self._done = terminated or truncated
        obs = self.observe()
        return StepResult(
            obs=obs,
            rewards=np.asarray(rewards, dtype=np.float64).reshape(self.spec.n_agents).copy(),
            terminated=bool(terminated),
            truncated=bool(truncated),
            info={**info, NOMINAL_NEXT_STATE: self.state(), NOMINAL_NEXT_OBS: [o.copy() for o in obs]},
        )

    def perturb_physical_state(self, delta: np.ndarray) -> None:
        """Add ``delta`` (noise_dim,) to the physical state (see the subclass for the layout)."""
        checked = validate_delta(self.spec, delta)
        if not self._started:
            raise RuntimeError(f"{self.spec.name}: perturb_physical_state() called before reset()")
        self._perturb(checked)
        self._invalidate()

    def observe(self) -> list[np.ndarray]:
        """The per-agent observations of the current state (float32 copies; computed once per state)."""
        return [o.copy() for o in self._cached_obs()]

    def state(self) -> np.ndarray:
        """The global state (state_dim,), float32 (a copy; computed once per state)."""
        if self._state_cache is None:
            self._state_cache = self._state()
        return self._state_cache.copy()

    def _cached_obs(self) -> list[np.ndarray]:
        """The cached observations themselves (not copies: for :meth:`_state` of a subclass, read-only)."""
        if self._obs_cache is None:
            self._obs_cache = self._observe()
        return self._obs_cache

    def _invalidate(self) -> None:
        """Forget what was cached of the simulator's state (called before every reset and step, after every
        perturbation; a subclass's ``_reset``/``_step`` may then set ``_obs_cache`` to the observations its
        simulator returned for the new state)."""
        self._obs_cache = None
        self._state_cache = None

    # -- what a subclass provides ----------------------------------------------------------------------------

    def _reset(self, seed: int | None) -> list[np.ndarray]:
        raise NotImplementedError

    def _step(self, actions: list[Any]) -> tuple[np.ndarray, bool, dict[str, Any]]:
        raise NotImplementedError

    def _perturb(self, delta: np.ndarray) -> None:
        raise NotImplementedError

    def _observe(self) -> list[np.ndarray]:
        """The per-agent observations of the current state, computed from the simulator (float32 arrays)."""
        raise NotImplementedError

    def _state(self) -> np.ndarray:
        """The global state (state_dim,), float32, computed from the simulator."""
        raise NotImplementedError

    def close(self) -> None:
        """Release simulator resources."""
        raise NotImplementedError
