"""The cross-validation's exact references, from the game's numpy arrays: the others' nominal mix, the robust Q of
a fixed policy, a policy's robust value, and the certified bracket of a policy's ``sequential`` exploitability
(:mod:`deep.crossval`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from are_ref import Game, UncertaintySpec, worst_case
from tabular import robust_best_response, robust_evaluate, robust_exploitability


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


@dataclass(frozen=True)
class ExploitabilityBracket:
    """lower ≤ E ≤ upper for a policy's robust exploitability E = Σ_i max_s (V_i^BR − V_i^π) (Def. 3.5).

    Attributes
    ----------
    lower : float            :func:`tabular.robust_exploitability`'s total (a search under ``sequential``).
    upper : float            Σ_i max_s (V_i^BR,int − V_i^π): certified (see :func:`exploitability_bracket`).
    per_agent_lower, per_agent_upper : (N,) float64   the same per agent.
    exact : bool             whether ``lower`` is itself certified (then upper is not needed; it is still computed).
    """

    lower: float
    upper: float
    per_agent_lower: np.ndarray
    per_agent_upper: np.ndarray
    exact: bool


def exploitability_bracket(game: Game, policy: Sequence[np.ndarray], spec: UncertaintySpec) -> ExploitabilityBracket:
    r"""A certified bracket of ``policy``'s robust exploitability under ``spec`` (meant for ``sequential``, where
    :func:`tabular.robust_exploitability` is only a lower bound: its best response is a search).

    The upper end replaces agent i's best-response value by the best response of the interaction-only spec (the
    same interaction set, the nominal kernel; a monotone γ-contraction, solved exactly by
    :func:`tabular.robust_best_response`). It is an upper bound because the sequential stage value (Eq. 9–10) of
    any own mix x is at most x^T Q_nom(V) q*(x), with q*(x) the first stage's minimiser of x^T Q_nom(V) q over
    U(ν, ρ_int) and Q̲(V) ≤ Q_nom(V) entrywise (the environment minimum is below the nominal row's mean): the
    sequential operator is dominated by the interaction-only one, so (monotonicity and contraction of the latter)
    every sequential value, and the sequential best response, is below its fixed point V_i^BR,int. V_i^π is the
    exact sequential evaluation (:func:`tabular.robust_evaluate`). Shapes: ``policy`` N arrays (S, A_i)."""
    if spec.rho_int is None:
        raise ValueError("exploitability_bracket: needs the interaction source on (rho_int is None)")
    lo = robust_exploitability(game, policy, spec)
    inter = replace(spec, rho_env=None, structure="rectangular")
    up = np.array([float(np.max(robust_best_response(game, policy, i, inter).values - lo.policy_values[i]))
                   for i in range(game.n_agents)])
    return ExploitabilityBracket(float(lo.total), float(up.sum()), np.asarray(lo.per_agent, dtype=np.float64), up,
                                 bool(lo.certified))
