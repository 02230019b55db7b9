r"""Robust policy evaluation: agent i's robust value V_i^π of a joint policy (``docs/formulation.md``, "The
solution concept"; the paper's Eq. 5 with π_i fixed).

V_i^π is the fixed point of the evaluation operator T_π of :func:`are_ref.operators.evaluate` (x = π_i(· | s)
held fixed, nature minimising over its sets). For every structure but ``sequential`` (with both sources on) T_π
is a monotone γ-contraction, and nature's problem against π is a minimising MDP with convex action sets, so the
iteration is *nature's policy iteration* (Newton's method on V = T_π V): at V_k take nature's response (q, P̄),
solve the linear system V_{k+1} = r_nat + γ P_nat V_{k+1} exactly, and repeat. Each sweep is checked by the
a-posteriori bound

.. math::  \|T_\pi V - V^\pi\|_\infty \le \frac{\gamma \|T_\pi V - V\|_\infty + \delta}{1 - \gamma},

δ the operator's certified bracket width (rounding, the pooled multiplier search), and the iteration stops when
it is ≤ ``tol``; the returned values are T_π V. When the residual stops falling (eight sweeps without falling
below (1 + γ)/2 of its best) the tolerance is below what the operator can certify, and the iteration stops with
``converged`` False. For ``sequential`` the operator need not contract: plain fixed-point iteration,
``converged`` means ‖T_π V − V‖∞ ≤ tol (1 − γ) and ``error_bound`` is inf (no guarantee).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from are_ref.game import Game, validate_policy
from are_ref.operators import BellmanResult, evaluate, is_contraction
from are_ref.problem import AgentProblem, validate_operator_inputs
from are_ref.spec import UncertaintySpec

__all__ = ["EvaluationLoop", "EvaluationResult", "check_agent", "check_common", "evaluate_arrays", "robust_evaluate"]

Array = NDArray[np.float64]

#: Above this many states nature's linear system is solved by fixed-policy iteration instead of LU.
DIRECT_SOLVE_MAX_STATES = 1500


@dataclass(frozen=True)
class EvaluationResult:
    """Agent i's robust value of a joint policy, with nature's worst case.

    Attributes
    ----------
    values : (S,) float64
        V_i^π (within ``error_bound`` of the fixed point when ``converged``).
    q : (S, A_{−i}) float64
        Nature's distribution of the others' joint action at the last sweep.
    w : (S, A_i, A_{−i}) float64
        The perturbed joint play (x ⊗ q, or nature's joint distribution with ``perturb_own``).
    p_bar : (S, A_i, A_{−i}, S) float64
        Nature's transition rows.
    residual : float
        ‖T_π V − V‖∞ at the last sweep.
    error_bound : float
        Certified bound on ‖values − V_i^π‖∞ (inf where the operator need not contract).
    iterations : int
        Operator applications.
    converged : bool
        Whether the stopping rule was met within ``max_iter``.
    agent : int
    spec : UncertaintySpec
    """

    values: Array
    q: Array
    w: Array
    p_bar: Array
    residual: float
    error_bound: float
    iterations: int
    converged: bool
    agent: int
    spec: UncertaintySpec


def check_agent(game: Game, agent: int) -> int:
    """Validate an agent index (ValueError naming the range)."""
    bad = isinstance(agent, bool) or not isinstance(agent, int | np.integer)
    if bad or not 0 <= int(agent) < game.n_agents:
        raise ValueError(f"agent: must be an integer in [0, {game.n_agents}), got {agent!r}")
    return int(agent)


def check_common(game: Game, spec: UncertaintySpec, max_iter: int) -> None:
    if not isinstance(game, Game):
        raise ValueError(f"game: must be an are_ref.Game, got {type(game).__name__}")
    if not isinstance(spec, UncertaintySpec):
        raise ValueError(f"spec: must be an UncertaintySpec, got {type(spec).__name__}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"max_iter: must be an integer >= 1, got {max_iter!r}")


def _nature_values(R: Array, gamma: float, res: BellmanResult) -> Array:
    """The value of nature's fixed response (q, P̄) at the agent's x: V = r + γ P V, solved exactly."""
    w = res.w
    r = np.einsum("sab,sab->s", w, R)
    Pn = np.einsum("sab,sabt->st", w, res.p_bar)
    S = r.shape[0]
    if gamma == 0.0:
        return r
    if S <= DIRECT_SOLVE_MAX_STATES:
        return np.asarray(np.linalg.solve(np.eye(S) - gamma * Pn, r), dtype=np.float64)
    V = res.values.copy()
    for _ in range(100_000):
        Vn = r + gamma * (Pn @ V)
        if np.max(np.abs(Vn - V)) <= 1e-14 * (1.0 + np.max(np.abs(Vn))):
            return Vn
        V = Vn
    return V


@dataclass(frozen=True)
class EvaluationLoop:
    """The end of :func:`evaluate_arrays`'s loop.

    Attributes
    ----------
    operator : BellmanResult
        The last operator application (nature's response at the returned values).
    values : (S,) float64
        T_π V at the last sweep.
    residual : float
        ‖T_π V − V‖∞ at the last sweep.
    error_bound : float
        (γ r + δ)/(1 − γ) (inf where the operator need not contract).
    iterations : int
        Operator applications.
    converged : bool
        The stopping rule was met.
    """

    operator: BellmanResult
    values: Array
    residual: float
    error_bound: float
    iterations: int
    converged: bool


def evaluate_arrays(
    R: Array,
    P: Array,
    gamma: float,
    nu: Array,
    x: Array,
    spec: UncertaintySpec,
    *,
    tol: float,
    max_iter: int,
    V0: Array | None = None,
    problem: AgentProblem | None = None,
) -> EvaluationLoop:
    """The evaluation loop on agent-view arrays R (S, k, n), P (S, k, n, S), ν (S, n), x (S, k) (see the module
    docstring). ``problem``: the same arrays already prepared (:class:`~are_ref.problem.AgentProblem`, validated
    once by a caller that loops); R, P, γ and ν are then not read again."""
    S = R.shape[0]
    V = np.zeros(S) if V0 is None else np.array(V0, dtype=np.float64)
    if problem is None:
        R, P, gamma, nu, V, x_checked = validate_operator_inputs(R, P, gamma, nu, V, x)  # once; the sweeps skip it
        assert x_checked is not None
        x = x_checked
        problem = AgentProblem(R, P, gamma, nu, spec)
    else:
        x = np.asarray(x, dtype=np.float64)
        R, gamma = problem.rewards, problem.gamma
    contract = is_contraction(spec)
    res: BellmanResult | None = None
    residual = np.inf
    bound = np.inf
    newton = contract
    best_res = np.inf
    stalls = 0
    for it in range(1, max_iter + 1):
        res = evaluate(problem, V, x, tol=min(1e-13, tol), warm=res)
        residual = float(np.max(np.abs(res.values - V)))
        delta = float(np.max(res.gap))
        if contract:
            bound = (gamma * residual + delta) / (1.0 - gamma)
            if bound <= tol:
                return EvaluationLoop(res, res.values, residual, bound, it, True)
            # a contraction's residual falls at least by γ per sweep; when it stops falling it sits on the
            # rounding floor (tol is below what the operator can certify): stop and say so
            stalls = stalls + 1 if residual > 0.5 * (1.0 + gamma) * best_res else 0
            if stalls >= 8:
                return EvaluationLoop(res, res.values, residual, bound, it, False)
        elif residual <= tol * (1.0 - gamma):
            return EvaluationLoop(res, res.values, residual, np.inf, it, True)
        if newton:
            Vn = _nature_values(R, gamma, res)
            # safeguard: Newton must not make things worse than a plain sweep would
            if not np.all(np.isfinite(Vn)) or residual > 0.9 * best_res:
                newton = residual < best_res
                Vn = res.values
            V = Vn
        else:
            V = res.values
        best_res = min(best_res, residual)
    assert res is not None
    return EvaluationLoop(res, res.values, residual, bound if contract else np.inf, max_iter, False)


def robust_evaluate(
    game: Game,
    policy: Sequence[np.ndarray],
    agent: int,
    spec: UncertaintySpec,
    *,
    tol: float = 1e-10,
    max_iter: int = 10_000,
) -> EvaluationResult:
    """Agent ``agent``'s robust value V_i^π of the joint policy ``policy`` under ``spec`` (every structure,
    family and source switch, ``perturb_own`` on or off).

    Args:
        game: the game.
        policy: N arrays, ``policy[j]`` of shape (S, A_j) with rows in the simplex.
        agent: i in [0, N).
        spec: the uncertainty specification.
        tol: target accuracy of the values (sup norm); see the module docstring for the rule.
        max_iter: operator applications at most.

    Returns:
        :class:`EvaluationResult`; ``converged`` False (with the residual) when the budget runs out.
    """
    check_common(game, spec, max_iter)
    pol = validate_policy(game, policy)
    i = check_agent(game, agent)
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol: must be positive, got {tol!r}")
    view = game.agent_view(i)
    nu = view.joint_other(pol)
    loop = evaluate_arrays(np.asarray(view.rewards), np.asarray(view.transitions), game.gamma, nu, pol[i], spec,
                           tol=tol, max_iter=max_iter)
    res = loop.operator
    return EvaluationResult(
        values=loop.values,
        q=res.q,
        w=res.w,
        p_bar=res.p_bar,
        residual=loop.residual,
        error_bound=loop.error_bound,
        iterations=loop.iterations,
        converged=loop.converged,
        agent=i,
        spec=spec,
    )
