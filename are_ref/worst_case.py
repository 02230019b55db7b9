r"""The inner problem: nature's worst case of a linear cost over an uncertainty set.

For a nominal distribution ν on n categories, a radius ρ ≥ 0 and a cost vector c,

.. math::

    \underline{v}(c) = \min_{p \in U(\nu, \rho)} c \cdot p, \qquad
    U_{\text{entropy}} = \{p \in \Delta : H(\nu) - H(p) \le \rho\} \;(\text{Eq. 8, 9}), \qquad
    U_{\text{kl}} = \{p \in \Delta : \mathrm{KL}(p \| \nu) \le \rho\}.

Every family is a KL ball {p : KL(p ‖ m) ≤ r} around a *base* m (:meth:`are_ref.sets.SetFamily.kl_ball`):

- kl: m = ν, radius r = ρ;
- entropy: m = uniform u, radius r = ρ + log n − H(ν), because H(ν) − H(p) ≤ ρ ⇔ KL(p ‖ u) ≤ ρ + log n − H(ν).

so one solver serves every family: :func:`worst_case` validates the batch, asks the family (:mod:`are_ref.sets`)
for its ball and solves the ball by the Gibbs tilt of the base (:func:`are_ref.kl_ball.solve_kl_ball`: one scalar
per row, by a safeguarded Newton iteration; the module docstring there has the method and its edge cases). For
the entropy family the Lagrange dual reads max_{λ≥0} λ h − λ log Σ_i e^{−c_i/λ}, h = H(ν) − ρ.

This module is the definition: the records, the validation, the divergence of each family
(:func:`set_divergence`, :func:`in_set`) and the set written directly as a convex program,
:func:`worst_case_cvxpy` (CLARABEL); the reformulation lives in :mod:`are_ref.kl_ball`. The tests check the
two against each other.

References: Nilim & El Ghaoui (2005), Iyengar (2005) for the KL-ball dual; Hu & Hong (2013) "Kullback-Leibler
divergence constrained distributionally robust optimization" for the Gibbs form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.kl_ball import DIVERGENCE_RTOL, solve_kl_ball
from are_ref.sets import get_family, validate_radii

__all__ = [
    "WorstCaseResult",
    "worst_case",
    "worst_case_cvxpy",
    "set_divergence",
    "in_set",
    "SET_ATOL",
    "DIVERGENCE_RTOL",
    "prepare_rows",
    "solve_clarabel",
]

#: Absolute tolerance on simplex rows accepted as nominal distributions.
SET_ATOL = 1e-9
# DIVERGENCE_RTOL (re-exported from are_ref.kl_ball): |D(p) − r| ≤ DIVERGENCE_RTOL·r for the returned p.


@dataclass(frozen=True)
class WorstCaseResult:
    """Nature's worst case of a linear cost, one entry per row of the batch.

    Attributes
    ----------
    value : (...,) float64
        c·p at the returned minimiser p (the primal value).
    p : (..., n) float64
        The minimiser, on the simplex and in the set up to :data:`DIVERGENCE_RTOL`.
    dual : (...,) float64
        The Lagrange dual bound at the returned multiplier: a lower bound on the true minimum.
    multiplier : (...,) float64
        λ ≥ 0, the multiplier of the divergence constraint (0 when the constraint is slack, inf at radius 0).
    slack : (...,) float64
        Radius minus divergence of p (for entropy: ρ − (H(ν) − H(p))); ≥ 0 means p is in the set.
    """

    value: NDArray[np.float64]
    p: NDArray[np.float64]
    dual: NDArray[np.float64]
    multiplier: NDArray[np.float64]
    slack: NDArray[np.float64]

    @property
    def gap(self) -> NDArray[np.float64]:
        """value − dual: the certificate. Nonnegative up to rounding when p is feasible; 0 at the optimum."""
        return self.value - self.dual


def set_divergence(p: ArrayLike, nominal: ArrayLike, family: str) -> NDArray[np.float64]:
    """The divergence that defines the set (the definition, not the reformulation).

    entropy: H(ν) − H(p) (Eq. 8, 9); kl: KL(p ‖ ν); any registered family: its
    :meth:`~are_ref.sets.SetFamily.divergence`. Shapes (..., n), broadcast; returns (...,).
    """
    return get_family(family).divergence(p, nominal)


def in_set(p: ArrayLike, nominal: ArrayLike, radius: ArrayLike, family: str, atol: float = 1e-9) -> NDArray:
    """Membership test: p on the simplex and divergence ≤ radius + atol, row by row."""
    p = np.asarray(p, dtype=np.float64)
    simplex = (np.all(p >= -atol, axis=-1)) & (np.abs(p.sum(axis=-1) - 1.0) <= atol)
    return simplex & (set_divergence(np.clip(p, 0, None), nominal, family) <= np.asarray(radius) + atol)


# --------------------------------------------------------------------------------------------------------------
# input checking


def prepare_rows(
    costs: ArrayLike, nominal: ArrayLike, radius: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], tuple[int, ...]]:
    """Validate a batch of inner problems and flatten it: costs (B, n), nominal (B, n), radius (B,), and the
    batch shape (...,) of the broadcast (ValueError naming the offending entry otherwise)."""
    c = np.asarray(costs, dtype=np.float64)
    nu = np.asarray(nominal, dtype=np.float64)
    if c.ndim == 0 or nu.ndim == 0:
        raise ValueError("costs and nominal need a category axis (last axis); got a scalar")
    if c.shape[-1] != nu.shape[-1]:
        raise ValueError(f"costs have {c.shape[-1]} categories but nominal has {nu.shape[-1]}")
    if c.shape[-1] == 0:
        raise ValueError("the category axis is empty (n = 0)")
    try:
        lead = np.broadcast_shapes(c.shape[:-1], nu.shape[:-1], np.shape(radius))
    except ValueError as err:
        raise ValueError(
            f"batch shapes do not broadcast: costs {c.shape[:-1]}, nominal {nu.shape[:-1]}, "
            f"radius {np.shape(radius)}"
        ) from err
    if not np.all(np.isfinite(c)):
        idx = np.argwhere(~np.isfinite(c))[0]
        raise ValueError(f"costs has a non-finite entry at index {tuple(int(i) for i in idx)}")
    if not np.all(np.isfinite(nu)) or np.any(nu < 0):
        idx = np.argwhere(~(np.isfinite(nu) & (nu >= 0)))[0]
        raise ValueError(f"nominal has a negative or non-finite entry at index {tuple(int(i) for i in idx)}")
    sums = nu.sum(axis=-1)
    bad = np.abs(sums - 1.0) > SET_ATOL
    if np.any(bad):
        idx = np.argwhere(np.atleast_1d(bad))[0]
        raise ValueError(
            f"nominal row {tuple(int(i) for i in idx)} sums to {np.atleast_1d(sums)[tuple(idx)]!r}, "
            f"not 1 (tolerance {SET_ATOL:g})"
        )
    r = validate_radii(radius, "radius")
    n = c.shape[-1]
    c2 = np.broadcast_to(c, (*lead, n)).reshape(-1, n)
    nu2 = np.broadcast_to(nu, (*lead, n)).reshape(-1, n)
    r2 = np.broadcast_to(r, lead).reshape(-1)
    return c2, nu2, r2, lead


def worst_case(
    costs: ArrayLike,
    nominal: ArrayLike,
    radius: ArrayLike,
    family: str,
    *,
    solver: str = "fast",
) -> WorstCaseResult:
    """min_{p ∈ U(ν, ρ)} c·p for every row of a batch (Eq. 8 / Eq. 9 inner problem).

    Parameters
    ----------
    costs : array (..., n), float64, finite.
    nominal : array (..., n), float64, rows on the simplex (|Σ − 1| ≤ :data:`SET_ATOL`), zeros allowed.
    radius : float or array broadcastable to (...,), ≥ 0.
    family : a registered family name (:func:`are_ref.sets.get_family`): "entropy", "kl", ...
    solver : "fast" (the closed form up to one scalar, vectorised) or "cvxpy" (the definition as a convex
        program, CLARABEL; slow, for reference).

    Returns
    -------
    WorstCaseResult with value, p, dual bound, multiplier and slack, batch shape the broadcast of the inputs'
    leading shapes.
    """
    fam = get_family(family)
    if solver == "cvxpy":
        return worst_case_cvxpy(costs, nominal, radius, family)
    if solver != "fast":
        raise ValueError(f"unknown solver {solver!r}: expected 'fast' or 'cvxpy'")
    c, nu, rho, lead = prepare_rows(costs, nominal, radius)
    n = c.shape[1]
    m, r = fam.kl_ball(nu, rho)
    sol = solve_kl_ball(c, m, r)
    slack = r - sol.divergence  # KL(p‖u) − (log n − H(ν)) = H(ν) − H(p): the same slack for the entropy family
    return WorstCaseResult(
        value=sol.value.reshape(lead),
        p=sol.p.reshape(*lead, n),
        dual=sol.dual.reshape(lead),
        multiplier=sol.multiplier.reshape(lead),
        slack=slack.reshape(lead),
    )


def solve_clarabel(prob: object) -> None:
    """Solve with CLARABEL at tight tolerances, falling back to its defaults if those stall."""
    import cvxpy as cp

    assert isinstance(prob, cp.Problem)
    try:
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11, max_iter=400)
    except cp.error.SolverError:
        prob.solve(solver=cp.CLARABEL)


def worst_case_cvxpy(costs: ArrayLike, nominal: ArrayLike, radius: ArrayLike, family: str) -> WorstCaseResult:
    """Reference: the definition min c·p s.t. p ∈ Δ, divergence(p, ν) ≤ ρ as a CLARABEL conic program.

    The set is the family's :meth:`~are_ref.sets.SetFamily.cvxpy_constraints` (entropy: Σ entr(p) ≥ H(ν) − ρ,
    an exponential cone; kl: Σ rel_entr(p_S, ν_S) ≤ ρ on the support S of ν, with p zero off S). One program per
    row; same shapes and record as :func:`worst_case`. The dual bound is the optimal value reported by the
    solver's dual (the constraint's multiplier enters ``multiplier``).
    """
    import cvxpy as cp

    fam = get_family(family)
    c, nu, rho, lead = prepare_rows(costs, nominal, radius)
    B, n = c.shape
    values = np.empty(B)
    ps = np.empty((B, n))
    lams = np.empty(B)
    for b in range(B):
        p = cp.Variable(n, nonneg=True)
        div_con, extra = fam.cvxpy_constraints(p, nu[b], float(rho[b]))
        cons = [cp.sum(p) == 1, *extra, div_con]
        # costs enter as (c − min c)/scale so that the solver's absolute tolerances mean the same at any scale
        shift = float(np.min(c[b]))
        scale = max(float(np.ptp(c[b])), 1e-300)
        prob = cp.Problem(cp.Minimize(((c[b] - shift) / scale) @ p), cons)
        solve_clarabel(prob)
        if p.value is None:
            raise RuntimeError(f"cvxpy/CLARABEL failed on row {b}: status {prob.status}")
        pv = np.clip(np.asarray(p.value, dtype=np.float64), 0.0, None)
        ps[b] = pv / pv.sum()
        values[b] = shift + scale * float(prob.value)
        dv = div_con.dual_value
        lams[b] = scale * float(dv) if dv is not None else np.nan
    div = fam.divergence(ps, nu)
    return WorstCaseResult(
        value=values.reshape(lead),
        p=ps.reshape(*lead, n),
        dual=values.reshape(lead),
        multiplier=lams.reshape(lead),
        slack=(rho - div).reshape(lead),
    )
