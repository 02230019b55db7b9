"""A radius past the set's reach is a valid input with a known answer: the whole simplex (entropy) or the simplex
on the nominal's support (kl). The solvers return it, not a hang or an overflow (issue 15: ``solve_stage`` with
ρ = 1e200 hung in a least-squares solve; ``are-ref solve --rho-int 1e308`` ran past 60 s).

The reference is independent: the matrix game max_x min_{q ∈ Δ(supp)} xᵀMq as a linear program (scipy's HiGHS),
and min_j c_j over the support for the inner worst case. The timeout marks are hang guards, not speed targets.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from are_ref import games, solve_stage, worst_case
from are_ref.kl_ball import RADIUS_REACH
from are_ref.spec import UncertaintySpec
from tabular import solve_are

HUGE = [RADIUS_REACH, 1e3, 1e150, 1e200, 1e300, 1e308]


def matrix_game_value(M: np.ndarray, support: np.ndarray) -> float:
    """max_x min_{j ∈ support} (xᵀM)_j by linear programming: maximise v s.t. (Mᵀx)_j ≥ v, x ∈ Δ."""
    k = M.shape[0]
    cols = M[:, support]
    c = np.zeros(k + 1)
    c[-1] = -1.0
    A_ub = np.hstack([-cols.T, np.ones((cols.shape[1], 1))])
    res = linprog(c, A_ub=A_ub, b_ub=np.zeros(cols.shape[1]), A_eq=[[1.0] * k + [0.0]], b_eq=[1.0],
                  bounds=[(0, None)] * k + [(None, None)], method="highs")
    assert res.status == 0
    return float(-res.fun)


@pytest.mark.timeout(30)
@pytest.mark.parametrize("family", ["kl", "entropy"])
@pytest.mark.parametrize("rho", HUGE)
def test_the_issues_stage_game(family: str, rho: float) -> None:
    """solve_stage([[1,0,2],[0,1,-1]], [.2,.3,.5], ρ) at a radius past the reach is the matrix game over Δ."""
    M = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, -1.0]])
    st_ = solve_stage(M, np.array([0.2, 0.3, 0.5]), rho, family)
    assert abs(st_.value - matrix_game_value(M, np.ones(3, dtype=bool))) <= 1e-9
    assert st_.gap <= 1e-9 * np.ptp(M)


@st.composite
def stage_games(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """A k × n payoff matrix and a nominal with some zeros (a support to keep under kl)."""
    k, n = draw(st.integers(1, 4)), draw(st.integers(1, 5))
    M = np.array(draw(st.lists(st.floats(-10, 10), min_size=k * n, max_size=k * n))).reshape(k, n)
    w = np.array(draw(st.lists(st.sampled_from([0.0, 0.5, 1.0, 2.0]), min_size=n, max_size=n)))
    if w.sum() == 0:
        w[draw(st.integers(0, n - 1))] = 1.0
    return M, w / w.sum()


@pytest.mark.timeout(120)
@given(game=stage_games(), rho=st.sampled_from(HUGE), family=st.sampled_from(["kl", "entropy"]))
@settings(derandomize=True, deadline=None, max_examples=60)
def test_huge_radius_is_the_whole_support(game: tuple[np.ndarray, np.ndarray], rho: float, family: str) -> None:
    """Property: past the reach, the stage value is the matrix game over Δ(supp ν) (kl) or Δ (entropy), and the
    worst case of a cost is its minimum there, for every k × n game and radius up to 1e308."""
    M, nu = game
    support = nu > 0 if family == "kl" else np.ones(nu.size, dtype=bool)
    st_ = solve_stage(M, nu, rho, family)
    scale = max(1.0, float(np.ptp(M)))
    assert abs(st_.value - matrix_game_value(M, support)) <= 1e-8 * scale
    c = M[0]
    wc = worst_case(c, nu, rho, family)
    assert abs(wc.value - c[support].min()) <= 1e-12 * scale


@pytest.mark.timeout(60)
@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_solve_are_at_huge_radii(family: str) -> None:
    """The tabular solver (``are-ref solve matching_pennies --rho-int 1e308``) certifies at once: the environment
    cannot act on a one-state game, and past the reach nature may pick any mix of the opponent."""
    game = games.make("matching_pennies")
    res = solve_are(game, UncertaintySpec(family, 1e308, 1e308))
    assert res.exploitability.certified
