r"""The reformulation: min c·p over a KL ball {p ∈ Δ : KL(p ‖ m) ≤ r}, by the Gibbs tilt and one scalar.

Every uncertainty-set family of :mod:`are_ref.sets` is a KL ball around a base measure m with a radius r (the
family's :meth:`~are_ref.sets.SetFamily.kl_ball`); this module solves that ball and knows nothing of families.
The definition-level entry point is :func:`are_ref.worst_case.worst_case`. Over the ball the minimiser is the
Gibbs tilt of the base,

.. math::

    p_\beta \propto m \, e^{-\beta c}, \qquad \mathrm{KL}(p_\beta \| m) = r,

(β = 1/λ, with λ the multiplier of the divergence constraint), and the Lagrange dual is

.. math::

    \underline{v}(c) = \max_{\lambda \ge 0} \; -\lambda \log \mathbb{E}_m e^{-c/\lambda} - \lambda r .

KL(p_β ‖ m) increases in β from 0 (β = 0) to −log m(argmin c) (β → ∞), with d KL/dβ = β Var_{p_β}(c), so the
single scalar β is found by a safeguarded Newton iteration on log KL as a function of log β, kept inside a bracket
that bisection shrinks whenever Newton leaves it. The fast path (:func:`newton_moments`) evaluates D and its
derivative from the tilt's first two moments alone (KL(p_β ‖ m) = −β E_p c − log E_m e^{−βc}), one exponential
per entry per iteration into preallocated buffers; rows where that difference would cancel (tiny radii) go to the
reference path (:func:`solve_beta`, whose divergence is a cancellation-free series). Edge cases are closed-form:

- r ≥ −log m(argmin c): p = m restricted to the argmin set, λ = 0;
- r = 0: p = m, λ = ∞;
- constant costs (over the support of m): p = m.

Costs are shifted by their minimum and scaled by their range before solving, which makes the method invariant to
affine changes of c (costs of size 1e6 are as accurate as costs of size 1) and keeps every exponent ≤ 0.

References: Nilim & El Ghaoui (2005), Iyengar (2005) for the KL-ball dual; Hu & Hong (2013) "Kullback-Leibler
divergence constrained distributionally robust optimization" for the Gibbs form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.entropy import kl_divergence

__all__ = [
    "DIVERGENCE_RTOL",
    "RADIUS_REACH",
    "KLBallSolution",
    "gibbs_tilt",
    "newton_moments",
    "reach_capped",
    "solve_beta",
    "solve_kl_ball",
]

RADIUS_REACH = 745.0
"""A radius past every KL ball's reach. For a base m on the float64 simplex, every p ∈ Δ(supp m) has
KL(p ‖ m) ≤ −log min_{supp} m ≤ −log(5e-324) ≈ 744.44 (the smallest positive float64), so the ball of any radius
r ≥ 745 is Δ(supp m) itself: capping r there leaves the set, and so every answer, unchanged, and keeps a radius
such as 1e308 out of the arithmetic (it overflowed, and hung the stage solver's least squares)."""


def reach_capped(r: ArrayLike) -> NDArray[np.float64]:
    """min(r, :data:`RADIUS_REACH`): the same KL ball for every base (see there), with a radius the solvers can use."""
    return np.minimum(np.asarray(r, dtype=np.float64), RADIUS_REACH)


#: Relative accuracy of the divergence of the returned p against the radius: |D(p) − r| ≤ DIVERGENCE_RTOL·r.
DIVERGENCE_RTOL = 1e-11

_U_LO, _U_HI = -40.0, 40.0  # bracket on u = log β for costs scaled to [0, 1]
_MAX_ITER = 200
_MAX_LOG_STEP = 3.0  # largest Newton step in log β of the moment path
_MAX_FAST_ITER = 30  # moment Newton iterations before a row is handed to the bracketed path


@dataclass(frozen=True)
class KLBallSolution:
    """min c·p over KL(p ‖ m) ≤ r for a flat batch of B rows (:func:`solve_kl_ball`).

    Attributes
    ----------
    value : (B,) float64       c·p at the returned minimiser.
    p : (B, n) float64         the minimiser (the Gibbs tilt of m, or m on the argmin set).
    dual : (B,) float64        the Lagrange dual bound at the returned multiplier (a lower bound on the minimum).
    multiplier : (B,) float64  λ ≥ 0 of the divergence constraint (0 when slack, inf at r = 0).
    divergence : (B,) float64  KL(p ‖ m).
    """

    value: NDArray[np.float64]
    p: NDArray[np.float64]
    dual: NDArray[np.float64]
    multiplier: NDArray[np.float64]
    divergence: NDArray[np.float64]



def _phi(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """φ(x) = x eˣ − (eˣ − 1) = t log t − t + 1 at t = eˣ, accurate for small |x| (series)."""
    small = np.abs(x) < 1e-3
    xs = np.where(small, x, 0.0)
    series = xs * xs * (0.5 + xs * (1.0 / 3.0 + xs * (0.125 + xs / 30.0)))
    xl = np.where(small, 0.0, x)
    with np.errstate(under="ignore"):
        direct = xl * np.exp(xl) - np.expm1(xl)
    return np.where(small, series, direct)


def gibbs_tilt(
    cs: NDArray[np.float64],
    logm: NDArray[np.float64],
    supp: NDArray[np.bool_],
    beta: NDArray[np.float64],
    *,
    need_var: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Gibbs tilt p ∝ m e^{−βc} of rows with scaled costs cs ∈ [0, 1] on the support.

    ``logm`` is log m on the support and −inf off it. Returns p, log Z = log E_m e^{−βc}, D = KL(p ‖ m), and
    Var_p(c) (zeros unless ``need_var``: only the Newton iteration on β needs it).
    """
    b = beta[:, None]
    # divide: log1p(−1) = −inf in the log1p branch of large-β rows of a mixed batch (not selected)
    with np.errstate(under="ignore", invalid="ignore", divide="ignore"):
        # log E_m e^{−βc}: log1p/expm1 for small β (no cancellation), log-sum-exp otherwise; a batch whose
        # rows all fall on one side (the usual case) computes that branch only
        small = beta <= 1.0
        nbc = -b * cs
        m = None
        any_small, all_small = bool(np.any(small)), bool(np.all(small))
        if any_small:
            m = np.exp(logm)
            lz_small = np.log1p(np.sum(np.where(supp, m * np.expm1(nbc), 0.0), axis=1))
        if not all_small:
            a = logm + nbc  # −inf off the support
            amax = np.max(a, axis=1, keepdims=True)
            lz_big = amax[:, 0] + np.log(np.sum(np.exp(a - amax), axis=1))
        if all_small:
            logz = lz_small
        elif any_small:
            logz = np.where(small, lz_small, lz_big)
        else:
            logz = lz_big
        x = np.where(supp, nbc - logz[:, None], 0.0)  # log(p/m)
        p = np.exp(logm + x)  # 0 off the support; not m·eˣ: eˣ overflows where m is subnormal
        p /= p.sum(axis=1, keepdims=True)
        # D = Σ p log(p/m); where every |log(p/m)| is small that sum cancels, so use D = Σ m φ(log(p/m))
        d = np.sum(p * x, axis=1)
        near = np.max(np.abs(x), axis=1) < 1e-2
        if np.any(near):
            m = np.exp(logm) if m is None else m
            d[near] = np.sum(np.where(supp[near], m[near] * _phi(x[near]), 0.0), axis=1)
        if need_var:
            mean = np.sum(p * cs, axis=1)
            var = np.sum(p * (cs - mean[:, None]) ** 2, axis=1)
        else:
            var = np.zeros_like(d)
    return p, logz, np.maximum(d, 0.0), var


def solve_beta(
    cs: NDArray[np.float64], logm: NDArray[np.float64], supp: NDArray[np.bool_], r: NDArray[np.float64]
) -> NDArray[np.float64]:
    """β > 0 with KL(p_β ‖ m) = r for each row (r strictly inside (0, −log m(argmin))).

    Safeguarded Newton on g(u) = log D(e^u) − log r, g'(u) = β² Var_{p_β}(c) / D, within a bracket [lo, hi]
    with D(lo) ≤ r ≤ D(hi); a Newton step that leaves the bracket is replaced by bisection.
    """
    B = cs.shape[0]
    m = np.exp(logm)
    mean_m = np.sum(m * cs, axis=1)
    var_m = np.sum(m * (cs - mean_m[:, None]) ** 2, axis=1)
    # small-β expansion D ≈ β² Var_m(c) / 2 as the starting point
    u = np.clip(0.5 * np.log(2.0 * r / np.maximum(var_m, 1e-300)), _U_LO + 1, _U_HI - 1)
    lo = np.full(B, _U_LO)
    hi = np.full(B, _U_HI)
    done = np.zeros(B, dtype=bool)
    for _ in range(_MAX_ITER):
        act = ~done
        if not np.any(act):
            break
        ua = u[act]
        beta = np.exp(ua)
        if np.all(act):  # no gather (three (B, n) copies) while every row is still active
            _, _, d, var = gibbs_tilt(cs, logm, supp, beta)
        else:
            _, _, d, var = gibbs_tilt(cs[act], logm[act], supp[act], beta)
        ra = r[act]
        below = d <= ra
        lo_a = np.where(below, ua, lo[act])
        hi_a = np.where(below, hi[act], ua)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.log(d) - np.log(ra)
        ok = np.abs(g) <= 0.1 * DIVERGENCE_RTOL  # relative accuracy of the divergence
        ok |= (hi_a - lo_a) < 1e-15 * np.maximum(1.0, np.abs(ua))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            gp = beta * beta * var / d
            un = ua - g / gp
        bad = ~np.isfinite(un) | (un <= lo_a) | (un >= hi_a)
        un = np.where(bad, 0.5 * (lo_a + hi_a), un)
        lo[act], hi[act] = lo_a, hi_a
        u[act] = np.where(ok, ua, un)
        done[act] = ok
    # Rows Newton did not settle: plain bisection on the bracket, then its feasible end (D(lo) ≤ r), so the
    # returned p is always in the set and the certificate reports any loss of optimality.
    rest = np.flatnonzero(~done)
    if rest.size:
        lo_r, hi_r = lo[rest], hi[rest]
        for _ in range(_MAX_ITER):
            mid = 0.5 * (lo_r + hi_r)
            _, _, d, _ = gibbs_tilt(cs[rest], logm[rest], supp[rest], np.exp(mid))
            below = d <= r[rest]
            lo_r = np.where(below, mid, lo_r)
            hi_r = np.where(below, hi_r, mid)
            if np.all(hi_r - lo_r < 1e-15 * np.maximum(1.0, np.abs(mid))):
                break
        u[rest] = lo_r
        hi[rest] = hi_r
    # rows whose bracket never moved off the lower end: r is below D(e^{U_LO}) ~ 1e-35, treat β as 0
    return np.where(hi <= _U_LO, 0.0, np.exp(u))


def newton_moments(
    cs: NDArray[np.float64], m: NDArray[np.float64], r: NDArray[np.float64]
) -> tuple[
    NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
    NDArray[np.bool_],
]:
    """β with KL(p_β ‖ m) = r for each row by Newton on log D(log β), from the tilt's first two moments only.

    The fast path of :func:`solve_beta`. Costs cs ∈ [0, 1] with min 0 on the support (so the argmin entry gives
    e⁰ = 1 and Z ≥ m(argmin) > 0 without a log-sum-exp), m the base (zero off the support, where cs = 0). One
    iteration is one exponential per entry into preallocated buffers, and three row reductions:

    Z = Σ m e^{−βc}, S₁ = Σ m e^{−βc} c, S₂ = Σ m e^{−βc} c², and, with p_β = m e^{−βc} / Z,
    KL(p_β ‖ m) = Σ p_β(−βc − log Z) ⇔ D = −β S₁/Z − log Z,   dD/dβ = β Var_{p_β}(c) = β (S₂/Z − (S₁/Z)²).

    D is a difference of two terms of size β·E_p c; rounding is ≈ 4 ε (β E_p c + |log Z|). A row is accepted only
    where that bound is below 1 % of the tolerance DIVERGENCE_RTOL·r (else — tiny radii, where D cancels — it is
    left to :func:`solve_beta`, whose tilt sums D in a cancellation-free series). The working set is compacted
    when a third of it has converged, so the arrays are gathered a few times, not every iteration.

    Returns β, p (rows ``done`` only), log Z, E_p c, D and the mask ``done`` of the rows settled here.
    """
    B, n = cs.shape
    eps = np.finfo(np.float64).eps
    w = np.empty_like(cs)
    wc = np.empty_like(cs)
    np.multiply(m, cs, out=w)
    mean_m = np.add.reduce(w, axis=1)
    var_m = np.maximum(np.einsum("ij,ij->i", w, cs) - mean_m * mean_m, 1e-300)
    # small-β expansion D ≈ β² Var_m(c) / 2 as the starting point
    u_all = np.clip(0.5 * np.log(2.0 * r / var_m), _U_LO + 1, _U_HI - 1)
    beta_out = np.zeros(B)
    p_out = np.empty_like(cs)
    logz_out = np.zeros(B)
    mean_out = np.zeros(B)
    d_out = np.zeros(B)
    done = np.zeros(B, dtype=bool)
    idx = np.arange(B)
    C, Mm, R, u = cs, m, r, u_all
    lo = np.full(B, _U_LO)
    hi = np.full(B, _U_HI)
    live = np.ones(B, dtype=bool)
    for _ in range(_MAX_FAST_ITER):
        nb = idx.size
        if nb == 0:
            break
        W, WC = w[:nb], wc[:nb]
        beta = np.exp(u)
        np.multiply(C, -beta[:, None], out=W)
        with np.errstate(under="ignore"):
            np.exp(W, out=W)
        W *= Mm
        Z = np.add.reduce(W, axis=1)
        np.multiply(W, C, out=WC)
        mean = np.add.reduce(WC, axis=1) / Z
        var = np.maximum(np.einsum("ij,ij->i", WC, C) / Z - mean * mean, 0.0)
        logz = np.log(Z)
        d = -beta * mean - logz
        trusted = 4.0 * eps * (beta * mean + np.abs(logz) + np.abs(d)) <= 0.01 * DIVERGENCE_RTOL * R
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            g = np.log(d) - np.log(R)
            un = u - g / (beta * beta * var / d)
        below = d <= R
        lo = np.where(below, u, lo)
        hi = np.where(below, hi, u)
        ok = live & trusted & (np.abs(g) <= 0.1 * DIVERGENCE_RTOL)
        # log D is increasing and concave in log β, so Newton overshoots at most once (to the left, where the
        # curve is flat) and then climbs monotonically: cap the step at e³ in β, bisect if it leaves the bracket
        un = np.clip(un, u - _MAX_LOG_STEP, u + _MAX_LOG_STEP)
        bad = ~np.isfinite(un) | (un <= lo) | (un >= hi)
        u = np.where(ok | ~live, u, np.where(bad, 0.5 * (lo + hi), un))
        if np.any(ok):
            k = np.flatnonzero(ok)
            rows = idx[k]
            done[rows] = True
            beta_out[rows] = beta[k]
            p_out[rows] = W[k] / Z[k, None]
            logz_out[rows] = logz[k]
            mean_out[rows] = mean[k]
            d_out[rows] = d[k]
            live &= ~ok
        live &= trusted  # untrusted rows leave for the cancellation-free path
        n_live = int(np.count_nonzero(live))
        if n_live < 0.67 * nb:
            k = np.flatnonzero(live)
            idx, C, Mm, R, u, lo, hi, live = idx[k], C[k], Mm[k], R[k], u[k], lo[k], hi[k], live[k]
    return beta_out, p_out, logz_out, mean_out, d_out, done


def solve_kl_ball(
    c: NDArray[np.float64], m: NDArray[np.float64], r: NDArray[np.float64]
) -> KLBallSolution:
    """Minimise c·p over KL(p ‖ m) ≤ r, row by row, for validated flat rows.

    Parameters
    ----------
    c : (B, n) float64, finite costs.
    m : (B, n) float64, base measures on the simplex (zeros allowed).
    r : (B,) float64, radii ≥ 0.

    Returns
    -------
    KLBallSolution with value, p, dual bound, multiplier λ and KL(p ‖ m), each of batch shape (B,).
    """
    B, n = c.shape
    supp = m > 0
    full = bool(np.all(supp))
    if full:
        cmin = np.min(c, axis=1)
        cmax = np.max(c, axis=1)
    else:
        big = np.finfo(np.float64).max
        cmin = np.min(np.where(supp, c, big), axis=1)
        cmax = np.max(np.where(supp, c, -big), axis=1)
    rng = cmax - cmin
    const = rng <= 0
    scale = np.where(const, 1.0, rng)
    cs = np.subtract(c, cmin[:, None])
    cs /= scale[:, None]
    np.clip(cs, 0.0, 1.0, out=cs)
    if not full:
        cs[~supp] = 0.0
    argmin = supp & (cs == 0.0)
    m_star = np.einsum("ij,ij->i", m, argmin)
    with np.errstate(divide="ignore"):
        kl_max = -np.log(m_star)

    # radius 0 first: U = {m}, so p = m bit for bit, even where the argmin set already holds all but a
    # subnormal share of m (kl_max = −log m* rounds to 0 and the corner test would drop that share)
    zero = ~const & (r <= 0.0)
    corner = ~const & ~zero & (r >= kl_max)  # the whole argmin set is reachable: λ = 0
    inner = ~const & ~corner & ~zero
    every = bool(np.all(inner))
    p = np.empty_like(m) if every else m.copy()
    beta = np.zeros(B)
    logz = np.zeros(B)
    mean_s = np.zeros(B)
    div = np.zeros(B)
    fresh = np.zeros(B, dtype=bool)  # rows whose divergence is still to be computed from p
    if np.any(corner):
        p[corner] = np.where(argmin[corner], m[corner], 0.0) / m_star[corner, None]
        beta[corner] = np.inf
        fresh |= corner
    if np.any(inner):
        ii = slice(None) if every else np.flatnonzero(inner)
        bi, pi, lzi, mi, di, ok = newton_moments(cs[ii], m[ii], r[ii])
        if every:
            p, beta, logz, mean_s, div = pi, bi, lzi, mi, di
            slow = np.flatnonzero(~ok)
        else:
            rows = np.flatnonzero(inner)
            good, slow = rows[ok], rows[~ok]
            p[good], beta[good], logz[good], mean_s[good], div[good] = pi[ok], bi[ok], lzi[ok], mi[ok], di[ok]
        if slow.size:  # tiny radii (D cancels) and rows Newton did not settle: the cancellation-free path
            with np.errstate(divide="ignore"):
                logm = np.where(supp[slow], np.log(m[slow]), -np.inf)
            beta[slow] = solve_beta(cs[slow], logm, supp[slow], r[slow])
            p[slow], logz[slow], _, _ = gibbs_tilt(cs[slow], logm, supp[slow], beta[slow], need_var=False)
            fresh[slow] = True
    done_mean = inner & ~fresh
    if not np.all(done_mean):
        other = np.flatnonzero(~done_mean)
        mean_s[other] = np.einsum("ij,ij->i", p[other], cs[other])
        div[other] = kl_divergence(p[other], m[other])
    value = cmin + rng * mean_s
    # dual bound at λ = 1/β:  −λ log E_m e^{−c/λ} − λ r  (scaled back), limits at β = 0 and β = ∞
    dual = value.copy()
    pos = inner & (beta > 0)
    if np.any(pos):  # log E_m e^{−βc} of the tilt above
        dual[pos] = cmin[pos] + rng[pos] * (-(logz[pos] + r[pos]) / beta[pos])
    dual[corner] = cmin[corner]
    with np.errstate(divide="ignore"):
        lam = np.where(beta > 0, rng / np.where(beta > 0, beta, 1.0), np.inf)
    lam = np.where(const | corner, 0.0, lam)
    return KLBallSolution(value=value, p=p, dual=dual, multiplier=lam, divergence=div)
