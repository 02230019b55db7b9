r"""Noise injection of Appendix B.3, the same for every algorithm.

Two sources, each switched off (``None``) or set by a radius ρ (the paper's ρ_env of Eq. 9 and ρ_int of Eq. 8):

- **environmental** noise: after every transition, a Gaussian perturbation of the physical state (MPE: agents'
  positions and velocities; MaMuJoCo: joint velocities, with joint accelerations as an impulse; Multiwalker: body
  velocities), through the environment's ``perturb_physical_state``;
- **interaction** noise: the executed action ã_i differs from the intended a_i: Gaussian on continuous actions
  (clipped to the bounds), replacement by another action on discrete ones.

The levels of B.2–B.3 are :data:`NOISE_LEVELS`: low, mid, high = ρ 0.1, 0.5, 1.5, for both sources; the
evaluation of §4.2–4.3 uses both at once ("combined"), §4.4–4.5 one at a time (:class:`NoiseSetting`).

From ρ to a noise scale (the one mapping used everywhere)
-------------------------------------------------------
This mapping, and every σ_ref of the wrappers, is this project's choice: the paper says ρ_env and ρ_int "do not
directly set a fixed additive-noise scale" (§4.1, likewise B.3) and gives none.

Continuous coordinates (actions, physical state). Each coordinate has a reference standard deviation σ_ref (the
environment's ``noise_scale``; for actions :data:`ACTION_NOISE_REF` × (high − low)). The KL ball of radius ρ around
a Gaussian of standard deviation σ_ref holds exactly the mean shifts δ with

.. math::

    \mathrm{KL}\big(\mathcal N(\mu+\delta, \sigma_{ref}^2) \,\|\, \mathcal N(\mu, \sigma_{ref}^2)\big)
    = \frac{\delta^2}{2\sigma_{ref}^2} \le \rho
    \iff |\delta| \le \sigma_{ref}\sqrt{2\rho},

the set the adversaries of Alg. 1 work in (formulation note, last section). The injected noise is a zero-mean
Gaussian whose standard deviation is that largest shift:

.. math::  \sigma(\rho) = \sigma_{ref}\sqrt{2\rho}

(:func:`gaussian_noise_scale`), so a one-σ draw lies on the boundary of the ball. low/mid/high give
σ/σ_ref = √0.2, 1, √3 ≈ 0.447, 1, 1.732.

Discrete actions. With probability ε the intended action a is replaced by one of the other n − 1 actions,
uniformly. From the intended (deterministic) action's point of view, the executed distribution
p_ε = (1 − ε)·1_a + ε·uniform(others) has

.. math::  \mathrm{KL}(1_a \,\|\, p_\varepsilon) = -\log(1-\varepsilon) = \rho
    \iff \varepsilon(\rho) = 1 - e^{-\rho}

(:func:`replacement_probability`; the reverse direction KL(p_ε ‖ 1_a) is infinite for every ε > 0, since p_ε puts
mass outside the support of 1_a). low/mid/high give ε ≈ 0.095, 0.393, 0.777.

Both maps are increasing in ρ, vanish at ρ = 0 (radius 0 equals the source switched off, as for the KL family
of the tabular solvers) and do not depend on the algorithm.

Determinism: :class:`NoisyEnv` draws from its own generators (one per source, so that switching one source on or
off leaves the other's draws unchanged), seeded at construction and re-seeded by ``reset(seed)``; the seed is
mixed with a fixed stream tag so that the noise is not the simulator's own random stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from deep.envs._common import validate_actions
from deep.envs.base import (
    INTENDED_ACTIONS,
    NOMINAL_NEXT_OBS,
    NOMINAL_NEXT_STATE,
    EnvSpec,
    MultiAgentEnv,
    PerturbableEnv,
    StepResult,
)

__all__ = [
    "NOISE_LEVELS",
    "NOISE_SOURCES",
    "ACTION_NOISE_REF",
    "NoiseSetting",
    "noise_level",
    "gaussian_noise_scale",
    "gaussian_shift_kl",
    "replacement_probability",
    "replacement_kl",
    "perturb_continuous_actions",
    "perturb_discrete_actions",
    "environment_delta",
    "NoisyEnv",
]

NOISE_LEVELS: dict[str, float | None] = {"none": None, "low": 0.1, "mid": 0.5, "high": 1.5}
"""The radii ρ of Appendix B.2–B.3 (the same for ρ_env and ρ_int); ``none`` switches the source off."""

NOISE_SOURCES = ("both", "env", "interaction")
"""Which sources a level applies to: both (evaluation, B.3 "combined"), env-only or interaction-only (§4.4)."""

ACTION_NOISE_REF = 0.1
"""σ_ref of an action coordinate, as a fraction of its range (high − low): 0.1 on MPE's [0, 1], 0.2 on [−1, 1]."""

_NOISE_STREAM = 0x4E4F495345  # "NOISE": mixed into the seed so the noise stream differs from the simulator's


def _check_rho(rho: float | None, name: str) -> float | None:
    if rho is None:
        return None
    if isinstance(rho, bool) or not isinstance(rho, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number ≥ 0 or None, got {rho!r}")
    value = float(rho)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be finite and ≥ 0, got {rho!r}")
    return value


def noise_level(level: str) -> float | None:
    """The radius ρ of a named level (:data:`NOISE_LEVELS`); ValueError naming the valid levels otherwise."""
    if level not in NOISE_LEVELS:
        raise ValueError(f"unknown noise level {level!r}; valid: {list(NOISE_LEVELS)}")
    return NOISE_LEVELS[level]


@dataclass(frozen=True)
class NoiseSetting:
    """The radii of the two sources, ``None`` meaning switched off (ρ_env of Eq. 9, ρ_int of Eq. 8)."""

    rho_env: float | None
    rho_int: float | None

    def __post_init__(self) -> None:
        object.__setattr__(self, "rho_env", _check_rho(self.rho_env, "rho_env"))
        object.__setattr__(self, "rho_int", _check_rho(self.rho_int, "rho_int"))

    @classmethod
    def from_level(cls, level: str, source: str = "both") -> NoiseSetting:
        """A named level applied to ``source`` ∈ :data:`NOISE_SOURCES`, the other source off."""
        rho = noise_level(level)
        if source not in NOISE_SOURCES:
            raise ValueError(f"unknown noise source {source!r}; valid: {list(NOISE_SOURCES)}")
        return cls(
            rho_env=rho if source in ("both", "env") else None,
            rho_int=rho if source in ("both", "interaction") else None,
        )

    @property
    def is_off(self) -> bool:
        """Both sources switched off (the nominal environment)."""
        return self.rho_env is None and self.rho_int is None


def gaussian_noise_scale(rho: float, reference: Any) -> np.ndarray:
    """σ(ρ) = σ_ref·√(2ρ): the largest mean shift in the KL ball of radius ρ around N(μ, σ_ref²), per coordinate.

    ``reference`` is σ_ref, a scalar or an array of positive entries; returns an array of its shape.
    """
    value = _check_rho(rho, "rho")
    if value is None:
        raise ValueError("rho must be a number ≥ 0, got None")
    ref = np.asarray(reference, dtype=np.float64)
    if not np.all(np.isfinite(ref)) or np.any(ref <= 0):
        raise ValueError(f"reference scales must be finite and > 0, got {reference!r}")
    return ref * math.sqrt(2.0 * value)


def gaussian_shift_kl(shift: Any, sigma: Any) -> float:
    """KL(N(μ + δ, diag σ²) ‖ N(μ, diag σ²)) = ½ Σ_k (δ_k/σ_k)²: the definition σ(ρ) is solved from."""
    d = np.asarray(shift, dtype=np.float64) / np.asarray(sigma, dtype=np.float64)
    return 0.5 * float(np.sum(d * d))


def replacement_probability(rho: float) -> float:
    """ε(ρ) = 1 − e^{−ρ}: the replacement probability with KL(1_a ‖ p_ε) = ρ (module docstring)."""
    value = _check_rho(rho, "rho")
    if value is None:
        raise ValueError("rho must be a number ≥ 0, got None")
    return -math.expm1(-value)


def replacement_kl(epsilon: float) -> float:
    """KL(1_a ‖ p_ε) = −log(1 − ε) of the replacement mixture p_ε = (1 − ε)·1_a + ε·uniform(others)."""
    if not 0.0 <= epsilon < 1.0:
        raise ValueError(f"epsilon must be in [0, 1), got {epsilon}")
    return -math.log1p(-epsilon)


def perturb_continuous_actions(
    actions: list[np.ndarray], sigma: float, low: float, high: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """ã_i = clip(a_i + σ·ξ_i, low, high), ξ_i ~ N(0, I): the executed continuous actions (float32)."""
    return [np.clip(a + sigma * rng.standard_normal(a.shape), low, high).astype(np.float32) for a in actions]


def perturb_discrete_actions(
    actions: list[int], n_actions: tuple[int, ...], epsilon: float, rng: np.random.Generator
) -> list[int]:
    """With probability ε replace a_i by a uniformly drawn other action (kept when n_i = 1).

    Draws the same numbers whatever happens (one uniform and one index per agent), so that the noise stream
    stays aligned across trajectories.
    """
    coins = rng.random(len(actions))
    out = []
    for a, n, coin in zip(actions, n_actions, coins, strict=True):
        other = int(rng.integers(0, max(n - 1, 1)))
        if coin < epsilon and n > 1:
            out.append(other if other < a else other + 1)
        else:
            out.append(int(a))
    return out


def environment_delta(sigma: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A physical-state perturbation δ ~ N(0, diag σ²), shape of ``sigma``."""
    return sigma * rng.standard_normal(sigma.shape)


class NoisyEnv:
    """A :class:`deep.envs.base.MultiAgentEnv` with the noise of Appendix B.3 injected.

    Parameters
    ----------
    env : the environment. Environmental noise needs ``noise_dim > 0`` and ``observe()`` (a
        :class:`deep.envs.base.PerturbableEnv`: every simulator wrapper of ``deep.envs``).
    rho_env : ρ_env (Eq. 9), or None for no environmental noise.
    rho_int : ρ_int (Eq. 8), or None for no interaction noise.
    seed : seeds the noise generators (re-seeded by ``reset(seed)``).
    env_noise_scale : σ_ref per physical-state coordinate (noise_dim,); default ``env.noise_scale``, else 1.
    action_noise_ref : σ_ref of an action coordinate as a fraction of the action range.

    Each step: the intended actions are validated (ValueError, as the bare environment), the interaction noise
    turns them into the executed actions, the environment steps on those, then the environmental noise moves the
    physical state and the returned observations are re-read from the perturbed state. ``info`` gains
    ``intended_actions``, ``executed_actions`` and ``env_delta`` (None when that source is off), which the
    entropy diagnostics of §4.4 need, and — with environmental noise — the state and observations after it as
    ``nominal_next_state``/``nominal_next_obs`` (:mod:`deep.envs.base`).
    """

    def __init__(
        self,
        env: MultiAgentEnv,
        rho_env: float | None = None,
        rho_int: float | None = None,
        seed: int | None = 0,
        *,
        env_noise_scale: Any = None,
        action_noise_ref: float = ACTION_NOISE_REF,
    ) -> None:
        self.setting = NoiseSetting(rho_env, rho_int)
        self.env = env
        self.spec: EnvSpec = env.spec
        spec = env.spec
        self.env_sigma: np.ndarray | None = None
        if self.setting.rho_env is not None:
            if spec.noise_dim == 0:
                raise ValueError(
                    f"{spec.name} has no physical state (noise_dim == 0), so environmental noise cannot be injected "
                    "by perturbing it (a tabular game's environmental uncertainty is a kernel perturbation); "
                    "use rho_env=None"
                )
            if not isinstance(env, PerturbableEnv):
                raise ValueError(f"{spec.name}: environmental noise needs env.observe() (a PerturbableEnv)")
            if env_noise_scale is None:
                env_noise_scale = getattr(env, "noise_scale", np.ones(spec.noise_dim))
            reference = np.broadcast_to(np.asarray(env_noise_scale, dtype=np.float64), (spec.noise_dim,))
            self.env_sigma = gaussian_noise_scale(self.setting.rho_env, reference).copy()
        self.action_sigma: float | None = None
        self.replace_prob: float | None = None
        if self.setting.rho_int is not None:
            if spec.discrete:
                self.replace_prob = replacement_probability(self.setting.rho_int)
            else:
                ref = action_noise_ref * (spec.action_high - spec.action_low)
                self.action_sigma = float(gaussian_noise_scale(self.setting.rho_int, ref))
        self._seed(seed)

    @property
    def rho_env(self) -> float | None:
        """ρ_env, or None when environmental noise is off."""
        return self.setting.rho_env

    @property
    def rho_int(self) -> float | None:
        """ρ_int, or None when interaction noise is off."""
        return self.setting.rho_int

    @property
    def noise_scale(self) -> np.ndarray:
        """The wrapped environment's σ_ref (so that a NoisyEnv can itself be wrapped)."""
        return np.asarray(getattr(self.env, "noise_scale", np.ones(self.spec.noise_dim)), dtype=np.float64)

    def _seed(self, seed: int | None) -> None:
        entropy = None if seed is None else [int(seed), _NOISE_STREAM]
        int_seq, env_seq = np.random.SeedSequence(entropy).spawn(2)
        self._rng_int = np.random.default_rng(int_seq)
        self._rng_env = np.random.default_rng(env_seq)

    def reset(self, seed: int | None = None) -> list[np.ndarray]:
        """Reset the environment; a ``seed`` also re-seeds the noise generators."""
        if seed is not None:
            self._seed(seed)
        return self.env.reset(seed)

    def executed_actions(self, actions: list[Any]) -> list[Any]:
        """The interaction noise alone: validated intended actions → executed actions (draws from the stream)."""
        intended = validate_actions(self.spec, actions)
        if self.action_sigma is not None:
            return perturb_continuous_actions(
                intended, self.action_sigma, self.spec.action_low, self.spec.action_high, self._rng_int
            )
        if self.replace_prob is not None:
            return perturb_discrete_actions(intended, self.spec.action_dims, self.replace_prob, self._rng_int)
        return intended

    def step(self, actions: list[Any]) -> StepResult:
        """Step on the executed actions, then perturb the physical state (see the class docstring)."""
        intended = validate_actions(self.spec, actions)
        executed = self.executed_actions(intended)
        result = self.env.step(executed)
        obs = result.obs
        delta = None
        if self.env_sigma is not None:
            delta = environment_delta(self.env_sigma, self._rng_env)
            self.env.perturb_physical_state(delta)
            obs = self.observe()
        info = {**result.info, INTENDED_ACTIONS: intended, "executed_actions": executed, "env_delta": delta}
        if delta is not None:  # the nominal next state of the learners is the one the agents train in: noise included
            info[NOMINAL_NEXT_STATE] = self.env.state()
            info[NOMINAL_NEXT_OBS] = [np.array(o, copy=True) for o in obs]
        return StepResult(
            obs=obs, rewards=result.rewards, terminated=result.terminated, truncated=result.truncated, info=info
        )

    def observe(self) -> list[np.ndarray]:
        """The wrapped environment's observations of its current state (needs a PerturbableEnv)."""
        if not isinstance(self.env, PerturbableEnv):
            raise ValueError(f"{self.spec.name} does not implement observe()")
        return self.env.observe()

    def state(self) -> np.ndarray:
        """The wrapped environment's global state."""
        return self.env.state()

    def perturb_physical_state(self, delta: np.ndarray) -> None:
        """Forwarded to the wrapped environment (the environment adversary acts through the noise wrapper)."""
        self.env.perturb_physical_state(delta)

    def close(self) -> None:
        """Close the wrapped environment."""
        self.env.close()
