"""The kl endgame of the tracing solver (tabular/tracing.py; issue 18): the pure AREs of a perturb_own-off kl game
are decided by the perturb_own reduction (:func:`tabular.tracing.pure_reduction_spec`), which certifies pooled games
whose tracing paths fail."""

from __future__ import annotations

import numpy as np
import pytest

import tabular.tracing as tracing
from are_ref import games
from are_ref.spec import UncertaintySpec
from tabular.are import solve_are
from tabular.exploitability import robust_exploitability
from tabular.pure_enumeration import one_hot
from tabular.tracing import pure_reduction_spec, solve_tracing


def _tol(g: games.Game) -> float:
    return 1e-6 * float(np.ptp(g.rewards)) / (1.0 - g.gamma)


@pytest.mark.parametrize("structure", ["rectangular", "pooled"])
def test_a_pure_profiles_exploitability_is_the_same_with_perturb_own_off_and_on(structure: str) -> None:
    """The reduction's premise: at a pure profile kl nature has no interaction room either way, and a mixed
    deviation is no better than a pure one (linear in x, or convex under pooled), so the exact certificates agree
    (the best responses are computed over mixed policies, the pooled one by branch and bound)."""
    g = games.make("random", n_agents=2, n_states=2, n_actions=3, seed=7, gamma=0.9)
    off = UncertaintySpec("kl", rho_int=1.5, rho_env=0.5, structure=structure)  # type: ignore[arg-type]
    on = pure_reduction_spec(off)
    assert on is not None and on.perturb_own and on.structure == structure
    rng = np.random.default_rng(3)
    totals = []
    for _ in range(3):
        pol = one_hot(g, rng.integers(0, 3, size=(2, 2)))
        e_off = robust_exploitability(g, pol, off, eps=1e-9, tol=1e-11)
        e_on = robust_exploitability(g, pol, on, eps=1e-9, tol=1e-11)
        assert e_off.certified and e_on.certified
        np.testing.assert_allclose(e_off.per_agent, e_on.per_agent, atol=1e-7)
        totals.append(e_off.total)
    assert max(totals) > 0.1  # not all equilibria: the comparison sees real deviations


def test_pure_reduction_applies_to_kl_with_perturb_own_off_only() -> None:
    assert pure_reduction_spec(UncertaintySpec("kl", rho_int=0.5, rho_env=0.5, structure="pooled")) is not None
    assert pure_reduction_spec(UncertaintySpec("entropy", rho_int=0.5, rho_env=0.5)) is None  # ball ∋ every q
    assert pure_reduction_spec(UncertaintySpec("kl", rho_int=0.5, rho_env=0.5, perturb_own=True)) is None
    assert pure_reduction_spec(UncertaintySpec("kl", rho_int=None, rho_env=0.5)) is None


def test_a_pooled_game_whose_paths_fail_is_certified_by_the_pure_enumeration(monkeypatch: pytest.MonkeyPatch) -> None:
    """kl/pooled seed 240648 of the benchmark (N = 2, S = 3, A = 2): the path tends to a near-pure profile and is
    lost at tau ~ 7e-4; without the enumeration nothing certifies, with it a pure ARE is certified."""
    g = games.make("random", n_agents=2, n_states=3, n_actions=2, seed=240648, gamma=0.9)
    spec = UncertaintySpec("kl", rho_int=1.5, rho_env=0.5, structure="pooled")
    tol = _tol(g)
    with monkeypatch.context() as mp:
        mp.setattr(tracing, "pure_reduction_spec", lambda _spec: None)  # the earlier solver: paths only
        old = solve_tracing(g, spec, tol=tol, max_paths=1)
    assert not old.converged and old.pure_status == ""
    res = solve_are(g, spec, tol=tol)
    assert res.converged, res.message
    assert res.method == "pure_search" and res.existence == "pure_equilibrium"
    assert all(np.all((p == 0.0) | (p == 1.0)) for p in res.policy)
    again = robust_exploitability(g, res.policy, spec)  # from scratch, under the perturb_own-off spec itself
    assert again.certified and again.total <= tol


def test_exact_budget_rows_are_solved_by_their_own_bisection() -> None:
    """_Exact.solve_lambda: every pooled budget row b(λ(θ)) + min(θ, 0) is zero after it, or at a jump of the row
    (each row depends on its own θ_i(s) alone and is nondecreasing in it), whatever θ the start carried; the other
    unknowns are untouched."""
    g = games.make("random", n_agents=2, n_states=2, n_actions=2, seed=3, gamma=0.9)
    spec = UncertaintySpec("kl", rho_int=0.5, rho_env=0.5, structure="pooled")
    model = tracing.TracingModel(g, spec)
    rng = np.random.default_rng(0)
    pol = [rng.dirichlet(np.ones(2), size=2) for _ in range(2)]
    supports = [np.ones((2, 2), dtype=bool) for _ in range(2)]
    ex = tracing._Exact(model, supports, [None, None])
    z0 = ex.pack(pol, [np.zeros((2, 2))] * 2, rng.normal(size=(2, 2)), np.array([[-2.0, 0.5], [3.0, 0.0]]))
    rows = ex.lam_idx.ravel()
    assert np.max(np.abs(ex.F(z0)[rows])) > 0.1
    z = ex.solve_lambda(z0, iters=70)
    F0, F1 = ex.F(z0), ex.F(z)
    for k in rows:
        if abs(F1[k]) > 1e-9:
            # no root: the row jumps across the returned θ (nature's vertex answer switches columns there, a kink
            # of the concave dual in λ), and bisection returns the jump
            lo, hi = z.copy(), z.copy()
            lo[k] -= 1e-12
            hi[k] += 1e-12
            assert ex.F(lo)[k] < 0.0 < ex.F(hi)[k]
    assert np.sum(np.abs(F1[rows]) <= 1e-9) >= 2
    others = np.setdiff1d(np.arange(z.size), rows)
    np.testing.assert_array_equal(z[others], z0[others])
    assert not np.allclose(F0[others], F1[others])  # the values' rows see the new multipliers


def test_a_pooled_game_without_a_pure_are_is_certified_by_the_budget_rows_polish(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """kl/pooled seed 409380 of the benchmark (N = 3, S = A = 3, no pure ARE): the exact systems stall on the
    budget rows (started at the path's θ, or steep where the budget binds at a tiny λ); with them solved
    exactly the path's tightening certifies a mixed ARE."""
    g = games.make("random", n_agents=3, n_states=3, n_actions=3, seed=409380, gamma=0.9)
    spec = UncertaintySpec("kl", rho_int=0.1, rho_env=0.5, structure="pooled")
    tol = _tol(g)
    with monkeypatch.context() as mp:  # the earlier endgame: the path's θ, Newton's verdict, each system once
        mp.setattr(tracing._Exact, "solve_lambda", lambda self, z, iters=40: z)
        mp.setattr(tracing, "_stalled_on_budget", lambda ex, z: False)
        mp.setattr(tracing, "_small_residual", lambda ex, z: False)
        mp.setattr(tracing, "_RETRY", 0.0)
        mp.setattr(tracing, "pure_reduction_spec", lambda _spec: None)
        old = solve_tracing(g, spec, tol=tol, max_paths=1)
    assert not old.converged
    res = solve_are(g, spec, tol=tol)
    assert res.converged, res.message
    assert res.method == "tracing"  # the first path's tightening (the pure enumeration did not run)
    assert any(np.any((p > 1e-3) & (p < 1 - 1e-3)) for p in res.policy)
    again = robust_exploitability(g, res.policy, spec)
    assert again.certified and again.total <= tol


def test_a_path_ending_deep_has_its_last_point_certified_and_only_there() -> None:
    """_last_offer: a path that ends (lost, or out of budget) below τ = 1e-3 hands its last point to the
    certificate, which decides; above it nothing is certified (no certificate is spent)."""
    g = games.make("random", n_agents=2, n_states=1, n_actions=2, seed=152958, gamma=0.95)
    spec = UncertaintySpec("entropy", rho_int=0.1, rho_env=0.1, structure="pooled")
    tol = _tol(g)
    are = solve_are(g, spec, tol=tol)
    assert are.converged
    search = tracing._Search(g, spec, tol, float("inf"))
    ok, _, why = tracing._last_offer(search, are.policy, float(np.log(1e-2)), "the path was lost")
    assert not ok and search.certificates == 0 and "reached tau = 0.01" in why
    uniform = [np.full((1, 2), 0.5), np.full((1, 2), 0.5)]
    ok, _, _ = tracing._last_offer(search, uniform, float(np.log(1e-5)), "the path was lost")
    assert not ok and search.certificates == 1  # certified, and not an ARE
    ok, _, why = tracing._last_offer(search, are.policy, float(np.log(1e-5)), "the path was lost")
    assert ok and search.certificates == 2 and "certified as it is" in why
