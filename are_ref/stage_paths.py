r"""The stage solver's slow paths (see :mod:`are_ref.stage`): where active-set Newton does not certify.

- :func:`polish_corner`: the support solve of the matrix game, for games whose divergence constraint is slack at
  the optimum (λ* = 0);
- :func:`lp_nature`: nature's LP min_{q ∈ Δ(supp m)} max_k (Mq)_k by HiGHS (scipy), its dual giving x;
- :func:`central_path`: the agent's central path of max t·F + Σ log x_k + log λ (damped Newton in scaled
  variables, up to t = (k + 1)/ε);
- :func:`nature_path`: nature's own central path, whose q is feasible by construction.

Inputs are scaled payoffs Ms ∈ [0, 1] (B, k, n) and a KL ball (base m, radius r) from the family; no family is
named here. Each result is certified by the caller (:func:`are_ref.stage.certify_stage`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from are_ref.kl_ball import gibbs_tilt, solve_kl_ball
from are_ref.stage_newton import solve_rows

__all__ = ["agent_barrier", "central_path", "lp_nature", "nature_path", "polish_corner"]


def polish_corner(
    M: NDArray[np.float64], m: NDArray[np.float64], r: NDArray[np.float64], x0: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """The stage solution where nature's divergence constraint is slack (λ = 0): a matrix game on the support.

    With S the support of x0 and C the |S| cheapest columns of c = Mᵀx0 (scaled M ∈ [0, 1]), solve
    (M_SC q_C)_a = v (a ∈ S), Σ q_C = 1 and (M_SCᵀ x_S)_j = w (j ∈ C), Σ x_S = 1 (square when
    |S| = |C|), as in support enumeration. Returns x (B, k), the candidate q (B, n) (NaN rows where this fails)
    and a success mask; the caller certifies both (q must lie in the set).
    """
    B, k, n = M.shape
    x = x0.copy()
    q = np.full((B, n), np.nan)
    ok = np.zeros(B, dtype=bool)
    for b in range(B):
        c = M[b].T @ x0[b]
        supp = m[b] > 0
        Sx = np.flatnonzero(x0[b] > 1e-6)
        cols = np.flatnonzero(supp)
        if Sx.size == 0 or Sx.size > cols.size:
            continue
        # nature's support: as many of the cheapest columns as x has actions (ties at the optimum)
        C = np.sort(cols[np.argsort(c[cols], kind="stable")[: Sx.size]])
        sub = M[b][np.ix_(Sx, C)]
        t = C.size
        A1 = np.zeros((t + 1, t + 1))
        A1[:t, :t] = sub
        A1[:t, t] = -1.0
        A1[t, :t] = 1.0
        A2 = np.zeros((t + 1, t + 1))
        A2[:t, :t] = sub.T
        A2[:t, t] = -1.0
        A2[t, :t] = 1.0
        rhs = np.zeros(t + 1)
        rhs[t] = 1.0
        try:
            sq = np.linalg.solve(A1, rhs)
            sx = np.linalg.solve(A2, rhs)
        except np.linalg.LinAlgError:
            continue
        if np.any(sq[:t] < -1e-14) or np.any(sx[:t] < -1e-14):
            continue
        xb = np.zeros(k)
        xb[Sx] = np.clip(sx[:t], 0.0, None)
        qb = np.zeros(n)
        qb[C] = np.clip(sq[:t], 0.0, None)
        x[b] = xb / xb.sum()
        q[b] = qb / qb.sum()
        ok[b] = True
    return x, q, ok


def lp_nature(
    Ms: NDArray[np.float64], supp: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """min_{q ∈ Δ, q = 0 off supp, s} s s.t. Ms q ≤ s·1 by scipy's HiGHS: a vertex q and the multipliers x of
    the payoff constraints (the agent's LP optimum), or None if HiGHS fails."""
    from scipy.optimize import linprog

    k, n = Ms.shape
    cost = np.r_[np.zeros(n), 1.0]
    a_ub = np.c_[Ms, -np.ones(k)]
    a_eq = np.r_[np.ones(n), 0.0][None, :]
    bounds = [(0.0, None if on else 0.0) for on in supp] + [(None, None)]
    res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(k), A_eq=a_eq, b_eq=[1.0], bounds=bounds, method="highs")
    if res.status != 0:
        return None
    q = np.where(supp, np.clip(res.x[:n], 0.0, None), 0.0)
    x = np.clip(-np.asarray(res.ineqlin.marginals, dtype=np.float64), 0.0, None)  # marginals are ≤ 0
    if not (q.sum() > 0 and x.sum() > 0):
        return None
    return np.asarray(q / q.sum(), dtype=np.float64), x / x.sum()


def agent_barrier(
    Ms: NDArray[np.float64],
    logm: NDArray[np.float64],
    supp: NDArray[np.bool_],
    r: NDArray[np.float64],
    x: NDArray[np.float64],
    lam: NDArray[np.float64],
    t: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """ψ = t·F(x, λ) + Σ log x + log λ, and the tilt q, log Z, KL(q ‖ m) at (x, λ)."""
    c = np.clip((x[:, None, :] @ Ms)[:, 0, :], 0.0, 1.0)
    q, logz, kl, _ = gibbs_tilt(c, logm, supp, 1.0 / lam, need_var=False)
    F = -lam * logz - lam * r
    with np.errstate(divide="ignore", invalid="ignore"):
        psi = t * F + np.sum(np.log(x), axis=1) + np.log(lam)
    psi = np.where(np.all(x > 0, axis=1) & (lam > 0), psi, -np.inf)
    return psi, q, c, kl


def central_path(
    Ms: NDArray[np.float64], m: NDArray[np.float64], r: NDArray[np.float64], tol: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """Follow the central path of max F(x, λ) over Δ × (0, ∞) for scaled payoffs Ms ∈ [0, 1].

    Returns x, the path's q (the Gibbs tilt at the final (x, λ): feasible, since on the central path
    KL(q ‖ m) = r − 1/(tλ) < r, and it converges to nature's minimax q), and the Newton iteration count.
    """
    B, k, n = Ms.shape
    supp = m > 0
    with np.errstate(divide="ignore"):
        logm = np.where(supp, np.log(m), -np.inf)
    x = np.full((B, k), 1.0 / k)
    # start λ at the inner problem's multiplier for uniform x (scaled units), kept in a sane range
    wc = solve_kl_ball(np.einsum("bkn,bk->bn", Ms, x), m, r)
    lam = np.where(np.isfinite(wc.multiplier) & (wc.multiplier > 0), wc.multiplier, 1.0)
    lam = np.clip(lam, 1e-6, 1e6)
    t = np.full(B, 1.0)
    t_final = (k + 1) / (0.1 * tol)
    mu = 16.0
    total = 0
    active = np.ones(B, dtype=bool)
    cached = np.zeros(B, dtype=bool)  # the active set the gathered arrays below belong to
    for _stage in range(200):
        for _newton in range(60):
            a = active
            if not np.any(a):
                break
            total += 1
            xa, la, ta = x[a], lam[a], t[a]
            if not np.array_equal(a, cached):  # gather the active rows only when the set changes
                cached = a.copy()
                Ma, lm, sp, ra = Ms[a], logm[a], supp[a], r[a]
                J = np.empty((Ma.shape[0], k + 1, n))  # (b, k+1, n): rows M, then −c/λ
                J[:, :k] = Ma
            psi, q, c, kl = agent_barrier(Ma, lm, sp, ra, xa, la, ta)
            # gradient and Hessian of ψ
            g = np.concatenate([ta[:, None] * (Ma @ q[:, :, None])[:, :, 0] + 1.0 / xa,
                                (ta * (kl - ra) + 1.0 / la)[:, None]], axis=1)
            J[:, k] = -(c / la[:, None])
            Jq = (J @ q[:, :, None])[:, :, 0]
            A = J - Jq[:, :, None]
            H = -(ta / la)[:, None, None] * ((A * q[:, None, :]) @ A.transpose(0, 2, 1))
            diag = np.concatenate([1.0 / xa**2, (1.0 / la**2)[:, None]], axis=1)
            ii = np.arange(k + 1)
            H[:, ii, ii] -= diag
            # scaled variables: step = D·e with D = diag(x, λ)
            D = np.concatenate([xa, la[:, None]], axis=1)
            Hs = D[:, :, None] * H * D[:, None, :]
            gs = D * g
            eq = np.concatenate([xa, np.zeros((xa.shape[0], 1))], axis=1)  # Σ dx = 0 in scaled form
            K = np.zeros((xa.shape[0], k + 2, k + 2))
            K[:, : k + 1, : k + 1] = Hs
            K[:, : k + 1, k + 1] = eq
            K[:, k + 1, : k + 1] = eq
            rhs = np.concatenate([-gs, np.zeros((xa.shape[0], 1))], axis=1)
            sol = solve_rows(K, rhs)
            e = sol[:, : k + 1]
            # Newton decrement² = gᵀe = −eᵀHe on the constraint's null space; the quadratic form avoids the
            # cancellation in gᵀe, whose entries grow like t
            dec = -(e[:, None, :] @ Hs @ e[:, :, None])[:, 0, 0]
            # centring accuracy: loose on intermediate stages, tight on the last
            converged = dec <= np.where(ta >= t_final, 1e-12, 1e-3)
            # fraction-to-boundary on the scaled step: 1 + e_j > 0
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                smax = np.min(np.where(e < 0, -0.99 / e, np.inf), axis=1)
            s = np.minimum(1.0, smax)
            # inside the quadratic-convergence region take the (feasible) Newton step as it is: an Armijo test
            # on t·F would compare numbers of size t at a resolution t·1e-16, which fails for large t
            quad = ~converged & (dec < 0.25)
            if np.any(quad):
                qi = np.flatnonzero(quad)
                xn = xa[qi] * (1.0 + s[qi, None] * e[qi, :k])
                xa[qi] = xn / xn.sum(axis=1, keepdims=True)
                la[qi] = la[qi] * (1.0 + s[qi] * e[qi, k])
            accept = converged | quad
            stalled = np.zeros_like(accept)
            for _ls in range(60):
                todo = ~accept
                if not np.any(todo):
                    break
                xn = xa[todo] * (1.0 + s[todo, None] * e[todo, :k])
                xn = xn / xn.sum(axis=1, keepdims=True)
                ln = la[todo] * (1.0 + s[todo] * e[todo, k])
                psin, _, _, _ = agent_barrier(Ma[todo], lm[todo], sp[todo], ra[todo], xn, ln, ta[todo])
                ok = psin >= psi[todo] + 0.01 * s[todo] * dec[todo]
                # a tiny step passes if ψ does not fall beyond its rounding (the Armijo test itself is lost
                # in rounding at large t); one that lowers ψ more follows a direction of rounding noise
                # (λ ~ 1e-11 at the end of a path whose KL constraint is slack): keep the point, never a
                # worse one, and end the row's stage
                tiny = s[todo] < 1e-12
                ok |= tiny & (psin >= psi[todo] - 1e-12 * np.maximum(1.0, np.abs(psi[todo])))
                stuck = ~ok & tiny
                idx = np.flatnonzero(todo)
                acc_i = idx[ok]
                xa[acc_i] = xn[ok]
                la[acc_i] = ln[ok]
                accept[acc_i] = True
                accept[idx[stuck]] = stalled[idx[stuck]] = True
                s[idx[~ok]] *= 0.5
            x[a], lam[a] = xa, la
            sub = np.flatnonzero(a)
            stage_done = converged | stalled
            # a row finished its centring step: leave the Newton loop for it this stage
            active[sub[stage_done]] = False
        # next barrier stage
        finished = t >= t_final
        if np.all(finished):
            break
        t = np.where(finished, t, t * mu)
        active = ~finished
    _, q, _, _ = agent_barrier(Ms, logm, supp, r, x, lam, t)
    return x / x.sum(axis=1, keepdims=True), q, total


def nature_path(
    Ms: NDArray[np.float64],
    m: NDArray[np.float64],
    r: NDArray[np.float64],
    tol: float,
    q_start: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], int]:
    """Nature's side: the central path of min_{q, s} s s.t. Mq ≤ s·1, KL(q ‖ m) ≤ r, q ∈ Δ(supp m).

    Barrier τ·s − Σ_k log(s − (Mq)_k) − log(r − KL(q ‖ m)) − Σ_j log q_j, damped Newton in the scaled variable
    q_j(1 + e_j). Its q is feasible by construction and accurate where the agent's path is not (when the KL
    constraint is nearly slack, q read off the agent's path is exponentially sensitive to x). Requires r > 0.
    """
    B, k, n = Ms.shape
    supp = m > 0
    ns = supp.sum(axis=1)
    with np.errstate(divide="ignore"):
        logm = np.where(supp, np.log(m), 0.0)
    # start at m or, given a feasible q_start, at (m + q_start)/2: KL(· ‖ m) ≤ r/2 there (KL is convex), and
    # near nature's optimum (a path started at m needs ~log(1/m_j) steps to lift a q_j from m_j ~ 1e-300)
    q = m.copy() if q_start is None else 0.5 * (m + q_start)
    s = np.max(np.einsum("bkn,bn->bk", Ms, q), axis=1) + 1.0
    tau = np.full(B, 1.0)
    tau_final = (k + ns + 2) / (0.1 * tol)
    total = 0

    def barrier(q: NDArray[np.float64], s: NDArray[np.float64], sel: NDArray[np.intp]) -> NDArray[np.float64]:
        sig = s[:, None] - np.einsum("bkn,bn->bk", Ms[sel], q)
        with np.errstate(divide="ignore", invalid="ignore"):
            lq = np.where(supp[sel], np.log(np.where(supp[sel], q, 1.0)), 0.0)
            D = np.sum(np.where(supp[sel], q * (lq - logm[sel]), 0.0), axis=1)
            val = tau[sel] * s - np.sum(np.log(sig), axis=1) - np.log(r[sel] - D) - np.sum(lq, axis=1)
        ok = np.all(sig > 0, axis=1) & (D < r[sel]) & np.all(np.where(supp[sel], q > 0, True), axis=1)
        return np.where(ok, val, np.inf)

    # the best (lowest max_k (Mq)_k) feasible q met on the path: the last one can be worse where the Newton
    # systems lose accuracy at large τ on degenerate games (ties in M, many q_j → 0)
    best_q = q.copy()
    best_u = np.max(np.einsum("bkn,bn->bk", Ms, q), axis=1)
    active = np.ones(B, dtype=bool)
    for _stage in range(200):
        for _newton in range(60):
            sel = np.flatnonzero(active)
            if sel.size == 0:
                break
            total += 1
            qa, sa, Ma, sp, ta = q[sel], s[sel], Ms[sel], supp[sel], tau[sel]
            sig = sa[:, None] - np.einsum("bkn,bn->bk", Ma, qa)
            lq = np.where(sp, np.log(np.where(sp, qa, 1.0)), 0.0)
            D = np.sum(np.where(sp, qa * (lq - logm[sel]), 0.0), axis=1)
            slackD = r[sel] - D
            gD = np.where(sp, lq - logm[sel] + 1.0, 0.0)
            w = 1.0 / sig  # (b, k)
            w2 = w * w
            # the gradient in q scaled by q (q_j·∂/∂q_j): its −1/q_j term is −1, formed without 1/q_j (which
            # overflows for subnormal q_j and divides by zero off the support)
            gq_scaled = np.where(sp, qa * (np.einsum("bkn,bk->bn", Ma, w) + gD / slackD[:, None]) - 1.0, 0.0)
            gs = ta - w.sum(axis=1)
            Hqq = (Ma * w2[:, :, None]).transpose(0, 2, 1) @ Ma
            Hqq += (gD[:, :, None] * gD[:, None, :]) / (slackD**2)[:, None, None]
            Hsq = -np.einsum("bkn,bk->bn", Ma, w2)
            Hss = w2.sum(axis=1)
            # scaled variables: dq_j = q_j e_j (off the support: fixed at 0), ds = σ d (σ below)
            Dq = np.where(sp, qa, 0.0)
            K = np.zeros((sel.size, n + 2, n + 2))
            K[:, :n, :n] = Dq[:, :, None] * Hqq * Dq[:, None, :]
            # the diagonal 1/(q_j·slackD) + 1/q_j², scaled by q_j² directly: 1/q_j² overflows for q_j ~ 1e-300
            K[:, :n, :n] += np.einsum("bn,nj->bnj", np.where(sp, qa / slackD[:, None] + 1.0, 0.0), np.eye(n))
            K[:, :n, n] = Dq * Hsq
            K[:, n, :n] = Dq * Hsq
            K[:, n, n] = Hss
            K[:, :n, n + 1] = Dq
            K[:, n + 1, :n] = Dq
            off = ~sp
            K[:, :n, :n] += np.einsum("bn,nj->bnj", off.astype(float), np.eye(n))
            rhs = np.concatenate([-gq_scaled, -gs[:, None], np.zeros((sel.size, 1))], axis=1)
            # scale s as q is scaled: ds = σ·d, σ = min_k (s − (Mq)_k); unscaled, the s row and column grow
            # like 1/σ² (~1e20 at the end of a degenerate path) and the solve loses every digit
            sgm = np.min(sig, axis=1)
            K[:, n, :] *= sgm[:, None]
            K[:, :, n] *= sgm[:, None]
            rhs[:, n] *= sgm
            sol = solve_rows(K, rhs)
            e, ds = np.where(sp, sol[:, :n], 0.0), sol[:, n] * sgm
            full = np.concatenate([e, sol[:, n, None]], axis=1)  # in the scaled variables of K
            Kh = K[:, : n + 1, : n + 1].copy()
            Kh[:, :n, :n] -= np.einsum("bn,nj->bnj", off.astype(float), np.eye(n))
            dec = np.einsum("bi,bij,bj->b", full, Kh, full)  # = −gᵀ(step): the same cancellation-free form
            converged = dec <= np.where(ta >= tau_final[sel], 1e-12, 1e-3)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                smax = np.min(np.where(e < 0, -0.99 / e, np.inf), axis=1)
                # keep s − (Mq)_k > 0 along the step as well (fraction to the boundary)
                dsig = ds[:, None] - np.einsum("bkn,bn->bk", Ma, Dq * e)
                smax = np.minimum(smax, np.min(np.where(dsig < 0, -0.99 * sig / dsig, np.inf), axis=1))
            step = np.minimum(1.0, smax)
            quad = ~converged & (dec < 0.25)
            if np.any(quad):
                qi = np.flatnonzero(quad)
                qn = qa[qi] * (1.0 + step[qi, None] * e[qi])
                qn = qn / qn.sum(axis=1, keepdims=True)
                sn = sa[qi] + step[qi] * ds[qi]
                fine = np.isfinite(barrier(qn, sn, sel[qi]))
                qa[qi[fine]], sa[qi[fine]] = qn[fine], sn[fine]
                quad[qi[~fine]] = False
            f0 = barrier(qa, sa, sel)
            accept = converged | quad
            stalled = np.zeros_like(accept)
            for _ls in range(60):
                todo = np.flatnonzero(~accept)
                if todo.size == 0:
                    break
                qn = qa[todo] * (1.0 + step[todo, None] * e[todo])
                qn = qn / qn.sum(axis=1, keepdims=True)
                sn = sa[todo] + step[todo] * ds[todo]
                fn = barrier(qn, sn, sel[todo])
                ok = fn <= f0[todo] - 0.01 * step[todo] * dec[todo]
                # as in central_path: a tiny step passes if it is feasible and no worse beyond rounding; else
                # keep the point (an infeasible q would void the certificate) and end the row's stage
                tiny = step[todo] < 1e-12
                ok |= tiny & (fn <= f0[todo] + 1e-12 * np.maximum(1.0, np.abs(f0[todo])))
                stuck = ~ok & tiny
                qa[todo[ok]] = qn[ok]
                sa[todo[ok]] = sn[ok]
                accept[todo[ok]] = True
                accept[todo[stuck]] = stalled[todo[stuck]] = True
                step[todo[~ok]] *= 0.5
            q[sel], s[sel] = qa, sa
            u = np.max(np.einsum("bkn,bn->bk", Ma, qa), axis=1)
            improved = u < best_u[sel]
            best_q[sel[improved]], best_u[sel[improved]] = qa[improved], u[improved]
            active[sel[converged | stalled]] = False
        finished = tau >= tau_final
        if np.all(finished):
            break
        tau = np.where(finished, tau, tau * 16.0)
        active = ~finished
    return best_q, total
