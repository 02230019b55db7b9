r"""The ``pooled`` operator (Eq. 9 read as one conditional-entropy budget per state).

Nature picks q ∈ U_int and rows P̄_ab with Σ_ab w_ab d_ab(P̄_ab) ≤ ρ_env, w = x ⊗ q, with d_ab the family's
divergence (kl: KL(p ‖ P_ab); entropy: [H(P_ab) − H(p)]₊). A multiplier λ on the budget decouples the joint
actions:

.. math::   \Phi_{ab}(\lambda) = R_{ab} + \min_p \big(\gamma\, p \cdot V + \lambda\, d_{ab}(p)\big), \qquad
            G(x, \lambda) = \min_{q \in U_{\text{int}}} x^\top \Phi(\lambda)\, q - \lambda \rho_{\text{env}},

.. math::   (T_x V)(s) = \max_{\lambda \ge 0} G(x, \lambda), \qquad
            (TV)(s) = \max_{\lambda \ge 0} \big[\mathrm{val}_{\text{int}}(\Phi(\lambda)) - \lambda
            \rho_{\text{env}}\big].

(Lagrange duality for the convex inner problem in P̄ at fixed (x, q), then Sion's theorem for min_q max_λ, since
G is linear in q and concave in λ.) Φ is in closed form, one per family
(:meth:`are_ref.sets.SetFamily.pooled_rows`): kl, Φ_ab(λ) = R_ab − λ log E_{P_ab} exp(−γV/λ); entropy,
Φ_ab(λ) − R_ab = D_ab(min(λ, μ*_ab)) with D_ab(μ) = μ H(P_ab) − μ log Σ_s' exp(−γV(s')/μ) and μ*_ab the multiplier
of the radius-0 entropy worst case (the dual function capped at its maximiser). Each Φ_ab is concave and
nondecreasing in λ, and λ* ∈ [0, γ span(V)/ρ_env]. Evaluation (:func:`pooled_evaluate`): G(x, ·) is concave,
maximised by multisection on its supergradient Σ_ab w_ab d_ab(p_ab(λ)) − ρ_env, with the tangent-line upper bound
as certificate. Optimality (:func:`pooled_best_response`): val_int(Φ(λ)) − λρ is *not* concave in λ (a max over
x of concave functions); it is maximised by a branch and bound that uses only the monotonicity of Φ: on
[λ1, λ2], val(Φ(λ)) − λρ ≤ val_hi(Φ(λ2)) − λ1 ρ. The bound gap is certified (``upper``), and the returned x is
then evaluated exactly. A γ-contraction. With ``perturb_own`` (or the interaction off) the candidates are where
the family puts the optimum (:attr:`~are_ref.sets.SetFamily.perturb_own_optimum`; for fixed λ).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.operators.records import BellmanResult, finish_result
from are_ref.operators.rectangular import interaction_worst_case
from are_ref.problem import AgentProblem
from are_ref.sets import PooledPhi, PooledRows, get_family
from are_ref.spec import UncertaintySpec
from are_ref.stage_polish import stage_max_min

__all__ = ["PooledEval", "evaluate", "interval_bounds", "multiplier_bound", "optimise", "pooled_best_response",
           "pooled_evaluate", "pooled_phi", "quad_max01"]

Array = NDArray[np.float64]
Index = NDArray[np.intp]


def pooled_phi(
    rewards: ArrayLike, transitions: ArrayLike, gamma: float, V: ArrayLike, lam: ArrayLike, family: str
) -> PooledPhi:
    """Φ_ab(λ) = R_ab + min_p (γ p·V + λ d_ab(p)) at one λ per state: rewards (S, k, n), transitions (S, k, n, S),
    V (S,), lam (S,) ≥ 0 → arrays (S, k, n[, S]). The closed forms are the family's (module docstring)."""
    R = np.asarray(rewards, dtype=np.float64)
    P = np.asarray(transitions, dtype=np.float64)
    lam_a = np.asarray(lam, dtype=np.float64)
    if lam_a.shape != (R.shape[0],) or np.any(lam_a < 0) or not np.all(np.isfinite(lam_a)):
        raise ValueError(f"lam: needs shape (S,) = ({R.shape[0]},) with finite entries >= 0")
    env = get_family(family).pooled_rows(R, P, float(gamma), np.asarray(V, dtype=np.float64))
    out = env.phi(np.arange(R.shape[0]), lam_a[:, None], need_p=True)
    return PooledPhi(phi=out.phi[:, 0], p=out.p[:, 0], d=out.d[:, 0])


def multiplier_bound(gamma: float, V: Array, rho_env: float) -> float:
    """γ span(V) / ρ_env: no larger multiplier need be searched (0 at ρ_env = 0)."""
    return gamma * float(np.ptp(V)) / rho_env if rho_env > 0 else 0.0


@dataclass(frozen=True)
class PooledEval:
    """max_λ G(x, λ) per row: the certified bracket [lower, upper], the maximiser λ and nature's joint play w."""

    lower: Array
    upper: Array
    lam: Array
    w: Array


def pooled_evaluate(
    env: PooledRows,
    states: Index,
    x: Array,
    nu: Array,
    spec: UncertaintySpec,
    tol: Array,
    lam_max: Array,
) -> PooledEval:
    """max_λ G(x, λ) for rows (state, x): G concave in λ; multisection on its supergradient
    G'(λ) = Σ_ab w_ab d_ab(p_ab(λ)) − ρ_env, then regula falsi for G'(λ̂) = 0. Nature's solution is the mixture
    θ w(l) + (1 − θ) w(u) of its responses at the ends of the final bracket that spends the budget exactly
    (complementary slackness); where nature's inner minimiser jumps at λ* (G has a kink there) that mixture is
    its optimal solution, where it does not the two ends coincide.

    Certificate: for a bracket [l, u] with G'(l) ≥ 0 ≥ G'(u), max G ≤ min(G(l) + G'(l)(u − l),
    G(u) − G'(u)(u − l)); outside the bracket G is below its value at the nearer end.
    """
    assert spec.rho_env is not None
    rho = spec.rho_env
    B = states.size
    K = 9

    def G_at(idx: Index, lams: Array) -> tuple[Array, Array, Array, Array]:
        """G upper/lower estimates, supergradient and w at lams (len(idx), K')."""
        Kp = lams.shape[1]
        ph = env.phi(states[idx], lams)
        rep = np.repeat(idx, Kp)
        pay = ph.phi.reshape(idx.size * Kp, *ph.phi.shape[2:])
        v, dl, w = interaction_worst_case(pay, x[rep], nu[rep], spec.rho_int, spec.family, spec.perturb_own)
        lam_flat = lams.reshape(-1)
        G_hi = (v - lam_flat * rho).reshape(idx.size, Kp)
        G_lo = (dl - lam_flat * rho).reshape(idx.size, Kp)
        dG = (np.einsum("bkn,bkn->b", w, ph.d.reshape(pay.shape)) - rho).reshape(idx.size, Kp)
        return G_hi, G_lo, dG, w.reshape(idx.size, Kp, *w.shape[1:])

    lo = np.zeros(B)
    hi = lam_max.copy()
    d_lo = np.full(B, np.nan)
    d_hi = np.full(B, np.nan)
    best_lo = np.full(B, -np.inf)
    best_lam = np.zeros(B)
    upper = np.full(B, np.inf)
    bracket = np.zeros(B, dtype=bool)
    w_l: Array | None = None
    w_u: Array | None = None
    done = hi <= 0  # V constant: Φ does not depend on λ, the maximum is at 0
    if np.any(done):
        zi = np.flatnonzero(done)
        G_hi, G_lo, _, _ = G_at(zi, np.zeros((zi.size, 1)))
        best_lo[zi], upper[zi] = G_lo[:, 0], G_hi[:, 0]
    for _round in range(60):
        act = np.flatnonzero(~done)
        if act.size == 0:
            break
        grid = lo[act, None] + (hi[act] - lo[act])[:, None] * np.linspace(0.0, 1.0, K)[None, :]
        G_hi, G_lo, dG, w_grid = G_at(act, grid)
        if w_l is None or w_u is None:
            w_l = np.zeros((B, *w_grid.shape[2:]))
            w_u = np.zeros((B, *w_grid.shape[2:]))
        ar = np.arange(act.size)
        jbest = np.argmax(G_lo, axis=1)
        cand = G_lo[ar, jbest]
        better = cand > best_lo[act]
        best_lo[act] = np.where(better, cand, best_lo[act])
        best_lam[act] = np.where(better, grid[ar, jbest], best_lam[act])
        nonneg = dG >= 0
        last = np.where(nonneg.any(axis=1), K - 1 - np.argmax(nonneg[:, ::-1], axis=1), -1)
        at_lo = last < 0
        at_hi = last == K - 1
        l_idx = np.clip(last, 0, K - 2)
        new_lo, new_hi = grid[ar, l_idx], grid[ar, l_idx + 1]
        gl, gu = G_hi[ar, l_idx], G_hi[ar, l_idx + 1]
        dl_, du_ = dG[ar, l_idx], dG[ar, l_idx + 1]
        width = new_hi - new_lo
        ub = np.minimum(gl + np.maximum(dl_, 0.0) * width, gu + np.maximum(-du_, 0.0) * width)
        ub = np.where(at_lo, G_hi[:, 0], ub)
        ub = np.where(at_hi, G_hi[:, -1], ub)
        ub = np.maximum(ub, G_hi.max(axis=1))
        upper[act] = np.minimum(upper[act], ub)
        moved = ~(at_lo | at_hi)
        lo[act] = np.where(moved, new_lo, lo[act])
        hi[act] = np.where(moved, new_hi, hi[act])
        d_lo[act] = np.where(moved, dl_, d_lo[act])
        d_hi[act] = np.where(moved, du_, d_hi[act])
        mv = act[moved]
        w_l[mv] = w_grid[ar[moved], l_idx[moved]]
        w_u[mv] = w_grid[ar[moved], l_idx[moved] + 1]
        bracket[act] = bracket[act] | moved
        best_lam[act] = np.where(at_lo, grid[:, 0], np.where(at_hi, grid[:, -1], best_lam[act]))
        narrow = (hi[act] - lo[act]) <= 1e-13 * (1.0 + hi[act])
        fin = at_lo | at_hi | ((upper[act] - best_lo[act] <= tol[act]) & narrow)
        done[act[fin]] = True
    # regula falsi inside the final bracket: G'(λ̂) ≈ 0
    rf = np.flatnonzero(bracket & np.isfinite(d_lo) & np.isfinite(d_hi) & (d_lo >= 0) & (d_hi < 0))
    if rf.size:
        t = d_lo[rf] / (d_lo[rf] - d_hi[rf])
        lam_rf = lo[rf] + np.clip(t, 0.0, 1.0) * (hi[rf] - lo[rf])
        _, G_lo, _, _ = G_at(rf, lam_rf[:, None])
        use = G_lo[:, 0] >= best_lo[rf] - 1e-15 * (1.0 + np.abs(best_lo[rf]))
        best_lam[rf[use]] = lam_rf[use]
        best_lo[rf[use]] = np.maximum(best_lo[rf[use]], G_lo[use, 0])
    upper = np.maximum(upper, best_lo)
    _, _, _, w = G_at(np.arange(B), best_lam[:, None])
    w = w[:, 0]
    if rf.size and w_l is not None and w_u is not None:
        theta = np.clip(-d_hi[rf] / (d_lo[rf] - d_hi[rf]), 0.0, 1.0)
        shape = (-1,) + (1,) * (w.ndim - 1)
        w[rf] = theta.reshape(shape) * w_l[rf] + (1.0 - theta).reshape(shape) * w_u[rf]
    return PooledEval(lower=best_lo, upper=upper, lam=best_lam, w=w)


def quad_max01(alpha: Array, beta: Array, kappa: Array) -> Array:
    """max over t ∈ [0, 1] of α + βt + κt², elementwise (exact: endpoints and the vertex when κ < 0)."""
    best = np.maximum(alpha, alpha + beta + kappa)
    with np.errstate(divide="ignore", invalid="ignore"):
        tv = np.where(kappa < 0, -beta / (2.0 * kappa), -1.0)
    inside = (tv > 0) & (tv < 1)
    return np.where(inside, np.maximum(best, alpha + beta * tv + kappa * tv * tv), best)


def interval_bounds(
    lam: Array, F_lo: Array, v_hi: Array, phi: Array, d: Array, q: Array, rho: float
) -> Array:
    """Certified upper bounds of F(λ) = val(Φ(λ)) − λρ on each interval [λ_j, λ_{j+1}] of sorted points.

    Three valid bounds, the smallest is kept:
    (1) monotone: Φ is nondecreasing, so F ≤ val_hi(Φ(λ_{j+1})) − λ_j ρ;
    (2), (3) tangent and interpolation: Φ is concave, so Φ(λ) ≤ Φ(λ_e) + (λ − λ_e) d(λ_e) entrywise at
        either end e; the interpolated q_t = (1 − t) q_j + t q_{j+1} is feasible (U is convex), and
        val(M) ≤ max_a (M q_t)_a; at λ = λ_j + tΔ this is a quadratic in t per action a, maximised exactly.
    (2)–(3) are tight to O(Δ²) where the stage solution moves smoothly. Shapes: lam, F_lo, v_hi (P,); phi, d
    (P, k, n); q (P, n). Returns (P − 1,).
    """
    lft, u = slice(0, -1), slice(1, None)
    delta = lam[u] - lam[lft]
    mono = v_hi[u] - lam[lft] * rho
    dq = q[u] - q[lft]
    Pl, Pu, Dl, Du = phi[lft], phi[u], d[lft], d[u]
    ql = q[lft]
    # tangent at the left end: M(t) = Φ_l + tΔ D_l
    a_l = np.einsum("pkn,pn->pk", Pl, ql) - (lam[lft] * rho)[:, None]
    b_l = np.einsum("pkn,pn->pk", Pl, dq) + delta[:, None] * (np.einsum("pkn,pn->pk", Dl, ql) - rho)
    k_l = delta[:, None] * np.einsum("pkn,pn->pk", Dl, dq)
    ub_l = np.max(quad_max01(a_l, b_l, k_l), axis=1)
    # tangent at the right end: M(t) = Φ_u − (1 − t)Δ D_u
    base = Pu - delta[:, None, None] * Du
    a_u = np.einsum("pkn,pn->pk", base, ql) - (lam[lft] * rho)[:, None]
    b_u = np.einsum("pkn,pn->pk", base, dq) + delta[:, None] * (np.einsum("pkn,pn->pk", Du, ql) - rho)
    k_u = delta[:, None] * np.einsum("pkn,pn->pk", Du, dq)
    ub_u = np.max(quad_max01(a_u, b_u, k_u), axis=1)
    ub = np.minimum(mono, np.minimum(ub_l, ub_u))
    return np.maximum(ub, np.maximum(F_lo[lft], F_lo[u]))


def pooled_best_response(
    env: PooledRows, nu: Array, spec: UncertaintySpec, tol: Array, lam_max: Array, warm: BellmanResult | None,
    k: int,
) -> tuple[Array, Array, Array]:
    """Branch and bound over λ of F(λ) = val_int(Φ(λ)) − λρ (interaction on, perturbing the others only).

    Points are evaluated exactly by :func:`stage_max_min`; intervals are bounded by :func:`interval_bounds`
    and split where their bound exceeds the incumbent by more than ``tol``. λ > λ_max need not be searched:
    there F(λ) ≤ F(0). Returns x (S, k), lower (S,) (attained by x at the incumbent λ), upper (S,).
    """
    assert spec.rho_env is not None and spec.rho_int is not None
    rho = spec.rho_env
    S = nu.shape[0]
    J = 13
    grid = np.concatenate([np.zeros((S, 1)), lam_max[:, None] * np.geomspace(2.0**-10, 1.0, J - 1)[None, :]],
                          axis=1)
    if warm is not None and np.all(np.isfinite(warm.multiplier)):
        wl = np.clip(warm.multiplier, 0.0, lam_max)[:, None]
        grid = np.concatenate([grid, wl * (1.0 + np.array([-1e-4, 0.0, 1e-4]))[None, :]], axis=1)
    grid = np.clip(grid, 0.0, lam_max[:, None])
    store: list[dict[str, list]] = [{"lam": [], "F": [], "vh": [], "phi": [], "d": [], "q": [], "x": []}
                                    for _ in range(S)]

    def evaluate(states: Index, lams: Array, warm_x: Array | None) -> None:
        ph = env.phi(states, lams[:, None])
        sb = stage_max_min(ph.phi[:, 0], nu[states], spec.rho_int, spec.family, warm_x=warm_x,
                           gap_target=1e-13)
        for j, s in enumerate(states):
            st = store[int(s)]
            st["lam"].append(float(lams[j]))
            st["F"].append(float(sb.value[j] - lams[j] * rho))
            st["vh"].append(float(sb.upper[j]))
            st["phi"].append(ph.phi[j, 0])
            st["d"].append(ph.d[j, 0])
            st["q"].append(sb.q_dual[j])
            st["x"].append(sb.x[j])

    states0 = np.repeat(np.arange(S), grid.shape[1])
    wx0 = None if warm is None else warm.x[states0]
    evaluate(states0, grid.reshape(-1), wx0)
    lower = np.empty(S)
    upper = np.empty(S)
    x_best = np.empty((S, k))
    for _round in range(40):
        new_s: list[int] = []
        new_l: list[float] = []
        new_x: list[Array] = []
        for s in range(S):
            st = store[s]
            lam = np.asarray(st["lam"])
            order = np.argsort(lam, kind="stable")
            lam = lam[order]
            F = np.asarray(st["F"])[order]
            best = int(np.argmax(F))
            lower[s] = F[best]
            x_best[s] = st["x"][int(order[best])]
            if lam.size < 2:
                upper[s] = lower[s]
                continue
            ub = interval_bounds(lam, F, np.asarray(st["vh"])[order], np.asarray(st["phi"])[order],
                                  np.asarray(st["d"])[order], np.asarray(st["q"])[order], rho)
            upper[s] = max(float(ub.max()), lower[s])
            if upper[s] - lower[s] <= tol[s]:
                continue
            cand = np.flatnonzero(ub > lower[s] + tol[s])
            cand = cand[np.argsort(-ub[cand])][:4]
            for j in cand:
                a, b = lam[j], lam[j + 1]
                if b - a <= 1e-14 * max(b, 1e-300):
                    continue
                xa = st["x"][int(order[j])]
                for t in (0.25, 0.5, 0.75):
                    new_s.append(s)
                    new_l.append(float(a + t * (b - a)))
                    new_x.append(xa)
        if not new_s:
            break
        evaluate(np.asarray(new_s), np.asarray(new_l), np.asarray(new_x))
    return x_best, lower, upper


def evaluate(problem: AgentProblem, V: Array, x: Array, *, tol: float) -> BellmanResult:
    """Pooled T_x V at x (S, k), bracketed to ``tol`` relative to 1 + |R| + γ|V|."""
    spec = problem.spec
    assert spec.rho_env is not None
    R, P, g, N = problem.rewards, problem.transitions, problem.gamma, problem.nu
    S = problem.n_states
    env = problem.family.pooled_rows(R, P, g, V, constants=problem)
    lm = np.full(S, multiplier_bound(g, V, spec.rho_env))
    tol_a = tol * (1.0 + np.abs(R).max(axis=(1, 2)) + g * np.abs(V).max())
    pe = pooled_evaluate(env, np.arange(S), x, N, spec, tol_a, lm)
    ph = env.phi(np.arange(S), pe.lam[:, None], need_p=True)
    return finish_result(R, g, V, x, pe.w, ph.p[:, 0], pe.lower, pe.upper, pe.lower.copy(), pe.lam,
                         np.full(R.shape, np.nan), True)


def optimise(problem: AgentProblem, V: Array, *, tol: float, warm: BellmanResult | None = None) -> BellmanResult:
    """Pooled TV: the family's candidates (interaction off or ``perturb_own``) or the branch and bound over λ."""
    spec = problem.spec
    assert spec.rho_env is not None
    R, P, g, N = problem.rewards, problem.transitions, problem.gamma, problem.nu
    S, k, n = R.shape
    env = problem.family.pooled_rows(R, P, g, V, constants=problem)
    lm = np.full(S, multiplier_bound(g, V, spec.rho_env))
    scale = 1.0 + np.ptp(R, axis=(1, 2)) + g * float(np.ptp(V))
    tol_a = tol * scale
    int_trivial = (not spec.interaction_on) or (n == 1 and not spec.perturb_own)
    if int_trivial or spec.perturb_own:
        if spec.perturb_own and problem.family.perturb_own_optimum == "uniform" and not int_trivial:
            cands = np.full((S, 1, k), 1.0 / k)
        else:
            cands = np.broadcast_to(np.eye(k), (S, k, k))
        m_c = cands.shape[1]
        st = np.repeat(np.arange(S), m_c)
        pe = pooled_evaluate(env, st, cands.reshape(-1, k), N[st], spec, np.repeat(tol_a, m_c), lm[st])
        lo = pe.lower.reshape(S, m_c)
        j = np.argmax(lo, axis=1)
        X = cands[np.arange(S), j]
        lower = lo[np.arange(S), j]
        upper = pe.upper.reshape(S, m_c).max(axis=1)
    else:
        X, lower, upper = pooled_best_response(env, N, spec, tol_a, lm, warm, k)
    pe = pooled_evaluate(env, np.arange(S), X, N, spec, tol_a, lm)
    lower = np.maximum(lower, pe.lower)
    upper = np.maximum(upper, lower)
    ph = env.phi(np.arange(S), pe.lam[:, None], need_p=True)
    return finish_result(R, g, V, X, pe.w, ph.p[:, 0], pe.lower, upper, pe.lower.copy(), pe.lam,
                         np.full(R.shape, np.nan), True)
