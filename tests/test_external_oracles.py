"""solve_are against external solvers on the reductions (both sources off; issue 18).

- sgamesolver (QRE homotopy for stationary equilibria of stochastic games; its own virtualenv, ``make oracles``):
  on multi-state general-sum games, its equilibrium certifies under our robust exploitability, and ours passes its
  ``check_equilibrium``.
- nashpy (support enumeration) on one-state bimatrix games: ours is one of its equilibria.
- pygambit (enumpoly; max regret) on one-state three-player games: ours has no regret in gambit's own profile
  arithmetic, is one of its equilibria, and gambit's logit equilibrium certifies under our exploitability.
"""

from __future__ import annotations

import nashpy
import numpy as np
import pygambit as gbt
import pytest
from gambit_check import assert_gambit_equilibrium

from are_ref import games
from are_ref.spec import UncertaintySpec
from tabular.are import solve_are
from tabular.exploitability import robust_exploitability
from tabular.oracles import ORACLE_VENV, oracle_python, sgamesolver_check, sgamesolver_solve

NOMINAL = UncertaintySpec.nominal()

needs_oracle = pytest.mark.skipif(
    oracle_python() is None,
    reason=f"sgamesolver oracle not installed ({ORACLE_VENV} absent): run `make oracles` to build it")


def _scale(game: games.Game) -> float:
    return float(np.ptp(game.rewards)) / (1.0 - game.gamma)


@needs_oracle
@pytest.mark.parametrize(("n_agents", "n_states", "n_actions", "seed"),
                         [(2, 3, 2, 1), (2, 2, 3, 2), (3, 2, 2, 3), (2, 4, 2, 4)])
def test_agrees_with_sgamesolver_on_nominal_markov_games(n_agents: int, n_states: int, n_actions: int,
                                                          seed: int) -> None:
    g = games.make("random", n_agents=n_agents, n_states=n_states, n_actions=n_actions, seed=seed, gamma=0.9)
    tol = 1e-6 * _scale(g)
    sol = sgamesolver_solve(g)
    assert sol.losses.max() <= 1e-6 * _scale(g)  # sgamesolver's own check of its answer
    theirs = robust_exploitability(g, sol.policy, NOMINAL)
    assert theirs.certified and theirs.total <= tol  # its equilibrium is an ARE of the nominal game
    ours = solve_are(g, NOMINAL, tol=tol)
    assert ours.converged, ours.message
    assert sgamesolver_check(g, ours.policy).max() <= 1e-9 * _scale(g)  # ours is an equilibrium by its check


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_one_state_bimatrix_equilibrium_is_one_of_nashpys(seed: int) -> None:
    g = games.make("random", n_agents=2, n_states=1, n_actions=3, seed=seed, gamma=0.9)
    A, B = g.rewards[0, 0], g.rewards[1, 0]
    eqs = list(nashpy.Game(A, B).support_enumeration())
    res = solve_are(g, NOMINAL, tol=1e-6 * _scale(g))
    assert res.converged and res.method == "tracing"
    dist = [max(np.abs(res.policy[0][0] - x).max(), np.abs(res.policy[1][0] - y).max()) for x, y in eqs]
    assert min(dist) <= 1e-8


@pytest.mark.parametrize("seed", [4, 5])
def test_one_state_three_player_equilibrium_agrees_with_pygambit(seed: int) -> None:
    g = games.make("random", n_agents=3, n_states=1, n_actions=2, seed=seed, gamma=0.9)
    pay = g.rewards[:, 0]
    res = solve_are(g, NOMINAL, tol=1e-6 * _scale(g))
    assert res.converged
    gg = assert_gambit_equilibrium(pay, res.policy)
    # and gambit's logit equilibrium is an ARE of the one-state game under our certificate
    logit = gbt.nash.logit_solve(gg).equilibria[0]
    theirs = [np.array([[float(logit[s]) for s in player.strategies]]) for player in gg.players]
    cert = robust_exploitability(g, theirs, NOMINAL)
    assert cert.certified and cert.total <= 1e-5 * _scale(g)
