r"""The agent's stage problem: a matrix game against nature's interaction set.

At a state, agent i with stage payoffs M (its own actions × the others' joint actions) mixes x ∈ Δ(A_i) and nature
picks the others' joint action distribution q within the interaction set U(ν, ρ) of Eq. 8 (ν = π_{−i}(· | s)):

.. math::

    v = \max_{x \in \Delta} \min_{q \in U(\nu, \rho)} x^\top M q
      = \min_{q \in U(\nu, \rho)} \max_k (Mq)_k \qquad \text{(minimax: both sets convex and compact)}.

The definition as a convex program (:func:`solve_stage_cvxpy`): min_{q ∈ U, t} t s.t. Mq ≤ t·1, x being the
multiplier of the constraint.

Fast reformulation (:func:`solve_stage`). Writing the set as a KL ball of radius r around a base m (see
:meth:`are_ref.sets.SetFamily.kl_ball`) and dualising the inner minimum,

.. math::

    v = \max_{x \in \Delta,\, \lambda \ge 0} F(x, \lambda), \qquad
    F(x, \lambda) = -\lambda \log \mathbb{E}_m e^{-(M^\top x)/\lambda} - \lambda r,

a smooth jointly concave problem in k + 1 variables (F is the perspective of a concave function of a linear map).
Its derivatives, with q the Gibbs tilt of m at costs Mᵀx and temperature λ:
∇ₓF = M q, ∂_λ F = KL(q ‖ m) − r, ∇²F = −(1/λ) J Cov_q Jᵀ with J = [M; −(Mᵀx)ᵀ/λ].
The fast solver maximises F by an active-set Newton method (:func:`are_ref.stage_newton.active_set_newton`): Newton
steps on the equality-constrained problem over the current support of x (and λ, in the scaled variable dλ = λ·e),
actions dropped by a ratio test when they reach 0 and added, once the current face is solved, where their
multiplier (Mq)_a − xᵀMq is positive; a Levenberg–Marquardt term that vanishes at the optimum, an Armijo search on
F, and λ re-optimised for each new x by scalar Newton steps. F is smooth where λ > 0, so the iteration converges
quadratically once the support is right: 6–12 steps from the uniform x on random 5 × 25 games, 2 from a nearby
warm start (a sweep's previous x). Where nature's constraint is slack at the optimum (λ* = 0: the game is the
matrix game on supp m) Newton stalls as λ → 0; those games go to the support solve of the matrix game
(:func:`are_ref.stage_paths.polish_corner`), then to the LP by HiGHS (:func:`are_ref.stage_paths.lp_nature`),
each certified, and what remains (the constraint barely binding, degenerate ties) to the earlier method: the
central path of max t·F + Σ log x_k + log λ (damped Newton in scaled variables, up to t = (k + 1)/ε) and
nature's own central path where the agent's q̂ does not close the gap (:mod:`are_ref.stage_paths`).

Certificate. For the returned x the closed-form inner problem gives the *primal bound* v_lo = min_{q ∈ U} xᵀMq (the
value x guarantees) and its minimiser q; the *dual bound* v_hi = max_k (Mq)_k is what the best pure action earns
against that feasible q. Then v_lo ≤ v ≤ v_hi and ``gap = v_hi − v_lo`` bounds the error of both the value and x.
:func:`certify_stage` computes it, for every path of this solver and for the polish of
:func:`are_ref.stage_polish.stage_max_min`.

Files: this module holds the definition (records, validation, the certificate, :func:`solve_stage_cvxpy`) and the
entry point; the reformulation's numerics are in :mod:`are_ref.stage_newton` (the fast path) and
:mod:`are_ref.stage_paths` (the slow paths), the KKT polish in :mod:`are_ref.stage_polish`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.entropy import kl_divergence
from are_ref.sets import get_family
from are_ref.stage_newton import active_set_newton
from are_ref.stage_paths import central_path, lp_nature, nature_path, polish_corner
from are_ref.worst_case import in_set, prepare_rows, solve_clarabel, worst_case

__all__ = [
    "STAGE_TOL",
    "StageCertificate",
    "StageResult",
    "certify_stage",
    "fast_stage",
    "prepare_stage",
    "solve_stage",
    "solve_stage_cvxpy",
]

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


@dataclass(frozen=True)
class StageCertificate:
    """The closed-form certificate of candidate maximisers x of a flat batch of stage games (:func:`certify_stage`).

    Attributes
    ----------
    value : (B,) float64     min_{q ∈ U} xᵀMq at x by the closed-form inner problem (the primal bound).
    dual : (B,) float64      the inner problem's dual bound (≤ the exact min_q xᵀMq ≤ ``value``).
    upper : (B,) float64     max_a (M q̂)_a at the feasible q̂ = ``q_dual``: an upper bound on the stage value.
    x : (B, k) float64       the candidates.
    q : (B, n) float64       nature's closed-form response to x (attains ``value``).
    q_dual : (B, n) float64  the feasible q̂ certifying ``upper``.
    """

    value: NDArray[np.float64]
    dual: NDArray[np.float64]
    upper: NDArray[np.float64]
    x: NDArray[np.float64]
    q: NDArray[np.float64]
    q_dual: NDArray[np.float64]

    @property
    def gap(self) -> NDArray[np.float64]:
        """upper − value."""
        return self.upper - self.value

    @property
    def guaranteed(self) -> NDArray[np.float64]:
        """min(value, dual): what x certifiably guarantees (the exact min_q xᵀMq lies in [dual, value])."""
        return np.minimum(self.value, self.dual)


def certify_stage(
    M: NDArray[np.float64],
    nu: NDArray[np.float64],
    radius: NDArray[np.float64],
    family: str,
    x: NDArray[np.float64],
    q_alt: NDArray[np.float64] | None = None,
) -> StageCertificate:
    """Certify candidates x (B, k) of validated flat stage games M (B, k, n), ν (B, n), ρ (B,).

    Nature's closed-form response to x (:func:`~are_ref.worst_case.worst_case`) gives the primal bound; its best
    reply the dual bound. Where ``q_alt`` (B, n) is given (rows with NaN skipped) and lies in the set, it
    certifies instead wherever its best reply is lower.
    """
    wc = worst_case(np.einsum("bkn,bk->bn", M, x), nu, radius, family)
    q_dual = wc.p.copy()
    upper = np.max(np.einsum("bkn,bn->bk", M, q_dual), axis=1)
    if q_alt is not None:
        have = np.all(np.isfinite(q_alt), axis=1)
        if np.any(have):
            qa = np.where(have[:, None], q_alt, nu)
            feas = have & in_set(qa, nu, radius, family, atol=0.0)
            up_alt = np.max(np.einsum("bkn,bn->bk", M, qa), axis=1)
            use = feas & (up_alt < upper)
            q_dual[use] = qa[use]
            upper = np.where(use, up_alt, upper)
    return StageCertificate(value=wc.value, dual=wc.dual, upper=upper, x=x, q=wc.p, q_dual=q_dual)


def _adopt(
    rows: NDArray[np.intp], cand: StageCertificate, take: NDArray[np.bool_], x: NDArray[np.float64],
    value: NDArray[np.float64], q: NDArray[np.float64], q_cert: NDArray[np.float64], upper: NDArray[np.float64],
) -> None:
    """Write the rows ``take`` of ``cand`` into the rows ``rows`` of the running solution (in place)."""
    x[rows], value[rows], q[rows] = cand.x[take], cand.value[take], cand.q[take]
    q_cert[rows], upper[rows] = cand.q_dual[take], cand.upper[take]


def prepare_stage(
    M: ArrayLike, nominal_q: ArrayLike, radius: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], tuple[int, ...]]:
    """Validate a batch of stage games and flatten it: M (B, k, n), nominal_q (B, n), radius (B,) and the batch
    shape (...,); the nominal rows and the radius are checked as :func:`~are_ref.worst_case.worst_case` checks them."""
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
    prepare_rows(M2[:, 0, :], nu2, r2)  # the nominal rows and the radius, as worst_case validates them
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
    family : a registered family name ("entropy", "kl", ...; :mod:`are_ref.sets`).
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
    fam = get_family(family)
    if solver == "cvxpy":
        return solve_stage_cvxpy(M, nominal_q, radius, family)
    if solver != "fast":
        raise ValueError(f"unknown solver {solver!r}: expected 'fast' or 'cvxpy'")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be positive, got {tol!r}")
    M2, nu2, r2, lead = prepare_stage(M, nominal_q, radius)
    B, k, n = M2.shape
    x0 = np.full((B, k), 1.0 / k) if warm_x is None else prepare_warm(warm_x, lead, k)
    res, miss = fast_stage(M2, nu2, r2, family, tol, x0)
    if np.any(miss):
        # rows neither Newton nor the support solve certified (the KL constraint barely binding, ties,
        # ill-conditioning): the central paths and the LP, and per row the candidate with the smaller gap
        idx = np.flatnonzero(miss)
        m, r = fam.kl_ball(nu2[idx], r2[idx])
        lo = M2[idx].min(axis=(1, 2))
        rng = M2[idx].max(axis=(1, 2)) - lo
        Ms = (M2[idx] - lo[:, None, None]) / rng[:, None, None]
        fb = solve_by_paths(M2[idx], nu2[idx], r2[idx], family, Ms, m, r, rng, tol)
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


def fast_stage(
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
    m, r = get_family(family).kl_ball(nu2, r2)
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
        newton = active_set_newton(Ms[run], m[run], r[run], x0[run], tol)
        x[run] = newton.x
        iters = newton.iterations
    # nature's response to x in closed form: the primal bound; its best reply the dual bound
    cert = certify_stage(M2, nu2, r2, family, x)
    q_cert = cert.q_dual.copy()
    q_cert[pinned] = m[pinned]
    upper = np.where(pinned, np.max(np.einsum("bkn,bn->bk", M2, q_cert), axis=1), cert.upper)
    value = cert.value.copy()
    q = cert.q.copy()
    miss = run & ((upper - value) > tol * rng)
    if np.any(miss):
        # Newton's x is near the LP regime's optimum (λ → 0) on most of these rows: the support solve of the
        # matrix game there, certified (its q must lie in the set, its x is evaluated in closed form)
        idx = np.flatnonzero(miss)
        xc, qc, okc = polish_corner(Ms[idx], m[idx], r[idx], x[idx])
        if np.any(okc):
            rows = idx[okc]
            cand = certify_stage(M2[rows], nu2[rows], r2[rows], family, xc[okc], qc[okc])
            take = cand.gap < (upper[rows] - value[rows])
            _adopt(rows[take], cand, take, x, value, q, q_cert, upper)
        miss = run & ((upper - value) > tol * rng)
    if np.any(miss):
        # the support guess was wrong: the LP min_{q ∈ Δ(supp m)} max_k (Mq)_k by HiGHS (about 1 ms a game);
        # where its q lies in the set, the stage game is that LP (U ⊆ Δ(supp m)) and its dual x is optimal
        found = []
        for b in np.flatnonzero(miss):
            lp = lp_nature(Ms[b], m[b] > 0)
            if lp is not None and in_set(lp[0], nu2[b], r2[b], family, atol=0.0):
                found.append((b, lp[0], lp[1]))
        if found:
            rows = np.array([f[0] for f in found])
            q_lp, x_lp = np.array([f[1] for f in found]), np.array([f[2] for f in found])
            cand = certify_stage(M2[rows], nu2[rows], r2[rows], family, x_lp, q_lp)
            take = cand.gap < (upper[rows] - value[rows])
            _adopt(rows[take], cand, take, x, value, q, q_cert, upper)
        miss = run & ((upper - value) > tol * rng)
    res = StageResult(value=value, x=x, q=q, dual_bound=upper, dual_q=q_cert, iterations=int(iters))
    return res, miss


def prepare_warm(warm_x: ArrayLike, lead: tuple[int, ...], k: int) -> NDArray[np.float64]:
    """The warm start broadcast to (B, k) and normalised; ValueError where it is not a valid start."""
    w = np.asarray(warm_x, dtype=np.float64)
    try:
        w2 = np.broadcast_to(w, (*lead, k)).reshape(-1, k)
    except ValueError as err:
        raise ValueError(f"warm_x must broadcast to {(*lead, k)}; got {w.shape}") from err
    if not np.all(np.isfinite(w2)) or np.any(w2 < 0) or np.any(w2.sum(axis=1) <= 0):
        raise ValueError("warm_x rows must be finite, ≥ 0 and have a positive sum")
    return np.asarray(w2 / w2.sum(axis=1, keepdims=True), dtype=np.float64)


def solve_by_paths(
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
    (:func:`~are_ref.stage_paths.central_path`), nature's where the agent's q̂ does not close the gap
    (:func:`~are_ref.stage_paths.nature_path`), and HiGHS where the KL constraint is slack at the optimum
    (:func:`~are_ref.stage_paths.lp_nature`). Flat (B,) shapes."""
    x, q_run, iters = central_path(Ms, m, r, tol)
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
        q_miss, iters_q = nature_path(Ms[miss], m[miss], r[miss], tol, q_cert[miss])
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
            lp = lp_nature(Ms[b], m[b] > 0)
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


def solve_stage_cvxpy(M: ArrayLike, nominal_q: ArrayLike, radius: ArrayLike, family: str) -> StageResult:
    """Reference: min_{q ∈ U(ν, ρ), t} t s.t. Mq ≤ t·1 as a CLARABEL program per stage game; x from the duals.

    The set is written from its definition, the family's :meth:`~are_ref.sets.SetFamily.cvxpy_constraints`
    (entropy: Σ entr(q) ≥ H(ν) − ρ; kl: Σ rel_entr(q_S, ν_S) ≤ ρ).
    """
    import cvxpy as cp

    fam = get_family(family)
    M2, nu2, r2, lead = prepare_stage(M, nominal_q, radius)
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
        div_con, extra = fam.cvxpy_constraints(q, nu2[b], float(r2[b]))
        cons = [cp.sum(q) == 1, *extra, div_con]
        pay = Mb @ q <= tv
        prob = cp.Problem(cp.Minimize(tv), [*cons, pay])
        solve_clarabel(prob)
        if q.value is None:
            raise RuntimeError(f"cvxpy/CLARABEL failed on stage game {b}: status {prob.status}")
        xv = np.clip(np.asarray(pay.dual_value, dtype=np.float64), 0.0, None)
        xs[b] = xv / xv.sum() if xv.sum() > 0 else np.full(k, 1.0 / k)
        qv = np.clip(np.asarray(q.value, dtype=np.float64), 0.0, None)
        qs[b] = qv / qv.sum()
        vals[b] = lo + sc * float(prob.value)
    upper = np.max(np.einsum("bkn,bn->bk", M2, qs), axis=1)
    return StageResult(
        value=vals.reshape(lead),
        x=xs.reshape(*lead, k),
        q=qs.reshape(*lead, n),
        dual_bound=upper.reshape(lead),
        dual_q=qs.reshape(*lead, n),
        iterations=0,
    )
