r"""The ``sequential`` operator: the environment conditioned on the worst-case perturbed play (Eq. 9–10).

.. math::   q^*(x) = \arg\min_{q \in U(\nu, \rho_{\text{int}})} x^\top Q_{\text{nom}}\, q, \qquad
            (T_x V)(s) = x^\top \underline{Q}(s)\, q^*(x).

Ties in the first stage (a constant cost xᵀQ_nom on the support, or a reachable argmin face, exactly as
:func:`~are_ref.worst_case.worst_case` classifies them) are broken against the agent: nature picks, among its
first-stage minimisers, the one minimising xᵀQ̲q (a lexicographic minimum; the face is again a KL ball, so this
is one more KL-ball solve). Evaluation is exact. The operator is not monotone (q* moves with V), so it need not
contract. The optimality form max_x xᵀQ̲q*(x) is not a concave problem (q*(x) is a non-linear function of x);
it is computed exactly where it reduces (k = 1; with a source off the dispatch of :mod:`are_ref.operators`
applies the rectangular operator) and otherwise by an honest search (:func:`sequential_search`): every vertex
and a simplex grid, then a pattern search from the three best points. Each candidate is evaluated exactly, so
the returned value is a value that the returned x achieves (a lower bound on the operator); ``upper`` holds the
certified bound max_a (Q_nom q̃)_a ≥ max_x min_q xᵀQ_nom q ≥ (TV)(s) at a feasible q̃, and ``exact`` is False.
With ``perturb_own`` the search runs over the joint action's set.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray

from are_ref.kl_ball import solve_kl_ball
from are_ref.operators.environment import problem_environment
from are_ref.operators.records import BellmanResult, finish_result
from are_ref.operators.rectangular import own_best
from are_ref.problem import AgentProblem
from are_ref.sets import get_family
from are_ref.spec import UncertaintySpec
from are_ref.worst_case import worst_case

__all__ = ["evaluate", "optimise", "sequential_rows", "sequential_search", "simplex_grid"]

Array = NDArray[np.float64]
Index = NDArray[np.intp]


def sequential_rows(
    Q_nom: Array, Q_rob: Array, x: Array, nu: Array, rho_int: float, family: str, perturb_own: bool
) -> tuple[Array, Array]:
    """The sequential evaluation for rows (B, k, n): q* = argmin of the nominal stage cost, ties against the
    agent; returns value = Σ w*·Q̲ (B,) and w* (B, k, n)."""
    B, k, n = Q_nom.shape
    if perturb_own:
        nom = (x[:, :, None] * nu[:, None, :]).reshape(B, k * n)
        c1 = Q_nom.reshape(B, k * n)
        c2 = Q_rob.reshape(B, k * n)
    else:
        nom = nu
        c1 = np.einsum("bkn,bk->bn", Q_nom, x)
        c2 = np.einsum("bkn,bk->bn", Q_rob, x)
    first = worst_case(c1, nom, rho_int, family)
    q = first.p.copy()
    tie = first.multiplier == 0.0
    if np.any(tie):
        ti = np.flatnonzero(tie)
        m, r = get_family(family).kl_ball(nom[ti], rho_int)
        supp = m > 0
        cmin = np.min(np.where(supp, c1[ti], np.inf), axis=1)
        face = supp & (c1[ti] == cmin[:, None])
        mass = np.sum(np.where(face, m, 0.0), axis=1)
        mf = np.where(face, m, 0.0) / mass[:, None]
        rf = np.maximum(r + np.log(mass), 0.0)
        second = solve_kl_ball(c2[ti], mf, rf)  # the face is again a KL ball
        q[ti] = second.p
    if perturb_own:
        w = q.reshape(B, k, n)
        return np.einsum("bkn,bkn->b", w, Q_rob), w
    w = x[:, :, None] * q[:, None, :]
    return np.einsum("bn,bn->b", c2, q), w


def simplex_grid(k: int, budget: int = 200) -> tuple[Array, int]:
    """All points of the simplex Δ_k with coordinates in (1/R)ℤ, R as large as keeps the count ≤ budget."""
    R = 1
    while math.comb(R + 1 + k - 1, k - 1) <= budget:
        R += 1
    pts = []
    for bars in itertools.combinations(range(R + k - 1), k - 1):
        prev = -1
        comp = []
        for bpos in (*bars, R + k - 1):
            comp.append(bpos - prev - 1)
            prev = bpos
        pts.append(comp)
    return np.asarray(pts, dtype=np.float64) / R, R


def sequential_search(
    Q_nom: Array, Q_rob: Array, nu: Array, spec: UncertaintySpec, warm_x: Array | None = None
) -> tuple[Array, Array]:
    """max_x of the sequential evaluation: every point of a simplex grid (vertices included) and ``warm_x``,
    then a pattern search (moves of mass h between two actions; h doubled after a success, quartered after a
    failure, down to 1e-8) from the three best. Returns x (S, k) and its exact value (S,)."""
    assert spec.rho_int is not None
    S, k, n = Q_nom.shape
    grid, resolution = simplex_grid(k, 200 if warm_x is None else 60)
    G = grid.shape[0]

    rho_int = float(spec.rho_int)

    def f(states: Index, X: Array) -> Array:
        val, _ = sequential_rows(Q_nom[states], Q_rob[states], X, nu[states], rho_int, spec.family,
                                  spec.perturb_own)
        return val

    st = np.repeat(np.arange(S), G)
    vals = f(st, np.tile(grid, (S, 1))).reshape(S, G)
    n_start = min(3, G)
    starts = np.argsort(-vals, axis=1)[:, :n_start]
    X = grid[starts].reshape(S * n_start, k)
    F = vals[np.arange(S)[:, None], starts].reshape(-1)
    rows = np.repeat(np.arange(S), n_start)
    h = np.full(rows.size, 0.5 / resolution)
    if warm_x is not None:
        X = np.concatenate([X, warm_x])
        F = np.concatenate([F, f(np.arange(S), warm_x)])
        rows = np.concatenate([rows, np.arange(S)])
        h = np.concatenate([h, np.full(S, 1e-3)])
        n_start += 1
    dirs = [(a, b) for a in range(k) for b in range(k) if a != b]
    h_max = h.copy()
    for _ in range(60):
        act = np.flatnonzero(h > 1e-8)
        if act.size == 0:
            break
        cand = []
        for a, b in dirs:
            step = np.minimum(h[act], X[act, b])
            Xn = X[act].copy()
            Xn[:, a] += step
            Xn[:, b] -= step
            cand.append(Xn)
        C = np.stack(cand, axis=1)
        D = len(dirs)
        fv = f(np.repeat(rows[act], D), C.reshape(-1, k)).reshape(act.size, D)
        j = np.argmax(fv, axis=1)
        best = fv[np.arange(act.size), j]
        imp = best > F[act] + 1e-14 * (1.0 + np.abs(F[act]))
        ii = act[imp]
        X[ii] = C[np.flatnonzero(imp), j[imp]]
        F[ii] = best[imp]
        h[ii] = np.minimum(2.0 * h[ii], h_max[ii])  # expand on success, shrink on failure
        h[act[~imp]] *= 0.25
    order = np.argsort(rows, kind="stable")
    Fr = F[order].reshape(S, n_start)
    Xr = X[order].reshape(S, n_start, k)
    jbest = np.argmax(Fr, axis=1)
    Xb = np.clip(Xr[np.arange(S), jbest], 0.0, None)
    Xb = Xb / Xb.sum(axis=1, keepdims=True)
    return Xb, f(np.arange(S), Xb)


def evaluate(problem: AgentProblem, V: Array, x: Array, *, warm: BellmanResult | None = None) -> BellmanResult:
    """Sequential T_x V at x (S, k): exact (see the module docstring)."""
    spec = problem.spec
    assert spec.rho_int is not None
    nan_s = np.full(problem.n_states, np.nan)
    envr = problem_environment(problem, V, None if warm is None else warm.env_multiplier)
    val, w = sequential_rows(envr.q_nominal, envr.q_robust, x, problem.nu, spec.rho_int, spec.family,
                             spec.perturb_own)
    return finish_result(problem.rewards, problem.gamma, V, x, w, envr, val, val.copy(), val.copy(), nan_s,
                         envr.multiplier, True)


def optimise(problem: AgentProblem, V: Array, *, warm: BellmanResult | None = None) -> BellmanResult:
    """Sequential TV: the search of :func:`sequential_search` (``exact`` False), or the fixed x when k = 1."""
    spec = problem.spec
    assert spec.rho_int is not None
    R, g, N = problem.rewards, problem.gamma, problem.nu
    S, k = problem.n_states, problem.k
    nan_s = np.full(S, np.nan)
    envr = problem_environment(problem, V, None if warm is None else warm.env_multiplier)
    Qr = envr.q_robust
    if k == 1:  # x is fixed
        X = np.ones((S, 1))
        val, w = sequential_rows(envr.q_nominal, Qr, X, N, spec.rho_int, spec.family, spec.perturb_own)
        return finish_result(R, g, V, X, w, envr, val, val.copy(), val.copy(), nan_s, envr.multiplier, True)
    X, val = sequential_search(envr.q_nominal, Qr, N, spec, None if warm is None else warm.x)
    val, w = sequential_rows(envr.q_nominal, Qr, X, N, spec.rho_int, spec.family, spec.perturb_own)
    # certified upper bound: max_x min_q xᵀ Q_nom q (environment off), bounded at a feasible q
    if spec.perturb_own:
        ub = own_best(envr.q_nominal, N, spec)[1]
    else:
        qf = w.sum(axis=1)
        ub = np.max(np.einsum("sab,sb->sa", envr.q_nominal, qf), axis=1)
    return finish_result(R, g, V, X, w, envr, val, np.maximum(ub, val), val.copy(), nan_s, envr.multiplier, False)
