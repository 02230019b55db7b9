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
