"""The exact inner solver for the audit, with the rare rows it returns outside the set repaired.

:func:`safe_worst_case` is :func:`are_ref.worst_case.worst_case`, each row whose minimiser violates the set (by the
solver's own slack) re-solved from the definition by bisection on the Gibbs tilt of the family's KL ball
(:meth:`are_ref.sets.SetFamily.kl_ball`). The audit's operators (:mod:`proofs_check.operators`) build on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from are_ref.entropy import kl_divergence
from are_ref.sets import get_family
from are_ref.worst_case import worst_case

__all__ = ["REPAIR_SLACK", "SafeWorstCase", "safe_worst_case"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SafeWorstCase:
    """What the audit uses of a :class:`are_ref.worst_case.WorstCaseResult`, after :func:`safe_worst_case`.

    Attributes:
        value, p, gap: as in ``WorstCaseResult`` (batch shape (...,), (..., n), (...,)).
        repaired: how many rows were re-solved because the fast solver returned a point outside the set.
    """

    value: Array
    p: Array
    gap: Array
    repaired: int


#: rows whose returned point violates the set by more than this (nats) are re-solved by bisection
REPAIR_SLACK = 1e-9


def safe_worst_case(costs: Array, nominal: Array, radius: Array | float, family: str) -> SafeWorstCase:
    """:func:`are_ref.worst_case`, with every row whose minimiser lies outside the set re-solved.

    The fast solver reports the slack radius − divergence(p); on rare rows it returns p far outside the set
    (e.g. c = (1.155, 0.617), ν = (0.99548, 0.00452), ρ = 0.181, kl: KL(p ‖ ν) = 5.07). Such rows (slack below
    −REPAIR_SLACK·max(1, ρ)) are re-solved here from the definition: the Gibbs tilt p_β ∝ m e^{−βc} of the
    set's base m (ν for kl, uniform for entropy) with KL(p_β ‖ m) = r found by bisection on log β (KL is
    increasing in β), or m restricted to argmin c where r reaches it.
    """
    with np.errstate(all="ignore"):  # the solver's safeguarded Newton steps may overflow harmlessly
        res = worst_case(costs, nominal, radius, family)
    r_all = np.broadcast_to(np.asarray(radius, dtype=np.float64), res.value.shape)
    bad = res.slack < -REPAIR_SLACK * np.maximum(1.0, r_all)
    if not np.any(bad):
        return SafeWorstCase(res.value, res.p, res.gap, 0)
    c = np.broadcast_to(np.asarray(costs, dtype=np.float64), res.p.shape)[bad]
    nu = np.broadcast_to(np.asarray(nominal, dtype=np.float64), res.p.shape)[bad]
    m, r = get_family(family).kl_ball(nu, r_all[bad])
    supp = m > 0
    big = np.finfo(np.float64).max
    cmin = np.min(np.where(supp, c, big), axis=1, keepdims=True)
    rng = np.max(np.where(supp, c, -big), axis=1, keepdims=True) - cmin
    cs = np.where(supp, (c - cmin) / np.where(rng > 0, rng, 1.0), 0.0)
    with np.errstate(divide="ignore"):
        logm = np.where(supp, np.log(np.where(supp, m, 1.0)), -np.inf)

    def tilt(beta: Array) -> tuple[Array, Array]:
        a = logm - beta[:, None] * cs
        a = a - a.max(axis=1, keepdims=True)
        w = np.where(supp, np.exp(a), 0.0)
        p = w / w.sum(axis=1, keepdims=True)
        return p, kl_divergence(p, m)

    lo = np.full(len(r), -50.0)
    hi = np.full(len(r), 50.0)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        _, d = tilt(np.exp(mid))
        over = d > r
        hi = np.where(over, mid, hi)
        lo = np.where(over, lo, mid)
    p, _ = tilt(np.exp(lo))  # the lower end: KL ≤ r, inside the set
    argmin = supp & (cs <= 0.0)
    corner = r >= -np.log(np.sum(np.where(argmin, m, 0.0), axis=1))
    p_corner = np.where(argmin, m, 0.0)
    p_corner = p_corner / p_corner.sum(axis=1, keepdims=True)
    p = np.where(corner[:, None], p_corner, p)
    value = res.value.copy()
    P = res.p.copy()
    gap = res.gap.copy()
    value[bad] = np.sum(c * p, axis=1)
    P[bad] = p
    gap[bad] = 0.0  # bisection to machine precision: the tilt at the bracket's lower end is within 1e-15 of r
    return SafeWorstCase(value, P, gap, int(np.sum(bad)))
