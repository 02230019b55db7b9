r"""The stage solver's fast path: active-set Newton on the dual F(x, λ) (see :mod:`are_ref.stage`).

For scaled payoffs Ms ∈ [0, 1] (B, k, n), a KL ball (base m, radius r) from the family
(:meth:`are_ref.sets.SetFamily.kl_ball`) and c = Msᵀx,

.. math::

    F(x, \lambda) = -\lambda \log \mathbb{E}_m e^{-c/\lambda} - \lambda r,

maximised over x ∈ Δ, λ > 0 by :func:`active_set_newton`; :func:`stage_gibbs` is nature's Gibbs tilt and F,
:func:`lambda_steps` the scalar Newton steps on λ at fixed x, :func:`solve_rows` the batched linear solve shared
with the central paths of :mod:`are_ref.stage_paths`. No family is named here: the caller hands over the ball.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from are_ref.kl_ball import solve_kl_ball

__all__ = ["NewtonResult", "active_set_newton", "lambda_steps", "solve_rows", "stage_gibbs"]


def stage_gibbs(
    Ms: NDArray[np.float64], logm: NDArray[np.float64], r: NDArray[np.float64], x: NDArray[np.float64],
    lam: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The Gibbs tilt q ∝ m e^{−c/λ} at c = Msᵀx and F(x, λ) = −λ log E_m e^{−c/λ} − λ r (log-sum-exp; ``logm``
    is −inf off the support). Shapes (B, k, n), (B, n), (B,), (B, k), (B,) → q (B, n), F (B,)."""
    c = np.einsum("bkn,bk->bn", Ms, x)
    with np.errstate(under="ignore", invalid="ignore"):
        a = logm - c / lam[:, None]
        amax = np.max(a, axis=1)
        e = np.exp(a - amax[:, None])
        s = e.sum(axis=1)
        q = e / s[:, None]
        F = -lam * (amax + np.log(s) + r)
    return q, F


def lambda_steps(
    Ms: NDArray[np.float64], logm: NDArray[np.float64], r: NDArray[np.float64], x: NDArray[np.float64],
    lam: NDArray[np.float64], q: NDArray[np.float64], F: NDArray[np.float64], steps: int = 2,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Newton steps on λ ↦ F(x, λ) at fixed x in the scaled variable (λ e^{e}, e = λ ∂_λF / (Var_q(c)/λ)),
    each capped at |e| ≤ 3 and kept only where F does not fall (F(x, ·) is concave). Returns λ, q, F."""
    lam, q, F = lam.copy(), q.copy(), F.copy()
    c = np.einsum("bkn,bk->bn", Ms, x)
    rows = np.arange(x.shape[0])
    for _ in range(steps):
        qc = np.sum(q[rows] * c[rows], axis=1)
        var = np.sum(q[rows] * c[rows] ** 2, axis=1) - qc * qc
        gl = F[rows] - qc  # λ ∂F/∂λ
        with np.errstate(divide="ignore", invalid="ignore"):
            e = np.clip(np.where(var > 0, gl * lam[rows] / var, 0.0), -3.0, 3.0)
        # rows whose λ is already within 1e-6 (relative) of the partial optimum are left to the joint step
        move = np.abs(e) > 1e-6
        rows, e = rows[move], e[move]
        if rows.size == 0:
            break
        ln = lam[rows] * np.exp(e)
        qn, Fn = stage_gibbs(Ms[rows], logm[rows], r[rows], x[rows], ln)
        up = Fn >= F[rows]
        u = rows[up]
        lam[u], q[u], F[u] = ln[up], qn[up], Fn[up]
        rows = u
    return lam, q, F


@dataclass(frozen=True)
class NewtonResult:
    """The active-set Newton method's end point: x (B, k), λ (B,), the rows that met the stopping rule and the
    iteration count (the batch's slowest row)."""

    x: NDArray[np.float64]
    lam: NDArray[np.float64]
    converged: NDArray[np.bool_]
    iterations: int


def active_set_newton(
    Ms: NDArray[np.float64],
    m: NDArray[np.float64],
    r: NDArray[np.float64],
    x0: NDArray[np.float64],
    tol: float,
    max_iter: int = 25,
) -> NewtonResult:
    r"""max F(x, λ) over x ∈ Δ, λ > 0 by an active-set Newton method, for scaled payoffs Ms ∈ [0, 1] (B, k, n),
    base m (B, n) with at least two support points and radius r > 0 (B,).

    Scaled step dλ = λ·e (so the λ row of the Jacobian is −c and the system stays conditioned as λ → 0). With
    C = Cov_q(M) (k × k, rows of M as random variables under the tilt q), the Hessian in (x, e) is

    .. math::   \nabla^2 F = -\frac{1}{\lambda} \begin{pmatrix} C & -Cx \\ -x^\top C & x^\top C x \end{pmatrix},
                \qquad \nabla F = \big(Mq,\; \lambda\,\partial_\lambda F = F - x^\top M q\big)

    (F is positively homogeneous in (x, λ), so (x, 1) spans the Hessian's null space; Σ dx = 0 excludes it).
    Each step solves the equality-constrained Newton system on the free set (x_a > 0, plus, once the current face
    is solved (the last step full and ≤ 1e-3), the action with the largest multiplier violation
    (Mq)_a − xᵀMq > tol/10 at x_a = 0), regularised by δ = 10‖projected gradient‖² (Levenberg–Marquardt: bounded
    steps where C is singular, nature's tilt living on ≤ |free| columns; Newton's rate as δ → 0), with the
    projected gradient instead where the solve gives no ascent direction and the step scaled to |e| ≤ 3; then a
    ratio test (the blocking x_a is set to 0 and leaves the free set) and an Armijo backtrack on F; λ moves as
    λ e^{s·e} (> 0; the Newton step to first order), then up to two scalar Newton steps on F(x, ·)
    (:func:`lambda_steps`) move it towards its partial optimum for the new x. A row stops when a full step of
    size ≤ √(tol/100) was taken with no action to add (the next error is of order its square), when its line
    search stalls, or when λ < 1e-6 (scaled payoffs: nature's tilt then weighs every column 3e-5 above the
    cheapest by ≤ e^{−30}; the LP regime, left to the caller's support solve). The caller certifies x with the
    closed-form inner problem.
    """
    B, k, n = Ms.shape
    supp = m > 0
    with np.errstate(divide="ignore"):
        logm = np.where(supp, np.log(m), -np.inf)
    x = x0.copy()
    # λ: nature's multiplier for x0 in closed form (scaled units); where that is 0 or ∞ (constant costs, a
    # reachable argmin), the small-β expansion KL ≈ Var_m(c)/(2λ²) = r; kept in a sane range
    c0 = np.einsum("bkn,bk->bn", Ms, x)
    lam = solve_kl_ball(c0, m, r).multiplier
    mean = np.sum(m * c0, axis=1)
    var = np.sum(m * (c0 - mean[:, None]) ** 2, axis=1)
    guess = np.clip(np.sqrt(var / (2.0 * r)), 1e-3, 1e3)
    lam = np.clip(np.where(np.isfinite(lam) & (lam > 0), lam, guess), 1e-6, 1e6)
    q, F = stage_gibbs(Ms, logm, r, x, lam)
    done = np.zeros(B, dtype=bool)
    converged = np.zeros(B, dtype=bool)
    face_done = np.ones(B, dtype=bool)  # the start's support may miss an action: test the multipliers at once
    step_tol = np.sqrt(0.01 * tol)
    total = 0
    for _it in range(max_iter):
        act = np.flatnonzero(~done)
        if act.size == 0:
            break
        total += 1
        A = act.size
        Ma, xa, la, qa, Fa, ra, lma = Ms[act], x[act], lam[act], q[act], F[act], r[act], logm[act]
        Mq = np.einsum("bkn,bn->bk", Ma, qa)
        nu = np.sum(xa * Mq, axis=1)  # the multiplier of Σx = 1 (equal to (Mq)_a on the support at optimum)
        gl = Fa - nu  # λ ∂F/∂λ = λ (KL(q ‖ m) − r), without the cancellation of KL − r
        free = xa > 0
        # add an action only once the current face is solved (else a just-dropped action ping-pongs back)
        viol = np.where(free, -np.inf, Mq - nu[:, None])
        j = np.argmax(viol, axis=1)
        enter = face_done[act] & (viol[np.arange(A), j] > 0.1 * tol)
        free[np.flatnonzero(enter), j[enter]] = True
        fm = free.astype(np.float64)
        # C = Cov_q(M) restricted to the free actions
        C = (Ma * qa[:, None, :]) @ Ma.transpose(0, 2, 1) - Mq[:, :, None] * Mq[:, None, :]
        C *= fm[:, :, None] * fm[:, None, :]
        Cx = np.einsum("bkj,bj->bk", C, xa)
        # λ·(−∇²F) with the constraint Σ_free dx = 0; fixed actions get identity rows (dx_a = 0)
        K = np.zeros((A, k + 2, k + 2))
        K[:, :k, :k] = C
        K[:, :k, k] = -Cx
        K[:, k, :k] = -Cx
        K[:, k, k] = np.sum(Cx * xa, axis=1)
        diag = np.einsum("bii->bi", K)
        # Levenberg–Marquardt term δ = 10·‖projected gradient‖²: bounded steps where the face is too large for
        # nature's effective support (C singular: F linear along a direction), Newton's rate as δ → 0
        pg = la * (np.max(np.where(free, np.abs(Mq - nu[:, None]), 0.0), axis=1) + np.abs(gl))
        diag[:, : k + 1] += (np.maximum(1e-13 * np.max(diag[:, : k + 1], axis=1), 10.0 * pg**2) + 1e-300)[:, None]
        diag[:, :k] += 1.0 - fm
        K[:, :k, k + 1] = fm
        K[:, k + 1, :k] = fm
        rhs = np.zeros((A, k + 2))
        rhs[:, :k] = fm * (la[:, None] * Mq)
        rhs[:, k] = la * gl
        sol = solve_rows(K, rhs)
        d = fm * sol[:, :k]
        e = sol[:, k]
        slope = np.sum(d * Mq, axis=1) + e * gl  # gᵀ(step) ≥ 0: the ascent rate
        # Where the system is too ill-conditioned for an ascent direction (nature's tilt on ≤ k points, λ → 0),
        # the projected gradient instead (scaled variables, Σ_free dx = 0)
        bad = ~(np.isfinite(slope) & (slope > 0) & np.all(np.isfinite(sol), axis=1))
        if np.any(bad):
            gx = fm[bad] * Mq[bad]
            gx -= fm[bad] * (gx.sum(axis=1) / fm[bad].sum(axis=1))[:, None]
            d[bad], e[bad] = gx, gl[bad]
            slope[bad] = np.sum(d[bad] * Mq[bad], axis=1) + e[bad] * gl[bad]
        # a full step changes λ by at most e^3: scale the whole direction (it stays an ascent direction)
        cap = np.minimum(1.0, 3.0 / np.maximum(np.abs(e), 1e-300))
        d *= cap[:, None]
        e = e * cap
        slope = slope * cap
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where((d < 0) & (xa > 0), xa / -d, np.inf)
        smax = np.min(ratio, axis=1)
        blocking = np.argmin(ratio, axis=1)
        s = np.minimum(1.0, smax)
        accepted = np.zeros(A, dtype=bool)
        for _ls in range(40):
            todo = np.flatnonzero(~accepted)
            if todo.size == 0:
                break
            st = s[todo]
            xn = xa[todo] + st[:, None] * d[todo]
            hit = np.flatnonzero(st >= smax[todo])
            xn[hit, blocking[todo][hit]] = 0.0
            xn = np.clip(xn, 0.0, None)  # an entering action with dx < 0 stays at 0
            xn /= xn.sum(axis=1, keepdims=True)
            ln = la[todo] * np.exp(st * e[todo])
            qn, Fn = stage_gibbs(Ma[todo], lma[todo], ra[todo], xn, ln)
            # Armijo, up to the rounding of F (near the optimum the increase is below it)
            good = Fn >= Fa[todo] + 1e-4 * st * slope[todo] - 1e-15 * (1.0 + np.abs(Fa[todo]))
            g = todo[good]
            rows = act[g]
            x[rows], lam[rows], q[rows], F[rows] = xn[good], ln[good], qn[good], Fn[good]
            accepted[g] = True
            s[todo[~good]] *= 0.5
        # λ re-optimised for the new x (safeguarded scalar Newton steps on the concave F(x, ·)): the joint
        # model's λ step is unreliable where C is ill-conditioned, and a joint step from a λ far from its
        # partial optimum wanders along the λ → 0 ridge
        acc_rows = act[accepted]
        if acc_rows.size:
            lam[acc_rows], q[acc_rows], F[acc_rows] = lambda_steps(
                Ms[acc_rows], logm[acc_rows], r[acc_rows], x[acc_rows], lam[acc_rows], q[acc_rows], F[acc_rows])
        small = (s >= 1.0) & (np.max(np.abs(d), axis=1) <= step_tol) & (np.abs(e) <= step_tol) & ~enter
        face_done[act] = accepted & (s >= 1.0) & (np.max(np.abs(d), axis=1) <= 1e-3) & (np.abs(e) <= 1e-3)
        fin = small & accepted & ~np.any(np.where(xa > 0, False, viol > 0.1 * tol), axis=1)
        converged[act[fin]] = True
        done[act[fin | ~accepted]] = True
        done[act[lam[act] < 1e-6]] = True
    return NewtonResult(x=x / x.sum(axis=1, keepdims=True), lam=lam, converged=converged, iterations=total)


def solve_rows(K: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve K[b] e[b] = rhs[b] for every b; least squares only for the rows whose K is singular.

    (A least-squares solve of every row whenever one is singular truncates the small singular values of the
    others' ill-conditioned but regular systems, and stalls their paths: the rows must not interact.)
    """
    try:
        return np.asarray(np.linalg.solve(K, rhs[:, :, None])[:, :, 0], dtype=np.float64)
    except np.linalg.LinAlgError:
        out = np.empty_like(rhs)
        for i in range(K.shape[0]):
            try:
                out[i] = np.linalg.solve(K[i], rhs[i])
            except np.linalg.LinAlgError:
                out[i] = np.linalg.lstsq(K[i], rhs[i], rcond=None)[0]
        return out
