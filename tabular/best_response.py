r"""Robust best response: agent i's robust MDP against the others' nominal policies (``docs/formulation.md``; the
paper's Eq. 6, and Eq. 13 at fixed π_{−i}).

V_i^BR is the fixed point of the optimality operator T of :func:`are_ref.operators.optimise`. For every
structure but ``sequential`` (both sources on) T is a monotone γ-contraction. The iteration is value iteration
accelerated by policy evaluation (robust policy iteration; Puterman 1994 §6.4–6.5, Iyengar 2005): V_{k+1} is the
robust value of the policy greedy for V_k, and each step applies T once, which gives the residual
r_k = ‖T V_k − V_k‖∞. The stopping rule is the value-iteration one (Puterman Thm 6.3.1; QuantEcon's
``value_iteration``), with the operator's certified bracket width δ_k added:

.. math::  \gamma\, r_k + \delta_k < \varepsilon (1 - \gamma) / 2
           \;\Longrightarrow\; \|T V_k - V^*\|_\infty \le \frac{\gamma r_k + \delta_k}{1-\gamma} <
           \varepsilon / 2,

and with δ = 0 it reads r_k < ε(1 − γ)/(2γ). The operator's inner tolerance follows r_k down (it is never
loosened), and when the residual stops falling at the tightest inner tolerance the iteration stops with
``converged`` False: ε is then below what the operator can certify. The returned values are T V_k; the returned
policy is greedy for them, which makes it ε-optimal (‖V^σ − V*‖ ≤ ε). γ = 0 is legal (one sweep).

``sequential`` with both sources on: the operator need not contract and its max over x is a search (see
:mod:`are_ref.operators.sequential`), so the iteration is plain value iteration, ``converged`` means
r_k < ε(1 − γ)/(2γ) only, ``certified`` is False and ``error_bound`` is inf; the budget ends a non-convergent
run with the full residual history.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from are_ref.game import Game, validate_policy
from are_ref.operators import BellmanResult, is_contraction, optimise
from are_ref.problem import AgentProblem, validate_operator_inputs
from are_ref.spec import UncertaintySpec
from tabular.evaluate import check_agent, check_common, evaluate_arrays

__all__ = ["BestResponseArrays", "BestResponseResult", "best_response_arrays", "robust_best_response"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class BestResponseResult:
    """Agent i's robust best response to the others' policies.

    Attributes
    ----------
    policy : (S, A_i) float64
        A mixed policy greedy for ``values`` (ε-optimal when ``certified``).
    values : (S,) float64
        V_i^BR, within ``error_bound`` (< ε/2 when ``certified``) of the fixed point.
    iterations : int
        Applications of the optimality operator (policy-evaluation sweeps not counted).
    residuals : tuple[float, ...]
        r_k = ‖T V_k − V_k‖∞, one per iteration.
    converged : bool
        The stopping rule was met within ``max_iter``.
    certified : bool
        ``converged`` and the ε/2 bound holds (a contraction computed with certified brackets).
    error_bound : float
        (γ r + δ)/(1 − γ) at the last iteration (inf where no bound holds).
    agent : int
    spec : UncertaintySpec
    """

    policy: Array
    values: Array
    iterations: int
    residuals: tuple[float, ...]
    converged: bool
    certified: bool
    error_bound: float
    agent: int
    spec: UncertaintySpec


@dataclass(frozen=True)
class BestResponseArrays:
    """The end of :func:`best_response_arrays`'s loop (the fields of :class:`BestResponseResult` it computes).

    Attributes
    ----------
    policy : (S, A_i) float64        greedy for ``values``.
    values : (S,) float64            T V at the last iteration.
    residuals : tuple[float, ...]    r_k, one per iteration.
    converged, certified : bool      as in :class:`BestResponseResult`.
    error_bound : float              (γ r + δ)/(1 − γ) (inf where no bound holds).
    iterations : int                 optimality-operator applications.
    """

    policy: Array
    values: Array
    residuals: tuple[float, ...]
    converged: bool
    certified: bool
    error_bound: float
    iterations: int


def _scale(R: Array, gamma: float) -> float:
    return 1.0 + float(np.ptp(R)) / (1.0 - gamma)


def best_response_arrays(
    R: Array,
    P: Array,
    gamma: float,
    nu: Array,
    spec: UncertaintySpec,
    *,
    eps: float,
    max_iter: int,
    V0: Array | None = None,
) -> BestResponseArrays:
    """The best-response loop on agent-view arrays R (S, k, n), P (S, k, n, S), ν (S, n) (see the module
    docstring); the problem is prepared once and every sweep reuses it."""
    S = R.shape[0]
    V = np.zeros(S) if V0 is None else np.array(V0, dtype=np.float64)
    R, P, gamma, nu, V, _ = validate_operator_inputs(R, P, gamma, nu, V)  # once; the sweeps skip it
    problem = AgentProblem(R, P, gamma, nu, spec)
    contract = is_contraction(spec)
    scale = _scale(R, gamma)
    threshold = eps * (1.0 - gamma) / 2.0
    residuals: list[float] = []
    res: BellmanResult | None = None
    converged = certified = False
    bound = np.inf
    out = V
    its = 0
    stage_tol = 1e-6
    best_r = np.inf
    stalls = 0
    for k in range(1, max_iter + 1):
        its = k
        res = optimise(problem, V, tol=stage_tol, warm=res)
        r = float(np.max(np.abs(res.values - V)))
        delta = float(np.max(res.gap))
        residuals.append(r)
        out = res.values
        if contract and res.exact:
            bound = (gamma * r + delta) / (1.0 - gamma)
            if gamma * r + delta < threshold:
                converged = certified = True
                break
            # policy iteration converges superlinearly; when the residual stops falling it sits on the floor
            # set by the operator's certified bracket: tighten the inner tolerance, and at its floor stop and
            # say so
            if r < 0.5 * (1.0 + gamma) * best_r:
                stage_tol = float(np.clip(1e-3 * r / scale, 1e-12, stage_tol))
            elif stage_tol > 1e-12:
                stage_tol = max(1e-12, 1e-2 * stage_tol)
            else:
                stalls += 1
                if stalls >= 3:
                    break
        elif gamma * r < threshold:
            converged = True
            break
        best_r = min(best_r, r)
        if contract:
            # evaluate the greedy policy (nature's policy iteration) to a fraction of the current residual
            V = evaluate_arrays(R, P, gamma, nu, res.x, spec, tol=max(0.01 * r, 1e-14), max_iter=50,
                                V0=res.values, problem=problem).values
        else:
            V = res.values
    assert res is not None
    final = optimise(problem, out, tol=1e-12, warm=res)
    return BestResponseArrays(policy=final.x, values=out, residuals=tuple(residuals), converged=converged,
                              certified=certified, error_bound=bound if contract else np.inf, iterations=its)


def robust_best_response(
    game: Game,
    policy: Sequence[np.ndarray],
    agent: int,
    spec: UncertaintySpec,
    *,
    eps: float = 1e-8,
    max_iter: int = 10_000,
) -> BestResponseResult:
    """Agent ``agent``'s robust best response to the others' policies in ``policy`` (its own entry is ignored).

    Stops when γ r + δ < ε(1 − γ)/2 (r = ‖TV − V‖∞, δ the operator's certified bracket width), so that the
    returned values are within ε/2 of the fixed point and the returned greedy policy is ε-optimal; see the
    module docstring (and for ``sequential``, where no such bound holds).

    Args:
        game: the game.
        policy: N arrays (S, A_j); only the others' parts are used (they define ν = π_{−i}).
        agent: i in [0, N).
        spec: the uncertainty specification.
        eps: ε > 0.
        max_iter: optimality-operator applications at most.
    """
    check_common(game, spec, max_iter)
    pol = validate_policy(game, policy)
    i = check_agent(game, agent)
    if not (np.isfinite(eps) and eps > 0):
        raise ValueError(f"eps: must be positive, got {eps!r}")
    view = game.agent_view(i)
    nu = view.joint_other(pol)
    br = best_response_arrays(np.asarray(view.rewards), np.asarray(view.transitions), game.gamma, nu, spec,
                              eps=eps, max_iter=max_iter)
    return BestResponseResult(
        policy=br.policy,
        values=br.values,
        iterations=br.iterations,
        residuals=br.residuals,
        converged=br.converged,
        certified=br.certified,
        error_bound=br.error_bound,
        agent=i,
        spec=spec,
    )
