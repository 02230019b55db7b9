"""Mixed AREs of perturb_own/kl games: the theory's checkable parts and the two-pair search
(tabular/mixed_search.py; issue 18).

The independent method throughout is the definition: robust_exploitability and robust_evaluate of the original
game under the full spec, and are_ref.worst_case for the stage payoff.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from are_ref import games
from are_ref.game import Game
from are_ref.spec import UncertaintySpec
from are_ref.worst_case import worst_case
from tabular.are import solve_are
from tabular.evaluate import robust_evaluate
from tabular.exploitability import robust_exploitability
from tabular.mixed_search import _clamped, is_flat_vertex, mixed_search, own_stage_value
from tabular.pure_enumeration import enumerate_pure
from tabular.pure_search import pure_search


def _spec(structure: str = "rectangular", rho_int: float = 0.5, rho_env: float | None = 0.5) -> UncertaintySpec:
    return UncertaintySpec("kl", rho_int=rho_int, rho_env=rho_env, structure=structure,  # type: ignore[arg-type]
                           perturb_own=True)


def _tol(game: Game) -> float:
    return 1e-6 * float(np.ptp(game.rewards)) / (1.0 - game.gamma)


def _two_loop_game(noise: float = 0.0, seed: int = 0) -> Game:
    """Two agents, two states, deterministic moves: at state 0 agent 0 stays (action 0) or moves to state 1
    (action 1); at state 1 agent 1 stays (0) or moves to state 0 (1). Built so that agent 0 mixing at state 0 and
    agent 1 at state 1 is a vertex-type ARE (derivation in :func:`_analytic_weight`)."""
    R = np.zeros((2, 2, 2, 2))  # (agent, state, a0, a1)
    R[0, 0, 0, :], R[0, 0, 1, :] = 1.0, 0.5
    R[0, 1, 0, 0], R[0, 1, 0, 1] = 2.0, 1.5
    R[1, 1, :, 0], R[1, 1, :, 1] = 1.0, 0.5
    R[1, 0, 0, 0], R[1, 0, 1, 0] = 2.0, 1.5
    R += noise * np.random.default_rng(seed).uniform(-1.0, 1.0, R.shape)
    P = np.zeros((2, 2, 2, 2))
    P[0, 0, :, 0] = P[0, 1, :, 1] = 1.0
    P[1, :, 0, 1] = P[1, :, 1, 0] = 1.0
    return Game(rewards=R, transitions=P, gamma=0.5, initial=np.array([0.5, 0.5]))


def _analytic_weight(rho: float) -> float:
    """Agent 0's tie at state 0: Q̲(0, stay) = 1 + γ V(0) and Q̲(0, move) = 0.5 + γ V(1) with V(0) = c = 1/(1 − γ)
    = 2 (flatness: V(0) is the tied value) need V(1) = 3. At state 1 agent 0 plays 0 against agent 1's mix (1 − y, y)
    over (stay: 2 + γ·3, move: 1.5 + γ·2) = (3.5, 2.5), and V(1) is nature's KL-ball minimum of that: y solves
    worst_case((3.5, 2.5), (1 − y, y), ρ) = 3. Agent 1's problem is the mirror image (same y)."""
    return float(brentq(lambda y: float(worst_case(np.array([3.5, 2.5]), np.array([1.0 - y, y]), rho,
                                                   "kl").value) - 3.0, 0.0, 1.0, xtol=1e-15))


def test_own_stage_value_is_convex_in_the_own_mix() -> None:
    """Property: f(x) = min over the KL ball around x ⊗ ν is convex in x, on random stages, mixes and radii."""
    rng = np.random.default_rng(2024)
    for _ in range(40):
        k, n = rng.integers(2, 4), rng.integers(1, 4)
        M = rng.normal(size=(k, n))
        nu = rng.dirichlet(np.ones(n))
        rho = float(rng.choice([0.1, 0.5, 1.5]))
        x, y = rng.dirichlet(np.ones(k)), rng.dirichlet(np.ones(k))
        lam = float(rng.uniform())
        mid = own_stage_value(M, lam * x + (1 - lam) * y, nu, rho)
        assert mid <= lam * own_stage_value(M, x, nu, rho) + (1 - lam) * own_stage_value(M, y, nu, rho) + 1e-9


def _flat(M: np.ndarray, nu: np.ndarray, rho: float) -> bool:
    vals = [own_stage_value(M, np.array([1 - u, u]), nu, rho) for u in np.linspace(0.0, 1.0, 11)]
    return float(np.ptp(vals)) <= 1e-9


def test_flat_iff_the_vertex_tie_with_a_pure_opponent() -> None:
    # ν = δ_b: f is flat on the face {0, 1} exactly when the two cells tie
    nu = np.array([0.0, 1.0])
    for gap in (0.0, 0.3, -1e-3):
        M = np.array([[0.2, 1.0], [0.7, 1.0 + gap]])
        assert _flat(M, nu, 0.5) == (gap == 0.0) == is_flat_vertex(M, nu, (0, 1), 0.5)


def test_flat_iff_nature_reaches_the_cheapest_cells() -> None:
    # both rows' minimum is at column 0 (c = 0); flatness needs ν_0 ≥ e^{−ρ}
    M = np.array([[0.0, 1.0], [0.0, 3.0]])
    for rho in (0.1, 0.5, 1.5):
        for nu0 in (math.exp(-rho) + 0.02, math.exp(-rho) - 0.05):
            nu = np.array([nu0, 1 - nu0])
            reach = nu0 >= math.exp(-rho)
            assert is_flat_vertex(M, nu, (0, 1), rho) == reach
            assert _flat(M, nu, rho) == reach


def test_constructed_game_has_the_derived_mixed_are_and_the_search_finds_it() -> None:
    g = _two_loop_game()
    rho = 0.5
    y = _analytic_weight(rho)
    assert 0.0 < y < 1.0
    derived = [np.array([[1 - y, y], [1.0, 0.0]]), np.array([[1.0, 0.0], [1 - y, y]])]
    for structure in ("rectangular", "pooled"):  # deterministic rows: the environment has no room in either
        spec = _spec(structure, rho_int=rho)
        cert = robust_exploitability(g, derived, spec, eps=1e-11, tol=1e-12)
        assert cert.certified and cert.total <= 1e-9
        res = mixed_search(g, spec, tol=1e-8)
        assert res.found and res.policy is not None and res.certificate is not None
        assert res.exhaustive == (structure == "rectangular")
        np.testing.assert_allclose(res.policy[0], derived[0], atol=1e-8)
        np.testing.assert_allclose(res.policy[1], derived[1], atol=1e-8)
        assert robust_exploitability(g, res.policy, spec, eps=1e-11, tol=1e-12).total <= 1e-8


def test_the_tie_does_not_depend_on_the_own_mix() -> None:
    # point 1 of the theory: at the other agent's q*, agent 0's values are the same for every own mix p at state
    # 0; away from q* they move with p
    g = _two_loop_game()
    spec = _spec()
    y = _analytic_weight(0.5)

    def values(p: float, q: float) -> np.ndarray:
        pol = [np.array([[1 - p, p], [1.0, 0.0]]), np.array([[1.0, 0.0], [1 - q, q]])]
        return robust_evaluate(g, pol, 0, spec, tol=1e-12).values

    at = np.array([values(p, y) for p in (0.0, 0.3, 0.8, 1.0)])
    assert float(np.ptp(at, axis=0).max()) <= 1e-9
    off = np.array([values(p, 0.5) for p in (0.0, 0.3, 0.8, 1.0)])
    assert float(np.ptp(off, axis=0).max()) > 1e-3


@pytest.mark.parametrize("seed", range(10, 15))
def test_perturbed_constructed_games_keep_a_mixed_are(seed: int) -> None:
    """Property: the two-pair ARE is generic (two equations, two unknowns): small random reward perturbations of
    the constructed game keep one, the search finds it, and the definition certifies it."""
    g = _two_loop_game(noise=0.05, seed=seed)
    spec = _spec()
    tol = 1e-8
    res = mixed_search(g, spec, tol=tol)
    assert res.found and res.policy is not None and res.exhaustive
    assert robust_exploitability(g, res.policy, spec, eps=1e-11, tol=1e-12).total <= tol
    assert sum(int(np.sum((p > 1e-9) & (p < 1 - 1e-9)) > 0) for p in res.policy) == 2  # two agents mix


def test_clamped_values_are_concave_with_the_tangents_above() -> None:
    """Property: Q̲(t) of the clamped MDP is concave in t, lies below the tangents the search uses and has slope in
    [0, γ] (random profiles of a random game with the environment on)."""
    g = games.make("random", n_agents=2, n_states=3, n_actions=2, seed=5, gamma=0.9)
    spec = _spec(rho_env=1.5)
    rng = np.random.default_rng(7)
    acts = rng.integers(0, 2, size=(6, 2, 3))
    ts = np.linspace(-4.0, 6.0, 11)
    pts = [_clamped(g, spec, 0, acts, 2, np.full(6, t)) for t in ts]
    Q = np.stack([p.q for p in pts])  # (T, n, S, A)
    np.testing.assert_allclose(np.stack([p.values[:, 2] for p in pts]), np.broadcast_to(ts[:, None], (11, 6)))
    assert np.all(Q[2:] - 2 * Q[1:-1] + Q[:-2] <= 1e-8)  # concave (equal spacing)
    diff = np.diff(Q, axis=0) / (ts[1] - ts[0])
    assert np.all(diff >= -1e-8) and np.all(diff <= g.gamma + 1e-8)
    for k, p in enumerate(pts):
        tangent = p.q[None] + p.slope[None] * (ts - ts[k])[:, None, None, None]
        assert np.all(Q <= tangent + 1e-8)


def test_random_game_without_pure_are_has_a_certified_mixed_one() -> None:
    # found by scanning random(2, 3, 2) seeds 0-99 (one of the 28 without a pure ARE has a two-pair mixed one)
    g = games.make("random", n_agents=2, n_states=3, n_actions=2, seed=86, gamma=0.9)
    spec = _spec()
    tol = _tol(g)
    assert enumerate_pure(g, spec, tol=tol).status == "no_pure_equilibrium"
    ps = pure_search(g, spec, tol=tol)
    assert ps.status == "mixed_equilibrium" and ps.converged and ps.mixed is not None and ps.mixed.exhaustive
    assert robust_exploitability(g, ps.policy, spec, eps=1e-10, tol=1e-12).total <= tol
    res = solve_are(g, spec, tol=tol)
    assert res.converged and res.existence == "mixed_equilibrium"
    # under pooled the same profile is no ARE: flatness there also needs the two rows' budget multipliers to agree
    # (module docstring), which the rectangular tie does not give
    pooled = robust_exploitability(g, ps.policy, _spec("pooled"), eps=1e-10, tol=1e-12)
    assert pooled.certified and pooled.total > 100 * tol


@pytest.mark.parametrize(("params", "structure"), [
    (dict(n_agents=2, n_states=2, n_actions=2, seed=8), "rectangular"),
    (dict(n_agents=2, n_states=3, n_actions=2, seed=86), "pooled"),
    (dict(n_agents=3, n_states=2, n_actions=2, seed=1), "rectangular"),
    (dict(n_agents=2, n_states=2, n_actions=3, seed=1), "rectangular"),
])
def test_games_without_one_say_none_found_and_never_certify_falsely(params: dict[str, int], structure: str) -> None:
    """Property: on games without a pure ARE, the search's answer is a profile the definition certifies, or "none
    found" with a statement of what was searched; rectangular runs are exhaustive over the class."""
    g = games.make("random", gamma=0.9, **params)
    spec = _spec(structure)
    tol = _tol(g)
    assert enumerate_pure(g, spec, tol=tol).status == "no_pure_equilibrium"
    res = mixed_search(g, spec, tol=tol)
    if res.found:
        assert res.policy is not None
        assert robust_exploitability(g, res.policy, spec, eps=1e-10, tol=1e-12).total <= tol
    else:
        assert res.policy is None and res.certificate is None and "no two-pair mixed ARE" in res.message
        assert res.exhaustive == (structure == "rectangular")
    assert res.candidates > 0


def test_bad_inputs() -> None:
    g = games.make("random", n_agents=2, n_states=2, n_actions=2, seed=0)
    with pytest.raises(ValueError, match="reduction"):
        mixed_search(g, UncertaintySpec("kl", 0.5, 0.5))  # perturb_own off
    with pytest.raises(ValueError, match="tol"):
        mixed_search(g, _spec(), tol=0.0)
    with pytest.raises(ValueError, match="time_limit"):
        mixed_search(g, _spec(), time_limit=-1.0)
    with pytest.raises(ValueError, match="max_profiles"):
        mixed_search(g, _spec(), max_profiles=0)
    with pytest.raises(ValueError, match="M must be"):
        own_stage_value(np.zeros((2, 2)), np.ones(3) / 3, np.ones(2) / 2, 0.5)
    assert not mixed_search(g, _spec(), max_profiles=2).exhaustive
    one = games.make("random", n_agents=2, n_states=1, n_actions=2, seed=0)
    assert mixed_search(one, _spec()).candidates == 0
