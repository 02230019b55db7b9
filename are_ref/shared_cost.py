r"""The worst case of many KL balls that share one cost vector, by Chebyshev moments (Eq. 9's inner problem).

Model. B rows, each a KL ball around its own base measure m_r on n points with its own radius r_r, and ONE cost
vector c shared by every row (in a Bellman sweep: c = V, the next-state values; m_r the nominal transition row
for the kl family, the uniform distribution for entropy, see :mod:`are_ref.worst_case`):

.. math::

    \underline{v}_r = \min_{\mathrm{KL}(p \| m_r) \le r_r} c \cdot p .

With ĉ = (c − c_lo)/span ∈ [0, 1] (c_lo = min c, span = max c − min c) the minimiser is the Gibbs tilt
p_β ∝ m_r e^{−βĉ} with KL(p_β ‖ m_r) = r_r (β = span/λ), and everything the solver needs is the partition
function and its first two β-derivatives:

.. math::

    Z_r(\beta) = \sum_j m_{rj} e^{-\beta \hat c_j}, \qquad
    E_{p_\beta}\hat c = -Z_r'/Z_r, \qquad
    \mathrm{KL}(p_\beta \| m_r) = -\beta E_{p_\beta}\hat c - \log Z_r, \qquad
    \text{dual} = c_{lo} - \mathrm{span}\,(\log Z_r(\beta) + r_r)/\beta .

Reformulation (Chebyshev–Bessel). With t = 2ĉ − 1 ∈ [−1, 1] and z = β/2, the generating function of the
modified Bessel functions gives e^{−zt} = I_0(z) + 2 Σ_{l≥1} (−1)^l I_l(z) T_l(t) (Abramowitz & Stegun 9.6.34),
so

.. math::

    Z_r(\beta) = \sum_j m_{rj} e^{-\beta \hat c_j} \;\Leftrightarrow\;
    Z_r(\beta) = \sum_{l \ge 0} a_l(z)\, \mu_{rl}, \qquad
    a_l = (2 - \delta_{l0}) (-1)^l e^{-z} I_l(z), \qquad \mu_{rl} = \sum_j m_{rj} T_l(t_j).

The moments μ = m T (T the n × (L+1) Chebyshev basis at t, shared by all rows) are ONE matrix product per call;
afterwards each Newton step on β costs O(L) per row instead of O(n) exponentials. The derivatives
−Z' = Σ_j m_j ĉ_j e^{−βĉ_j} and Z'' = Σ_j m_j ĉ_j² e^{−βĉ_j} are the same series in the moments ν, ξ of ĉ m and
ĉ² m, fixed linear combinations of μ (ĉ T_l = (T_l + (T_{l+1} + T_{|l−1|})/2)/2, exact for l ≤ L − 1 and
L − 2). The scaled Bessel values e^{−z}I_l(z) are computed by Miller's backward recurrence on the ratios
I_l/I_{l−1} = z/(2l + z I_{l+1}/I_l), normalised by e^{−z}(I_0 + 2 Σ_{l≥1} I_l) = 1 (:func:`scaled_bessel`), which
also gives 1 − e^{−z}I_0 without cancellation (so log Z and the dual stay accurate at small β).

Error bound. Since Σ_l |a_l| = 1 and |μ_rl| ≤ μ_r0, the truncated sums err by the tail plus rounding. From
I_{l−1} − I_{l+1} = (2l/z) I_l and I_l > 0, I_{l+1}/I_l < z/(2(l+1)), so for q = z/(2(L+2)) < 1

.. math::

    \Big|\sum_{l > L} a_l \mu_{rl}\Big| \le \frac{2 e^{-z} I_{L+1}(z)}{1 - q}\,\mu_{r0}, \qquad
    \Big|\sum_{l \ge L} a_l \nu_{rl}\Big| \le \frac{2 e^{-z} I_L(z)}{1 - z/(2(L+1))}\,\mu_{r0},

and the rounding of the moments and the coefficients is bounded by :data:`MOMENT_EPS` (a multiple of the machine
epsilon, checked against an elementwise evaluation in the tests) times the size of the summed terms,
Σ_l |a_l| (l + 1) (the moments and the coefficients from recurrences lose about one ulp per order). The solver
computes this bound for every row; a row whose bound on E_p ĉ (relative to span) exceeds :data:`ACCEPT_RTOL`
(large β, tiny Z: partial supports far above the global minimum, or radii near the corner), or whose Newton
iteration does not settle, is handed to the exact elementwise KL-ball solver :func:`~are_ref.kl_ball.solve_kl_ball`.

The closed forms of :mod:`are_ref.worst_case` are kept: constant costs on the support and radius 0 (p = m),
radius ≥ −log m(argmin) (p = m restricted to the argmin, λ = 0).

The same product gives each row's nominal value m_r·c = c_lo μ_r0 + span (μ_r0 + μ_r1)/2 (P·V in a sweep), and
its column 0 is replaced by the indicator of ĉ > 0, whose moment (the mass off the argmin) is exactly 0 iff the row's
costs are constant on its support; the mass on the argmin is a gather of those columns.

The minimising rows are not formed: :class:`SharedCostResult` holds β per row and :meth:`SharedCostResult.kernel`
computes p_r = m_r e^{−β_r ĉ}/Z_r exactly, elementwise, when asked.

References: Abramowitz & Stegun (1964) 9.6.34 and 9.6.26 (the expansion and the recurrences); Gautschi (1967)
"Computational aspects of three-term recurrence relations" (Miller's algorithm); Hu & Hong (2013) (the Gibbs form
of the KL-ball worst case).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.kl_ball import solve_kl_ball
from are_ref.worst_case import SET_ATOL

__all__ = [
    "ACCEPT_RTOL",
    "MOMENT_EPS",
    "SharedCostResult",
    "chebyshev_basis",
    "moment_partition",
    "partition_exact",
    "scaled_bessel",
    "shared_cost_worst_case",
]

Array = NDArray[np.float64]
Index = NDArray[np.intp]

#: A row is solved from the moments only if its bound on |E_p ĉ − exact| is at most this (relative to span).
ACCEPT_RTOL = 1e-12
#: Bound on the rounding error of one normalised moment μ_l/μ_0 and of the coefficient sums, in units of
#: the summed terms' size, weighted by (l + 1) (BLAS sums and the recurrences; calibrated with a margin of
#: more than 10 against elementwise sums in the tests).
MOMENT_EPS = 16.0 * float(np.finfo(np.float64).eps)

_Z_COLD = 6.0  # the cap on z = β/2 of a cold start (the order L grows with the cap; rows beyond escalate × 4)
_Z_MAX = 384.0  # the largest cap; rows needing larger β go to the exact path
_U_FLOOR = math.log(1e-17)  # below this β the tilt equals the base to rounding
_MAX_ITER = 60

#: Codes of ``SharedCostResult.method``.
PLAIN, CORNER, MOMENTS, EXACT = 0, 1, 2, 3


@dataclass(frozen=True)
class SharedCostResult:
    """Worst case of B KL balls sharing one cost vector (see the module docstring).

    Attributes
    ----------
    value : (B,) float64
        c·p at the row's minimiser (from the moments for ``method == MOMENTS``, within ``error``).
    dual : (B,) float64
        A certified lower bound on the minimum (the Lagrange dual at λ, less its error bound).
    multiplier : (B,) float64
        λ = span/β ≥ 0 in the units of c (0 when the constraint is slack, inf at radius 0).
    beta : (B,) float64
        β in the scaled cost ĉ ∈ [0, 1] (0 for p = m, inf at the corner).
    error : (B,) float64
        Bound on |value − c·p̄| with p̄ the exact tilt at ``beta`` (0 for the closed forms and exact rows).
    method : (B,) int8
        PLAIN (p = m), CORNER (m on the argmin), MOMENTS (tilt from the moments), EXACT (solve_kl_ball).
    order : int
        The largest Chebyshev order L used.
    c, base, shift : the shared costs (n,), the bases ((B, n), or (n,) shared by every row; referenced, not
        copied) and each row's min of ĉ over its support (B,), from which :meth:`kernel` forms p̄.
    exact_rows, exact_p : the rows solved by :func:`~are_ref.kl_ball.solve_kl_ball` and their minimisers.
    nominal : (B,) float64
        m_r·c, the base's own value (for the kl family the nominal row's: P·V without a second pass over P).
    """

    value: Array
    dual: Array
    multiplier: Array
    beta: Array
    error: Array
    method: NDArray[np.int8]
    order: int
    c: Array
    base: Array
    shift: Array
    exact_rows: Index
    exact_p: Array
    nominal: Array

    @property
    def gap(self) -> Array:
        """value − dual ≥ 0 (up to ``error``): the certificate."""
        return self.value - self.dual

    def kernel(self, rows: Index | None = None) -> Array:
        """The minimising rows p̄ (len(rows), n), computed exactly from β (elementwise; one exp per entry)."""
        B = self.value.shape[0]
        idx = np.arange(B) if rows is None else np.asarray(rows, dtype=np.intp)
        n = self.c.shape[0]
        lo = float(np.min(self.c))
        span = float(np.max(self.c)) - lo
        cs = (self.c - lo) / span if span > 0 else np.zeros(n)
        if self.base.ndim == 1:
            m = np.broadcast_to(self.base, (idx.size, n))
        else:  # (no gather for all rows: a fresh (B, n) copy costs its page faults)
            m = self.base if rows is None else self.base[idx]
        meth = self.method[idx]
        tilt = meth == MOMENTS
        every = bool(np.all(tilt))
        out = np.empty((idx.size, n)) if every else np.array(m, dtype=np.float64)
        if np.any(tilt):
            b = self.beta[idx][tilt]
            e = out if every else np.empty((b.size, n))  # (the usual case: every row tilted, one buffer)
            np.multiply((-b)[:, None], cs[None, :], out=e)
            e += (b * self.shift[idx][tilt])[:, None]
            with np.errstate(under="ignore"):
                np.exp(e, out=e)
            e *= m if every else m[tilt]
            e /= e.sum(axis=1, keepdims=True)
            if not every:
                out[tilt] = e
        corner = meth == CORNER
        if np.any(corner):
            mc = m[corner]
            pc = np.where((mc > 0) & (cs[None, :] == self.shift[idx][corner, None]), mc, 0.0)
            out[corner] = pc / pc.sum(axis=1, keepdims=True)
        ex = meth == EXACT
        if np.any(ex):
            pos = np.searchsorted(self.exact_rows, idx[ex])
            out[ex] = self.exact_p[pos]
        return out


# --------------------------------------------------------------------------------------------------------------
# Building blocks: the basis, the Bessel coefficients, the partition function two ways


def chebyshev_basis(t: ArrayLike, L: int) -> Array:
    """T_l(t_j) for l = 0..L: shape (n, L+1), by the recurrence T_{l+1} = 2t T_l − T_{l−1}; t (n,) in [−1, 1]."""
    tt = np.asarray(t, dtype=np.float64)
    if tt.ndim != 1 or np.any(np.abs(tt) > 1.0):
        raise ValueError("t: needs shape (n,) with entries in [-1, 1]")
    if L < 0:
        raise ValueError(f"L: must be >= 0, got {L}")
    T = np.empty((tt.shape[0], L + 1))
    T[:, 0] = 1.0
    if L >= 1:
        T[:, 1] = tt
    for l in range(1, L):
        np.multiply(2.0 * tt, T[:, l], out=T[:, l + 1])
        T[:, l + 1] -= T[:, l - 1]
    return T


def _miller_start(L: int, z_max: float) -> int:
    """Start index of the backward recurrence: past both L and the bulk of e^{−z}I_l (l ≲ z + 12√z)."""
    return max(L + 3, math.ceil(z_max + 12.0 * math.sqrt(z_max))) + 12


def _bessel_lb(z: Array, L: int, out: Array | None = None) -> tuple[Array, Array]:
    """e^{−z} I_l(z), l = 0..L, as an (L+1, B) array (l-major, contiguous per order), and 1 − e^{−z} I_0(z).

    The backward pass keeps the ratios ρ_l for l ≤ L (in ``out``) and the tail sums s_l = Σ_{j≥l} I_j/I_{l−1}
    by s_l = ρ_l (1 + s_{l+1}), so Σ_{l≥1} I_l/I_0 = s_1 needs no storage past L.
    """
    B = z.shape[0]
    N = _miller_start(L, float(np.max(z, initial=0.0)))
    E = np.empty((L + 1, B)) if out is None else out
    r = np.zeros(B)
    sl = np.zeros(B)
    tmp = np.empty(B)
    for l in range(N, 0, -1):  # r ← ρ_l = I_l/I_{l−1} = z/(2l + z ρ_{l+1}); sl ← s_l
        np.multiply(z, r, out=tmp)
        tmp += 2.0 * l
        np.divide(z, tmp, out=r)
        sl += 1.0
        sl *= r
        if l <= L:
            E[l] = r
    e0 = 1.0 / (1.0 + 2.0 * sl)
    E[0] = e0
    with np.errstate(under="ignore"):
        for l in range(1, L + 1):  # e^{−z}I_l = e^{−z}I_{l−1} ρ_l (row by row: np.cumprod along axis 0 is slow)
            E[l] *= E[l - 1]
    return E, 2.0 * sl * e0


def scaled_bessel(z: ArrayLike, L: int) -> tuple[Array, Array]:
    """e^{−z} I_l(z) for l = 0..L (shape (B, L+1)) and 1 − e^{−z} I_0(z) (shape (B,)), z (B,) ≥ 0 finite.

    Miller's algorithm on the ratios ρ_l = I_l/I_{l−1} = z/(2l + z ρ_{l+1}) from ρ_N = 0 (no overflow at small
    z), then I_l/I_0 = Π ρ and the normalisation e^{−z}(I_0 + 2 Σ_{l≥1} I_l) = 1 (A&S 9.6.37 at θ = 0), which
    also gives 1 − e^{−z}I_0 = 2 Σ_{l≥1} e^{−z}I_l without cancellation.
    """
    zz = np.atleast_1d(np.asarray(z, dtype=np.float64))
    if zz.ndim != 1 or not np.all(np.isfinite(zz)) or np.any(zz < 0):
        raise ValueError("z: needs shape (B,) with finite entries >= 0")
    if L < 0:
        raise ValueError(f"L: must be >= 0, got {L}")
    E, om = _bessel_lb(zz, L)
    return np.ascontiguousarray(E.T), om


def partition_exact(c: ArrayLike, base: ArrayLike, beta: ArrayLike) -> tuple[Array, Array]:
    """The definition: Z_r = Σ_j m_rj e^{−β_r ĉ_j} and N1_r = Σ_j m_rj ĉ_j e^{−β_r ĉ_j} elementwise.

    Shapes: c (n,), base (B, n), beta (B,) in the scaled cost ĉ = (c − min c)/range ∈ [0, 1].
    """
    cv = np.asarray(c, dtype=np.float64)
    m = np.asarray(base, dtype=np.float64)
    b = np.asarray(beta, dtype=np.float64)
    span = float(np.ptp(cv))
    cs = (cv - cv.min()) / span if span > 0 else np.zeros_like(cv)
    with np.errstate(under="ignore"):
        w = m * np.exp(-b[:, None] * cs[None, :])
    return w.sum(axis=1), w @ cs


@dataclass(frozen=True)
class _Moments:
    """The partition function and its derivatives from the moments, with their error bounds (per unit mass)."""

    zm1: Array  # Z/μ0 − 1
    z: Array  # Z/μ0
    n1: Array  # −(dZ/dβ)/μ0 = Σ m ĉ e^{−βĉ}/μ0
    n2: Array  # (d²Z/dβ²)/μ0 = Σ m ĉ² e^{−βĉ}/μ0
    err_z: Array  # bound on |Z/μ0 − exact|
    err_n1: Array  # bound on |N1/μ0 − exact|


def _times_c(mu: Array, out: Array) -> Array:
    """Moments of ĉ·m from those of m (l-major (L+1, B) → out[:L]): ĉ T_l = (T_l + (T_{l+1} + T_{|l−1|})/2)/2."""
    L = mu.shape[0] - 1
    np.add(mu[0], mu[1], out=out[0])
    out[0] *= 0.5
    if L > 1:
        o = out[1:L]
        np.add(mu[2:], mu[: L - 1], out=o)
        o *= 0.5
        o += mu[1:L]
        o *= 0.5
    return out[:L]


def _prepare(muT: Array) -> tuple[Array, Array, Array]:
    """The β-independent sums from the normalised moments muT (L+1, B), l-major: a_l-signs times the moments of
    m, ĉ m and ĉ² m, (L+1, B) each.

    Z/μ0 = Σ_l s_l E_l μ_l, N1/μ0 = Σ_l s_l E_l ν_l, N2/μ0 = Σ_l s_l E_l ξ_l with s = (1, −2, 2, −2, ...) and
    E_l = e^{−z}I_l(z); ν, ξ are the moments of ĉ m and ĉ² m (exact for l ≤ L−1, L−2; zero above).
    """
    L = muT.shape[0] - 1
    sign = np.where(np.arange(L + 1) % 2 == 0, 2.0, -2.0)
    sign[0] = 1.0
    sm = muT * sign[:, None]
    sn1 = np.zeros_like(sm)
    sn2 = np.zeros_like(sm)
    if L >= 1:
        nu = _times_c(muT, sn1)
        if L >= 2:
            _times_c(nu, sn2)
        sn2[: L - 1] *= sign[: L - 1, None]
        sn1[:L] *= sign[:L, None]
    return sm, sn1, sn2


def _evaluate(sm: Array, sn1: Array, sn2: Array, beta: Array, out: Array | None = None) -> _Moments:
    """Z, N1, N2 and their bounds at β from the prepared sums (l-major (L+1, B)); ``out`` (L+2, B): workspace."""
    L = sm.shape[0] - 1
    z = 0.5 * beta
    E, one_minus_e0 = _bessel_lb(z, L + 1, out)
    El = E[: L + 1]
    # Z/μ0 − 1 = (e^{−z}I_0 − 1) + Σ_{l≥1} a_l μ_l/μ_0   (no cancellation at small z)
    zm1 = np.einsum("lb,lb->b", El[1:], sm[1:]) - one_minus_e0
    n1 = np.einsum("lb,lb->b", El, sn1)
    n2 = np.einsum("lb,lb->b", El, sn2)
    # tails: I_{l+1}/I_l < z/(2(l+1)); Z sums to L, N1 (moments of ĉ m) to L − 1
    with np.errstate(divide="ignore", invalid="ignore"):
        q0 = z / (2.0 * (L + 2))
        q1 = z / (2.0 * (L + 1))
        tail0 = np.where(q0 < 1.0, 2.0 * E[L + 1] / (1.0 - q0), np.inf)
        tail1 = np.where(q1 < 1.0, 2.0 * E[L] / (1.0 - q1), np.inf)
    # rounding: the l-th moment and coefficient carry errors growing like (l + 1) ulps (the recurrences);
    # |a_l| = 2 E_l for l ≥ 1
    weight = 2.0 * np.arange(2, L + 2, dtype=np.float64)
    size = np.einsum("lb,l->b", El[1:], weight)
    return _Moments(
        zm1=zm1,
        z=1.0 + zm1,
        n1=n1,
        n2=n2,
        err_z=tail0 + MOMENT_EPS * (one_minus_e0 + size),
        err_n1=tail1 + MOMENT_EPS * (El[0] + 1.5 * size),
    )


def moment_partition(mu: Array, beta: Array) -> _Moments:
    """Z, −Z', Z'' (per unit mass) from the normalised moments mu (B, L+1) = μ_l/μ_0 at β (B,) (the reformulation).

    Tested against :func:`partition_exact`. The tails are bounded as in the module docstring; the rounding by
    :data:`MOMENT_EPS` times the summed terms' size.
    """
    sm, sn1, sn2 = _prepare(np.ascontiguousarray(np.asarray(mu, dtype=np.float64).T))
    return _evaluate(sm, sn1, sn2, np.asarray(beta, dtype=np.float64))


@functools.lru_cache(maxsize=64)
def _order(z_cap: float) -> int:
    """The least L whose tail bounds at z = z_cap are below 2⁻⁵³ (the rounding level of Z ≈ 1)."""
    big = int(z_cap + 12.0 * math.sqrt(z_cap)) + 40
    E, _ = scaled_bessel(np.array([z_cap]), big)
    e = E[0]
    for L in range(2, big - 1):
        q0, q1 = z_cap / (2.0 * (L + 2)), z_cap / (2.0 * (L + 1))
        if q1 < 1.0 and max(2.0 * e[L + 1] / (1.0 - q0), 2.0 * e[L] / (1.0 - q1)) <= 2.0**-53:
            return L
    return big - 2


# --------------------------------------------------------------------------------------------------------------
# The solver


def _check(c: Array, base: Array, radius: Array) -> None:
    if c.ndim != 1 or c.shape[0] == 0:
        raise ValueError(f"c: needs shape (n,) with n >= 1, got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("c: entries must be finite")
    n = c.shape[0]
    if base.shape[-1] != n or base.ndim not in (1, 2):
        raise ValueError(f"base: needs shape (B, {n}) or ({n},), got {base.shape}")
    if not np.all(np.isfinite(base)) or np.any(base < 0) or np.any(np.abs(base.sum(axis=-1) - 1.0) > SET_ATOL):
        raise ValueError(f"base: rows must be probability distributions (>= 0, summing to 1 within {SET_ATOL:g})")
    if radius.ndim != 1 or (base.ndim == 2 and radius.shape[0] != base.shape[0]):
        raise ValueError(f"radius: needs shape (B,) matching base, got {radius.shape}")
    if not np.all(np.isfinite(radius)) or np.any(radius < 0):
        raise ValueError("radius: entries must be finite and >= 0")


def shared_cost_worst_case(
    c: ArrayLike,
    base: ArrayLike,
    radius: ArrayLike,
    *,
    warm_multiplier: ArrayLike | None = None,
    check: bool = True,
) -> SharedCostResult:
    """min_{KL(p ‖ m_r) ≤ r_r} c·p for every row r, one cost vector c shared by all rows (module docstring).

    Parameters
    ----------
    c : (n,) float64, finite.
    base : (B, n) float64 rows on the simplex (zeros allowed), or (n,) one base shared by every row.
    radius : (B,) float64 ≥ 0.
    warm_multiplier : (B,) multipliers λ of a previous call (in the units of c); NaN/inf/0 entries are ignored.
    check : validate the inputs (a loop that validated them once may pass False).

    Returns
    -------
    SharedCostResult; its ``kernel()`` forms the minimising rows.
    """
    cv = np.asarray(c, dtype=np.float64)
    m = np.asarray(base, dtype=np.float64)
    rad = np.asarray(radius, dtype=np.float64)
    if check:
        _check(cv, m, rad)
    shared = m.ndim == 1
    n = cv.shape[0]
    B = rad.shape[0]
    c_lo = float(np.min(cv))
    span = float(np.max(cv)) - c_lo
    value = np.full(B, c_lo)
    dual = np.full(B, c_lo)
    lam = np.zeros(B)
    beta = np.zeros(B)
    error = np.zeros(B)
    method = np.full(B, PLAIN, dtype=np.int8)
    shift = np.zeros(B)
    none = np.zeros(0, dtype=np.intp)
    if span <= 0.0:  # constant costs: p = m
        nominal = np.full(B, c_lo) * (m.sum(axis=-1) if not shared else 1.0)
        return SharedCostResult(value, dual, lam, beta, error, method, 0, cv, m, shift, none, np.zeros((0, n)),
                                nominal)
    cs = (cv - c_lo) / span
    t = np.clip(2.0 * cs - 1.0, -1.0, 1.0)
    at_min = np.flatnonzero(cs == 0.0)

    # the order: from the warm multipliers' largest z (β/2) with a margin, else the cold cap; rows whose β
    # outgrows it escalate (z cap × 4) and get the extra moments
    beta0 = np.full(B, np.nan)
    if warm_multiplier is not None:
        wl = np.asarray(warm_multiplier, dtype=np.float64).reshape(-1)
        good = np.isfinite(wl) & (wl > 0)
        beta0[good] = span / wl[good]
    z_cap = _Z_COLD
    if np.any(good := np.isfinite(beta0)):  # the 99th percentile: a few outlying rows escalate, not all rows
        z_warm = 0.5 * float(np.quantile(beta0[good], 0.99))
        z_cap = min(max(1.0, math.ceil(2.0 * 1.25 * z_warm) / 2.0), _Z_MAX)
    L = _order(z_cap)
    T = chebyshev_basis(t, L)
    T[:, 0] = cs > 0.0  # column 0 carries the mass off the argmin (exactly 0 iff the row is constant)
    # the one matrix product, l-major: mom[l, r] = Σ_j m_rj T_l(t_j)
    mom = (T.T @ m)[:, None] if shared else T.T @ m.T
    m_star = m[at_min].sum(keepdims=True) if shared else m[:, at_min].sum(axis=1)
    off_mass = mom[0].copy()
    mu0 = m_star + off_mass
    nominal = c_lo * mu0 + 0.5 * span * (mu0 + mom[1])  # m·c = c_lo μ0 + span Σ m ĉ, ĉ = (1 + t)/2
    if shared:  # every row has the same base
        m_star, mu0, off_mass, nominal = (np.broadcast_to(a, (B,)) for a in (m_star, mu0, off_mass, nominal))
    # rows whose support misses the global argmin: their own min/max of ĉ and argmin mass (elementwise, those rows)
    const = np.zeros(B, dtype=bool)
    on = m_star > 0
    const[on] = off_mass[on] == 0.0
    off = np.flatnonzero(~on)
    if off.size:
        sub = m[off]
        sp = sub > 0
        lo_s = np.min(np.where(sp, cs, np.inf), axis=1)
        hi_s = np.max(np.where(sp, cs, -np.inf), axis=1)
        shift[off] = lo_s
        m_star = np.array(m_star)
        m_star[off] = np.sum(np.where(sp & (cs[None, :] == lo_s[:, None]), sub, 0.0), axis=1)
        const[off] = hi_s <= lo_s
    with np.errstate(divide="ignore"):
        kl_max = -np.log(m_star / mu0)
    zero = ~const & (rad <= 0.0)  # radius 0 first, as in kl_ball: U = {m} even when the argmin holds all but a
    corner = ~const & ~zero & (rad >= kl_max)  # subnormal share of m (kl_max rounds to 0)
    inner = np.flatnonzero(~const & ~corner & ~zero)
    # normalised moments μ_l/μ_0 (row 0 = 1), l-major
    inv0 = 1.0 / mu0
    if shared:
        col = mom[:, 0] / float(mu0[0])
        col[0] = 1.0
        mu_n = np.broadcast_to(col[:, None], (L + 1, B))
    else:
        mu_n = mom
        mu_n[1:] *= inv0
        mu_n[0] = 1.0
    # closed forms
    value[const] = c_lo + span * shift[const]
    dual[const] = value[const]
    method[corner] = CORNER
    beta[corner] = np.inf
    value[corner] = c_lo + span * shift[corner]
    dual[corner] = value[corner]
    if np.any(zero):
        mean_m = 0.5 * (1.0 + mu_n[1, zero])  # E_m ĉ = (1 + E_m t)/2
        value[zero] = c_lo + span * mean_m
        dual[zero] = value[zero] - span * MOMENT_EPS
        error[zero] = span * MOMENT_EPS
        lam[zero] = np.inf
    # the tilted rows: Newton on log KL in log β from the moments, escalating the order where β outgrows it
    exact = np.zeros(B, dtype=bool)
    rows = inner
    mu_rows = mu_n if rows.size == B else mu_n[:, rows]  # the moments of ``rows``, column by column
    order = L
    while rows.size:
        cap = 2.0 * z_cap
        done, esc, b_r, mo = _newton(mu_rows, rad[rows], beta0[rows], cap)
        acc = np.flatnonzero(done)
        if acc.size:
            ri = rows[acc]
            mm = _take(mo, acc)
            b = b_r[acc]
            mean = mm.n1 / mm.z
            err_mean = (mm.err_n1 + mean * mm.err_z) / mm.z
            ok = err_mean <= ACCEPT_RTOL
            ri, b, mean, err_mean = ri[ok], b[ok], mean[ok], err_mean[ok]
            logz = np.where(mm.z[ok] < 0.5, np.log(np.maximum(mm.z[ok], 1e-300)), np.log1p(mm.zm1[ok]))
            err_logz = mm.err_z[ok] / mm.z[ok]
            method[ri] = MOMENTS
            beta[ri] = b
            value[ri] = c_lo + span * mean
            error[ri] = span * err_mean
            with np.errstate(divide="ignore"):
                lam[ri] = np.where(b > 0, span / np.where(b > 0, b, 1.0), np.inf)
                d = np.where(b > 0, -(logz + err_logz + rad[ri]) / np.where(b > 0, b, 1.0), 0.0)
            dual[ri] = np.where(b > 0, np.minimum(c_lo + span * d, value[ri]), value[ri] - error[ri])
            exact[rows[acc[~ok]]] = True
        exact[rows[~done & ~esc]] = True
        if not np.any(esc):
            break
        if z_cap >= _Z_MAX:  # beyond the largest order: the exact path
            exact[rows[esc]] = True
            break
        mu_rows, rows = mu_rows[:, esc], rows[esc]
        z_cap = min(4.0 * z_cap, _Z_MAX)
        L_new = _order(z_cap)
        T_new = chebyshev_basis(t, L_new)[:, order + 1 :]
        extra = (T_new.T @ m)[:, None] if shared else T_new.T @ m[rows].T
        mu_rows = np.concatenate([mu_rows, extra * inv0[rows]], axis=0)
        order = L_new
        beta0[rows] = cap  # start at the old cap, where KL was still below the radius
    ex_rows = np.flatnonzero(exact)
    ex_p = np.zeros((0, n))
    if ex_rows.size:
        mb = np.broadcast_to(m, (ex_rows.size, n)) if shared else m[ex_rows]
        wc = solve_kl_ball(np.broadcast_to(cv, mb.shape).copy(), np.ascontiguousarray(mb), rad[ex_rows])
        value[ex_rows], dual[ex_rows], lam[ex_rows] = wc.value, np.minimum(wc.dual, wc.value), wc.multiplier
        method[ex_rows] = EXACT
        beta[ex_rows] = np.where(wc.multiplier > 0, span / np.where(wc.multiplier > 0, wc.multiplier, 1.0), np.inf)
        ex_p = wc.p
    return SharedCostResult(value, dual, lam, beta, error, method, order, cv, m, shift, ex_rows, ex_p,
                            np.array(nominal))


def _take(mo: _Moments, idx: Index) -> _Moments:
    return _Moments(mo.zm1[idx], mo.z[idx], mo.n1[idx], mo.n2[idx], mo.err_z[idx], mo.err_n1[idx])


def _newton(
    mu: Array, r: Array, beta0: Array, beta_cap: float
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], Array, _Moments]:
    """β with KL(p_β ‖ m) = r per row from the normalised moments mu (L+1, B), l-major.

    Safeguarded Newton on g(u) = log KL − log r, u = log β, with g'(u) = β² Var_p(ĉ)/KL; a step that leaves the
    bracket is replaced by bisection (or a step of ±2 while the bracket is open). β is capped at ``beta_cap``
    (the order's reach): a row with KL(β_cap) < r escalates. Returns done, escalate, β and the moments at β
    (for the done rows).
    """
    B = r.shape[0]
    mean_m = 0.5 * (1.0 + mu[1])
    ec2 = 0.25 * (1.0 + 2.0 * mu[1] + 0.5 * (1.0 + mu[2]))  # ĉ² = (1 + 2t + t²)/4, t² = (1 + T_2)/2
    var_m = np.maximum(ec2 - mean_m**2, 1e-300)
    u_cap = math.log(beta_cap)
    start = np.where(np.isfinite(beta0) & (beta0 > 0), beta0, np.sqrt(2.0 * r / var_m))
    u = np.clip(np.log(start), _U_FLOOR, u_cap)
    lo = np.full(B, -np.inf)
    hi = np.full(B, np.inf)
    done = np.zeros(B, dtype=bool)
    esc = np.zeros(B, dtype=bool)
    zm1, zz, n1, n2, ez, en1 = (np.zeros(B) for _ in range(6))
    sm, sn1, sn2 = _prepare(mu)
    work = np.empty((mu.shape[0] + 1, B))  # the Bessel values, reused (fresh large arrays cost page faults)
    act = np.arange(B)
    cols = act  # the rows the prepared sums hold (a superset of the active rows)
    for _ in range(_MAX_ITER):
        if act.size == 0:
            break
        if act.size < 0.5 * cols.size:  # compact to the active rows (rarely: the copies cost more than sums)
            keep = np.searchsorted(cols, act)
            sm, sn1, sn2 = sm[:, keep], sn1[:, keep], sn2[:, keep]
            cols = act
        mo = _evaluate(sm, sn1, sn2, np.exp(u[cols]), work[:, : cols.size])
        if cols.size != act.size:
            mo = _take(mo, np.searchsorted(cols, act))
        ua = u[act]
        b = np.exp(ua)
        zm1[act], zz[act], n1[act], n2[act], ez[act], en1[act] = mo.zm1, mo.z, mo.n1, mo.n2, mo.err_z, mo.err_n1
        ra = r[act]
        with np.errstate(divide="ignore", invalid="ignore"):
            mean = mo.n1 / mo.z
            var = np.maximum(mo.n2 / mo.z - mean * mean, 0.0)
            logz = np.where(mo.z < 0.5, np.log(np.maximum(mo.z, 1e-300)), np.log1p(mo.zm1))
            D = -b * mean - logz
            g = np.log(D) - np.log(ra)
            gp = b * b * var / D
            step = -g / gp
        finite = np.isfinite(g)
        below = finite & (g < 0)
        lo_a = np.where(below, np.maximum(lo[act], ua), lo[act])
        hi_a = np.where(finite & ~below, np.minimum(hi[act], ua), hi[act])
        # converged: KL matches the radius, or the step no longer moves the value (β Var |Δu| ≤ 1e-14) while
        # KL is within rounding of r (tiny radii, where log KL is itself only as accurate as the moments)
        ok = finite & (np.abs(g) <= 1e-12)
        with np.errstate(invalid="ignore"):
            ok |= finite & (b * var * np.abs(step) <= 1e-14) & (np.abs(D - ra) <= 1e-14 + 1e-12 * ra)
        ok |= (ua <= _U_FLOOR) & finite & ~below  # KL(β_floor) ≥ r: β below 1e-17 is p = m to rounding
        up = (ua >= u_cap) & below
        un = ua + step
        bad = ~np.isfinite(un) | (un <= lo_a) | (un >= hi_a)
        fin_br = np.isfinite(lo_a) & np.isfinite(hi_a)
        mid = np.where(fin_br, 0.5 * (lo_a + hi_a), np.where(np.isfinite(lo_a), ua + 2.0, ua - 2.0))
        un = np.clip(np.where(bad, mid, un), _U_FLOOR, u_cap)
        lo[act], hi[act] = lo_a, hi_a
        u[act] = np.where(ok, ua, un)
        done[act] = ok & ~up
        esc[act] = up
        act = act[~(ok | up)]
    return done, esc, np.exp(u), _Moments(zm1, zz, n1, n2, ez, en1)
