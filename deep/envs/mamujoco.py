"""Multi-agent MuJoCo (gymnasium-robotics ``mamujoco_v1``): the paper's four continuous-control tasks (B.1.5).

==================  ======================  =====================================================
registry name       scenario, agent_conf    agents
==================  ======================  =====================================================
``halfcheetah_2x3`` HalfCheetah, ``2x3``    2 agents × 3 joints (back leg, front leg)
``halfcheetah_6x1`` HalfCheetah, ``6x1``    6 agents × 1 joint
``swimmer_2x1``     Swimmer, ``2x1``        2 agents × 1 joint
``walker2d_2x3``    Walker2d, ``2x3``       2 agents × 3 joints (right leg, left leg)
==================  ======================  =====================================================

The paper gives the Cheetah partitions (2×3, 6×1) but not those of Swimmer and Walker: 2×1 and 2×3 are this
project's choices (:data:`MAMUJOCO_TASKS`).

Observations: MaMuJoCo's local observations with its default ``agent_obsk=1`` (each agent sees its own joints
and those one edge away, and the global categories ``qpos, qvel`` of the root). Actions: the agent's joints'
torques in [−1, 1]. Rewards: the single-agent task's reward (forward progress − control cost + healthy bonus),
shared by all agents. Global state: the underlying single-agent Gymnasium environment's observation (MaMuJoCo's
``state()``): HalfCheetah and Walker2d 17, Swimmer 8 (the root's x position excluded, as in Gymnasium).
Termination: Walker2d when unhealthy (Gymnasium's rule); HalfCheetah and Swimmer never. ``truncated`` after
``episode_length`` steps (50 by default, the paper's Table 2; the Gymnasium tasks' own limit is 1000).

Physical state (what ``perturb_physical_state`` moves, Appendix B.3 "joint accelerations and velocities"): the
generalised velocities ``data.qvel`` (nv coordinates, root dofs included: HalfCheetah and Walker2d 9, Swimmer 5);
after adding the delta the wrapper calls ``mujoco.mj_forward`` so that every derived quantity (and the next
observation) reflects it. Joint *accelerations* are perturbed through the same coordinates, as an impulse: an
acceleration disturbance ``a`` held over one control step of length ``dt`` changes the velocities by ``a·dt``.
So the environmental noise of :mod:`deep.envs.noise` draws Δqvel = σ_v·ξ_v + dt·σ_a·ξ_a with independent standard
normal ξ_v, ξ_a, i.e. a Gaussian of per-coordinate reference standard deviation
``noise_scale = √(σ_v² + (dt·σ_a)²)`` with σ_v = :data:`QVEL_NOISE_REF` and σ_a = :data:`QACC_NOISE_REF`.

Repeated work avoided (bit-identical, ``tests/test_envs_mamujoco.py``): MaMuJoCo's ``step`` builds every agent's
observation with ``obsk.build_obs``, a Python walk over the agent's joint graph per call (the larger part of the
raw simulator's step on these small robots). For these tasks every observation entry is one entry of
``data.qpos`` or ``data.qvel`` (:class:`ObsGather` checks it when the wrapper is built), so the wrapper reads the
same entries with one precomputed index array per step instead, and steps the single-agent Gymnasium environment
that MaMuJoCo's ``step`` wraps with the same global action (MaMuJoCo's ``map_local_actions_to_global_action``, as a
fixed permutation). The Gymnasium environment's own observation, which its step returns anyway, is MaMuJoCo's
``state()``: it is kept instead of being computed again.

MuJoCo writes its warnings (here the deprecation of ``settotalmass`` when a model is compiled) to
``MUJOCO_LOG.TXT`` in the working directory; the repository's ``.gitignore`` lists that file and the tests run
MuJoCo from a temporary directory.

Reference: B. Peng, T. Rashid, C. Schroeder de Witt, P.-A. Kamienny, P. Torr, W. Böhmer, S. Whiteson,
"FACMAC: Factored Multi-Agent Centralised Policy Gradients", NeurIPS 2021 (MaMuJoCo); gymnasium-robotics
(https://robotics.farama.org/envs/MaMuJoCo/).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from deep.envs._common import SimulatorEnv
from deep.envs.base import EnvSpec

__all__ = ["MAMUJOCO_TASKS", "MaMuJoCoEnv", "ObsGather", "QVEL_NOISE_REF", "QACC_NOISE_REF"]

QVEL_NOISE_REF = 0.1
"""σ_v, reference std of a velocity coordinate: Gymnasium's ``reset_noise_scale`` for HalfCheetah's qvel. This
project's choice, like σ_a and the ρ → noise-scale map of :mod:`deep.envs.noise`: the paper says ρ does "not
directly set a fixed additive-noise scale" (§4.1) and gives none."""
QACC_NOISE_REF = 1.0
"""σ_a, reference std of an acceleration coordinate (per s²), applied as the impulse dt·a (this project's
choice, see :data:`QVEL_NOISE_REF`)."""

#: Registry name → (MaMuJoCo scenario, agent partition). The paper (§4.1, B.1.5) gives the partitions of the two
#: Cheetah tasks (2×3, 6×1) but names "Swimmer" and "Walker" without one: Swimmer 2×1 and Walker 2×3 (one leg per
#: agent) are this project's choices, each the only multi-agent partition gymnasium-robotics 1.4 defines for the
#: robot (``obsk.get_parts_and_edges``).
MAMUJOCO_TASKS: dict[str, tuple[str, str]] = {
    "halfcheetah_2x3": ("HalfCheetah", "2x3"),
    "halfcheetah_6x1": ("HalfCheetah", "6x1"),
    "swimmer_2x1": ("Swimmer", "2x1"),
    "walker2d_2x3": ("Walker2d", "2x3"),
}


_GATHERED = frozenset({"qpos", "qvel"})
"""The MuJoCo data fields an :class:`ObsGather` reads (the observation categories of the four tasks)."""


class _IndexData:
    """A stand-in for ``mujoco.MjData`` whose ``qpos`` and ``qvel`` hold, instead of values, each entry's position in
    ``concatenate((qpos, qvel))`` plus ``offset`` (float64), so that ``obsk.build_obs`` applied to it tells which
    entry every observation coordinate reads."""

    def __init__(self, nq: int, nv: int, offset: float) -> None:
        self.qpos = np.arange(nq, dtype=np.float64) + offset
        self.qvel = np.arange(nq, nq + nv, dtype=np.float64) + offset


@dataclass(frozen=True)
class ObsGather:
    """MaMuJoCo's local observations (``MultiAgentMujocoEnv._get_obs_agent``, i.e. ``obsk.build_obs``) as one
    index array into ``concatenate((data.qpos, data.qvel))``.

    Attributes
    ----------
    index : int64 (sum of obs_dims,): every agent's observation coordinates, agent after agent.
    bounds : (n_agents + 1,) offsets of each agent's slice of ``index``.
    """

    index: np.ndarray
    bounds: tuple[int, ...]

    @classmethod
    def of(cls, env: Any) -> ObsGather:
        """The gather of a ``mamujoco_v1.parallel_env``; ValueError when some observation entry is not a plain
        ``qpos``/``qvel`` entry (another category, a ``body_fn``, or an ``extra_obs`` that computes rather than
        selects): such an observation is not a gather and this wrapper does not claim to reproduce it."""
        from gymnasium_robotics.envs.multiagent_mujoco.obsk import build_obs

        categories = {c for level in env.local_categories for c in level} | set(env.global_categories)
        if not categories <= _GATHERED:
            raise ValueError(f"MaMuJoCo observation categories {sorted(categories - _GATHERED)} are not gathered")
        model = env.single_agent_env.unwrapped.model
        nq, nv = int(model.nq), int(model.nv)
        parts: list[np.ndarray] = []
        for agent_id in range(len(env.possible_agents)):
            probes = [
                np.asarray(
                    build_obs(_IndexData(nq, nv, offset), env.k_dicts[agent_id], env.local_categories,
                              env.mujoco_globals, env.global_categories),
                    dtype=np.float64,
                ).reshape(-1)
                for offset in (0.0, 0.5)
            ]
            index = probes[0].astype(np.int64)
            # A selection reads every coordinate from one entry: integral codes, shifted exactly by the offset.
            if not (np.array_equal(index, probes[0]) and np.array_equal(probes[1], probes[0] + 0.5)
                    and np.all((index >= 0) & (index < nq + nv))):
                raise ValueError(f"MaMuJoCo agent {agent_id}'s observation is not a selection of qpos and qvel")
            parts.append(index)
        bounds = tuple(int(b) for b in np.cumsum([0, *(len(p) for p in parts)]))
        return cls(index=np.concatenate(parts), bounds=bounds)

    def __call__(self, data: Any) -> list[np.ndarray]:
        """Every agent's observation of ``data`` (an ``MjData``), float32 (views of one fresh array)."""
        values = np.concatenate((data.qpos, data.qvel))[self.index].astype(np.float32)
        b = self.bounds
        return [values[b[i] : b[i + 1]] for i in range(len(b) - 1)]


def _global_action_order(env: Any, action_dims: tuple[int, ...]) -> np.ndarray:
    """The permutation ``order`` with ``concatenate(local actions)[order]`` = MaMuJoCo's
    ``map_local_actions_to_global_action`` (agent i's j-th action coordinate drives actuator
    ``agent_action_partitions[i][j].act_ids``); ValueError unless every actuator is driven exactly once."""
    targets = [int(node.act_ids) for partition in env.agent_action_partitions for node in partition]
    if len(targets) != sum(action_dims) or sorted(targets) != list(range(len(targets))):
        raise ValueError(f"MaMuJoCo's action partition {targets} is not a permutation of the actuators")
    return np.argsort(np.asarray(targets, dtype=np.int64))


class MaMuJoCoEnv(SimulatorEnv):
    """A MaMuJoCo task as a :class:`deep.envs.base.PerturbableEnv` (see the module docstring for the spaces)."""

    def __init__(self, name: str, *, episode_length: int = 50, seed: int | None = 0) -> None:
        if name not in MAMUJOCO_TASKS:
            raise ValueError(f"unknown MaMuJoCo task {name!r}; valid: {sorted(MAMUJOCO_TASKS)}")
        if episode_length < 1:
            raise ValueError(f"episode_length must be ≥ 1, got {episode_length}")
        super().__init__(seed)
        import mujoco
        from gymnasium_robotics import mamujoco_v1

        self._mj_forward = mujoco.mj_forward
        scenario, agent_conf = MAMUJOCO_TASKS[name]
        # The inner TimeLimit agrees with ours; truncation is decided by SimulatorEnv.step.
        self._env: Any = mamujoco_v1.parallel_env(scenario, agent_conf, max_episode_steps=episode_length)
        self._mj: Any = self._env.single_agent_env.unwrapped
        self._names: list[str] = list(self._env.possible_agents)
        lows = np.concatenate([self._env.action_space(a).low for a in self._names])
        highs = np.concatenate([self._env.action_space(a).high for a in self._names])
        if not (np.all(lows == lows[0]) and np.all(highs == highs[0])):
            raise ValueError(f"{name}: MaMuJoCo action bounds differ across joints, EnvSpec needs common bounds")
        nv = int(self._mj.model.nv)
        self.spec = EnvSpec(
            name=name,
            n_agents=len(self._names),
            obs_dims=tuple(int(self._env.observation_space(a).shape[0]) for a in self._names),
            state_dim=int(np.asarray(self._env.state()).shape[0]),
            action_dims=tuple(int(self._env.action_space(a).shape[0]) for a in self._names),
            discrete=False,
            action_low=float(lows[0]),
            action_high=float(highs[0]),
            episode_length=episode_length,
            noise_dim=nv,
        )
        # Length of one control step (timestep × frame_skip): the dt of the acceleration impulse.
        self.dt = float(self._mj.dt)
        self.noise_scale = np.full(nv, np.hypot(QVEL_NOISE_REF, self.dt * QACC_NOISE_REF))
        self._gym: Any = self._env.single_agent_env  # what MaMuJoCo's step and reset call
        self._gather = ObsGather.of(self._env)
        self._order = _global_action_order(self._env, self.spec.action_dims)

    def _reset(self, seed: int | None) -> list[np.ndarray]:
        # MaMuJoCo's reset: the Gymnasium reset, every agent back (then the observations, gathered).
        state, _ = self._gym.reset(seed=seed)
        self._env.agents = self._env.possible_agents
        self._keep(state)
        return self.observe()

    def _step(self, actions: list[Any]) -> tuple[np.ndarray, bool, dict[str, Any]]:
        # MaMuJoCo's step: the Gymnasium step of the global action; one reward and one termination for all agents.
        global_action = np.concatenate(actions)[self._order].astype(np.float64)
        state, reward, terminated, _, _ = self._gym.step(global_action)
        self._keep(state)
        if terminated:
            self._env.agents = []
        return np.full(self.spec.n_agents, float(reward)), bool(terminated), {}

    def _keep(self, state: np.ndarray) -> None:
        """Cache the state the Gymnasium environment just returned (its ``_get_obs()`` of the new data, what
        MaMuJoCo's ``state()`` would compute again) and the observations gathered from the same data."""
        self._state_cache = np.array(state, dtype=np.float32)
        self._obs_cache = self._gather(self._mj.data)

    def _observe(self) -> list[np.ndarray]:
        """Each agent's MaMuJoCo local observation of the current MuJoCo data (float32, :class:`ObsGather`)."""
        return self._gather(self._mj.data)

    def _state(self) -> np.ndarray:
        """The single-agent Gymnasium observation of the current data, float32 (state_dim,)."""
        return np.array(self._env.state(), dtype=np.float32)

    def physical_state(self) -> np.ndarray:
        """``data.qvel`` (noise_dim,), float64: what the noise moves."""
        return np.array(self._mj.data.qvel, dtype=np.float64)

    def _perturb(self, delta: np.ndarray) -> None:
        self._mj.data.qvel[:] += delta
        self._mj_forward(self._mj.model, self._mj.data)

    def close(self) -> None:
        """Close the Gymnasium environment."""
        self._env.close()
