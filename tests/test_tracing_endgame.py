"""The tracing homotopy's endgame (tabular/tracing.py, tabular/continuation.py; issue 18): the minimum-norm Newton
step on exact systems whose solution set is not isolated, and the configurations tried around a path point."""

from __future__ import annotations

import math

import numpy as np

from tabular.continuation import newton
from tabular.tracing import _neighbours


def _system(z: np.ndarray) -> np.ndarray:
    """Four equations in four unknowns, z[3] seen by none (as an opponent's mix that nature's vertex answer
    ignores), the fourth equation redundant at the solution: the solution set is the line z[:3] = (1, 2, −1).
    Like a policy weight below −0.5 in the exact systems, |z[3]| > 10 is outside the domain (NaN)."""
    x, y, w = z[0], z[1], z[2]
    if abs(z[3]) > 10.0:
        return np.full(4, np.nan)
    return np.array([x * x + y - 3.0, math.sin(y - 2.0) + w + 1.0, x * w + 1.0, x * y - 2.0])


def _jac(z: np.ndarray, _: np.ndarray) -> np.ndarray:
    """The exact Jacobian plus forward-difference noise of 1e-14 in the unseen column (numerically nonsingular)."""
    x, y, w = z[0], z[1], z[2]
    return np.array([[2 * x, 1.0, 0.0, 1e-14], [0.0, math.cos(y - 2.0), 1.0, -1e-14], [w, 0.0, x, 2e-14],
                     [y, x, 0.0, 1e-14]])


def test_minimum_norm_steps_converge_where_the_solution_set_is_not_isolated() -> None:
    z0 = np.array([1.3, 1.6, -0.7, 0.25])
    _, ok_plain, _ = newton(_system, _jac, z0, 30, 1e-12, math.inf)
    assert not ok_plain  # the plain solve's step runs off along the null direction, out of the domain
    z, ok, _ = newton(_system, _jac, z0, 30, 1e-12, math.inf, rcond=1e-9)
    assert ok
    np.testing.assert_allclose(z[:3], [1.0, 2.0, -1.0], atol=1e-10)
    assert abs(z[3] - 0.25) < 1e-9  # the unseen unknown stays put (minimum-norm steps have no component there)


def test_neighbours_flip_one_entry_lightest_first() -> None:
    pol = [np.array([[0.7, 0.299, 0.001], [1.0, 0.0, 0.0]])]
    qs = [np.array([[0.5, 0.5], [0.9, 0.1]])]
    sup = [np.array([[True, True, True], [True, False, False]])]
    faces: list[np.ndarray | None] = [np.array([[True, True], [True, True]])]
    out = _neighbours(pol, qs, sup, faces)
    diffs = []
    for s2, f2 in out:
        ds = int(np.sum(s2[0] != sup[0]))
        df = 0 if f2[0] is None else int(np.sum(f2[0] != faces[0]))
        assert ds + df == 1
        diffs.append((ds, df))
    # the first flip drops the 0.001 weight (state 0, action 2)
    first = out[0][0][0]
    assert not first[0, 2] and first[0, 0] and first[0, 1]
    # state 0: its lightest action leaves; state 1: its heaviest outside action joins; each face's lightest
    # column leaves
    assert len(out) == 1 + 1 + 2
