r"""The stage problem polished to a certified bracket: :func:`stage_max_min` (the Bellman operators' stage).

max_{x ∈ Δ} min_{q ∈ U(ν, ρ)} xᵀMq for a batch, as :func:`are_ref.stage.solve_stage` solves it, then certified
by :func:`are_ref.stage.certify_stage` and, where the gap is still above the target, polished: by Newton's
method on the KKT system of the saddle point where nature's divergence constraint binds (:func:`polish_kkt`,
residual and Jacobian :func:`kkt_residual`), and by the support solve of the matrix game where it is slack
(:func:`are_ref.stage_paths.polish_corner`); the best certified candidate is kept per row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.kl_ball import solve_kl_ball
from are_ref.sets import get_family
from are_ref.stage import StageCertificate, certify_stage, fast_stage, solve_stage
from are_ref.stage_paths import polish_corner
from are_ref.worst_case import worst_case

__all__ = ["StageBound", "kkt_residual", "polish_kkt", "stage_max_min"]

Array = NDArray[np.float64]
Index = NDArray[np.intp]
Mask = NDArray[np.bool_]


@dataclass(frozen=True)
class StageBound:
    """A batch of stage problems max_x min_{q ∈ U(ν, ρ)} xᵀMq with a certified bracket.

    Attributes
    ----------
    value : (B,) float64    min_{q ∈ U} xᵀMq at the returned x (what x guarantees; a lower bound).
    upper : (B,) float64    max_a (M q̂)_a at the feasible q̂ = ``q_dual``: an upper bound on the stage value.
    x : (B, k) float64      the maximiser.
    q : (B, n) float64      nature's response to x (attains ``value``).
    q_dual : (B, n) float64 the feasible q̂ certifying ``upper`` (nature's minimax strategy up to the gap).
    """

    value: Array
    upper: Array
    x: Array
    q: Array
    q_dual: Array


def kkt_residual(
    M: Array, m: Array, r: Array, x: Array, u: Array, v: Array, S_mask: Array
) -> tuple[Array, Array]:
    """Residual and Jacobian of the stage KKT system in (x, u = log β, v) for scaled payoffs M ∈ [0, 1].

    With c = Mᵀx and nature's Gibbs response q ∝ m e^{−βc} (KL(q ‖ m) = r when the set binds):
    (Mq)_a = v on the support S, x_a = 0 off it, Σ x = 1, KL(q ‖ m) = r.
    """
    B, k, n = M.shape
    supp = m > 0
    beta = np.exp(np.minimum(u, 700.0))  # a diverging row gives a non-finite residual and is rejected
    c = np.einsum("bkn,bk->bn", M, x)
    cmin = np.min(np.where(supp, c, np.inf), axis=1)
    with np.errstate(under="ignore", over="ignore", invalid="ignore"):
        e = np.where(supp, m * np.exp(-beta[:, None] * np.where(supp, c - cmin[:, None], 0.0)), 0.0)
    Z = e.sum(axis=1)
    q = e / Z[:, None]
    cbar = np.sum(q * c, axis=1)
    dc = np.where(supp, c - cbar[:, None], 0.0)
    Sc = q * dc
    var = np.sum(Sc * dc, axis=1)
    Mq = np.einsum("bkn,bn->bk", M, q)
    MSc = np.einsum("bkn,bn->bk", M, Sc)
    kl = -beta * (cbar - cmin) - np.log(Z)
    A = M - Mq[:, :, None]
    AqA = np.einsum("bkn,bn,bjn->bkj", A, q, A)
    F = np.zeros((B, k + 2))
    F[:, :k] = np.where(S_mask, Mq - v[:, None], x)
    F[:, k] = x.sum(axis=1) - 1.0
    F[:, k + 1] = kl - r
    J = np.zeros((B, k + 2, k + 2))
    eye = np.broadcast_to(np.eye(k), (B, k, k))
    J[:, :k, :k] = np.where(S_mask[:, :, None], -beta[:, None, None] * AqA, eye)
    # ∂/∂u = β ∂/∂β
    J[:, :k, k] = np.where(S_mask, -MSc * beta[:, None], 0.0)
    J[:, :k, k + 1] = np.where(S_mask, -1.0, 0.0)
    J[:, k, :k] = 1.0
    J[:, k + 1, :k] = (beta**2)[:, None] * MSc
    J[:, k + 1, k] = beta * beta * var
    return F, J


def polish_kkt(M: Array, m: Array, r: Array, x0: Array, beta0: Array) -> tuple[Array, Mask]:
    """Newton on the stage KKT system from (x0, β0), adjusting the support (see :func:`kkt_residual`).

    Rows are scaled payoffs (B, k, n) ∈ [0, 1]; returns x (B, k) and a mask of rows that converged with a
    consistent support. The caller certifies x with the closed-form inner problem.
    """
    B, k, n = M.shape
    x = np.clip(x0, 0.0, None)
    x = x / x.sum(axis=1, keepdims=True)
    S_mask = x > 1e-6
    S_mask[np.arange(B), np.argmax(x, axis=1)] = True
    x = np.where(S_mask, x, 0.0)
    x = x / x.sum(axis=1, keepdims=True)
    u = np.log(beta0)
    F, _ = kkt_residual(M, m, r, x, u, np.zeros(B), S_mask)
    Mq = F[:, :k]
    v = np.max(np.where(S_mask, Mq, -np.inf), axis=1)
    ok = np.zeros(B, dtype=bool)
    active = np.ones(B, dtype=bool)
    for _round in range(6):
        for _it in range(40):
            act = np.flatnonzero(active)
            if act.size == 0:
                break
            F, J = kkt_residual(M[act], m[act], r[act], x[act], u[act], v[act], S_mask[act])
            norm = np.max(np.abs(F), axis=1)
            conv = norm < 1e-13
            try:
                step = -np.linalg.solve(J, F[:, :, None])[:, :, 0]
            except np.linalg.LinAlgError:
                step = np.stack([np.linalg.lstsq(J[j], -F[j], rcond=None)[0] for j in range(act.size)])
            step = np.where(np.isfinite(step), step, 0.0)
            # limit the step in u (β changes by at most e^{±2} per iteration)
            du = np.clip(step[:, k], -2.0, 2.0)
            t = np.ones(act.size)
            accepted = conv.copy()
            xa, ua, va = x[act].copy(), u[act].copy(), v[act].copy()
            for _ls in range(12):
                todo = np.flatnonzero(~accepted)
                if todo.size == 0:
                    break
                xn = xa[todo] + t[todo, None] * step[todo, :k]
                un = ua[todo] + t[todo] * du[todo]
                vn = va[todo] + t[todo] * step[todo, k + 1]
                Fn, _ = kkt_residual(M[act[todo]], m[act[todo]], r[act[todo]], xn, un, vn, S_mask[act[todo]])
                nn = np.max(np.abs(Fn), axis=1)
                good = np.isfinite(nn) & ((nn < (1.0 - 1e-4 * t[todo]) * norm[todo]) | (t[todo] < 1e-3))
                gi = todo[good]
                xa[gi], ua[gi], va[gi] = xn[good], un[good], vn[good]
                accepted[gi] = True
                t[todo[~good]] *= 0.5
            x[act], u[act], v[act] = xa, ua, va
            stalled = ~conv & (t < 1e-3)
            active[act[conv | stalled]] = False
            ok[act[conv]] = True
            ok[act[stalled]] = False
        # support check on the rows that converged
        F, _ = kkt_residual(M, m, r, x, u, v, S_mask)
        beta = np.exp(np.minimum(u, 700.0))
        c = np.einsum("bkn,bk->bn", M, x)
        supp = m > 0
        cmin = np.min(np.where(supp, c, np.inf), axis=1)
        with np.errstate(under="ignore", over="ignore", invalid="ignore"):
            e = np.where(supp, m * np.exp(-beta[:, None] * np.where(supp, c - cmin[:, None], 0.0)), 0.0)
        q = e / e.sum(axis=1, keepdims=True)
        Mq = np.einsum("bkn,bn->bk", M, q)
        neg = S_mask & (x < -1e-13)
        viol = ~S_mask & (Mq > v[:, None] + 1e-12)
        change = ok & (np.any(neg, axis=1) | np.any(viol, axis=1))
        if not np.any(change):
            break
        for j in np.flatnonzero(change):
            if np.any(neg[j]):
                a = int(np.argmin(np.where(neg[j], x[j], np.inf)))
                S_mask[j, a] = False
                x[j, a] = 0.0
            else:
                a = int(np.argmax(np.where(viol[j], Mq[j], -np.inf)))
                S_mask[j, a] = True
            xj = np.clip(x[j], 0.0, None)
            if xj.sum() <= 0:
                xj = S_mask[j].astype(float)
            x[j] = np.where(S_mask[j], xj, 0.0) / np.where(S_mask[j], xj, 0.0).sum()
            if not np.isfinite(x[j]).all():
                x[j] = S_mask[j] / S_mask[j].sum()
            ok[j] = False
            active[j] = True
    x = np.clip(x, 0.0, None)
    x = x / x.sum(axis=1, keepdims=True)
    return x, ok


def _bound(cert: StageCertificate) -> StageBound:
    """The stage bracket of a certificate: value = min(primal, dual) of min_q xᵀMq (what x certifiably
    guarantees), upper = max_a (M q̂)_a at the feasible q̂, never below value."""
    value = cert.guaranteed
    return StageBound(value=value, upper=np.maximum(cert.upper, value), x=cert.x, q=cert.q, q_dual=cert.q_dual)


def _pick(a: StageBound, b: StageBound, use_b: Mask) -> StageBound:
    sel = use_b[:, None]
    return StageBound(
        value=np.where(use_b, b.value, a.value),
        upper=np.where(use_b, b.upper, a.upper),
        x=np.where(sel, b.x, a.x),
        q=np.where(sel, b.q, a.q),
        q_dual=np.where(sel, b.q_dual, a.q_dual),
    )


def _replace_rows(a: StageBound, idx: Index, value: Array, upper: Array, x: Array, q: Array,
                  q_dual: Array) -> StageBound:
    out = StageBound(value=a.value.copy(), upper=a.upper.copy(), x=a.x.copy(), q=a.q.copy(),
                     q_dual=a.q_dual.copy())
    out.value[idx], out.upper[idx], out.x[idx], out.q[idx], out.q_dual[idx] = value, upper, x, q, q_dual
    return out


def stage_max_min(
    M: ArrayLike,
    nu: ArrayLike,
    radius: float | None | ArrayLike,
    family: str,
    *,
    warm_x: ArrayLike | None = None,
    gap_target: float = 1e-12,
) -> StageBound:
    """max_{x ∈ Δ} min_{q ∈ U(ν, ρ)} xᵀ M q for a batch (B, k, n), with a certified bracket [value, upper].

    :func:`~are_ref.stage.solve_stage` (its active-set Newton method, started from ``warm_x``, a previous
    sweep's maximiser, where given) solves the batch to ``gap_target`` relative to range M. Its x is certified
    here by the closed-form inner problem (value = min(primal, dual) of min_q xᵀMq, upper = max_a (M q̂)_a at a
    feasible q̂). Rows whose gap still exceeds ``gap_target`` · (1 + range M) are polished: by Newton's method on
    the KKT system of the saddle point where nature's divergence constraint binds (support S of x; (Mq*)_a equal
    on S, q* nature's Gibbs response with KL(q* ‖ m) = r), and by the support linear solve of
    :func:`~are_ref.stage_paths.polish_corner` where it is slack; the best certified candidate is kept. ``radius`` None:
    interaction off, exactly max_a (Mν)_a at a pure x.
    """
    Ma = np.asarray(M, dtype=np.float64)
    nu_a = np.asarray(nu, dtype=np.float64)
    if Ma.ndim != 3 or nu_a.shape != (Ma.shape[0], Ma.shape[2]):
        raise ValueError(f"M must be (B, k, n) and nu (B, n); got {Ma.shape} and {nu_a.shape}")
    B, k, n = Ma.shape
    if radius is None or n == 1:
        pay = np.einsum("bkn,bn->bk", Ma, nu_a)
        a = np.argmax(pay, axis=1)
        x = np.zeros((B, k))
        x[np.arange(B), a] = 1.0
        val = pay[np.arange(B), a]
        return StageBound(value=val, upper=val.copy(), x=x, q=nu_a.copy(), q_dual=nu_a.copy())
    rad = np.broadcast_to(np.asarray(radius, dtype=np.float64), (B,)).copy()
    if k == 1:
        wc = worst_case(Ma[:, 0, :], nu_a, rad, family)
        return StageBound(value=np.minimum(wc.value, wc.dual), upper=wc.value, x=np.ones((B, 1)), q=wc.p,
                          q_dual=wc.p)
    wx = None
    if warm_x is not None:
        wx = np.asarray(warm_x, dtype=np.float64)
        if wx.shape != (B, k):
            raise ValueError(f"warm_x must have shape {(B, k)}, got {wx.shape}")
        # a start needs a positive sum: rows that do not have one start from the uniform x
        wx = np.where((np.all(wx >= 0, axis=1) & (wx.sum(axis=1) > 0))[:, None], np.clip(wx, 0.0, None), 1.0)
    rng_M = np.ptp(Ma, axis=(1, 2))
    target = gap_target * (1.0 + rng_M)
    x0 = np.full((B, k), 1.0 / k) if wx is None else wx / wx.sum(axis=1, keepdims=True)
    st, _ = fast_stage(Ma, nu_a, rad, family, gap_target, x0)
    best = _bound(certify_stage(Ma, nu_a, rad, family, st.x, st.dual_q))
    for attempt in ("polish", "paths"):
        need = np.flatnonzero((best.upper - best.value) > target)
        if not need.size:
            break
        if attempt == "polish":
            cand = _polish_rows(Ma[need], nu_a[need], rad[need], family, best.x[need], target[need])
        else:  # solve_stage with its central-path and LP fallbacks
            full = solve_stage(Ma[need], nu_a[need], rad[need], family, tol=gap_target, warm_x=best.x[need])
            cand = _bound(certify_stage(Ma[need], nu_a[need], rad[need], family, full.x, full.dual_q))
        use = (cand.upper - cand.value) < (best.upper[need] - best.value[need])
        best = _replace_rows(best, need[use], cand.value[use], cand.upper[use], cand.x[use], cand.q[use],
                             cand.q_dual[use])
    return best


def _polish_rows(Ma: Array, nu_a: Array, rad: Array, family: str, x0: Array, target: Array) -> StageBound:
    """Certify x0, its interior Newton polish and its slack-regime support solve; the best per row (B, k, n)."""
    B, k, n = Ma.shape
    rng_M = np.ptp(Ma, axis=(1, 2))
    m, r = get_family(family).kl_ball(nu_a, rad)
    lo = Ma.min(axis=(1, 2))
    Ms = (Ma - lo[:, None, None]) / np.where(rng_M > 0, rng_M, 1.0)[:, None, None]

    def better(a: StageBound, b: StageBound) -> Mask:
        return (b.upper - b.value) < (a.upper - a.value)

    lam = solve_kl_ball(np.einsum("bkn,bk->bn", Ms, x0), m, r).multiplier
    live = (r > 0) & (rng_M > 0)
    best_c = _bound(certify_stage(Ma, nu_a, rad, family, x0))
    interior = live & np.isfinite(lam) & (lam > 0)
    if np.any(interior):
        xi = x0.copy()
        xp, okp = polish_kkt(Ms[interior], m[interior], r[interior], x0[interior], 1.0 / lam[interior])
        xi[np.flatnonzero(interior)[okp]] = xp[okp]
        cand = _bound(certify_stage(Ma, nu_a, rad, family, xi))
        best_c = _pick(best_c, cand, better(best_c, cand))
    # where the interior polish did not close the gap, try the slack regime (λ = 0)
    slack = live & ((best_c.upper - best_c.value) > target)
    if np.any(slack):
        xs = x0.copy()
        q_alt = np.full((B, n), np.nan)
        xc, qc, okc = polish_corner(Ms[slack], m[slack], r[slack], x0[slack])
        sel = np.flatnonzero(slack)[okc]
        xs[sel] = xc[okc]
        q_alt[sel] = qc[okc]
        cand = _bound(certify_stage(Ma, nu_a, rad, family, xs, q_alt))
        best_c = _pick(best_c, cand, better(best_c, cand))
    return best_c
