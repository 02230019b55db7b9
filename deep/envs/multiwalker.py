"""Multiwalker (PettingZoo SISL, ``multiwalker_v10`` in PettingZoo 1.28): 3 bipedal walkers carrying a package.

One of the paper's benchmarks: a column of Table 1 (beside Keep-Away, Physical Deception and Predator-Prey),
although §4.1 and Appendix B.1 do not describe it; the configuration below is therefore PettingZoo's default,
with the changes listed. Its Table 1 metric is the walkers' mean return per step (:mod:`deep.envs.roles`).

The wrapper drives PettingZoo's own simulator class, ``pettingzoo.sisl.multiwalker.multiwalker_base.MultiWalkerEnv``
(the object ``multiwalker_v10.raw_env`` wraps), stepping all walkers in one parallel step exactly as the AEC
wrapper does (each walker's motors are set, then one Box2D step). It keeps PettingZoo's defaults
(``n_walkers=3``, shared reward, ``terminate_on_fall=True``) with one change: ``remove_on_fall=False``, so
that a fallen walker's bodies stay in the world and the observations, state and noise keep a fixed shape.

Termination: as in PettingZoo by default, the episode ends (``terminated``) for every walker as soon as any
walker falls (each walker then receives the −100 ``terminate_reward``, the fallen one also −10), when the package
falls or goes behind the start, or when the package reaches the end of the terrain. The agent count is therefore
always 3. ``truncated`` after ``episode_length`` steps (50 by default, the paper's Table 2; PettingZoo's own
default is 500).

Spaces: per walker an observation of 31 floats (PettingZoo's: 24 of the walker's own sensors, hull angle and
velocities, joint angles and speeds, ground contacts, 10 lidar, then noisy relative positions of the
neighbours and the package and the package angle) and an action in [−1, 1]^4 (hip and knee torques of both
legs). Global state: PettingZoo's ``state()``, the 24 own-sensor readings of every walker and the package's
(x, y, angle): 3·24 + 3 = 75.

Physical state (what ``perturb_physical_state`` moves): the velocities of every Box2D body of every walker, in
walker order and, per walker, for the hull then the four leg segments (left upper, left lower, right upper, right
lower) ``[v_x, v_y, ω]``: 3 walkers × 5 bodies × 3 = 45 coordinates. Positions are not moved: teleporting a body
of a jointed walker would tear its revolute joints apart (Box2D then snaps them back with large impulses), whereas
a velocity change is resolved smoothly by the joint constraints at the next step. The package and the terrain
are not perturbed.

Repeated work avoided: PettingZoo's step (and reset) computes every walker's 24 own sensors, lidar ray casts
included, and keeps them in ``last_obs``; the wrapper reads them from there instead of calling
``get_observation()`` again for ``observe()`` and again for ``state()`` (PettingZoo's ``state()`` re-casts every
lidar). Only after ``perturb_physical_state`` are the sensors re-read from the bodies, once, for both. The values
are bit-identical to PettingZoo's (``tests/test_deep_envs.py``).

Reference: J. K. Gupta, M. Egorov, M. Kochenderfer, "Cooperative Multi-Agent Control Using Deep Reinforcement
Learning", AAMAS 2017 (the SISL environments); J. Terry et al., "PettingZoo: Gym for Multi-Agent Reinforcement
Learning", NeurIPS 2021.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from deep.envs._common import SimulatorEnv
from deep.envs.base import EnvSpec

__all__ = ["MultiwalkerEnv", "N_WALKERS", "BODY_VEL_NOISE_REF"]

N_WALKERS = 3
BODY_VEL_NOISE_REF = 0.05
"""σ_ref of every body-velocity coordinate (m/s and rad/s; a walking hull moves at about 1 m/s). This project's
choice, as is the ρ → noise-scale map of :mod:`deep.envs.noise`: the paper gives no noise scale ("These
parameters do not directly set a fixed additive-noise scale", §4.1)."""

_OWN_SENSORS = 24  # the first 24 entries of a walker's observation depend on its state only


class MultiwalkerEnv(SimulatorEnv):
    """Multiwalker as a :class:`deep.envs.base.PerturbableEnv` (see the module docstring for the spaces)."""

    _own: list[np.ndarray] | None = None
    """The walkers' own sensors of the current state, once computed (:meth:`_own_sensors`)."""
    _sensors_current: bool = False
    """Whether PettingZoo's ``last_obs`` holds the sensors of the current state (no perturbation since)."""

    def __init__(self, *, n_walkers: int = N_WALKERS, episode_length: int = 50, seed: int | None = 0) -> None:
        if n_walkers < 2:
            raise ValueError(f"multiwalker needs at least 2 walkers, got {n_walkers}")
        if episode_length < 1:
            raise ValueError(f"episode_length must be ≥ 1, got {episode_length}")
        super().__init__(seed)
        from pettingzoo.sisl.multiwalker.multiwalker_base import MultiWalkerEnv as _Simulator

        # max_cycles only matters to PettingZoo's AEC wrapper, which this wrapper replaces; truncation is ours.
        self._sim: Any = _Simulator(
            n_walkers=n_walkers, terminate_on_fall=True, remove_on_fall=False, max_cycles=episode_length
        )
        obs_dim = int(self._sim.observation_space[0].shape[0])
        act_dim = int(self._sim.action_space[0].shape[0])
        self.spec = EnvSpec(
            name="multiwalker",
            n_agents=n_walkers,
            obs_dims=(obs_dim,) * n_walkers,
            state_dim=int(self._sim.state_space.shape[0]),
            action_dims=(act_dim,) * n_walkers,
            discrete=False,
            action_low=-1.0,
            action_high=1.0,
            episode_length=episode_length,
            noise_dim=n_walkers * 5 * 3,
        )
        self.noise_scale = np.full(self.spec.noise_dim, BODY_VEL_NOISE_REF)

    def _reset(self, seed: int | None) -> list[np.ndarray]:
        if seed is not None:
            self._sim._seed(seed)
        self._sim.reset()
        self._sensors_current = True
        return self.observe()

    def _step(self, actions: list[Any]) -> tuple[np.ndarray, bool, dict[str, Any]]:
        n = self.spec.n_agents
        for i, action in enumerate(actions):
            self._sim.step(action, i, i == n - 1)
        self._sensors_current = True
        rewards = np.array(self._sim.last_rewards, dtype=np.float64)
        return rewards, bool(any(self._sim.last_dones)), {}

    def _invalidate(self) -> None:
        super()._invalidate()
        self._own = None

    def _own_sensors(self) -> list[np.ndarray]:
        """Every walker's 24 own sensors of the current state, float64 (24,) each, computed once per state: the
        ones PettingZoo's last step or reset stored in ``last_obs``, or — after a perturbation moved the bodies —
        ``get_observation()`` read again."""
        if self._own is None:
            if self._sensors_current:
                self._own = [np.asarray(last, dtype=np.float64)[:_OWN_SENSORS] for last in self._sim.last_obs]
            else:
                self._own = [np.asarray(w.get_observation(), dtype=np.float64) for w in self._sim.walkers]
        return self._own

    def _bodies(self) -> list[Any]:
        return [body for walker in self._sim.walkers for body in (walker.hull, *walker.legs)]

    def _observe(self) -> list[np.ndarray]:
        """Each walker's observation: its own 24 sensors of the current state, then the 7 neighbour/package
        entries.

        The last 7 entries (relative positions with PettingZoo's observation noise, and the package angle) are
        the ones drawn at the last step; they do not depend on velocities, so a perturbation leaves them valid.
        """
        return [
            np.concatenate([own.astype(np.float32), np.asarray(last, dtype=np.float32)[_OWN_SENSORS:]])
            for own, last in zip(self._own_sensors(), self._sim.last_obs, strict=True)
        ]

    def _state(self) -> np.ndarray:
        """PettingZoo's global state: every walker's 24 own sensors and the package (x, y, angle), float32
        (the values of PettingZoo's ``state()``, from the sensors of this state instead of new ray casts)."""
        package = self._sim.package
        tail = np.array([package.position.x, package.position.y, package.angle], dtype=np.float64)
        return np.concatenate([*self._own_sensors(), tail]).astype(np.float32)

    def physical_state(self) -> np.ndarray:
        """``[v_x, v_y, ω]`` of every walker body (hull, then 4 leg segments), walker by walker (noise_dim,)."""
        return np.array(
            [c for body in self._bodies() for c in (*body.linearVelocity, body.angularVelocity)], dtype=np.float64
        )

    def _perturb(self, delta: np.ndarray) -> None:
        for body, d in zip(self._bodies(), delta.reshape(-1, 3), strict=True):
            vx, vy = body.linearVelocity
            body.linearVelocity = (vx + float(d[0]), vy + float(d[1]))
            body.angularVelocity = body.angularVelocity + float(d[2])
            body.awake = True
        self._sensors_current = False  # the velocities moved: the sensors of last_obs are stale

    def close(self) -> None:
        """Close the simulator (its pygame screen, if any)."""
        self._sim.close()
