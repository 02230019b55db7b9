"""perturb_own with the kl family: the pure-profile reduction, the certified enumeration and the search
(tabular/pure_enumeration.py, tabular/pure_search.py; issue 18).

The independent method throughout is the definition: robust_exploitability (and robust_evaluate /
robust_best_response) of the original game under the full spec, profile by profile.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from are_ref import games
from are_ref.game import Game
from are_ref.spec import UncertaintySpec
from tabular.are import solve_are
from tabular.best_response import robust_best_response
from tabular.evaluate import robust_evaluate
from tabular.exploitability import robust_exploitability
from tabular.pure_enumeration import enumerate_pure, one_hot, pure_rows, pure_values, refute_bound
from tabular.pure_search import pure_search, random_better_response


def _tol(game: Game) -> float:
    return 1e-6 * float(np.ptp(game.rewards)) / (1.0 - game.gamma)


def _spec(structure: str = "rectangular", rho_int: float = 0.5, rho_env: float | None = 0.5) -> UncertaintySpec:
    return UncertaintySpec("kl", rho_int=rho_int, rho_env=rho_env, structure=structure,  # type: ignore[arg-type]
                           perturb_own=True)


def _all_profiles(game: Game) -> list[np.ndarray]:
    N, S = game.n_agents, game.n_states
    ranges = [range(game.action_counts[i]) for i in range(N) for _ in range(S)]
    return [np.array(p).reshape(N, S) for p in itertools.product(*ranges)]


@pytest.mark.parametrize("structure", ["rectangular", "pooled"])
def test_reduced_values_are_the_full_specs_values_at_pure_profiles(structure: str) -> None:
    g = games.make("random", n_agents=3, n_states=2, n_actions=2, seed=3, gamma=0.9)
    rng = np.random.default_rng(0)
    acts = rng.integers(0, 2, size=(3, 3, 2))
    for rho_int in (0.1, 1.5):  # the interaction radius plays no part at a pure profile
        spec = _spec(structure, rho_int=rho_int)
        for i in range(3):
            R, P = pure_rows(g, i, acts)
            ev = pure_values(R, P, g.gamma, spec, policy=acts[:, i])
            br = pure_values(R, P, g.gamma, spec)
            assert np.all(ev.bound < 1e-8) and np.all(br.bound < 1e-8)
            for b in range(len(acts)):
                pol = one_hot(g, acts[b])
                np.testing.assert_allclose(ev.values[b], robust_evaluate(g, pol, i, spec, tol=1e-11).values,
                                           atol=1e-8)
                np.testing.assert_allclose(br.values[b],
                                           robust_best_response(g, pol, i, spec, eps=1e-10).values, atol=1e-8)


def test_reduced_values_with_the_environment_off_are_the_nominal_ones() -> None:
    g = games.make("random", n_agents=2, n_states=3, n_actions=2, seed=4, gamma=0.8)
    acts = np.array([[[0, 1, 1], [1, 0, 1]]])
    R, P = pure_rows(g, 0, acts)
    ev = pure_values(R, P, g.gamma, _spec(rho_env=None), policy=acts[:, 0])
    nominal = robust_evaluate(g, one_hot(g, acts[0]), 0, UncertaintySpec.nominal(), tol=1e-12).values
    np.testing.assert_allclose(ev.values[0], nominal, atol=1e-10)


# tiny games, with and without a pure ARE (found among seeds 0..39 of each size; "no" = none exists)
TINY = [
    (dict(n_agents=2, n_states=1, n_actions=2, seed=22), "no"),
    (dict(n_agents=2, n_states=1, n_actions=2, seed=0), "yes"),
    (dict(n_agents=2, n_states=2, n_actions=2, seed=8), "no"),
    (dict(n_agents=2, n_states=2, n_actions=2, seed=0), "yes"),
    (dict(n_agents=3, n_states=1, n_actions=2, seed=0), "no"),
    (dict(n_agents=2, n_states=1, n_actions=3, seed=4), "no"),
]


@pytest.mark.parametrize(("params", "exists"), TINY, ids=[f"{p['n_agents']}-{p['n_states']}-{p['n_actions']}-"
                                                          f"{p['seed']}" for p, _ in TINY])
def test_enumeration_agrees_with_brute_force(params: dict[str, int], exists: str) -> None:
    g = games.make("random", gamma=0.9, **params)
    spec = _spec()
    tol = _tol(g)
    res = enumerate_pure(g, spec, tol=tol)
    brute = [robust_exploitability(g, one_hot(g, a), spec, eps=1e-10, tol=1e-12) for a in _all_profiles(g)]
    assert all(c.certified for c in brute)
    totals = np.array([c.total for c in brute])
    assert res.profiles == len(brute)
    if exists == "yes":
        assert res.status == "pure_equilibrium" and totals.min() <= tol
        assert res.actions is not None and res.certificate is not None and res.certificate.total <= tol
        k = [np.array_equal(a, res.actions) for a in _all_profiles(g)].index(True)
        assert totals[k] <= tol
    else:
        assert res.status == "no_pure_equilibrium", res.message
        assert res.margin > tol and totals.min() > tol
        assert totals.min() >= res.margin - 1e-9  # the certified lower bound holds on every profile
        assert res.undecided == 0 and res.others * g.action_counts[0] ** g.n_states == res.profiles


def test_enumeration_agrees_with_brute_force_under_pooled() -> None:
    g = games.make("random", n_agents=2, n_states=2, n_actions=2, seed=8, gamma=0.9)
    spec = _spec("pooled", rho_int=0.1, rho_env=1.5)
    tol = _tol(g)
    res = enumerate_pure(g, spec, tol=tol)
    totals = [robust_exploitability(g, one_hot(g, a), spec).total for a in _all_profiles(g)]
    assert res.status in ("pure_equilibrium", "no_pure_equilibrium")
    assert (res.status == "pure_equilibrium") == (min(totals) <= tol)
    if res.status == "no_pure_equilibrium":
        assert min(totals) >= res.margin - 1e-9
    else:
        assert res.certificate is not None and res.certificate.total <= tol


def test_refutation_bound_is_below_the_exploitability() -> None:
    g = games.make("random", n_agents=2, n_states=2, n_actions=2, seed=9, gamma=0.9)
    spec = _spec()
    acts = np.stack(_all_profiles(g))
    for i in range(2):
        lb = refute_bound(g, spec, i, acts)
        for b, a in enumerate(acts):
            e = robust_exploitability(g, one_hot(g, a), spec).per_agent[i]
            assert lb[b] <= e + 1e-9
            assert lb[b] >= 0.0 or e <= 1e-9  # a profile agent i improves on has a positive bound


def test_matching_pennies_has_no_pure_are_but_the_uniform_profile_is_one() -> None:
    # f is flat at the uniform profile for every radius (the two rows are a relabelling of each other)
    R0 = np.array([[1.0, 0.0], [0.0, 1.0]])
    g = Game(rewards=np.stack([R0, 1.0 - R0])[:, None], transitions=np.ones((1, 2, 2, 1)), gamma=0.9,
             initial=np.ones(1))
    for rho in (0.3, 1.5):
        spec = _spec(rho_int=rho, rho_env=None)
        ps = pure_search(g, spec, tol=1e-8)
        assert ps.status == "mixed_equilibrium" and ps.converged and ps.enumerated
        np.testing.assert_allclose(ps.policy[0], [[0.5, 0.5]])
        res = solve_are(g, spec, tol=1e-8)
        assert res.method == "pure_search" and res.converged and res.existence == "mixed_equilibrium"
        assert enumerate_pure(g, spec, tol=1e-8).status == "no_pure_equilibrium"


def test_solve_are_reports_certified_non_existence() -> None:
    g = games.make("random", n_agents=2, n_states=2, n_actions=2, seed=8, gamma=0.9)
    res = solve_are(g, _spec(), tol=_tol(g))
    assert res.method == "pure_search" and not res.converged
    assert res.existence == "no_pure_equilibrium" and "no pure ARE" in res.message
    assert res.exploitability.certified and res.exploitability.total > _tol(g)
    ok = solve_are(games.make("random", n_agents=2, n_states=2, n_actions=2, seed=0, gamma=0.9), _spec())
    assert ok.converged and ok.existence == "pure_equilibrium"


@pytest.mark.parametrize(("params", "rho"), [
    (dict(n_agents=2, n_states=4, n_actions=3, seed=149522), 1.5),  # round-robin dynamics from uniform cycles here
    (dict(n_agents=3, n_states=5, n_actions=2, seed=0), 0.1),
])
def test_search_finds_the_pure_are_the_enumeration_proves(params: dict[str, int], rho: float) -> None:
    g = games.make("random", gamma=0.9, **params)
    spec = _spec(rho_int=rho, rho_env=rho)
    tol = _tol(g)
    assert enumerate_pure(g, spec, tol=tol).status == "pure_equilibrium"
    walk = random_better_response(g, spec, tol=tol, seed=1, time_limit=60.0)
    assert walk.actions is not None and walk.certificate is not None and walk.certificate.total <= tol
    ps = pure_search(g, spec, tol=tol, limit=1)  # the enumeration refused: the search alone
    assert ps.converged and ps.status == "pure_equilibrium" and not ps.enumerated and ps.rounds >= 1


def test_search_on_a_game_without_pure_are_says_undecided() -> None:
    g = games.make("random", n_agents=2, n_states=2, n_actions=2, seed=8, gamma=0.9)
    ps = pure_search(g, _spec(), tol=_tol(g), limit=1, time_limit=3.0)
    assert ps.status == "undecided" and not ps.converged and ps.certificate is not None
    assert ps.certificate.total > _tol(g)


def test_bad_inputs() -> None:
    g = games.make("random", n_agents=2, n_states=1, n_actions=2, seed=0)
    with pytest.raises(ValueError, match="reduction"):
        enumerate_pure(g, UncertaintySpec("kl", 0.5, 0.5))  # perturb_own off
    with pytest.raises(ValueError, match="reduction"):
        enumerate_pure(g, UncertaintySpec("entropy", 0.5, 0.5, perturb_own=True))  # the ball is not at ν
    with pytest.raises(ValueError, match="limit"):
        enumerate_pure(g, _spec(), limit=0)
    with pytest.raises(ValueError, match="shape"):
        pure_rows(g, 0, np.zeros((2, 1), dtype=np.int64))
    with pytest.raises(ValueError, match="noise"):
        random_better_response(g, _spec(), noise=2.0)
    assert enumerate_pure(g, _spec(), limit=1).status == "too_large"


def test_one_agent_game_is_its_robust_mdp() -> None:
    g = games.make("random", n_agents=1, n_states=3, n_actions=3, seed=1, gamma=0.9)
    spec = _spec()
    res = enumerate_pure(g, spec, tol=1e-8)
    assert res.status == "pure_equilibrium" and res.others == 1
    assert res.actions is not None
    br = robust_best_response(g, one_hot(g, res.actions), 0, spec, eps=1e-10)
    np.testing.assert_allclose(res.certificate.policy_values[0] if res.certificate else np.nan, br.values, atol=1e-8)
