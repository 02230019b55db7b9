"""Pseudo-arclength continuation's numerics: coloured forward-difference Jacobians, a damped Newton corrector,
and the path tangent (used by :mod:`tabular.tracing`).

A system's sparsity is a :class:`Pattern`: every unknown is local to a state (an agent's or nature's mix, a
multiplier at s) or is a value V_i(s'); every equation belongs to an (agent, state). A local unknown at s reaches the
equations of state s only, and V_i(s') those of agent i only, so unknowns of different states share a colour and a
Jacobian costs one system evaluation per colour (Curtis, Powell & Reid 1974) instead of one per unknown.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Pattern", "coloured_jacobian", "newton", "pattern", "tangent"]

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]




@dataclass(frozen=True)
class Pattern:
    """Sparsity of a system: every column is local to a state (x, q, λ at s) or is V_i(s'); every row belongs to
    an (agent, state). A local column at s reaches the rows of state s; V_i(s') reaches agent i's rows."""

    col_state: IntArray  # state of a local column, −1 for a V column
    col_agent: IntArray  # agent of a V column, −1 for a local one
    col_group: IntArray  # colour
    row_state: IntArray
    row_agent: IntArray
    n_groups: int


def pattern(local_states: list[int], v_agents: list[int], v_states: list[int], row_state: list[int],
             row_agent: list[int]) -> Pattern:
    ordinal: dict[int, int] = {}
    groups = []
    for s in local_states:
        o = ordinal.get(s, 0)
        ordinal[s] = o + 1
        groups.append(o)
    n_local = max(ordinal.values(), default=0)
    groups += [n_local + s for s in v_states]
    cs = np.array(local_states + [-1] * len(v_agents), dtype=np.intp)
    ca = np.array([-1] * len(local_states) + v_agents, dtype=np.intp)
    n_groups = n_local + (max(v_states) + 1 if v_states else 0)
    return Pattern(cs, ca, np.array(groups, dtype=np.intp), np.array(row_state, dtype=np.intp),
                    np.array(row_agent, dtype=np.intp), n_groups)


def coloured_jacobian(F: Callable[[Array], Array], z: Array, Fz: Array, pat: Pattern, h: Array) -> tuple[Array, int]:
    """Forward-difference Jacobian of F at z (columns of ``pat`` plus any trailing dense columns), with steps h."""
    n_pat = pat.col_group.size
    J = np.zeros((Fz.size, z.size))
    evals = 0
    for gidx in range(pat.n_groups):
        cols = np.flatnonzero(pat.col_group == gidx)
        if cols.size == 0:
            continue
        dz = np.zeros(z.size)
        dz[cols] = h[cols]
        dF = F(z + dz) - Fz
        evals += 1
        for col in cols:
            rows = ((pat.row_state == pat.col_state[col]) if pat.col_state[col] >= 0
                    else (pat.row_agent == pat.col_agent[col]))
            J[rows, col] = dF[rows] / h[col]
    for c in range(n_pat, z.size):  # dense columns (log τ)
        dz = np.zeros(z.size)
        dz[c] = h[c]
        J[:, c] = (F(z + dz) - Fz) / h[c]
        evals += 1
    return J, evals


def newton(F: Callable[[Array], Array], jac: Callable[[Array, Array], Array], z0: Array, max_iter: int,
            ftol: float, deadline: float, rcond: float | None = None) -> tuple[Array, bool, int]:
    """Newton's method with Broyden updates between Jacobians and backtracking on ‖F‖₂.

    ``rcond`` given: every step is the minimum-norm least-squares solution of J s = −F with singular values below
    rcond · σ_max cut (Gauss–Newton on a truncated SVD): where the solution set is not isolated (an unknown no
    equation sees, e.g. a mix that nature's vertex answer ignores), the plain solve's step runs off along the null
    direction and the line search fails; the truncated step stays put there and converges on the rest."""
    z = z0.copy()
    Fz = F(z)
    J: Array | None = None
    its = 0
    fresh = False
    for its in range(1, max_iter + 1):
        if not np.all(np.isfinite(Fz)):
            return z, False, its
        if np.max(np.abs(Fz)) <= ftol:
            return z, True, its
        if time.process_time() > deadline:
            return z, False, its
        if J is None:
            J = jac(z, Fz)
            fresh = True
            if not np.all(np.isfinite(J)):
                return z, False, its
        try:
            step = np.linalg.solve(J, -Fz) if rcond is None else np.linalg.lstsq(J, -Fz, rcond=rcond)[0]
            if not np.all(np.isfinite(step)):
                raise np.linalg.LinAlgError("non-finite step")
        except np.linalg.LinAlgError:
            try:
                step = np.linalg.lstsq(J, -Fz, rcond=None)[0]
            except np.linalg.LinAlgError:
                return z, False, its
        norm0 = float(np.linalg.norm(Fz))
        t = 1.0
        accepted = False
        zn, Fn = z, Fz
        for _ in range(10):
            zn = z + t * step
            Fn = F(zn)
            if np.all(np.isfinite(Fn)) and np.linalg.norm(Fn) < (1.0 - 1e-4 * t) * norm0:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            if not fresh:
                J = None  # refresh the Jacobian once before giving up
                continue
            return z, False, its
        s = zn - z
        y = Fn - Fz
        J = J + np.outer(y - J @ s, s) / float(s @ s)
        fresh = False
        z, Fz = zn, Fn
    return z, bool(np.all(np.isfinite(Fz)) and np.max(np.abs(Fz)) <= ftol), its


def tangent(J: Array, prev: Array | None) -> Array:
    """The unit null vector of the D × (D + 1) Jacobian, oriented along ``prev`` (or toward decreasing τ)."""
    _, _, vt = np.linalg.svd(J)
    t = vt[-1]
    if prev is not None:
        if float(t @ prev) < 0:
            t = -t
    elif t[-1] > 0:
        t = -t
    return t / np.linalg.norm(t)
