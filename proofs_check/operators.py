r"""Robust Bellman operators of one agent, written out for the audit (independently of ``are_ref.bellman``).

The audit must be able to look inside each structure of ``docs/formulation.md`` (nature's chosen perturbation,
the set a point lies in, a fixed nature strategy's value), so it carries its own short, vectorised
implementation of the three structures, built only on the exact inner solvers :func:`are_ref.worst_case` and
:func:`are_ref.solve_stage` (the agent's problem itself is :class:`are_ref.problem.AgentProblem`, the set
families :mod:`are_ref.sets`). The tests check the two against the project's :mod:`are_ref.operators`.

Agent i at state s plays x ∈ Δ(A_i) (k own actions); the others' nominal joint play is ν(· | s) on n joint
actions b. With

.. math::

    Q_{nom}(s, a) = R_i(s, a) + \gamma P(\cdot \mid s, a) \cdot V, \qquad
    \underline{Q}(s, a) = R_i(s, a) + \gamma \min_{p \in U_{env}(P(\cdot \mid s, a))} p \cdot V,

the operators of the paper's Eq. 6 under each structure are (``T_x`` with x held fixed is robust policy
evaluation; ``T = max_x T_x`` is the paper's operator):

- rectangular (the product set U_G):  (T_x V)(s) = min_{q ∈ U_int(ν)} xᵀ Q̲(s) q;
- sequential (Eq. 9–10, "conditioned on the worst-case perturbed policy"):
  q*(x) = argmin_{q ∈ U_int} xᵀ Q_nom(s) q, then (T_x V)(s) = xᵀ Q̲(s) q*;
- pooled (Eq. 9 as a conditional entropy): one budget Σ_a w(a) d_a(P̄_a) ≤ ρ_env, w = x ⊗ q, with
  d_a = KL(P̄_a ‖ P_a) (kl) or [H(P_a) − H(P̄_a)]₊ (entropy). By Lagrange duality (the nature problem is
  convex in (q, y = w ⊗ P̄) through the perspective),

  .. math::

      (T_x V)(s) = \max_{\lambda \ge 0} \Big[\min_{q \in U_{int}} x^\top \Phi(\lambda) q - \lambda
      \rho_{env}\Big], \quad \Phi_a(\lambda) = R_i(s, a) + \min_p \big(\gamma p \cdot V + \lambda d_a(p)\big),

  with Φ in closed form: kl: γ min V − λ log E_{P_a} e^{−γ(V − min V)/λ}; entropy: the Gibbs row g ∝ e^{−γV/λ}
  where H(g) ≤ H(P_a), else the radius-0 entropy worst case. The dual in λ is concave and is maximised by
  golden-section search in log λ; a primal point (q at λ*, and the rows at the two multipliers that
  bracket the budget, mixed to meet it) is feasible, so every pooled value comes with a bracket
  [dual, primal].

The optimal operator ``T = max_x T_x`` is exact for rectangular (:func:`solve_stage`, certified by its duality
gap) and for k = 1; for sequential and pooled it is the maximum over a fixed grid of mixed actions
(:func:`simplex_grid`), itself a well-defined operator (a maximum of the ``T_x``).

Every function takes value functions as a batch ``V`` of shape ``(B, S)`` and returns ``(B, S)`` arrays.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from are_ref.problem import AgentProblem
from are_ref.sets import FAMILIES
from are_ref.stage import solve_stage
from proofs_check.repair import SafeWorstCase, safe_worst_case

__all__ = [
    "AUDIT_FAMILIES",
    "AgentProblem",
    "OperatorValue",
    "NatureChoice",
    "simplex_grid",
    "q_nominal",
    "env_worst",
    "int_worst",
    "rect_eval",
    "rect_opt",
    "seq_eval",
    "pooled_phi",
    "radius0_worst",
    "pooled_eval",
    "grid_opt",
    "apply_operator",
    "evaluate_strategy",
    "robust_evaluation",
    "fixed_point",
    "FixedPoint",
    "env_divergence",
    "safe_worst_case",
    "SafeWorstCase",
    "budget_dual",
    "feasible_env_choice",
]

Array = NDArray[np.float64]

#: The families the audit reads, in the order its readings have always listed them (kl, then entropy).
AUDIT_FAMILIES: tuple[str, ...] = tuple(sorted(FAMILIES, reverse=True))

#: golden-section iterations on log λ (the bracket shrinks by 0.618 per iteration: 1e-10 of its width)
GOLDEN_ITERS = 48
_GOLD = (np.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class NatureChoice:
    """A stationary choice of nature at every state (and for every value function of a batch).

    Attributes:
        q: the others' perturbed joint play, shape (B, S, n).
        pbar: perturbed transition rows, shape (B, S, k, n, S).
    """

    q: Array
    pbar: Array


@dataclass(frozen=True)
class OperatorValue:
    """(T V) for a batch of value functions, with a bound on its numerical error.

    Attributes:
        value: shape (B, S).
        error: shape (B,), a bound on |computed − exact| over the states (certified where the solver
            certifies; for the grid operators of sequential/pooled it bounds the solver error of the grid
            operator itself).
        choice: nature's choice behind the value (None for the optimal operators).
        x: the agent's maximising mixed action (B, S, k), for the rectangular optimal operator; else None.
    """

    value: Array
    error: Array
    choice: NatureChoice | None = None
    x: Array | None = None


def simplex_grid(k: int, resolution: int) -> Array:
    """All points of Δ_k with coordinates in multiples of 1/resolution.

    Shape (G, k) with G = C(resolution + k − 1, k − 1).
    """
    if k == 1:
        return np.ones((1, 1))
    pts = []
    for c in itertools.combinations(range(resolution + k - 1), k - 1):
        bars = (-1, *c, resolution + k - 1)
        pts.append([bars[j + 1] - bars[j] - 1 for j in range(k)])
    return np.asarray(pts, dtype=np.float64) / resolution


def _batch(V: Array) -> Array:
    V = np.asarray(V, dtype=np.float64)
    if V.ndim != 2:
        raise ValueError(f"V must have shape (B, S), got {V.shape}")
    return V


def q_nominal(prob: AgentProblem, V: Array) -> Array:
    """Q_nom(s, a_i, b) = R + γ P·V for each value function: shape (B, S, k, n)."""
    V = _batch(V)
    return prob.rewards[None] + prob.gamma * np.einsum("skbt,Bt->Bskb", prob.transitions, V)


def env_divergence(prob: AgentProblem, pbar: Array) -> Array:
    """d_a(P̄_a) of the environment family, shape (B, S, k, n): KL(P̄ ‖ P) or [H(P) − H(P̄)]₊
    (:meth:`~are_ref.sets.SetFamily.pooled_divergence`)."""
    return prob.family.pooled_divergence(pbar, prob.transitions[None])


def env_worst(
    prob: AgentProblem, V: Array, radius: Array | float | None = None
) -> tuple[Array, Array, Array]:
    """Q̲ = R + γ min_{p ∈ U_env(P_a)} p·V per joint action (the row-wise set).

    ``radius`` overrides ρ_env (broadcast to (B, S, k, n)); None uses the spec (source off: P itself).

    Returns Q̲ (B, S, k, n), P̄ (B, S, k, n, S) and the error bound γ·max gap (B,).
    """
    V = _batch(V)
    B, S = V.shape
    rho = prob.spec.rho_env if radius is None else radius
    if rho is None:
        pbar = np.broadcast_to(prob.transitions[None], (B, *prob.transitions.shape)).copy()
        return q_nominal(prob, V), pbar, np.zeros(B)
    costs = np.broadcast_to(V[:, None, None, None, :], (B, S, prob.k, prob.n, S))
    res = safe_worst_case(costs, prob.transitions[None], rho, prob.spec.family)
    q_low = prob.rewards[None] + prob.gamma * res.value
    err = prob.gamma * np.max(np.abs(res.gap).reshape(B, -1), axis=1)
    return q_low, res.p, err


def int_worst(prob: AgentProblem, costs: Array) -> tuple[Array, Array, Array]:
    """min_{q ∈ U_int(ν(s))} c(s)·q for costs of shape (..., S, n): value (..., S), q (..., S, n), gap
    (...)."""
    c = np.asarray(costs, dtype=np.float64)
    lead = c.shape[:-2]
    if prob.spec.rho_int is None:
        q = np.broadcast_to(prob.nu, c.shape).copy()
        return np.sum(c * q, axis=-1), q, np.zeros(lead)
    res = safe_worst_case(c, prob.nu, prob.spec.rho_int, prob.spec.family)
    gap = np.max(np.abs(res.gap), axis=-1) if res.gap.ndim else np.abs(res.gap)
    return res.value, res.p, np.asarray(gap)


def _mix(x: Array, Q: Array) -> Array:
    """xᵀQ per state: x (…, S, k), Q (B, S, k, n) → (B, S, n) (x broadcast over B)."""
    return np.einsum("...sk,...skb->...sb", x, Q)


def rect_eval(prob: AgentProblem, x: Array, V: Array) -> OperatorValue:
    """Rectangular T_x: min_{q ∈ U_int} xᵀ Q̲ q, with nature's choice (q, P̄)."""
    q_low, pbar, err = env_worst(prob, V)
    val, q, gap = int_worst(prob, _mix(x, q_low))
    return OperatorValue(val, err + gap.reshape(len(err), -1).max(axis=1), NatureChoice(q, pbar))


def rect_opt(prob: AgentProblem, V: Array) -> OperatorValue:
    """Rectangular T = max_x min_q xᵀ Q̲ q (:func:`solve_stage`, certified by its duality gap)."""
    q_low, _, err = env_worst(prob, V)
    if prob.spec.rho_int is None:
        pay = np.einsum("Bskb,sb->Bsk", q_low, prob.nu)
        x = np.eye(prob.k)[np.argmax(pay, axis=-1)]
        return OperatorValue(pay.max(axis=-1), err, x=x)
    with np.errstate(all="ignore"):  # the inner solver's safeguarded steps may overflow harmlessly
        res = solve_stage(q_low, prob.nu[None], prob.spec.rho_int, prob.spec.family)
    gap = np.max(np.abs(res.gap), axis=1)
    return OperatorValue(res.value, err + gap, x=res.x)


def seq_eval(prob: AgentProblem, x: Array, V: Array) -> OperatorValue:
    """Sequential T_x: q* = argmin_{q ∈ U_int} xᵀ Q_nom q, then xᵀ Q̲ q*.

    x has shape (S, k) or (G, S, k) (a grid of own plays; the result is then (B, G, S)).
    """
    V = _batch(V)
    q_nom = q_nominal(prob, V)
    q_low, pbar, err = env_worst(prob, V)
    if x.ndim == 3:
        c_nom = np.einsum("gsk,Bskb->Bgsb", x, q_nom)
        _, qs, gap = int_worst(prob, c_nom)
        val = np.einsum("gsk,Bskb,Bgsb->Bgs", x, q_low, qs)
        return OperatorValue(val, err + gap.reshape(len(err), -1).max(axis=1))
    _, qs, gap = int_worst(prob, _mix(x, q_nom))
    val = np.einsum("sk,Bskb,Bsb->Bs", x, q_low, qs)
    return OperatorValue(val, err + gap.reshape(len(err), -1).max(axis=1), NatureChoice(qs, pbar))


# ----------------------------------------------------------------------------------------------------------
# pooled


def pooled_phi(
    prob: AgentProblem, V: Array, lam: Array, radius0: tuple[Array, Array] | None = None
) -> tuple[Array, Array]:
    """φ_a(λ) = min_p γ p·V + λ d_a(p) and its minimiser, per joint action.

    V (B, S); λ ≥ 0 broadcastable to (B, S, k, n). The family's set at radius 0 is the KL ball
    {p : KL(p ‖ m) ≤ r₀} around its base m (:meth:`~are_ref.sets.SetFamily.kl_ball`; kl: m = P_a, r₀ = 0;
    entropy: m = u, r₀ = KL(P_a ‖ u)), and d_a(p) = [KL(p ‖ m) − r₀]₊. So φ is the Gibbs row g ∝ m e^{−γV/λ},
    φ = min γV − λ log E_m e^{−γ(V − min V)/λ} − λ r₀, where KL(g ‖ m) ≥ r₀ (always for kl; H(g) ≤ H(P_a) for
    entropy), else the radius-0 worst case; at λ = 0, m restricted to the argmin of V. ``radius0``: the
    precomputed values and rows of the radius-0 worst case (:func:`radius0_worst`), which do not depend on λ.

    Returns φ (B, S, k, n) (without R) and P̄ (B, S, k, n, S).
    """
    V = _batch(V)
    B, S = V.shape
    shape = (B, S, prob.k, prob.n)
    lam = np.broadcast_to(np.asarray(lam, dtype=np.float64), shape)
    m_base, r0 = prob.family.kl_ball(prob.transitions, 0.0)  # (S, k, n, S'), (S, k, n)
    m = m_base[None]
    gv = prob.gamma * V  # (B, S')
    gvv = np.broadcast_to(gv[:, None, None, None, :], (*shape, S))
    pos = lam > 0
    safe = np.where(pos, lam, 1.0)[..., None]
    supp = np.broadcast_to(m > 0, (*shape, S))
    vmin = np.min(np.where(supp, gvv, np.inf), axis=-1)  # min over the support of each base
    z = np.where(supp, gvv - vmin[..., None], 0.0)  # ≥ 0 on the support
    with np.errstate(under="ignore"):
        b = -z / safe
        e = np.where(supp, np.exp(b), 0.0)
    lse = np.log1p(np.sum(np.where(supp, m * np.expm1(b), 0.0), axis=-1))  # log E_m e^{b}, E_m e^b − 1 ∈ (−1, 0]
    g = m * e
    g = g / g.sum(axis=-1, keepdims=True)
    kl_g = np.sum(np.where(supp, g * b, 0.0), axis=-1) - lse  # KL(g ‖ m) = E_g[b] − log E_m e^b
    phi_g = vmin - lam * lse - lam * r0[None]
    use_g = pos & ((r0[None] <= 0.0) | (kl_g >= r0[None]))
    if np.all(use_g | ~pos):
        phi, pbar = phi_g, g
    else:
        v0, p0 = radius0_worst(prob, V) if radius0 is None else radius0
        phi = np.where(use_g, phi_g, v0)
        pbar = np.where(use_g[..., None], g, p0)
    # λ = 0: the minimum of γV over the base's support (the entropy set may leave the support of P_a)
    arg = supp & (z <= 0.0)
    p_min = np.where(arg, m, 0.0)
    p_min = p_min / p_min.sum(axis=-1, keepdims=True)
    return np.where(pos, phi, vmin), np.where(pos[..., None], pbar, p_min)


def radius0_worst(prob: AgentProblem, V: Array) -> tuple[Array, Array]:
    """min_{p ∈ U(P_a, 0)} γ p·V per joint action: values (B, S, k, n) and rows (B, S, k, n, S)."""
    V = _batch(V)
    B, S = V.shape
    costs = np.broadcast_to((prob.gamma * V)[:, None, None, None, :], (B, S, prob.k, prob.n, S))
    res = safe_worst_case(costs, prob.transitions[None], 0.0, prob.spec.family)
    return res.value, res.p


def _radius0_if_capped(prob: AgentProblem, V: Array) -> tuple[Array, Array] | None:
    """:func:`radius0_worst` where some row's radius-0 ball has r₀ > 0 (the Gibbs row can then be capped), else
    None (kl: the Gibbs row always pays into the budget)."""
    return radius0_worst(prob, V) if bool(np.any(prob.family.kl_ball(prob.transitions, 0.0)[1] > 0)) else None


def _golden_max(
    f: Callable[[Array], Array], lo: Array, hi: Array, iters: int = GOLDEN_ITERS
) -> tuple[Array, Array]:
    """Vectorised golden-section maximisation of unimodal f on [lo, hi] (elementwise). Returns (u*, f(u*))."""
    a, b = lo.copy(), hi.copy()
    c = b - _GOLD * (b - a)
    d = a + _GOLD * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        left = fc >= fd  # maximum in [a, d]
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        new_c = b - _GOLD * (b - a)
        new_d = a + _GOLD * (b - a)
        c_next = np.where(left, new_c, d)
        d_next = np.where(left, c, new_d)
        fc_keep = np.where(left, np.nan, fd)
        fd_keep = np.where(left, fc, np.nan)
        # one new evaluation per element: at new_c (left) or new_d (right)
        probe = np.where(left, new_c, new_d)
        fp = f(probe)
        fc = np.where(left, fp, fc_keep)
        fd = np.where(left, fd_keep, fp)
        c, d = c_next, d_next
    best = np.where(fc >= fd, c, d)
    return best, np.maximum(fc, fd)


def budget_dual(
    prob: AgentProblem,
    V: Array,
    x: Array,
    q_fixed: Array | None,
    w_ratio: Array | None,
) -> tuple[Array, Array, Array, Array]:
    """max_λ of the pooled Lagrangian dual for fixed own play x (S, k).

    With ``q_fixed`` None: nature also picks q (the pooled operator). With ``q_fixed`` (B, S, n) and
    ``w_ratio`` (B, S, k, n) = w'(a)/w(a): the environment problem min Σ w (R + γP̄V) s.t. Σ w' d ≤ ρ (used by
    the union bound), each row at multiplier λ·w_ratio.

    Returns the dual value (B, S), λ* (B, S), q at λ* (B, S, n) and P̄ at λ* (B, S, k, n, S).
    """
    V = _batch(V)
    B, S = V.shape
    rho = float(prob.spec.rho_env)  # type: ignore[arg-type]
    spread = prob.gamma * (V.max(axis=1) - V.min(axis=1))
    scale = np.where(spread > 0, spread, 1.0)[:, None] * np.ones((1, S))
    ratio = np.ones((B, S, prob.k, prob.n)) if w_ratio is None else w_ratio

    radius0 = _radius0_if_capped(prob, V)

    def dual_at(lam: Array) -> tuple[Array, Array, Array]:
        phi, pbar = pooled_phi(prob, V, lam[:, :, None, None] * ratio, radius0)
        Phi = prob.rewards[None] + phi
        if q_fixed is None:
            val, q, _ = int_worst(prob, _mix(x, Phi))
        else:
            q = q_fixed
            val = np.einsum("sk,Bskb,Bsb->Bs", x, Phi, q)
        return val - lam * rho, q, pbar

    def f(u: Array) -> Array:
        return dual_at(scale * np.exp(u))[0]

    lo = np.full((B, S), -30.0)
    hi = np.full((B, S), np.log(10.0 / np.sqrt(max(rho, 1e-12))) + 5.0)
    u_star, f_star = _golden_max(f, lo, hi)
    lam_star = scale * np.exp(u_star)
    f0, q0, p0 = dual_at(np.zeros((B, S)))
    at_zero = f0 >= f_star
    lam_star = np.where(at_zero, 0.0, lam_star)
    val, q, pbar = dual_at(lam_star)
    return val, lam_star, q, pbar


def feasible_env_choice(
    prob: AgentProblem, V: Array, x: Array, q: Array, weights_q: Array, ratio: Array | None = None
) -> tuple[Array, Array]:
    """A feasible environment choice for fixed q and its primal value: an upper bound on the nature problem.

    The budget Σ_a w'(a) d_a(P̄_a) ≤ ρ (w' = x ⊗ q', q' = ``weights_q``) is met by bisection on λ: the rows
    P̄(λ) minimising γ p·V + λ·ratio_a·d_a(p) use less budget as λ grows; the two rows bracketing the budget
    are mixed (d is convex, so the mixture's divergence is at most the mixture of divergences) to use at most
    ρ. Returns (value (B, S), P̄ (B, S, k, n, S)).
    """
    V = _batch(V)
    B, S = V.shape
    rho = float(prob.spec.rho_env)  # type: ignore[arg-type]
    rat = np.ones((B, S, prob.k, prob.n)) if ratio is None else ratio
    radius0 = _radius0_if_capped(prob, V)
    spread = prob.gamma * (V.max(axis=1) - V.min(axis=1))
    scale = np.where(spread > 0, spread, 1.0)[:, None] * np.ones((1, S))

    def rows(lam: Array) -> tuple[Array, Array]:
        _, pbar = pooled_phi(prob, V, lam[:, :, None, None] * rat, radius0)
        used = np.einsum("sk,Bsb,Bskb->Bs", x, weights_q, env_divergence(prob, pbar))
        return pbar, used

    p0, used0 = rows(np.zeros((B, S)))
    lo = np.full((B, S), -30.0)
    hi = np.full((B, S), np.log(10.0 / np.sqrt(max(rho, 1e-12))) + 12.0)
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        _, used = rows(scale * np.exp(mid))
        over = used > rho
        lo = np.where(over, mid, lo)
        hi = np.where(over, hi, mid)
    p_lo, u_lo = rows(scale * np.exp(lo))
    p_hi, u_hi = rows(scale * np.exp(hi))
    # θ·u_lo + (1 − θ)·u_hi = ρ, θ ∈ [0, 1]; where even the largest λ overshoots, mix P̄(λ_hi) with P
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.where(u_lo > u_hi, (rho - u_hi) / (u_lo - u_hi), 0.0)
    theta = np.clip(theta, 0.0, 1.0)
    t5 = theta[..., None, None, None]
    mixed = t5 * p_lo + (1.0 - t5) * p_hi
    slack_ok = used0 <= rho
    mixed = np.where(slack_ok[..., None, None, None], p0, mixed)
    P = np.broadcast_to(prob.transitions[None], mixed.shape)
    eps = 1e-14
    for _ in range(60):  # rounding: shrink towards P (d(P) = 0) until the exact divergence fits
        used_m = np.einsum("sk,Bsb,Bskb->Bs", x, weights_q, env_divergence(prob, mixed))
        bad = used_m > rho
        if not np.any(bad):
            break
        mixed = np.where(bad[..., None, None, None], (1.0 - eps) * mixed + eps * P, mixed)
        eps = min(2.0 * eps, 1.0)
    Qp = prob.rewards[None] + prob.gamma * np.einsum("Bskbt,Bt->Bskb", mixed, V)
    return np.einsum("sk,Bskb,Bsb->Bs", x, Qp, q), mixed


def pooled_eval(prob: AgentProblem, x: Array, V: Array) -> OperatorValue:
    """Pooled T_x: one environment budget per state weighted by the perturbed play w = x ⊗ q.

    Value = the Lagrange dual at the golden-section λ*; error = primal (a feasible point's value) − dual.
    """
    V = _batch(V)
    if prob.spec.rho_env is None:
        return rect_eval(prob, x, V)
    dual, _, q, _ = budget_dual(prob, V, x, None, None)
    primal, pfeas = feasible_env_choice(prob, V, x, q, q)
    # the interaction minimum inside the dual is exact up to worst_case's gap (tiny); the bracket is
    # primal−dual
    err = np.max(np.abs(primal - dual), axis=1) + 1e-12 * (1.0 + np.abs(dual).max(axis=1))
    return OperatorValue(dual, err, NatureChoice(q, pfeas))


def grid_opt(prob: AgentProblem, V: Array, structure: str, resolution: int) -> OperatorValue:
    """max over the grid :func:`simplex_grid` (k, resolution) of T_x V, for sequential or pooled."""
    V = _batch(V)
    grid = simplex_grid(prob.k, resolution)
    S = prob.n_states
    if structure == "sequential":
        xs = np.broadcast_to(grid[:, None, :], (len(grid), S, prob.k))
        res = seq_eval(prob, np.ascontiguousarray(xs), V)
        return OperatorValue(res.value.max(axis=1), res.error)
    best = None
    err = np.zeros(V.shape[0])
    for g in grid:
        r = pooled_eval(prob, np.broadcast_to(g, (S, prob.k)).copy(), V)
        best = r.value if best is None else np.maximum(best, r.value)
        err = np.maximum(err, r.error)
    assert best is not None
    return OperatorValue(best, err)


def apply_operator(
    prob: AgentProblem, structure: str, V: Array, x: Array | None = None, resolution: int = 20
) -> OperatorValue:
    """T_x V (x given) or T V (x None) under ``structure``."""
    if structure not in ("rectangular", "sequential", "pooled"):
        raise ValueError(f"unknown structure {structure!r}")
    if x is not None:
        if structure == "rectangular":
            return rect_eval(prob, x, V)
        if structure == "sequential":
            return seq_eval(prob, x, V)
        return pooled_eval(prob, x, V)
    if structure == "rectangular":
        return rect_opt(prob, V)
    return grid_opt(prob, V, structure, resolution)


# ----------------------------------------------------------------------------------------------------------
# fixed points


def evaluate_strategy(prob: AgentProblem, x: Array, choice: NatureChoice) -> Array:
    """The exact value (B, S) of own play x against a fixed stationary nature choice (q, P̄): a linear solve.

    V = r + γ P_σ V with r(s) = Σ x q R, P_σ(s, s') = Σ x q P̄.
    """
    r = np.einsum("sk,Bsb,skb->Bs", x, choice.q, prob.rewards)
    Pm = np.einsum("sk,Bsb,Bskbt->Bst", x, choice.q, choice.pbar)
    S = prob.n_states
    A = np.eye(S)[None] - prob.gamma * Pm
    return np.linalg.solve(A, r[..., None])[..., 0]


@dataclass(frozen=True)
class FixedPoint:
    """A fixed point of T_x found by iteration.

    Attributes:
        value: V (S,).
        residual: ‖T_x V − V‖∞ at the returned V.
        iterations: iterations used.
        settled: residual ≤ the tolerance asked for.
        history: the residual after each iteration.
    """

    value: Array
    residual: float
    iterations: int
    settled: bool
    history: tuple[float, ...]


def robust_evaluation(
    prob: AgentProblem,
    x: Array,
    structure: str,
    *,
    tol: float = 1e-9,
    max_iter: int = 400,
    method: str = "auto",
) -> FixedPoint:
    """The fixed point of T_x (robust policy evaluation) under ``structure`` (see :func:`fixed_point`).

    method "auto" picks value iteration for sequential (its T_x is not a minimum of affine maps, so nature's
    policy iteration is not justified) and nature's policy iteration otherwise.
    """
    if method == "auto":
        method = "vi" if structure == "sequential" else "pi"

    def op(V: Array) -> OperatorValue:
        return apply_operator(prob, structure, V, x)

    return fixed_point(prob, x, op, tol=tol, max_iter=max_iter, method=method)


def fixed_point(
    prob: AgentProblem,
    x: Array,
    op: Callable[[Array], OperatorValue],
    *,
    tol: float = 1e-9,
    max_iter: int = 400,
    method: str = "pi",
) -> FixedPoint:
    """The fixed point of an evaluation operator ``op`` (a batch-of-one map returning :class:`OperatorValue`).

    method "pi": nature's policy iteration, V ← the exact value (:func:`evaluate_strategy`) of nature's
    minimiser at V; where T_x is a minimum of affine maps over a set that does not depend on V (rectangular,
    pooled, the union bound), this decreases monotonically to the fixed point after the first step. A step
    that would increase V (possible only through solver error) is replaced by a value-iteration step. method
    "vi": V ← T_x V. Stops when ‖T_x V − V‖∞ ≤ tol·max(1, max|R|/(1 − γ)).
    """
    S = prob.n_states
    V = np.zeros((1, S))
    history: list[float] = []
    scale = max(1.0, float(np.abs(prob.rewards).max()) / (1.0 - prob.gamma))
    for it in range(1, max_iter + 1):
        res = op(V)
        resid = float(np.max(np.abs(res.value - V)))
        history.append(resid)
        if resid <= tol * scale:
            return FixedPoint(V[0], resid, it, True, tuple(history))
        if method == "pi" and res.choice is not None:
            V_new = evaluate_strategy(prob, x, res.choice)
            V = V_new if (it == 1 or np.all(V_new <= V + 1e-9 * scale)) else res.value
        else:
            V = res.value
    res = op(V)
    resid = float(np.max(np.abs(res.value - V)))
    return FixedPoint(V[0], resid, max_iter, resid <= tol * scale, tuple(history))
