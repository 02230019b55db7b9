"""solve_are on general-sum robust Markov games: the smoothed tracing homotopy (tabular/tracing.py, issue 18).

Every claim is checked by the certificate (robust_exploitability, computed from scratch) and, for nature's
smoothed answer, against worst_case itself. The full seeded benchmark is benchmarks/bench_are.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from are_ref import games
from are_ref.spec import UncertaintySpec
from are_ref.worst_case import in_set, worst_case
from tabular.are import solve_are
from tabular.exploitability import robust_exploitability
from tabular.tracing import solve_tracing, tracing_applies
from tabular.tracing_model import TracingModel


def _tol(game: games.Game) -> float:
    return 1e-6 * float(np.ptp(game.rewards)) / (1.0 - game.gamma)


# one seeded game per family and exact structure, both sources on, the radii (low / mid / high)
CASES = [
    ("kl", "rectangular", 0.5, 0.5, dict(n_agents=2, n_states=3, n_actions=2, seed=100)),
    ("kl", "pooled", 0.1, 1.5, dict(n_agents=2, n_states=2, n_actions=3, seed=101)),
    ("entropy", "rectangular", 1.5, 0.1, dict(n_agents=2, n_states=2, n_actions=3, seed=102)),
    ("entropy", "pooled", 0.1, 1.5, dict(n_agents=2, n_states=2, n_actions=2, seed=100)),
    ("kl", "rectangular", 1.5, 0.5, dict(n_agents=3, n_states=1, n_actions=2, seed=104)),
]


@pytest.mark.parametrize(("family", "structure", "rho_int", "rho_env", "params"), CASES,
                         ids=[f"{c[0]}-{c[1]}-{c[2]}-{c[3]}" for c in CASES])
def test_auto_certifies_general_sum_robust_games(family: str, structure: str, rho_int: float, rho_env: float,
                                                 params: dict[str, int]) -> None:
    g = games.make("random", gamma=0.9, **params)
    spec = UncertaintySpec(family, rho_int=rho_int, rho_env=rho_env, structure=structure)  # type: ignore[arg-type]
    tol = _tol(g)
    res = solve_are(g, spec, tol=tol)
    assert res.method == "tracing"
    assert res.converged, res.message
    assert res.exploitability.certified and res.exploitability.total <= tol
    again = robust_exploitability(g, res.policy, spec)  # the certificate, recomputed from scratch
    assert again.certified and again.total <= tol


def test_zero_sum_with_the_environment_on_is_certified_where_minimax_is_not() -> None:
    g = games.make("random", n_agents=2, n_states=2, n_actions=2, seed=11, gamma=0.9, zero_sum=True)
    spec = UncertaintySpec("kl", rho_int=0.5, rho_env=0.5)
    tol = _tol(g)
    mm = solve_are(g, spec, method="minimax", tol=tol)
    assert mm.exploitability.certified and not mm.converged  # the robust game is not zero-sum
    res = solve_are(g, spec, tol=tol)
    assert res.converged and res.method == "tracing" and "minimax was not an ARE" in res.message


def test_perturb_own_keeps_its_exact_methods() -> None:
    g = games.make("random", n_agents=2, n_states=2, n_actions=2, seed=5, gamma=0.9)
    spec = UncertaintySpec("entropy", rho_int=0.5, rho_env=0.5, perturb_own=True)
    assert not tracing_applies(g, spec)
    res = solve_are(g, spec, tol=_tol(g))
    assert res.method == "uniform" and res.converged


def test_perturb_own_kl_restarts_find_a_pure_are_the_uniform_start_misses() -> None:
    g = games.make("random", n_agents=2, n_states=4, n_actions=3, seed=149522, gamma=0.9)
    spec = UncertaintySpec("kl", rho_int=1.5, rho_env=1.5, perturb_own=True)
    tol = _tol(g)
    brd = solve_are(g, spec, method="best_response_dynamics", tol=tol)
    assert not brd.converged  # the round-robin dynamics from the uniform profile cycles
    res = solve_are(g, spec, tol=tol)
    assert res.method == "pure_search" and res.converged, res.message
    assert all(np.all(np.isin(p, [0.0, 1.0])) for p in res.policy)


def test_tracing_refuses_what_it_does_not_solve() -> None:
    g = games.make("random", n_agents=2, n_states=2, n_actions=2, seed=5)
    one = games.make("random", n_agents=1, n_states=2, n_actions=2, seed=5)
    for game, spec in [(g, UncertaintySpec("kl", 0.5, 0.5, perturb_own=True)),
                       (g, UncertaintySpec("kl", 0.5, 0.5, structure="sequential")),
                       (one, UncertaintySpec("kl", 0.5, 0.5))]:
        with pytest.raises(ValueError, match="tracing"):
            solve_tracing(game, spec)
        with pytest.raises(ValueError, match="tracing"):
            solve_are(game, spec, method="tracing")
    # sequential with one source off is rectangular: tracing applies
    assert tracing_applies(g, UncertaintySpec("kl", 0.5, None, structure="sequential"))
    with pytest.raises(ValueError, match="time_limit"):
        solve_tracing(g, UncertaintySpec("kl", 0.5, 0.5), time_limit=0.0)


def test_an_exhausted_budget_says_so_and_returns_a_certified_candidate() -> None:
    g = games.make("random", n_agents=2, n_states=3, n_actions=3, seed=100, gamma=0.9)
    spec = UncertaintySpec("entropy", rho_int=0.3, rho_env=0.2)  # kl: the pure enumeration certifies one
    tr = solve_tracing(g, spec, tol=_tol(g), max_iter=2, max_paths=1)
    assert not tr.converged and "no path certified" in tr.message and "step budget" in tr.message
    res = solve_are(g, spec, method="tracing", tol=_tol(g), max_iter=2)
    assert not res.converged and "Not converged" in res.message
    assert res.exploitability.certified and res.exploitability.total > _tol(g)


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_smoothed_nature_is_a_gibbs_tilt_in_the_set_and_exact_where_the_constraint_binds(family: str) -> None:
    """q_τ = the tilt of m at t ≥ max(τ, λ(c)) (a C¹ blend of the max): in the set always; worst_case's answer
    where its multiplier λ ≥ 3τ/2; within 1.5 τ r of its value; and worst_case's answer itself at τ = 0 (the
    warm-started exact path, also after a warm start from other rows)."""
    g = games.make("random", n_agents=2, n_states=1, n_actions=3, seed=1)
    model = TracingModel(g, UncertaintySpec(family, rho_int=0.7, rho_env=None))  # type: ignore[arg-type]
    rng = np.random.default_rng(0)
    c = rng.normal(size=(200, 3)) * rng.uniform(0.01, 3.0, size=(200, 1))
    nu = rng.dirichlet(np.ones(3), size=200)
    wc = worst_case(c, nu, 0.7, family)
    _, r = model.radius(nu)
    for tau in (1.0, 0.1, 1e-3):
        q, d, excess = model.nature(c, nu, tau)
        assert np.all(in_set(q, nu, 0.7, family, atol=1e-9))
        bind = wc.multiplier >= 1.5 * tau
        np.testing.assert_allclose(q[bind], wc.p[bind], atol=1e-10)
        assert np.all(excess[wc.multiplier <= tau] == 0.0)
        value = np.sum(c * q, axis=1)
        assert np.all(value >= wc.value - 1e-9)
        assert np.all(value <= wc.value + 1.5 * tau * r + 1e-9)
        assert np.all(d <= r + 1e-9)
    for rows in (slice(0, 200), slice(100, 200), slice(0, 100)):  # cold, then warm from other rows
        q0, _, lam0 = model.nature(c[rows], nu[rows], 0.0, slot="exact-test")
        np.testing.assert_allclose(q0, wc.p[rows], atol=1e-11)
        np.testing.assert_allclose(lam0, wc.multiplier[rows], rtol=1e-9, atol=1e-12)
