"""pygambit as an independent oracle for one-state N-player games (used by test_tabular and test_external_oracles)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pygambit as gbt


def assert_gambit_equilibrium(pay: np.ndarray, policy: Sequence[np.ndarray]) -> gbt.Game:
    """Assert that ``policy`` (one (1, A_i) array per player) has no regret in gambit's own profile arithmetic
    (≤ 1e-9) and is within 1e-6 of one of gambit's ``enumpoly`` equilibria of the game with payoffs ``pay``
    (N, A_1, ..., A_N); returns the gambit game for further checks."""
    gg = gbt.Game.from_arrays(*pay)
    prof = gg.mixed_strategy_profile(rational=False)
    for i, player in enumerate(gg.players):
        for j, strat in enumerate(player.strategies):
            prof[strat] = float(policy[i][0, j])
    assert prof.max_regret() <= 1e-9
    equilibria = gbt.nash.enumpoly_solve(gg).equilibria
    dist = [max(abs(float(eq[strat]) - float(policy[i][0, j]))
                for i, player in enumerate(gg.players) for j, strat in enumerate(player.strategies))
            for eq in equilibria]
    assert min(dist) <= 1e-6
    return gg
