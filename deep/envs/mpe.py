"""The four MPE scenarios of the paper (§4.1, Appendix B.1.1–B.1.4) on the mpe2 package.

=====================  ========================  ========================================================
registry name          mpe2 module               agents (the paper's counts, Appendix B.1)
=====================  ========================  ========================================================
``simple_spread``      ``simple_spread_v4``      cooperative navigation: 3 agents, 3 landmarks (N=3)
``simple_tag``         ``simple_tag_v4``         predator-prey: 1 slower adversary, 3 faster good agents,
                                                 2 obstacles (num_adversaries=1, num_good=3: mpe2's
                                                 defaults are the reverse, 3 adversaries and 1 good agent)
``simple_push``        ``simple_push_v3``        keep-away: 1 adversary, 1 agent (B.1.3 says 1 landmark;
                                                 mpe2 has 2, one drawn as the agent's goal, and no
                                                 parameter for it: kept as mpe2 has it)
``simple_adversary``   ``simple_adversary_v3``   physical deception: 1 adversary, 2 good agents, 2
                                                 landmarks (N=2)
=====================  ========================  ========================================================

Agents are in mpe2's order (adversaries first): ``[adversary_0, agent_0, ...]``.

Actions: continuous by default (``continuous_actions=True``): a vector in [0, 1]^5 per agent,
``[no_action, left, right, down, up]``, the force along x being ``a[2] − a[1]`` and along y ``a[4] − a[3]`` (times
the agent's acceleration). With ``discrete=True`` one of the 5 moves. All scenarios here have silent agents, so
there is no communication action.

Observations: mpe2's per-agent observations (float32). Global state: mpe2's ``state()``, the concatenation of all
agents' observations in agent order (the input of MADDPG's centralised critic; state_dim = Σ_i obs_dims[i]).

Physical state (what ``perturb_physical_state`` moves, Appendix B.3 "agent positions and velocities after each
transition"): for every agent in order, ``[p_pos_x, p_pos_y, p_vel_x, p_vel_y]``, so noise_dim = 4·N. Landmarks
and obstacles are not moved. A velocity pushed above an agent's ``max_speed`` is clamped at the next integration
step, as mpe2 does for its own dynamics.

Episode length: 50 (the paper's Table 2); no scenario here terminates early (mpe2's ``terminate_on_success`` is
left off), so episodes end by truncation.

Reference: mpe2, the maintained MPE of the Farama Foundation (https://mpe2.farama.org), from Lowe et al. 2017,
"Multi-Agent Actor-Critic for Mixed Cooperative-Competitive Environments".
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from deep.envs._common import SimulatorEnv
from deep.envs.base import EnvSpec

__all__ = ["MPE_SCENARIOS", "MPEScenario", "MPEEnv", "POS_NOISE_REF", "VEL_NOISE_REF"]

POS_NOISE_REF = 0.02
"""σ_ref of a position coordinate (world units; the arena is about [−1, 1]², an agent moves ≲ 0.2 per step).

This project's choice, like every σ_ref and the ρ → noise-scale map of :mod:`deep.envs.noise`: the paper says ρ
does "not directly set a fixed additive-noise scale" (§4.1) and gives none."""
VEL_NOISE_REF = 0.05
"""σ_ref of a velocity coordinate (world units per second; one step of full thrust changes it by up to 0.5);
this project's choice (see :data:`POS_NOISE_REF`)."""


@dataclass(frozen=True)
class MPEScenario:
    """How a registry name maps onto an mpe2 module and its arguments (Appendix B.1)."""

    module: str
    kwargs: tuple[tuple[str, Any], ...]
    description: str


MPE_SCENARIOS: dict[str, MPEScenario] = {
    "simple_spread": MPEScenario("simple_spread_v4", (("N", 3),), "cooperative navigation (B.1.1)"),
    "simple_tag": MPEScenario(
        "simple_tag_v4", (("num_good", 3), ("num_adversaries", 1), ("num_obstacles", 2)), "predator-prey (B.1.2)"
    ),
    "simple_push": MPEScenario("simple_push_v3", (), "keep-away (B.1.3)"),
    "simple_adversary": MPEScenario("simple_adversary_v3", (("N", 2),), "physical deception (B.1.4)"),
}


class MPEEnv(SimulatorEnv):
    """An MPE scenario as a :class:`deep.envs.base.PerturbableEnv` (see the module docstring for the spaces)."""

    def __init__(self, name: str, *, discrete: bool = False, episode_length: int = 50, seed: int | None = 0) -> None:
        if name not in MPE_SCENARIOS:
            raise ValueError(f"unknown MPE scenario {name!r}; valid: {sorted(MPE_SCENARIOS)}")
        if episode_length < 1:
            raise ValueError(f"episode_length must be ≥ 1, got {episode_length}")
        super().__init__(seed)
        scenario = MPE_SCENARIOS[name]
        module = importlib.import_module(f"mpe2.{scenario.module}")
        self._env = module.parallel_env(
            continuous_actions=not discrete, max_cycles=episode_length, **dict(scenario.kwargs)
        )
        self._raw = self._env.unwrapped
        self._names: list[str] = list(self._env.possible_agents)
        self._agents = list(self._raw.world.agents)
        obs_dims = tuple(int(self._env.observation_space(a).shape[0]) for a in self._names)
        spaces = [self._env.action_space(a) for a in self._names]
        action_dims = tuple(int(s.n) if discrete else int(s.shape[0]) for s in spaces)
        self.spec = EnvSpec(
            name=name,
            n_agents=len(self._names),
            obs_dims=obs_dims,
            state_dim=sum(obs_dims),
            action_dims=action_dims,
            discrete=discrete,
            action_low=0.0,
            action_high=1.0,
            episode_length=episode_length,
            noise_dim=4 * len(self._names),
        )
        self.noise_scale = np.tile([POS_NOISE_REF, POS_NOISE_REF, VEL_NOISE_REF, VEL_NOISE_REF], len(self._names))

    @property
    def agent_names(self) -> list[str]:
        """mpe2's agent names, in the order of observations, actions and rewards."""
        return list(self._names)

    def _reset(self, seed: int | None) -> list[np.ndarray]:
        self._keep(self._env.reset(seed=seed)[0])
        return self.observe()

    def _step(self, actions: list[Any]) -> tuple[np.ndarray, bool, dict[str, Any]]:
        obs, rewards, terminations, _, _ = self._env.step(dict(zip(self._names, actions, strict=True)))
        self._keep(obs)
        reward_array = np.array([float(rewards[a]) for a in self._names], dtype=np.float64)
        return reward_array, any(bool(terminations.get(a, False)) for a in self._names), {}

    def _keep(self, obs: dict[str, Any]) -> None:
        """Cache the observations mpe2 just returned (its ``observe`` of the new world, the same arrays
        :meth:`_observe` would compute), when it returned every agent's."""
        if all(a in obs for a in self._names):
            self._obs_cache = [np.array(obs[a], dtype=np.float32) for a in self._names]

    def _observe(self) -> list[np.ndarray]:
        """Each agent's mpe2 observation of the current world (float32 copies)."""
        return [np.array(self._raw.observe(a), dtype=np.float32) for a in self._names]

    def _state(self) -> np.ndarray:
        """The concatenation of all agents' observations (mpe2's ``state()``), float32 (state_dim,), from the
        observations cached for this state."""
        return np.concatenate(self._cached_obs()).astype(np.float32)

    def physical_state(self) -> np.ndarray:
        """``[p_pos, p_vel]`` of every agent, in agent order (noise_dim,), float64: what the noise moves."""
        return np.concatenate([np.concatenate([a.state.p_pos, a.state.p_vel]) for a in self._agents])

    def _perturb(self, delta: np.ndarray) -> None:
        for agent, d in zip(self._agents, delta.reshape(-1, 4), strict=True):
            agent.state.p_pos = agent.state.p_pos + d[:2]
            agent.state.p_vel = agent.state.p_vel + d[2:]

    def close(self) -> None:
        """Close mpe2's environment (its pygame surface)."""
        self._env.close()
