"""The cross-validation's exact references, from the game's numpy arrays: the others' nominal mix, the robust Q of
a fixed policy, and a policy's robust value (:mod:`deep.crossval`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from are_ref import Game, UncertaintySpec, worst_case
from tabular import robust_evaluate


def others_view(game: Game, arr: np.ndarray, i: int) -> np.ndarray:
    """(S, A_1, …, A_N[, …]) → (S, A_i, A_{−i}[, …]) with A_{−i} in C order of the others (as the learners)."""
    n = game.n_agents
    moved = np.moveaxis(arr, 1 + i, 1)
    s, a_i = moved.shape[:2]
    rest = moved.shape[1 + n :]
    return moved.reshape(s, a_i, -1, *rest)


def nominal_others(game: Game, policy: Sequence[np.ndarray], i: int) -> np.ndarray:
    """ν_i(s, b) = Π_{j≠i} π_j(b_j | s), (S, A_{−i}) in C order."""
    nu = np.ones((game.n_states, 1))
    for j in range(game.n_agents):
        if j != i:
            nu = (nu[:, :, None] * policy[j][:, None, :]).reshape(game.n_states, -1)
    return nu


def exact_robust_q(game: Game, policy: Sequence[np.ndarray], spec: UncertaintySpec) -> np.ndarray:
    """Q̲_i(s, a) = R_i(s, a) + γ min_{p ∈ U_env(P(s,a))} p · V_i^π with V_i^π = :func:`tabular.robust_evaluate`
    (the environment minimum is the nominal expectation when that source is off): (N, S, A_1, …, A_N)."""
    out = np.empty(np.shape(game.rewards))
    P = np.asarray(game.transitions, dtype=np.float64)
    for i in range(game.n_agents):
        v = robust_evaluate(game, policy, i, spec).values
        if spec.rho_env is None:
            nxt = P @ v
        else:
            flat = P.reshape(-1, game.n_states)
            wc = worst_case(np.broadcast_to(v, flat.shape), flat, spec.rho_env, spec.family)
            nxt = wc.value.reshape(P.shape[:-1])
        out[i] = np.asarray(game.rewards[i], dtype=np.float64) + game.gamma * nxt
    return out



def mu_value(game: Game, policy: Sequence[np.ndarray], spec: UncertaintySpec) -> float:
    """Agent 0's μ₀-weighted robust value of ``policy`` (:func:`tabular.robust_evaluate`): μ₀ · V_0^π."""
    return float(robust_evaluate(game, policy, 0, spec).values @ np.asarray(game.initial))
