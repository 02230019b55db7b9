r"""The agent's stage problem: a matrix game against nature's interaction set.

At a state, agent i with stage payoffs M (its own actions × the others' joint actions) mixes x ∈ Δ(A_i) and nature
picks the others' joint action distribution q within the interaction set U(ν, ρ) of Eq. 8 (ν = π_{−i}(· | s)):

.. math::

    v = \max_{x \in \Delta} \min_{q \in U(\nu, \rho)} x^\top M q
      = \min_{q \in U(\nu, \rho)} \max_k (Mq)_k \qquad \text{(minimax: both sets convex and compact)}.

The definition as a convex program (:func:`solve_stage_cvxpy`): min_{q ∈ U, t} t s.t. Mq ≤ t·1, x being the
multiplier of the constraint.

Fast reformulation (:func:`solve_stage`). Writing the set as a KL ball of radius r around a base m (see
:mod:`are_ref.worst_case`) and dualising the inner minimum,

.. math::

    v = \max_{x \in \Delta,\, \lambda \ge 0} F(x, \lambda), \qquad
    F(x, \lambda) = -\lambda \log \mathbb{E}_m e^{-(M^\top x)/\lambda} - \lambda r,

a smooth jointly concave problem in k + 1 variables (F is the perspective of a concave function of a linear map).
Its derivatives, with q the Gibbs tilt of m at costs Mᵀx and temperature λ:
∇ₓF = M q, ∂_λ F = KL(q ‖ m) − r, ∇²F = −(1/λ) J Cov_q Jᵀ with J = [M; −(Mᵀx)ᵀ/λ].
The fast solver maximises F by an active-set Newton method (:func:`_active_set_newton`): Newton steps on the
equality-constrained problem over the current support of x (and λ, in the scaled variable dλ = λ·e), actions
dropped by a ratio test when they reach 0 and added, once the current face is solved, where their multiplier
(Mq)_a − xᵀMq is positive; a Levenberg–Marquardt term that vanishes at the optimum, an Armijo search on F,
and λ re-optimised for each new x by scalar Newton steps. F is smooth where λ > 0, so the iteration converges
quadratically once the support is right: 6–12 steps from the uniform x on random 5 × 25 games, 2 from a nearby
warm start (a sweep's previous x). Where nature's
constraint is slack at the optimum (λ* = 0: the game is the matrix game on supp m) Newton stalls as λ → 0; those
games go to the support solve of the matrix game (:func:`_polish_corner`), then to the LP by HiGHS
(:func:`_lp_nature`), each certified, and what remains (the constraint barely binding, degenerate ties) to the
earlier method: the central path of max t·F + Σ log x_k + log λ (damped Newton in scaled variables, up to
t = (k + 1)/ε) and nature's own central path where the agent's q̂ does not close the gap.

Certificate. For the returned x the closed-form inner problem gives the *primal bound* v_lo = min_{q ∈ U} xᵀMq (the
value x guarantees) and its minimiser q; the *dual bound* v_hi = max_k (Mq)_k is what the best pure action earns
against that feasible q. Then v_lo ≤ v ≤ v_hi and ``gap = v_hi − v_lo`` bounds the error of both the value and x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.entropy import kl_divergence
from are_ref.spec import check_family
from are_ref.worst_case import _base_and_radius, _prepare, _solve_clarabel, _tilt, in_set, set_divergence, worst_case

__all__ = ["StageResult", "solve_stage", "solve_stage_cvxpy", "STAGE_TOL"]

#: Target accuracy of the fast stage solver, relative to the range of M: gap ≤ STAGE_TOL · (max M − min M).
STAGE_TOL = 1e-9


@dataclass(frozen=True)
class StageResult:
    """Solution of a batch of stage problems max_x min_{q ∈ U} xᵀ M q.

    Attributes
    ----------
    value : (...,) float64
        The primal bound min_{q ∈ U} xᵀMq at the returned x: the value x guarantees.
    x : (..., k) float64
        The agent's (mixed) maximiser.
    q : (..., n) float64
        Nature's worst-case response to x (in the set).
    dual_bound : (...,) float64
        max_k (M q̂)_k for a feasible q̂ (``dual_q``): no x earns more than this against q̂, so the true value
        lies in [value, dual_bound].
    dual_q : (..., n) float64
        The feasible q̂ certifying the dual bound (nature's minimax strategy up to the gap). It differs from
        ``q`` where nature's response to x is not unique (ties in xᵀM at the optimum).
    iterations : int
        Newton steps of the active-set method (the batch's slowest row), plus those of the central paths (summed
        over their stages) where rows fell back to them.
    """

    value: NDArray[np.float64]
    x: NDArray[np.float64]
    q: NDArray[np.float64]
    dual_bound: NDArray[np.float64]
    dual_q: NDArray[np.float64]
    iterations: int

    @property
    def primal_bound(self) -> NDArray[np.float64]:
        return self.value

    @property
    def gap(self) -> NDArray[np.float64]:
        """dual_bound − value ≥ 0: the duality gap certificate."""
        return self.dual_bound - self.value


def _prepare_stage(
    M: ArrayLike, nominal_q: ArrayLike, radius: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], tuple[int, ...]]:
    Ma = np.asarray(M, dtype=np.float64)
    nu = np.asarray(nominal_q, dtype=np.float64)
    if Ma.ndim < 2:
        raise ValueError(f"M must have shape (..., k, n) (own actions × others' joint actions); got {Ma.shape}")
    if nu.ndim < 1 or nu.shape[-1] != Ma.shape[-1]:
        raise ValueError(f"nominal_q must have shape (..., {Ma.shape[-1]}) to match M {Ma.shape}; got {nu.shape}")
    k, n = Ma.shape[-2:]
    if k == 0 or n == 0:
        raise ValueError(f"M has an empty action axis: shape {Ma.shape}")
    if not np.all(np.isfinite(Ma)):
        idx = np.argwhere(~np.isfinite(Ma))[0]
        raise ValueError(f"M has a non-finite entry at index {tuple(int(i) for i in idx)}")
    try:
        lead = np.broadcast_shapes(Ma.shape[:-2], nu.shape[:-1], np.shape(radius))
    except ValueError as err:
        raise ValueError(
            f"batch shapes do not broadcast: M {Ma.shape[:-2]}, nominal_q {nu.shape[:-1]}, radius {np.shape(radius)}"
        ) from err
    M2 = np.broadcast_to(Ma, (*lead, k, n)).reshape(-1, k, n)
    nu2 = np.broadcast_to(nu, (*lead, n)).reshape(-1, n)
    r2 = np.broadcast_to(np.asarray(radius, dtype=np.float64), lead).reshape(-1)
    return M2, nu2, r2, lead


def solve_stage(
    M: ArrayLike,
    nominal_q: ArrayLike,
    radius: ArrayLike,
    family: str,
    *,
    solver: str = "fast",
    tol: float = STAGE_TOL,
    warm_x: ArrayLike | None = None,
) -> StageResult:
    """max_{x ∈ Δ} min_{q ∈ U(ν, ρ)} xᵀ M q for a batch of stage games (Eq. 13's inner max-min at one state).

    Parameters
    ----------
    M : array (..., k, n) float64
        Stage payoffs of the maximising agent: rows its own actions, columns the others' joint actions.
    nominal_q : array (..., n) float64
        Nominal distribution ν of the others' joint action (rows on the simplex).
    radius : float or array broadcastable to (...,)
        ρ ≥ 0 of the family's set.
    family : "entropy" or "kl".
    solver : "fast" (active-set Newton on F, see the module docstring) or "cvxpy" (the definition).
    tol : float
        Target gap relative to the range of M (fast solver).
    warm_x : array broadcastable to (..., k), optional
        A starting x per game (e.g. the previous sweep's maximiser), rows ≥ 0 with a positive sum (normalised
        here). Only the iteration count depends on it; the answer is certified either way.

    Returns
    -------
    StageResult with the certificate ``gap`` (≤ tol · range(M) on success).
    """
    check_family(family)
    if solver == "cvxpy":
        return solve_stage_cvxpy(M, nominal_q, radius, family)
    if solver != "fast":
        raise ValueError(f"unknown solver {solver!r}: expected 'fast' or 'cvxpy'")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be positive, got {tol!r}")
    M2, nu2, r2, lead = _prepare_stage(M, nominal_q, radius)
    _prepare(M2[:, 0, :], nu2, r2)  # validates nominal_q rows and radius as worst_case does
    B, k, n = M2.shape
    x0 = np.full((B, k), 1.0 / k) if warm_x is None else _prepare_warm(warm_x, lead, k)
    res, miss = _fast_stage(M2, nu2, r2, family, tol, x0)
    if np.any(miss):
        # rows neither Newton nor the support solve certified (the KL constraint barely binding, ties,
        # ill-conditioning): the central paths and the LP, and per row the candidate with the smaller gap
        idx = np.flatnonzero(miss)
        m, r = _base_and_radius(nu2[idx], r2[idx], family)
        lo = M2[idx].min(axis=(1, 2))
        rng = M2[idx].max(axis=(1, 2)) - lo
        Ms = (M2[idx] - lo[:, None, None]) / rng[:, None, None]
        fb = _solve_by_paths(M2[idx], nu2[idx], r2[idx], family, Ms, m, r, rng, tol)
        take = (fb.dual_bound - fb.value) < (res.dual_bound[idx] - res.value[idx])
        res = _replace(res, idx[take], fb, take, res.iterations + fb.iterations)
    return StageResult(
        value=res.value.reshape(lead),
        x=res.x.reshape(*lead, k),
        q=res.q.reshape(*lead, n),
        dual_bound=res.dual_bound.reshape(lead),
        dual_q=res.dual_q.reshape(*lead, n),
        iterations=int(res.iterations),
    )


def _replace(res: StageResult, rows: NDArray[np.intp], other: StageResult, take: NDArray[np.bool_],
             iterations: int) -> StageResult:
    """``res`` with its rows ``rows`` replaced by the rows ``take`` of ``other`` (flat (B,) records)."""
    out = StageResult(value=res.value.copy(), x=res.x.copy(), q=res.q.copy(), dual_bound=res.dual_bound.copy(),
                      dual_q=res.dual_q.copy(), iterations=iterations)
    out.value[rows], out.x[rows], out.q[rows] = other.value[take], other.x[take], other.q[take]
    out.dual_bound[rows], out.dual_q[rows] = other.dual_bound[take], other.dual_q[take]
    return out


def _fast_stage(
    M2: NDArray[np.float64],
    nu2: NDArray[np.float64],
    r2: NDArray[np.float64],
    family: str,
    tol: float,
    x0: NDArray[np.float64],
) -> tuple[StageResult, NDArray[np.bool_]]:
    """The fast path on validated flat inputs (B, k, n), (B, n), (B,), start x0 (B, k): closed forms where q is
    pinned, active-set Newton, the support solve where Newton ends in the LP regime; each x certified by the
    closed-form inner problem. Returns the flat record and the mask of rows whose gap exceeds tol · range(M)."""
    B, k, n = M2.shape
    m, r = _base_and_radius(nu2, r2, family)
    lo = M2.min(axis=(1, 2))
    rng = M2.max(axis=(1, 2)) - lo
    scale = np.where(rng > 0, rng, 1.0)
    Ms = (M2 - lo[:, None, None]) / scale[:, None, None]

    x = np.full((B, k), 1.0 / k)
    iters = 0
    # U = {m} where r = 0 or m is a point mass: q is pinned at m, and the agent mixes its best pure replies
    pinned = (r <= 0.0) | (np.count_nonzero(m > 0, axis=1) == 1)
    if np.any(pinned):
        pay = np.einsum("bkn,bn->bk", Ms[pinned], m[pinned])
        best = pay >= pay.max(axis=1, keepdims=True) - 1e-15
        x[pinned] = best / best.sum(axis=1, keepdims=True)
    run = (k > 1) & (rng > 0) & ~pinned
    if np.any(run):
        newton = _active_set_newton(Ms[run], m[run], r[run], x0[run], tol)
        x[run] = newton.x
        iters = newton.iterations
    # nature's response to x in closed form: the primal bound; its best reply the dual bound
    inner = worst_case(np.einsum("bkn,bk->bn", M2, x), nu2, r2, family)
    q_cert = inner.p.copy()
    q_cert[pinned] = m[pinned]
    upper = np.max(np.einsum("bkn,bn->bk", M2, q_cert), axis=1)
    value = inner.value
    q = inner.p
    miss = run & ((upper - value) > tol * rng)
    if np.any(miss):
        # Newton's x is near the LP regime's optimum (λ → 0) on most of these rows: the support solve of the
        # matrix game there, certified (its q must lie in the set, its x is evaluated in closed form)
        idx = np.flatnonzero(miss)
        xc, qc, okc = _polish_corner(Ms[idx], m[idx], r[idx], x[idx])
        if np.any(okc):
            rows = idx[okc]
            cand = worst_case(np.einsum("bkn,bk->bn", M2[rows], xc[okc]), nu2[rows], r2[rows], family)
            qa = qc[okc]
            feas = in_set(qa, nu2[rows], r2[rows], family, atol=0.0)
            up_resp = np.max(np.einsum("bkn,bn->bk", M2[rows], cand.p), axis=1)
            up_lp = np.where(feas, np.max(np.einsum("bkn,bn->bk", M2[rows], qa), axis=1), np.inf)
            use_lp = up_lp < up_resp
            up_c = np.where(use_lp, up_lp, up_resp)
            q_c = np.where(use_lp[:, None], qa, cand.p)
            take = (up_c - cand.value) < (upper[rows] - value[rows])
            tr = rows[take]
            x[tr], value[tr], q[tr] = xc[okc][take], cand.value[take], cand.p[take]
            q_cert[tr], upper[tr] = q_c[take], up_c[take]
        miss = run & ((upper - value) > tol * rng)
    if np.any(miss):
        # the support guess was wrong: the LP min_{q ∈ Δ(supp m)} max_k (Mq)_k by HiGHS (about 1 ms a game);
        # where its q lies in the set, the stage game is that LP (U ⊆ Δ(supp m)) and its dual x is optimal
        found = []
        for b in np.flatnonzero(miss):
            lp = _lp_nature(Ms[b], m[b] > 0)
            if lp is not None and in_set(lp[0], nu2[b], r2[b], family, atol=0.0):
                found.append((b, lp[0], lp[1]))
        if found:
            rows = np.array([f[0] for f in found])
            q_lp, x_lp = np.array([f[1] for f in found]), np.array([f[2] for f in found])
            cand = worst_case(np.einsum("bkn,bk->bn", M2[rows], x_lp), nu2[rows], r2[rows], family)
            up_resp = np.max(np.einsum("bkn,bn->bk", M2[rows], cand.p), axis=1)
            up_lp = np.max(np.einsum("bkn,bn->bk", M2[rows], q_lp), axis=1)
            use_lp = up_lp < up_resp
            up_c = np.where(use_lp, up_lp, up_resp)
            take = (up_c - cand.value) < (upper[rows] - value[rows])
            tr = rows[take]
            x[tr], value[tr], q[tr] = x_lp[take], cand.value[take], cand.p[take]
            q_cert[tr] = np.where(use_lp[take, None], q_lp[take], cand.p[take])
            upper[tr] = up_c[take]
        miss = run & ((upper - value) > tol * rng)
    res = StageResult(value=value, x=x, q=q, dual_bound=upper, dual_q=q_cert, iterations=int(iters))
    return res, miss


def _prepare_warm(warm_x: ArrayLike, lead: tuple[int, ...], k: int) -> NDArray[np.float64]:
    """The warm start broadcast to (B, k) and normalised; ValueError where it is not a valid start."""
    w = np.asarray(warm_x, dtype=np.float64)
    try:
        w2 = np.broadcast_to(w, (*lead, k)).reshape(-1, k)
    except ValueError as err:
        raise ValueError(f"warm_x must broadcast to {(*lead, k)}; got {w.shape}") from err
    if not np.all(np.isfinite(w2)) or np.any(w2 < 0) or np.any(w2.sum(axis=1) <= 0):
        raise ValueError("warm_x rows must be finite, ≥ 0 and have a positive sum")
    return np.asarray(w2 / w2.sum(axis=1, keepdims=True), dtype=np.float64)


def _gibbs(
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


def _lambda_steps(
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
        qn, Fn = _gibbs(Ms[rows], logm[rows], r[rows], x[rows], ln)
        up = Fn >= F[rows]
        u = rows[up]
        lam[u], q[u], F[u] = ln[up], qn[up], Fn[up]
        rows = u
    return lam, q, F


@dataclass(frozen=True)
class _NewtonResult:
    x: NDArray[np.float64]
    lam: NDArray[np.float64]
    converged: NDArray[np.bool_]
    iterations: int


def _active_set_newton(
    Ms: NDArray[np.float64],
    m: NDArray[np.float64],
    r: NDArray[np.float64],
    x0: NDArray[np.float64],
    tol: float,
    max_iter: int = 25,
) -> _NewtonResult:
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
    (:func:`_lambda_steps`) move it towards its partial optimum for the new x. A row stops when a full step of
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
    lam = worst_case(c0, m, r, "kl").multiplier
    mean = np.sum(m * c0, axis=1)
    var = np.sum(m * (c0 - mean[:, None]) ** 2, axis=1)
    guess = np.clip(np.sqrt(var / (2.0 * r)), 1e-3, 1e3)
    lam = np.clip(np.where(np.isfinite(lam) & (lam > 0), lam, guess), 1e-6, 1e6)
    q, F = _gibbs(Ms, logm, r, x, lam)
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
        sol = _solve_rows(K, rhs)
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
            qn, Fn = _gibbs(Ma[todo], lma[todo], ra[todo], xn, ln)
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
            lam[acc_rows], q[acc_rows], F[acc_rows] = _lambda_steps(
                Ms[acc_rows], logm[acc_rows], r[acc_rows], x[acc_rows], lam[acc_rows], q[acc_rows], F[acc_rows])
        small = (s >= 1.0) & (np.max(np.abs(d), axis=1) <= step_tol) & (np.abs(e) <= step_tol) & ~enter
        face_done[act] = accepted & (s >= 1.0) & (np.max(np.abs(d), axis=1) <= 1e-3) & (np.abs(e) <= 1e-3)
        fin = small & accepted & ~np.any(np.where(xa > 0, False, viol > 0.1 * tol), axis=1)
        converged[act[fin]] = True
        done[act[fin | ~accepted]] = True
        done[act[lam[act] < 1e-6]] = True
    return _NewtonResult(x=x / x.sum(axis=1, keepdims=True), lam=lam, converged=converged, iterations=total)


def _polish_corner(
    M: NDArray[np.float64], m: NDArray[np.float64], r: NDArray[np.float64], x0: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """The stage solution where nature's divergence constraint is slack (λ = 0): a matrix game on the support.

    With S the support of x0 and C the |S| cheapest columns of c = Mᵀx0 (scaled M ∈ [0, 1]), solve
    (M_SC q_C)_a = v (a ∈ S), Σ q_C = 1 and (M_SCᵀ x_S)_j = w (j ∈ C), Σ x_S = 1 (square when
    |S| = |C|), as in support enumeration. Returns x (B, k), the candidate q (B, n) (NaN rows where
    this fails)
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


def _solve_by_paths(
    M2: NDArray[np.float64],
    nu2: NDArray[np.float64],
    r2: NDArray[np.float64],
    family: str,
    Ms: NDArray[np.float64],
    m: NDArray[np.float64],
    r: NDArray[np.float64],
    rng: NDArray[np.float64],
    tol: float,
) -> StageResult:
    """The fallback for rows (B, k, n) with r > 0 and a non-constant M: the agent's central path
    (:func:`_central_path`), nature's where the agent's q̂ does not close the gap (:func:`_nature_path`), and
    HiGHS where the KL constraint is slack at the optimum (:func:`_lp_nature`). Flat (B,) shapes."""
    x, q_run, iters = _central_path(Ms, m, r, tol)
    inner = worst_case(np.einsum("bkn,bk->bn", M2, x), nu2, r2, family)
    # Candidates for the certifying q̂, each feasible: nature's closed-form response to x (exactly in the
    # set; tight where that response is unique), and the agent's path's Gibbs tilt where it is in the set.
    q_cert = inner.p.copy()
    upper = np.max(np.einsum("bkn,bn->bk", M2, q_cert), axis=1)
    feasible = kl_divergence(q_run, m) <= r
    upper_path = np.max(np.einsum("bkn,bn->bk", M2, q_run), axis=1)
    better = feasible & (upper_path < upper)
    q_cert[better] = q_run[better]
    # Where neither closes the gap (the response is not unique and the tilt is inaccurate as λ → 0),
    # follow nature's own central path.
    upper = np.max(np.einsum("bkn,bn->bk", M2, q_cert), axis=1)
    miss = (upper - inner.value) > 0.5 * tol * rng
    if np.any(miss):
        q_miss, iters_q = _nature_path(Ms[miss], m[miss], r[miss], tol, q_cert[miss])
        # keep the candidate with the lower bound (the path's q is feasible, but need not be better)
        upper_miss = np.max(np.einsum("bkn,bn->bk", M2[miss], q_miss), axis=1)
        take = np.flatnonzero(miss)[upper_miss < upper[miss]]
        q_cert[take] = q_miss[upper_miss < upper[miss]]
        iters += iters_q
        # Games whose KL constraint is slack at the optimum are LPs (ties in M make them degenerate), on
        # which both paths' Newton systems lose their accuracy before the gap reaches tol. If a vertex
        # q_lp of min_{q ∈ Δ(supp m)} max_k (Mq)_k (HiGHS) lies in the set, the stage game *is* that LP
        # (U ⊆ Δ(supp m)): q_lp is nature's optimum and the LP's dual solution x_lp an optimal x.
        upper = np.max(np.einsum("bkn,bn->bk", M2, q_cert), axis=1)
        lp_rows, lp_x = [], []
        for b in np.flatnonzero(miss & ((upper - inner.value) > tol * rng)):
            lp = _lp_nature(Ms[b], m[b] > 0)
            if lp is None or kl_divergence(lp[0], m[b]) > r[b]:
                continue
            if np.max(M2[b] @ lp[0]) < upper[b]:
                q_cert[b] = lp[0]
            lp_rows.append(b)
            lp_x.append(lp[1])
        if lp_rows:
            rows, x_lp = np.array(lp_rows), np.array(lp_x)
            cand = worst_case(np.einsum("bkn,bk->bn", M2[rows], x_lp), nu2[rows], r2[rows], family)
            take = cand.value > inner.value[rows]
            if np.any(take):
                x[rows[take]] = x_lp[take]
                inner = worst_case(np.einsum("bkn,bk->bn", M2, x), nu2, r2, family)
    upper = np.max(np.einsum("bkn,bn->bk", M2, q_cert), axis=1)
    return StageResult(value=inner.value, x=x, q=inner.p, dual_bound=upper, dual_q=q_cert, iterations=iters)


def _lp_nature(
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


def _solve_rows(K: NDArray[np.float64], rhs: NDArray[np.float64]) -> NDArray[np.float64]:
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


def _barrier(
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
    q, logz, kl, _ = _tilt(c, logm, supp, 1.0 / lam, need_var=False)
    F = -lam * logz - lam * r
    with np.errstate(divide="ignore", invalid="ignore"):
        psi = t * F + np.sum(np.log(x), axis=1) + np.log(lam)
    psi = np.where(np.all(x > 0, axis=1) & (lam > 0), psi, -np.inf)
    return psi, q, c, kl


def _central_path(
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
    wc = worst_case(np.einsum("bkn,bk->bn", Ms, x), m, r, "kl")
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
            psi, q, c, kl = _barrier(Ma, lm, sp, ra, xa, la, ta)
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
            sol = _solve_rows(K, rhs)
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
                psin, _, _, _ = _barrier(Ma[todo], lm[todo], sp[todo], ra[todo], xn, ln, ta[todo])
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
    _, q, _, _ = _barrier(Ms, logm, supp, r, x, lam, t)
    return x / x.sum(axis=1, keepdims=True), q, total


def _nature_path(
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
            sol = _solve_rows(K, rhs)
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
                # as in _central_path: a tiny step passes if it is feasible and no worse beyond rounding; else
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


def solve_stage_cvxpy(M: ArrayLike, nominal_q: ArrayLike, radius: ArrayLike, family: str) -> StageResult:
    """Reference: min_{q ∈ U(ν, ρ), t} t s.t. Mq ≤ t·1 as a CLARABEL program per stage game; x from the duals.

    The set is written from its definition (entropy: Σ entr(q) ≥ H(ν) − ρ; kl: Σ rel_entr(q_S, ν_S) ≤ ρ).
    """
    import cvxpy as cp

    from are_ref.entropy import shannon_entropy

    check_family(family)
    M2, nu2, r2, lead = _prepare_stage(M, nominal_q, radius)
    _prepare(M2[:, 0, :], nu2, r2)  # validates nominal_q rows and radius, as solve_stage does
    B, k, n = M2.shape
    xs = np.empty((B, k))
    qs = np.empty((B, n))
    vals = np.empty(B)
    for b in range(B):
        lo = float(M2[b].min())
        sc = max(float(np.ptp(M2[b])), 1e-300)
        Mb = (M2[b] - lo) / sc
        q = cp.Variable(n, nonneg=True)
        tv = cp.Variable()
        cons = [cp.sum(q) == 1]
        if family == "entropy":
            cons.append(cp.sum(cp.entr(q)) >= float(shannon_entropy(nu2[b])) - r2[b])
        else:
            s = nu2[b] > 0
            if not np.all(s):
                cons.append(q[np.flatnonzero(~s)] == 0)
            cons.append(cp.sum(cp.rel_entr(q[np.flatnonzero(s)], nu2[b][s])) <= r2[b])
        pay = Mb @ q <= tv
        prob = cp.Problem(cp.Minimize(tv), [*cons, pay])
        _solve_clarabel(prob)
        if q.value is None:
            raise RuntimeError(f"cvxpy/CLARABEL failed on stage game {b}: status {prob.status}")
        xv = np.clip(np.asarray(pay.dual_value, dtype=np.float64), 0.0, None)
        xs[b] = xv / xv.sum() if xv.sum() > 0 else np.full(k, 1.0 / k)
        qv = np.clip(np.asarray(q.value, dtype=np.float64), 0.0, None)
        qs[b] = qv / qv.sum()
        vals[b] = lo + sc * float(prob.value)
    _ = set_divergence  # the set's definition is the constraint above
    upper = np.max(np.einsum("bkn,bn->bk", M2, qs), axis=1)
    return StageResult(
        value=vals.reshape(lead),
        x=xs.reshape(*lead, k),
        q=qs.reshape(*lead, n),
        dual_bound=upper.reshape(lead),
        dual_q=qs.reshape(*lead, n),
        iterations=0,
    )
