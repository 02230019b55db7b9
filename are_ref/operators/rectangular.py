r"""The nominal and the ``rectangular`` operators (the product of the two sets; Eq. 5/6 with both minima independent).

.. math::   (TV)(s) = \max_{x \in \Delta} \min_{q \in U(\nu(s), \rho_{\text{int}})} x^\top \underline{Q}(s)\, q,

the environment rows by :func:`~are_ref.operators.environment.environment_worst_case`, the max-min by
:func:`~are_ref.stage_polish.stage_max_min`. A γ-contraction (monotone and T(V + c) = TV + γc), with mixed x.
``perturb_own``: one worst case over the joint action (evaluation); the optimum where the family puts it
(:func:`own_best`). Nominal (both sources off): (T_x V)(s) = xᵀ Q_nom(s) ν(s).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.operators.environment import problem_environment
from are_ref.operators.records import BellmanResult, finish_result
from are_ref.problem import AgentProblem, validate_operator_inputs
from are_ref.spec import UncertaintySpec
from are_ref.stage_polish import stage_max_min
from are_ref.worst_case import worst_case

__all__ = ["evaluate", "interaction_worst_case", "nominal_operator", "optimise", "own_best"]

Array = NDArray[np.float64]


def nominal_operator(
    rewards: ArrayLike,
    transitions: ArrayLike,
    gamma: float,
    nu: ArrayLike,
    V: ArrayLike,
    x: ArrayLike | None = None,
    *,
    check: bool = True,
) -> BellmanResult:
    """The nominal Bellman operator of agent i (both sources off; Eq. 3 with the others' policies fixed).

    (T_x V)(s) = xᵀ Q_nom(s) ν(s) for a given x (S, k); (TV)(s) = max_a (Q_nom(s) ν(s))_a (the first maximising
    pure action) when ``x`` is None. Shapes: rewards (S, k, n), transitions (S, k, n, S), nu (S, n), V (S,).
    """
    R, P, g, N, Vv, X = validate_operator_inputs(rewards, transitions, gamma, nu, V, x, check)
    S, k, n = R.shape
    Q = R + g * (P @ Vv)
    pay = np.einsum("sab,sb->sa", Q, N)
    if X is None:
        a = np.argmax(pay, axis=1)
        X = np.zeros((S, k))
        X[np.arange(S), a] = 1.0
    val = np.einsum("sa,sa->s", X, pay)
    w = X[:, :, None] * N[:, None, :]
    nan = np.full(S, np.nan)
    return BellmanResult(val, val.copy(), val.copy(), X, N.copy(), w, P, Q, nan,
                         np.full(R.shape, np.nan), True)


def interaction_worst_case(
    pay_joint: Array, x: Array, nu: Array, rho_int: float | None, family: str, perturb_own: bool
) -> tuple[Array, Array, Array]:
    """min over nature's interaction set of Σ w·pay, w the perturbed joint play.

    pay_joint (B, k, n); x (B, k); nu (B, n). Returns value (B,) (attained), dual (B,) (certified lower bound),
    w (B, k, n).
    """
    B, k, n = pay_joint.shape
    if rho_int is None:
        w = x[:, :, None] * nu[:, None, :]
        val = np.einsum("bkn,bkn->b", pay_joint, w)
        return val, val, w
    if perturb_own:
        nom = (x[:, :, None] * nu[:, None, :]).reshape(B, k * n)
        wc = worst_case(pay_joint.reshape(B, k * n), nom, rho_int, family)
        return wc.value, np.minimum(wc.dual, wc.value), wc.p.reshape(B, k, n)
    c = np.einsum("bkn,bk->bn", pay_joint, x)
    wc = worst_case(c, nu, rho_int, family)
    return wc.value, np.minimum(wc.dual, wc.value), x[:, :, None] * wc.p[:, None, :]


def own_best(Q: Array, nu: Array, spec: UncertaintySpec) -> tuple[Array, Array, Array]:
    """perturb_own optimality on the joint action (rectangular), where the family puts it
    (:attr:`~are_ref.sets.SetFamily.perturb_own_optimum`): kl → the best pure action; entropy → the uniform x.
    Q (S, k, n), nu (S, n); returns x (S, k), its value (S,) and nature's joint play w (S, k, n)."""
    assert spec.rho_int is not None
    S, k, n = Q.shape
    if spec.set_family.perturb_own_optimum == "pure":
        # a pure action a faces U(e_a ⊗ ν): nature perturbs ν alone, in the family's own set
        wc = worst_case(Q.reshape(S * k, n), np.repeat(nu, k, axis=0), spec.rho_int, spec.family)
        vals = wc.value.reshape(S, k)
        a = np.argmax(vals, axis=1)
        X = np.zeros((S, k))
        X[np.arange(S), a] = 1.0
    else:
        X = np.full((S, k), 1.0 / k)
    val, _, w = interaction_worst_case(Q, X, nu, spec.rho_int, spec.family, True)
    return X, val, w


def evaluate(problem: AgentProblem, V: Array, x: Array, *, warm: BellmanResult | None = None) -> BellmanResult:
    """Rectangular T_x V at x (S, k): min over U_int of xᵀ Q̲ q (or over the joint action, ``perturb_own``)."""
    spec = problem.spec
    R, g, N = problem.rewards, problem.gamma, problem.nu
    nan_s = np.full(problem.n_states, np.nan)
    envr = problem_environment(problem, V, None if warm is None else warm.env_multiplier)
    v_hi, v_lo, w = interaction_worst_case(envr.q_robust, x, N, spec.rho_int, spec.family, spec.perturb_own)
    # the environment's certified lower bound enters the lower bracket (monotone, 1-Lipschitz)
    lower = v_lo - envr.gap
    return finish_result(R, g, V, x, w, envr, lower, v_hi, v_hi.copy(), nan_s, envr.multiplier, True)


def optimise(problem: AgentProblem, V: Array, *, tol: float, warm: BellmanResult | None = None) -> BellmanResult:
    """Rectangular TV: the stage max-min of Q̲ against U_int, certified (:func:`stage_max_min`)."""
    spec = problem.spec
    R, g, N = problem.rewards, problem.gamma, problem.nu
    nan_s = np.full(problem.n_states, np.nan)
    envr = problem_environment(problem, V, None if warm is None else warm.env_multiplier)
    Qr = envr.q_robust
    int_trivial = (not spec.interaction_on) or (problem.n == 1 and not spec.perturb_own)
    if int_trivial:
        sb = stage_max_min(Qr, N, None, spec.family)
        w = sb.x[:, :, None] * N[:, None, :]
        return finish_result(R, g, V, sb.x, w, envr, sb.value - envr.gap, sb.upper, sb.value, nan_s,
                             envr.multiplier, True)
    if spec.perturb_own:
        X, val, w = own_best(Qr, N, spec)
        return finish_result(R, g, V, X, w, envr, val - envr.gap, val.copy(), val.copy(), nan_s,
                             envr.multiplier, True)
    sb = stage_max_min(Qr, N, spec.rho_int, spec.family, warm_x=None if warm is None else warm.x, gap_target=tol)
    w = sb.x[:, :, None] * sb.q[:, None, :]
    return finish_result(R, g, V, sb.x, w, envr, sb.value - envr.gap, sb.upper, sb.value, nan_s,
                         envr.multiplier, True)
