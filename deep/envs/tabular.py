r"""A finite game (:class:`are_ref.Game`) as a :class:`~deep.envs.base.MultiAgentEnv`, and its injected noise.

:class:`TabularEnv` plays a finite Markov game step by step: every agent observes the one-hot current state, picks
an integer action, and the next state is drawn from the kernel row :math:`P(\cdot \mid s, a)` (Eq. 1). Because the
state set is finite, the environment adversary of Alg. 1 (line 8, Eq. 19) perturbs that *row* rather than a
physical state: :meth:`TabularEnv.step` accepts ``next_state_distribution``, an override of
:math:`P(\cdot \mid s, a)` for this one step (validated to be a distribution), and :meth:`TabularEnv.transition_row`
gives the nominal row the adversary tilts. ``noise_dim`` is 0 and :meth:`perturb_physical_state` raises.

:class:`NoisyTabularEnv` injects the uncertainty of Appendix B.3 into a tabular game. The injected noise of the
continuous environments (``deep.envs.noise``) moves positions and velocities, which a finite game does not have,
so tabular games map a radius ρ to the same weight as the noise module's discrete actions,

.. math::

    w(\rho) = 1 - e^{-\rho} \qquad (\rho = 0.1, 0.5, 1.5 \;\mapsto\; w \approx 0.095, 0.39, 0.78),

(:func:`deep.envs.noise.replacement_probability`), which is 0 at ρ = 0, increasing, and below 1:

- interaction noise (ρ_int): each agent's executed action is replaced, with probability w(ρ_int), by another action
  drawn uniformly (:func:`deep.envs.noise.perturb_discrete_actions`, as on discrete MPE); the executed actions are
  reported in ``info["executed_actions"]``;
- environmental noise (ρ_env): the kernel row is mixed toward uniform, :math:`(1 - w)\,P(\cdot \mid s, a) + w\,u`.

The noisy row is what the learner sees as its nominal model (``transition_row`` and ``info["transition_row"]``):
the noise is part of the environment the agents live in, and nature's sets are centred on it.

Both classes are seeded and deterministic: ``reset(seed)`` with the same seed and the same actions gives the same
trajectory (noise included).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from are_ref.game import PROB_ATOL, Game
from deep.envs.base import EnvSpec, StepResult
from deep.envs.noise import perturb_discrete_actions, replacement_probability

__all__ = ["TabularEnv", "NoisyTabularEnv", "noise_weight"]


def noise_weight(rho: float | None) -> float:
    """The mixing weight w(ρ) = 1 − exp(−ρ) of a tabular noise source (0 when the source is off, ρ = None)."""
    if rho is None:
        return 0.0
    return replacement_probability(rho)


def _check_actions(actions: Sequence[Any], counts: tuple[int, ...]) -> tuple[int, ...]:
    if isinstance(actions, str | bytes) or not isinstance(actions, Sequence | np.ndarray):
        raise ValueError(f"actions: need a sequence of {len(counts)} integer actions, got {actions!r}")
    if len(actions) != len(counts):
        raise ValueError(f"actions: need one action per agent ({len(counts)}), got {len(actions)}")
    out = []
    for i, (a, n) in enumerate(zip(actions, counts, strict=True)):
        arr = np.asarray(a)
        if arr.ndim != 0 or arr.dtype.kind not in "iu":
            raise ValueError(f"actions[{i}]: must be an integer (a Python int or 0-d integer array), got {a!r}")
        v = int(arr)
        if not 0 <= v < n:
            raise ValueError(f"actions[{i}] = {v} is out of range: agent {i} has actions 0..{n - 1}")
        out.append(v)
    return tuple(out)


class TabularEnv:
    """A finite Markov game played step by step (see the module docstring).

    Parameters
    ----------
    game : the finite game (its rewards, kernel and initial distribution μ₀).
    episode_length : steps before ``truncated`` (Table 2: 50).

    Observations are the one-hot current state (float32, shape (S,)) for every agent; the global state is the
    same one-hot vector; rewards are ``game.rewards[:, s, a_1, ..., a_N]``. ``terminated`` is always False (the
    game is infinite-horizon and discounted; episodes only truncate).
    """

    def __init__(self, game: Game, episode_length: int = 50) -> None:
        if not isinstance(game, Game):
            raise ValueError(f"game: need an are_ref.Game, got {type(game).__name__}")
        if isinstance(episode_length, bool) or not isinstance(episode_length, int | np.integer) or episode_length < 1:
            raise ValueError(f"episode_length must be a positive integer, got {episode_length!r}")
        self.game = game
        s = game.n_states
        self.spec = EnvSpec(
            name=f"tabular:{game.name or 'game'}",
            n_agents=game.n_agents,
            obs_dims=(s,) * game.n_agents,
            state_dim=s,
            action_dims=game.action_counts,
            discrete=True,
            action_low=0.0,
            action_high=0.0,
            episode_length=int(episode_length),
            noise_dim=0,
        )
        self._rng = np.random.default_rng(0)
        self._state: int | None = None
        self._t = 0

    # ------------------------------------------------------------------------------------------------------------
    @property
    def current_state(self) -> int:
        """The index of the current state (ValueError before the first reset)."""
        if self._state is None:
            raise ValueError("TabularEnv: no current state; call reset() first")
        return self._state

    def _one_hot(self, s: int) -> np.ndarray:
        v = np.zeros(self.game.n_states, dtype=np.float32)
        v[s] = 1.0
        return v

    def _obs(self) -> list[np.ndarray]:
        v = self._one_hot(self.current_state)
        return [v.copy() for _ in range(self.game.n_agents)]

    def reset(self, seed: int | None = None) -> list[np.ndarray]:
        """Draw s₀ ∼ μ₀ (from a generator re-seeded by ``seed`` when given) and return the observations."""
        if seed is not None:
            self._rng = np.random.default_rng(int(seed))
        self._state = int(self._rng.choice(self.game.n_states, p=self.game.initial))
        self._t = 0
        return self._obs()

    def transition_row(self, actions: Sequence[Any]) -> np.ndarray:
        """The nominal row P(· | s, a) at the current state for the joint action ``actions`` (float64 copy)."""
        a = _check_actions(actions, self.game.action_counts)
        return np.array(self.game.transitions[(self.current_state, *a)], dtype=np.float64)

    def _check_row(self, row: Any) -> np.ndarray:
        p = np.asarray(row, dtype=np.float64)
        n = self.game.n_states
        if p.shape != (n,):
            raise ValueError(f"next_state_distribution: must have shape (S,) = ({n},), got {p.shape}")
        if not np.all(np.isfinite(p)) or np.any(p < 0):
            raise ValueError("next_state_distribution: entries must be finite and >= 0")
        total = float(p.sum())
        if abs(total - 1.0) > PROB_ATOL:
            raise ValueError(
                f"next_state_distribution: must sum to 1 within {PROB_ATOL:g}, sums to {total!r} "
                "(nothing is renormalised)"
            )
        return p

    def step(self, actions: Sequence[Any], next_state_distribution: np.ndarray | None = None) -> StepResult:
        """Apply one joint action; the next state is drawn from ``next_state_distribution`` when given
        (an override of P(· | s, a) for this step, e.g. the environment adversary's), else from the kernel.

        ``info`` holds ``executed_actions`` (the joint action applied), ``transition_row`` (the nominal row
        P(· | s, a) of that action, before any override) and ``state_index`` (the new state's index).
        """
        if self._state is None:
            raise ValueError("TabularEnv: step() before reset()")
        if self._t >= self.spec.episode_length:
            raise ValueError("TabularEnv: the episode is over (truncated); call reset()")
        a = _check_actions(actions, self.game.action_counts)
        nominal = np.array(self.game.transitions[(self._state, *a)], dtype=np.float64)
        row = nominal if next_state_distribution is None else self._check_row(next_state_distribution)
        index: tuple[Any, ...] = (slice(None), self._state, *a)
        rewards = np.array(self.game.rewards[index], dtype=np.float64)
        self._state = int(self._rng.choice(self.game.n_states, p=row))
        self._t += 1
        info = {"executed_actions": a, "transition_row": nominal, "state_index": self._state}
        return StepResult(
            obs=self._obs(),
            rewards=rewards,
            terminated=False,
            truncated=self._t >= self.spec.episode_length,
            info=info,
        )

    def state(self) -> np.ndarray:
        """The one-hot current state (S,), float32."""
        return self._one_hot(self.current_state)

    def perturb_physical_state(self, delta: np.ndarray) -> None:
        """Tabular games have no physical state (noise_dim = 0): the adversary perturbs the kernel row instead."""
        raise ValueError(
            "TabularEnv has no physical state (noise_dim = 0); perturb the transition with "
            "step(actions, next_state_distribution=...) instead"
        )

    def close(self) -> None:
        """Nothing to release."""


class NoisyTabularEnv:
    """Interaction and environmental noise on a :class:`TabularEnv` (see the module docstring for w(ρ)).

    Parameters
    ----------
    env : the tabular environment.
    rho_int, rho_env : radii of the two noise sources (None: that source off).
    seed : seed of the noise generator; ``reset(seed)`` re-seeds it from the episode seed, so a seeded episode
        is reproducible noise included.
    """

    def __init__(self, env: TabularEnv, rho_int: float | None = None, rho_env: float | None = None, seed: int = 0):
        if not isinstance(env, TabularEnv):
            raise ValueError(f"env: need a TabularEnv, got {type(env).__name__}")
        self.env = env
        self.spec = env.spec
        self.rho_int = rho_int
        self.rho_env = rho_env
        self.w_int = noise_weight(rho_int)
        self.w_env = noise_weight(rho_env)
        self._rng = np.random.default_rng([int(seed), 7])

    @property
    def game(self) -> Game:
        return self.env.game

    @property
    def current_state(self) -> int:
        return self.env.current_state

    def reset(self, seed: int | None = None) -> list[np.ndarray]:
        if seed is not None:
            self._rng = np.random.default_rng([int(seed), 7])
        return self.env.reset(seed)

    def _mix(self, row: np.ndarray) -> np.ndarray:
        if self.w_env == 0.0:
            return row
        mixed = (1.0 - self.w_env) * row + self.w_env / row.shape[0]
        return mixed / mixed.sum()

    def transition_row(self, actions: Sequence[Any]) -> np.ndarray:
        """The noisy row (1 − w) P(· | s, a) + w u: the nominal model as the agents experience it."""
        return self._mix(self.env.transition_row(actions))

    def step(self, actions: Sequence[Any], next_state_distribution: np.ndarray | None = None) -> StepResult:
        """Step with noisy executed actions and the noisy kernel.

        An override ``next_state_distribution`` (computed by the caller for the intended actions, e.g. by the
        environment adversary from :meth:`transition_row`) is used only when interaction noise left the joint
        action unchanged; otherwise the noisy row of the executed action applies.
        """
        intended = _check_actions(actions, self.spec.action_dims)
        executed = list(intended)
        if self.w_int > 0.0:
            executed = perturb_discrete_actions(executed, self.spec.action_dims, self.w_int, self._rng)
        row = self.transition_row(executed)
        if next_state_distribution is not None and tuple(executed) == intended:
            row = self.env._check_row(next_state_distribution)
        result = self.env.step(executed, next_state_distribution=row)
        info = dict(result.info)
        info["transition_row"] = self._mix(np.asarray(info["transition_row"]))
        info["intended_actions"] = intended
        return StepResult(result.obs, result.rewards, result.terminated, result.truncated, info)

    def state(self) -> np.ndarray:
        return self.env.state()

    def perturb_physical_state(self, delta: np.ndarray) -> None:
        self.env.perturb_physical_state(delta)

    def close(self) -> None:
        self.env.close()
