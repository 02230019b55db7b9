"""The environment's worst case of every transition row against V (the inner problem of Eq. 9)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.operators.records import EnvironmentResult
from are_ref.problem import AgentProblem, check_spec
from are_ref.shared_cost import shared_cost_worst_case
from are_ref.spec import UncertaintySpec
from are_ref.worst_case import worst_case

__all__ = ["FAST_ENV_MIN_ENTRIES", "environment_worst_case", "problem_environment"]

Array = NDArray[np.float64]

#: Above this many entries (rows × next states) the environment worst case uses the shared-cost (moment) solver.
FAST_ENV_MIN_ENTRIES = 10_000  # (measured: the moment solver is faster than worst_case from ~10^4 entries)


def environment_worst_case(
    rewards: ArrayLike,
    transitions: ArrayLike,
    gamma: float,
    V: ArrayLike,
    spec: UncertaintySpec,
    *,
    radius: float | None | str = "spec",
    warm_multiplier: Array | None = None,
    fast: bool | None = None,
    ball: tuple[Array, Array] | None = None,
) -> EnvironmentResult:
    """Q_nom and Q̲ = R + γ min_{p ∈ U(P_ab, ρ_env)} p·V for every (s, a, b) (Eq. 9, each row in its own set).

    Parameters
    ----------
    rewards : (S, k, n); transitions : (S, k, n, S); gamma in [0, 1); V : (S,).
    spec : the family and ρ_env (``radius`` overrides ρ_env when given; None = off).
    warm_multiplier : (S, k, n) multipliers of a previous call (warm start of the shared-cost solver).
    fast : use the shared-cost solver :func:`~are_ref.shared_cost.shared_cost_worst_case` (every row shares the
        cost V: one matrix product of the kernel with a Chebyshev basis of V, then O(L) per row and Newton step;
        rows it cannot certify go to ``worst_case``). Default: when S·k·n·S ≥ :data:`FAST_ENV_MIN_ENTRIES`;
        otherwise :func:`~are_ref.worst_case.worst_case` row by row, batched.
    ball : the rows' KL balls at this radius (:attr:`are_ref.problem.AgentProblem.env_ball`), precomputed once
        per solve; None computes them here (:meth:`~are_ref.sets.SetFamily.env_ball`).

    The rows of the result (``p_bar``) are formed only when read.
    """
    check_spec(spec)
    fam = spec.set_family
    R = np.asarray(rewards, dtype=np.float64)
    P = np.asarray(transitions, dtype=np.float64)
    Vv = np.asarray(V, dtype=np.float64)
    rho = spec.rho_env if radius == "spec" else radius
    S = P.shape[0]
    rows = P.reshape(-1, S)
    use_fast = fast if fast is not None else rows.size >= FAST_ENV_MIN_ENTRIES
    if rho is None or gamma == 0.0 or not use_fast or not fam.base_is_nominal:
        q_nom = R + gamma * (P @ Vv)
    if rho is None or gamma == 0.0:
        nan = np.full(R.shape, np.nan)
        return EnvironmentResult(q_nom, q_nom, q_nom, P, nan)  # p_bar is the (read-only) kernel itself
    rho_f = float(rho)
    shape = R.shape
    if use_fast:
        # kl: the rows themselves at radius ρ; entropy: one uniform base shared by every row, radius
        # ρ + KL(P_ab ‖ u) (H(P_ab) − H(p) ≤ ρ ⇔ KL(p ‖ u) ≤ ρ + KL(P_ab ‖ u))
        base, r = ball if ball is not None else fam.env_ball(rows, rho_f)
        warm = None if warm_multiplier is None else np.asarray(warm_multiplier, dtype=np.float64).reshape(-1)
        sc = shared_cost_worst_case(Vv, base, r, warm_multiplier=warm, check=False)
        if fam.base_is_nominal:  # P·V from the same matrix product (the first Chebyshev moment)
            q_nom = R + gamma * sc.nominal.reshape(shape)
        return EnvironmentResult(
            q_nominal=q_nom,
            q_robust=R + gamma * sc.value.reshape(shape),
            q_robust_lower=R + gamma * np.minimum(sc.dual, sc.value).reshape(shape),
            rows=sc,
            multiplier=sc.multiplier.reshape(shape),
        )
    wc = worst_case(Vv, rows, rho_f, spec.family)
    return EnvironmentResult(
        q_nominal=q_nom,
        q_robust=R + gamma * wc.value.reshape(shape),
        q_robust_lower=R + gamma * np.minimum(wc.dual, wc.value).reshape(shape),
        rows=wc.p.reshape(P.shape),
        multiplier=wc.multiplier.reshape(shape),
    )


def problem_environment(problem: AgentProblem, V: Array, warm_multiplier: Array | None = None) -> EnvironmentResult:
    """:func:`environment_worst_case` of a prepared problem at its ρ_env, with the rows' balls built once."""
    P = problem.transitions
    fast = P.size >= FAST_ENV_MIN_ENTRIES
    ball = problem.env_ball if fast and problem.gamma != 0.0 else None
    return environment_worst_case(problem.rewards, P, problem.gamma, V, problem.spec,
                                  warm_multiplier=warm_multiplier, fast=fast, ball=ball)
