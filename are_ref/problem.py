r"""The prepared agent problem: agent i's robust MDP against the others' nominal play, built once per solve.

Agent i's view of a finite game (:class:`~are_ref.game.AgentView`, ``docs/formulation.md``): rewards R(s, a, b)
(S, k, n) over its own action a and the others' joint action b, the kernel P(· | s, a, b) (S, k, n, S), the
discount γ, the others' nominal joint play ν(· | s) = π_{−i}(· | s) (S, n), and the uncertainty specification.
The Bellman operators (:mod:`are_ref.operators`) apply to an :class:`AgentProblem` and a value V; what does not
depend on V is computed here, once, on first use, and reused by every sweep of a solve: the set family object,
the kernel's rows, their supports and entropies, and the environment's KL balls (base and radius of every row at
ρ_env, Eq. 9). The inputs are validated once by :meth:`AgentProblem.prepare`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.entropy import shannon_entropy
from are_ref.game import Game, validate_policy
from are_ref.sets import SetFamily
from are_ref.spec import UncertaintySpec

__all__ = ["AgentProblem", "PROB_ATOL", "check_spec", "validate_operator_inputs"]

Array = NDArray[np.float64]

#: Tolerance on the row sums of the kernel, ν and x.
PROB_ATOL = 1e-9


def _finite(value: ArrayLike, name: str) -> Array:
    a = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: entries must be finite")
    return a


def _check_rows_simplex(a: Array, name: str) -> None:
    if np.any(a < 0) or np.any(np.abs(a.sum(axis=-1) - 1.0) > PROB_ATOL):
        raise ValueError(f"{name}: rows must be probability distributions (>= 0, summing to 1 within 1e-9)")


def check_spec(spec: UncertaintySpec) -> None:
    """ValueError unless ``spec`` is an :class:`~are_ref.spec.UncertaintySpec`."""
    if not isinstance(spec, UncertaintySpec):
        raise ValueError(f"spec: must be an UncertaintySpec, got {type(spec).__name__}")


def validate_operator_inputs(
    rewards: ArrayLike,
    transitions: ArrayLike,
    gamma: float,
    nu: ArrayLike,
    V: ArrayLike,
    x: ArrayLike | None = None,
    check: bool = True,
) -> tuple[Array, Array, float, Array, Array, Array | None]:
    """The operators' inputs as float64 arrays, validated unless ``check`` is False.

    Shapes: rewards (S, k, n), transitions (S, k, n, S) with rows on the simplex, gamma in [0, 1), nu (S, n) rows
    on the simplex, V (S,), x (S, k) rows on the simplex or None. ValueError naming the argument otherwise.
    """
    if not check:
        X0 = None if x is None else np.asarray(x, dtype=np.float64)
        return (np.asarray(rewards, dtype=np.float64), np.asarray(transitions, dtype=np.float64),
                float(gamma), np.asarray(nu, dtype=np.float64), np.asarray(V, dtype=np.float64), X0)
    R = _finite(rewards, "rewards")
    if R.ndim != 3:
        raise ValueError(f"rewards: needs shape (S, A_i, A_-i), got {R.shape}")
    S, k, n = R.shape
    P = _finite(transitions, "transitions")
    if P.shape != (S, k, n, S):
        raise ValueError(f"transitions: needs shape (S, A_i, A_-i, S) = {(S, k, n, S)}, got {P.shape}")
    _check_rows_simplex(P, "transitions")
    if isinstance(gamma, bool) or not isinstance(gamma, int | float) or not 0.0 <= float(gamma) < 1.0:
        raise ValueError(f"gamma: must be a float in [0, 1), got {gamma!r}")
    N = _finite(nu, "nu")
    if N.shape != (S, n):
        raise ValueError(f"nu: needs shape (S, A_-i) = {(S, n)}, got {N.shape}")
    _check_rows_simplex(N, "nu")
    Vv = _finite(V, "V")
    if Vv.shape != (S,):
        raise ValueError(f"V: needs shape (S,) = ({S},), got {Vv.shape}")
    X = None
    if x is not None:
        X = _finite(x, "x")
        if X.shape != (S, k):
            raise ValueError(f"x: needs shape (S, A_i) = {(S, k)}, got {X.shape}")
        _check_rows_simplex(X, "x")
    return R, P, float(gamma), N, Vv, X


@dataclass(frozen=True)
class AgentProblem:
    """Agent i's robust problem at every state, the others' nominal play fixed.

    Attributes
    ----------
    rewards : (S, k, n) float64
        R_i(s, a_i, b).
    transitions : (S, k, n, S) float64
        P(s' | s, a_i, b).
    gamma : float
        The discount, in [0, 1).
    nu : (S, n) float64
        The others' nominal joint play ν(b | s).
    spec : UncertaintySpec
        The family, the radii, the structure and ``perturb_own``.

    The per-game constants (:attr:`family`, :attr:`rows`, :attr:`supports`, :attr:`entropies`,
    :attr:`env_ball`) are computed on first access and cached on the instance.
    """

    rewards: Array
    transitions: Array
    gamma: float
    nu: Array
    spec: UncertaintySpec

    @classmethod
    def prepare(
        cls,
        rewards: ArrayLike,
        transitions: ArrayLike,
        gamma: float,
        nu: ArrayLike,
        spec: UncertaintySpec,
        *,
        check: bool = True,
    ) -> AgentProblem:
        """The problem from agent-view arrays, validated once (unless ``check`` is False)."""
        check_spec(spec)
        R = np.asarray(rewards, dtype=np.float64)
        V0 = np.zeros(R.shape[0]) if R.ndim == 3 else np.zeros(0)
        R, P, g, N, _, _ = validate_operator_inputs(R, transitions, gamma, nu, V0, None, check)
        return cls(rewards=R, transitions=P, gamma=g, nu=N, spec=spec)

    @classmethod
    def from_game(cls, game: Game, policy: Sequence[Array], agent: int, spec: UncertaintySpec) -> AgentProblem:
        """Agent ``agent``'s problem in ``game`` with the others playing ``policy`` (a joint policy)."""
        pol = validate_policy(game, policy)
        view = game.agent_view(agent)
        return cls(
            rewards=np.asarray(view.rewards),
            transitions=np.asarray(view.transitions),
            gamma=game.gamma,
            nu=view.joint_other(pol),
            spec=spec,
        )

    @property
    def n_states(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def k(self) -> int:
        """The agent's own action count."""
        return int(self.rewards.shape[1])

    @property
    def n(self) -> int:
        """The others' joint action count."""
        return int(self.rewards.shape[2])

    @cached_property
    def family(self) -> SetFamily:
        """The set family of :mod:`are_ref.sets`."""
        return self.spec.set_family

    @cached_property
    def rows(self) -> Array:
        """(S·k·n, S) float64: the kernel's rows, one per (s, a, b) (a view of ``transitions``)."""
        return self.transitions.reshape(-1, self.transitions.shape[-1])

    @cached_property
    def supports(self) -> NDArray[np.bool_]:
        """(S, k, n, S) bool: P(s' | s, a, b) > 0."""
        return self.transitions > 0

    @cached_property
    def entropies(self) -> Array:
        """(S, k, n) float64: H(P(· | s, a, b))."""
        return shannon_entropy(self.transitions)

    @cached_property
    def env_ball(self) -> tuple[Array, Array] | None:
        """The environment's KL balls at ρ_env (:meth:`~are_ref.sets.SetFamily.env_ball`): base (S·k·n, S) or
        a shared (S,), radius (S·k·n,); None when the environment is off."""
        if self.spec.rho_env is None:
            return None
        return self.family.env_ball(self.rows, float(self.spec.rho_env))

    @property
    def effective_structure(self) -> str:
        """The structure the operators apply: ``"nominal"`` (both sources off), ``"pooled"`` (pooled with
        ρ_env > 0 and γ > 0; at ρ_env = 0 every charged row keeps d_ab = 0, the rectangular operator),
        ``"sequential"`` (both sources on; with one off it equals the rectangular one), else ``"rectangular"``."""
        spec = self.spec
        if not spec.interaction_on and not spec.environment_on:
            return "nominal"
        if spec.structure == "pooled" and spec.environment_on and spec.rho_env and self.gamma > 0:
            return "pooled"
        if spec.structure == "sequential" and spec.interaction_on and spec.environment_on:
            return "sequential"
        return "rectangular"
