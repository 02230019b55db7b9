"""entropy/pooled 871712 (issue 18; ``docs/tabular.md``, "What still fails: entropy/pooled 871712"): the pooled
stage payoff is neither concave nor convex in the agent's own mix, and the game has a certified (mixed) ARE, found
by fictitious play of exact robust best responses and the exact tightening (:mod:`tabular.fictitious_play`)."""

from __future__ import annotations

import numpy as np
import pytest

from are_ref.operators import evaluation_operator
from are_ref.spec import UncertaintySpec
from benchmarks.bench_are import Case, tolerance
from tabular.evaluate import robust_evaluate
from tabular.exploitability import robust_exploitability
from tabular.fictitious_play import fictitious_play, tighten_profile

CASE = Case("entropy", "pooled", False, 3, 2, 3, 0.1, 0.5, 0.95, 871712)


def _edge_second_differences(spec: UncertaintySpec, agent: int, state: int, a: int, b: int) -> np.ndarray:
    """Second differences (per unit t²) of x ↦ (T_x V)(s) along the edge e_a → e_b (41 points), at V = V_i^π of
    the pure profile ((2, 0), (1, 0), (2, 1)) (the least exploitable pure profile)."""
    g = CASE.game()
    pol = [np.eye(3)[list(acts)] for acts in ((2, 0), (1, 0), (2, 1))]
    V = robust_evaluate(g, pol, agent, spec).values
    view = g.agent_view(agent)
    nu = view.joint_other(pol)
    ts = np.linspace(0.0, 1.0, 41)
    f = []
    for t in ts:
        X = pol[agent].copy()
        X[state] = (1.0 - t) * np.eye(3)[a] + t * np.eye(3)[b]
        f.append(evaluation_operator(view.rewards, view.transitions, g.gamma, nu, V, X, spec).values[state])
    fa = np.array(f)
    return (fa[:-2] - 2.0 * fa[1:-1] + fa[2:]) / ts[1] ** 2


def test_the_pooled_stage_payoff_is_neither_concave_nor_convex_in_the_own_mix() -> None:
    """f(x) = max_λ min_q xᵀΦ(λ)q − λρ_env is a max of concave functions (and, at fixed q, a convex function):
    along one edge it curves up, along another down; the rectangular stage (a min of linear functions) is concave
    on the same edges, up to the evaluation's noise."""
    pooled = CASE.spec()
    up = _edge_second_differences(pooled, agent=1, state=1, a=0, b=2)
    down = _edge_second_differences(pooled, agent=0, state=0, a=0, b=1)
    assert up.max() > 0.5 and down.min() < -10.0
    rect = UncertaintySpec("entropy", rho_int=0.1, rho_env=0.5, structure="rectangular")
    for agent, state, a, b in ((1, 1, 0, 2), (0, 0, 0, 1)):
        assert _edge_second_differences(rect, agent, state, a, b).max() < 1e-6


def test_fictitious_play_and_the_tightening_certify_a_mixed_are_of_871712() -> None:
    """Every tracing path of ``solve_are`` is lost on this game and no pure profile is an ARE (the smallest pure
    exploitability is 16.2); ten rounds of fictitious play and the tightening certify one in which every agent
    mixes."""
    g, spec = CASE.game(), CASE.spec()
    tol = tolerance(g)
    fp = fictitious_play(g, spec, 10)
    assert fp.gaps.shape == (10, 3)
    assert fp.gaps[-1].sum() < 0.2 * fp.gaps[0].sum()  # the average's exploitability falls (3.6 → 0.27 here)
    res = tighten_profile(g, spec, fp.policy, fp.responses, tol)
    assert res.converged and res.certificate.certified and res.certificate.total <= tol
    again = robust_exploitability(g, res.policy, spec)  # from scratch, at the default accuracy
    assert again.certified and again.total <= tol
    for p in res.policy:
        assert np.all(p >= 0.0) and np.allclose(p.sum(axis=1), 1.0)
        assert np.any(np.sum(p > 1e-3, axis=1) >= 2)


def test_the_inputs_are_checked() -> None:
    g, spec = CASE.game(), CASE.spec()
    with pytest.raises(ValueError, match="rounds"):
        fictitious_play(g, spec, 0)
    with pytest.raises(ValueError, match="sequential"):
        fictitious_play(g, UncertaintySpec("entropy", rho_int=0.1, rho_env=0.5, structure="sequential"), 1)
    pol = [np.full((2, 3), 1.0 / 3.0) for _ in range(3)]
    with pytest.raises(ValueError, match="threshold"):
        tighten_profile(g, spec, pol, pol, 1e-5, threshold=0.0)
    with pytest.raises(ValueError, match="perturb_own"):
        tighten_profile(g, UncertaintySpec("entropy", rho_int=0.1, rho_env=0.5, structure="pooled",
                                           perturb_own=True), pol, pol, 1e-5)


def test_solve_are_certifies_871712_through_the_pooled_fallback() -> None:
    """``solve_are`` (``auto`` → tracing): every tracing path of 871712 is lost, and the pooled fallback
    (fictitious play, then the tightening) returns a certified ARE, said in the message; the certificate is
    recomputed independently at the default ε."""
    from tabular import solve_are

    g, spec = CASE.game(), CASE.spec()
    tol = tolerance(g)
    res = solve_are(g, spec, tol=tol)
    assert res.converged and res.exploitability.total <= tol, res.message
    assert "fictitious play" in res.message
    again = robust_exploitability(g, res.policy, spec)
    assert again.certified and again.total <= tol
    assert min(float(np.max(p, axis=1).min()) for p in res.policy) < 0.99  # a mixed ARE


def test_fictitious_play_time_limit() -> None:
    """Fictitious play stops starting rounds once its CPU time is spent (at least one round runs)."""
    g, spec = CASE.game(), CASE.spec()
    fp = fictitious_play(g, spec, 50, time_limit=1e-6)
    assert fp.gaps.shape == (1, g.n_agents)
    with pytest.raises(ValueError, match="time_limit"):
        fictitious_play(g, spec, 2, time_limit=0.0)
