r"""K copies of one environment stepped together: the vectorised rollouts of ``deep.train`` (``num_envs``).

:class:`VectorEnv` holds K :class:`~deep.envs.base.MultiAgentEnv` copies of the same spec and steps them
synchronously (one Python loop over the copies; no subprocesses), so that the learner evaluates every network once
per step on the K observations (:meth:`deep.learner.MultiAgentLearner.act_batch`) instead of K times on one.

Episodes and seeds (the rule). A :meth:`VectorEnv.reset` starts a *segment* of episodes ``first .. stop − 1``
(Alg. 1's episode indices e): copy c runs episodes ``first + c, first + c + K, first + c + 2K, …`` below ``stop``,
and episode e is reset with the seed ``episode_seed(seed, e) = (seed · 1 000 003 + e) mod (2³¹ − 1)`` — the seed
``deep.train`` has always given episode e, so that K = 1 is today's run and copy c of K reproduces, step for step,
the single environment reset with its episodes' seeds (tested). A copy whose episode ends (``terminated`` or
``truncated``) is reset at once to its next episode (auto-reset), or goes idle when it has none left; idle copies
are not stepped. In this project every episode is truncated at ``spec.episode_length`` (Table 2's 50), so the
copies stay in step and a segment of K·m episodes is m rounds of K; Multiwalker and Walker2d may also
*terminate* early (a walker falls), and then a copy simply starts its next episode earlier than the others. A
segment ends when every copy is idle (:attr:`VectorEnv.done`): ``deep.train`` ends one at each checkpoint, so that
a checkpoint never falls inside an episode (the simulators' states are not checkpointed).

Observations are stacked, zero-padded to the largest agent's size: (K, N, obs_max) float32 (the per-agent sizes
are ``spec.obs_dims``); states (K, state_dim) float32; rewards (K, N) float64. Each copy's own
:class:`~deep.envs.base.StepResult` (the episode's last observations before an auto-reset, its ``info``) is kept in
:attr:`VectorStep.results` for the replay buffer.

Why not Gymnasium's ``SyncVectorEnv`` or a PettingZoo/SuperSuit vector wrapper: ``SyncVectorEnv`` steps
single-agent ``gymnasium.Env`` objects with one observation and one reward per copy, and PettingZoo has no
maintained vector wrapper for parallel multi-agent dicts (SuperSuit's ``pettingzoo_env_to_vec_env`` treats the
*agents* as the vector's elements). Neither carries what a step here needs besides the actions: the environment
adversary's kernel row on finite games, its physical push followed by ``observe()`` (Alg. 1 line 11), the global
``state()`` for the centralised critics, and episode seeds that keep K = 1 identical to the unvectorised loop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from deep.envs.base import EnvSpec, MultiAgentEnv, StepResult, step_decision

__all__ = ["VectorEnv", "VectorStep", "episode_seed", "make_vector_env"]

_SEED_MOD = 2**31 - 1


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of training episode ``episode`` of a run seeded ``seed``: (seed · 1 000 003 + e) mod (2³¹ − 1)."""
    return (int(seed) * 1_000_003 + int(episode)) % _SEED_MOD


@dataclass(frozen=True)
class VectorStep:
    """One synchronous step of the K copies.

    Attributes
    ----------
    results : per copy, its :class:`StepResult` (observations of the state it reached — after the physical push
        when one was given — rewards, flags, info), or None when the copy was idle.
    next_states : (K, state_dim) float32 — the state each stepped copy reached (after the push); zeros when idle.
    obs : (K, N, obs_max) float32 — what each copy acts on next: the reached state's observations, or the first
        observations of its next episode after an auto-reset; zeros when idle.
    states : (K, state_dim) float32 — likewise for the global state.
    rewards : (K, N) float64 — the step's rewards (zeros for idle copies).
    ended : (K,) bool — the copy's episode ended at this step.
    ended_episode : (K,) int64 — the index of the episode that ended, −1 where none did.
    """

    results: tuple[StepResult | None, ...]
    next_states: np.ndarray
    obs: np.ndarray
    states: np.ndarray
    rewards: np.ndarray
    ended: np.ndarray
    ended_episode: np.ndarray


class VectorEnv:
    """K environments of one spec stepped together (module docstring: the episode and seed rule)."""

    def __init__(self, envs: Sequence[MultiAgentEnv], *, seed: int = 0) -> None:
        envs = list(envs)
        if not envs:
            raise ValueError("VectorEnv needs at least one environment")
        spec = envs[0].spec
        for i, env in enumerate(envs):
            if not isinstance(env, MultiAgentEnv):
                raise ValueError(f"environment {i} is not a MultiAgentEnv: {type(env).__name__}")
            if env.spec != spec:
                raise ValueError(f"environment {i} has another spec than environment 0: {env.spec} != {spec}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise ValueError(f"seed must be an integer, got {seed!r}")
        self.envs = envs
        self.spec: EnvSpec = spec
        self.seed = int(seed)
        self.num_envs = len(envs)
        self.obs_dims = tuple(int(d) for d in spec.obs_dims)
        self.obs_max = max(self.obs_dims)
        k = self.num_envs
        self.episode = np.full(k, -1, dtype=np.int64)
        """(K,) int64: the episode each copy is in, −1 when idle."""
        self.t = np.zeros(k, dtype=np.int64)
        """(K,) int64: steps taken in each copy's current episode."""
        self._stop = 0
        self._obs = np.zeros((k, spec.n_agents, self.obs_max), dtype=np.float32)
        self._states = np.zeros((k, spec.state_dim), dtype=np.float32)

    # ------------------------------------------------------------------------------------------------------------

    @property
    def active(self) -> np.ndarray:
        """(K,) bool: the copies in an episode."""
        return self.episode >= 0

    @property
    def done(self) -> bool:
        """Whether every copy is idle (the segment is over)."""
        return not bool(self.active.any())

    @property
    def obs(self) -> np.ndarray:
        """(K, N, obs_max) float32: the observations each copy acts on next (a copy)."""
        return self._obs.copy()

    @property
    def states(self) -> np.ndarray:
        """(K, state_dim) float32: the global states each copy acts on next (a copy)."""
        return self._states.copy()

    def pad(self, obs: Sequence[Any]) -> np.ndarray:
        """Per-agent observations (N arrays of sizes ``obs_dims``) as one zero-padded (N, obs_max) float32 array."""
        if len(obs) != self.spec.n_agents:
            raise ValueError(f"need one observation per agent ({self.spec.n_agents}), got {len(obs)}")
        arr = np.zeros((self.spec.n_agents, self.obs_max), dtype=np.float32)
        for i, o in enumerate(obs):
            v = np.asarray(o, dtype=np.float32).reshape(-1)
            if v.shape[0] != self.obs_dims[i]:
                raise ValueError(f"observation {i} has size {v.shape[0]}, expected {self.obs_dims[i]}")
            arr[i, : v.shape[0]] = v
        return arr

    def transition_rows(self) -> list[Callable[[list[Any]], np.ndarray] | None]:
        """Per copy, its ``transition_row`` (finite games: the nominal kernel row of a joint action), else None."""
        return [getattr(env, "transition_row", None) for env in self.envs]

    def _start(self, c: int, episode: int) -> None:
        env = self.envs[c]
        obs = env.reset(seed=episode_seed(self.seed, episode))
        self.episode[c] = episode
        self.t[c] = 0
        self._obs[c] = self.pad(obs)
        self._states[c] = np.asarray(env.state(), dtype=np.float32).reshape(-1)

    def _idle(self, c: int) -> None:
        self.episode[c] = -1
        self.t[c] = 0
        self._obs[c] = 0.0
        self._states[c] = 0.0

    def reset(self, first: int, stop: int) -> np.ndarray:
        """Start the segment of episodes ``first .. stop − 1``: copy c begins episode ``first + c`` (idle when that
        is ``stop`` or beyond). Returns the observations (K, N, obs_max)."""
        for name, v in (("first", first), ("stop", stop)):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
        if stop <= first:
            raise ValueError(f"reset: stop ({stop}) must be greater than first ({first})")
        self._stop = int(stop)
        for c in range(self.num_envs):
            if first + c < stop:
                self._start(c, int(first) + c)
            else:
                self._idle(c)
        return self.obs

    def step(
        self,
        actions: Sequence[list[Any] | None],
        *,
        next_state_distributions: Sequence[np.ndarray | None] | None = None,
        physical_deltas: Sequence[np.ndarray | None] | None = None,
    ) -> VectorStep:
        """Step every active copy c with ``actions[c]`` (idle copies: None, ignored).

        ``next_state_distributions[c]``: finite games, the environment adversary's next-state distribution for copy
        c (passed to its ``step``). ``physical_deltas[c]``: a physical push applied after the step
        (``perturb_physical_state``), after which the copy's observations are re-read (``observe()``). Copies
        whose episode ended are reset to their next episode or go idle (module docstring)."""
        k = self.num_envs
        if len(actions) != k:
            raise ValueError(f"need one joint action per copy ({k}), got {len(actions)}")
        for name, seq in (("next_state_distributions", next_state_distributions), ("physical_deltas", physical_deltas)):
            if seq is not None and len(seq) != k:
                raise ValueError(f"{name}: need one entry per copy ({k}), got {len(seq)}")
        if self.done:
            raise RuntimeError("VectorEnv.step: every copy is idle; call reset() first")
        results: list[StepResult | None] = [None] * k
        next_states = np.zeros((k, self.spec.state_dim), dtype=np.float32)
        rewards = np.zeros((k, self.spec.n_agents), dtype=np.float64)
        ended = np.zeros(k, dtype=bool)
        ended_episode = np.full(k, -1, dtype=np.int64)
        for c in range(k):
            if self.episode[c] < 0:
                continue
            env, a = self.envs[c], actions[c]
            if a is None:
                raise ValueError(f"copy {c} is in an episode and needs a joint action, got None")
            nsd = None if next_state_distributions is None else next_state_distributions[c]
            delta = None if physical_deltas is None else physical_deltas[c]
            result = step_decision(env, a, next_state_distribution=nsd, physical_delta=delta)
            nxt = np.asarray(env.state(), dtype=np.float32).reshape(-1)
            results[c] = result
            next_states[c] = nxt
            rewards[c] = np.asarray(result.rewards, dtype=np.float64)
            self.t[c] += 1
            if result.terminated or result.truncated:
                ended[c], ended_episode[c] = True, self.episode[c]
                following = int(self.episode[c]) + k
                if following < self._stop:
                    self._start(c, following)
                else:
                    self._idle(c)
            else:
                self._obs[c] = self.pad(result.obs)
                self._states[c] = nxt
        return VectorStep(tuple(results), next_states, self.obs, self.states, rewards, ended, ended_episode)

    def close(self) -> None:
        """Close every copy (each is closed even when another's close raises; the first error is re-raised)."""
        error: BaseException | None = None
        for env in self.envs:
            try:
                env.close()
            except Exception as err:  # noqa: BLE001 - close the others first
                error = error or err
        if error is not None:
            raise error


def make_vector_env(factory: Callable[[int], MultiAgentEnv], num_envs: int, *, seed: int) -> VectorEnv:
    """A :class:`VectorEnv` of ``num_envs`` copies ``factory(c)`` (c = 0..K−1: the copy's index, e.g. for its noise
    generator's seed). Copies already built are closed when a later one fails."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
    envs: list[MultiAgentEnv] = []
    try:
        for c in range(int(num_envs)):
            envs.append(factory(c))
        return VectorEnv(envs, seed=seed)
    except BaseException:
        for env in envs:
            env.close()
        raise
