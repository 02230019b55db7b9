"""Tests of the audit's operators and of the checks that use them: Theorem 3.2 (contraction), Lemma 3.3 (set
inclusion), Theorem 3.4 (the value inequality), Theorem 3.6 (certified equilibria).

Each checker is driven on a case where its claim is known to hold and on one where it is known to fail: the
contraction checker on the rectangular operator and on a deliberately expansive one; the inclusion checker on
nested and on non-nested sets; the inequality checker on brackets of both signs; the equilibrium certificate
on an equilibrium and on a profile that is not one.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from are_ref import games
from are_ref.game import load_game
from are_ref.spec import UncertaintySpec
from proofs_check.common import RandomCase, random_case, save_counterexample
from proofs_check.contraction import (
    contraction_verdict,
    measure_contraction,
    tie_pairs,
    value_iteration,
)
from proofs_check.equilibrium import certify, exploitability_local, search_one_state
from proofs_check.operators import (
    AgentProblem,
    apply_operator,
    pooled_eval,
    rect_eval,
    robust_evaluation,
    simplex_grid,
)
from proofs_check.sets import (
    _pooled_points,
    hierarchy_values,
    in_pooled,
    in_rectangular,
    in_union,
    inclusion_verdict,
    inequality_verdict,
)

PROPERTY = settings(derandomize=True, deadline=None, max_examples=12)


@st.composite
def cases(draw: st.DrawFn) -> RandomCase:
    """A valid random case: a two-agent game (S ≤ 3, own actions ≤ 2, other's ≤ 3), policies, radii."""
    seed = draw(st.integers(0, 2**31 - 1))
    size = (draw(st.integers(1, 3)), draw(st.integers(1, 2)), draw(st.integers(2, 3)))
    family = draw(st.sampled_from(["kl", "entropy"]))
    return random_case(np.random.default_rng(seed), size, family)


def _op(case: RandomCase, structure: str, mode: str = "eval"):  # type: ignore[no-untyped-def]
    x = case.x if mode == "eval" else None

    def op(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = apply_operator(case.problem, structure, V, x, resolution=10)
        return r.value, r.error

    return op


# ------------------------------------------------------------------------------------------------------------
# operators against independent references


def test_simplex_grid() -> None:
    g = simplex_grid(3, 4)
    assert g.shape == (15, 3)
    assert np.allclose(g.sum(axis=1), 1.0) and np.all(g >= 0)
    assert simplex_grid(1, 7).shape == (1, 1)


def _pooled_cvxpy(prob: AgentProblem, x: np.ndarray, V: np.ndarray) -> np.ndarray:
    """The pooled nature problem as a convex program in (q, y = w ⊗ P̄) (perspective of the divergence)."""
    import cvxpy as cp

    from are_ref.entropy import shannon_entropy

    S, k, n = prob.rewards.shape
    vals = []
    for s in range(S):
        q = cp.Variable(n, nonneg=True)
        y = cp.Variable((k * n, S), nonneg=True)
        cons = [cp.sum(q) == 1]
        if prob.spec.family == "kl":
            cons.append(cp.sum(cp.rel_entr(q, prob.nu[s])) <= prob.spec.rho_int)
        else:
            cons.append(cp.sum(cp.entr(q)) >= float(shannon_entropy(prob.nu[s])) - prob.spec.rho_int)
        obj, budget = 0, 0
        for a in range(k):
            for b in range(n):
                i = a * n + b
                w = x[s, a] * q[b]
                P = prob.transitions[s, a, b]
                cons.append(cp.sum(y[i]) == w)
                obj = obj + w * prob.rewards[s, a, b] + prob.gamma * (y[i] @ V)
                if prob.spec.family == "kl":
                    budget = budget + cp.sum(cp.rel_entr(y[i], w * P))
                else:  # w [H(P) − H(y/w)]₊ = [w H(P) + Σ_s' y log(y/w)]₊
                    t = cp.Variable(nonneg=True)
                    terms = cp.hstack([cp.rel_entr(y[i][j], w) for j in range(S)])
                    cons.append(t >= w * float(shannon_entropy(P)) + cp.sum(terms))
                    budget = budget + t
        cons.append(budget <= prob.spec.rho_env)
        prob_cp = cp.Problem(cp.Minimize(obj), cons)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prob_cp.solve(solver=cp.CLARABEL)
        vals.append(prob_cp.value)
    return np.asarray(vals)


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_pooled_evaluation_matches_its_convex_program(family: str) -> None:
    rng = np.random.default_rng(11)
    for size in [(2, 2, 2), (3, 1, 3)]:
        case = random_case(rng, size, family)
        V = rng.normal(size=(1, size[0])) * 2
        got = pooled_eval(case.problem, case.x, V)
        ref = _pooled_cvxpy(case.problem, case.x, V[0])
        assert np.allclose(got.value[0], ref, atol=1e-6)
        # the primal point is feasible for the pooled budget, and its value brackets the dual
        assert got.choice is not None
        ok, _ = in_pooled(case.problem, case.x, got.choice.q, got.choice.pbar, tol=1e-9)
        assert ok.all()


def test_operators_agree_with_are_ref_bellman_where_available() -> None:
    bellman = pytest.importorskip("are_ref.bellman")
    rng = np.random.default_rng(2)
    for family in ("kl", "entropy"):
        for structure in ("rectangular", "sequential", "pooled"):
            case = random_case(rng, (3, 2, 2), family)
            p = case.problem
            spec = dataclasses.replace(case.spec, structure=structure)
            V = rng.normal(size=3)
            theirs = bellman.evaluation_operator(p.rewards, p.transitions, p.gamma, p.nu, V, case.x, spec)
            mine = apply_operator(p, structure, V[None], case.x).value[0]
            assert np.allclose(theirs.values, mine, atol=1e-9), (family, structure)


@given(cases())
@PROPERTY
def test_rectangular_and_pooled_evaluation_are_gamma_lipschitz(case: RandomCase) -> None:
    """Property: ‖T_x V₁ − T_x V₂‖∞ ≤ γ‖V₁ − V₂‖∞ + solver error, rectangular and pooled (Thm 3.2)."""
    rng = np.random.default_rng(0)
    S = case.game.n_states
    V1 = rng.uniform(-3, 3, size=(4, S))
    V2 = V1 + rng.uniform(-1, 1, size=(4, S)) * np.array([[1.0], [1e-2], [1e-4], [1.0]])
    for structure in ("rectangular", "pooled"):
        op = _op(case, structure)
        a, ea = op(V1)
        b, eb = op(V2)
        lhs = np.max(np.abs(a - b), axis=1)
        rhs = case.game.gamma * np.max(np.abs(V1 - V2), axis=1) + ea + eb + 1e-12
        assert np.all(lhs <= rhs), structure


# ------------------------------------------------------------------------------------------------------------
# Theorem 3.2: the checker detects both outcomes


def test_contraction_checker_holds_on_the_rectangular_operator() -> None:
    rng = np.random.default_rng(5)
    case = random_case(rng, (3, 2, 2), "kl")
    res = measure_contraction(
        _op(case, "rectangular", "opt"), 3, case.game.gamma, rng, n_pairs=3, zoom_steps=6
    )
    assert contraction_verdict(res) == "holds"
    assert res.max_ratio <= case.game.gamma * (1 + 1e-6)
    assert res.max_ratio >= case.game.gamma * (1 - 1e-9)  # constant shifts attain γ exactly


def test_contraction_checker_fails_on_an_expansive_operator() -> None:
    rng = np.random.default_rng(5)

    def expansive(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return 1.5 * V + 1.0, np.zeros(len(V))

    res = measure_contraction(expansive, 3, 0.9, rng, n_pairs=2, zoom_steps=3)
    assert res.violated and contraction_verdict(res) == "fails"
    assert res.max_lower == pytest.approx(1.5)
    assert not value_iteration(expansive, 3, tol=1e-8, max_iter=50).settled


def test_value_iteration_settles_for_a_contraction() -> None:
    case = random_case(np.random.default_rng(1), (2, 2, 2), "entropy")
    vi = value_iteration(_op(case, "rectangular"), 2, tol=1e-9, max_iter=300)
    assert vi.settled and vi.residuals[-1] <= 1e-9


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_sequential_operator_jumps_across_a_tie(family: str, tmp_path) -> None:
    """The sequential q* flips where two columns of xᵀQ_nom tie: the ratio grows like 1/‖V₁ − V₂‖."""
    rng = np.random.default_rng(3)
    case = random_case(rng, (2, 1, 2), family)
    V1, V2 = tie_pairs(case, rng, count=1, scale=3.0, distances=(1e-2, 1e-6))
    op = _op(case, "sequential")
    a, ea = op(V1)
    b, eb = op(V2)
    dist = np.max(np.abs(V1 - V2), axis=1)
    lower = (np.max(np.abs(a - b), axis=1) - ea - eb) / dist
    assert lower[1] > 100 * case.game.gamma
    assert lower[1] > 10 * lower[0]
    # the same pair through the rectangular operator is a contraction
    r_a, _ = _op(case, "rectangular")(V1)
    r_b, _ = _op(case, "rectangular")(V2)
    assert np.all(np.max(np.abs(r_a - r_b), axis=1) <= case.game.gamma * dist * (1 + 1e-9))
    # saved and reloaded, the counterexample re-checks
    path = save_counterexample(tmp_path, "seq", case.game, {"V1": V1[1], "V2": V2[1]}, case.policy, case.spec)
    g2 = load_game(path)
    p2 = AgentProblem.from_game(g2, list(case.policy), 0, case.spec)
    again = apply_operator(p2, "sequential", np.stack([V1[1], V2[1]]), case.x).value
    assert np.max(np.abs(again[0] - again[1])) / dist[1] > 100 * case.game.gamma


# ------------------------------------------------------------------------------------------------------------
# Lemma 3.3 and Theorem 3.4


def test_inclusion_verdict_rules() -> None:
    assert inclusion_verdict(10, 0, 10, 3) == "holds"
    assert inclusion_verdict(10, 0, 10, 0) == "equality"
    assert inclusion_verdict(10, 2, 10, 3) == "fails"
    assert inclusion_verdict(0, 0, 0, 0) == "inconclusive"


def test_inclusion_checker_on_nested_and_non_nested_sets() -> None:
    rng = np.random.default_rng(7)
    case = random_case(rng, (2, 2, 2), "kl", rho_int=0.2, rho_env=0.2)
    prob, x = case.problem, case.x
    # nested: product points are in the pooled set (Σ w d ≤ max d ≤ ρ) — the rectangular set ⊆ pooled set
    V = rng.normal(size=(5, 2))
    ch = rect_eval(prob, x, V).choice
    assert ch is not None
    assert in_rectangular(prob, ch.q, ch.pbar)[0].all()
    assert in_pooled(prob, x, ch.q, ch.pbar)[0].all()
    # not nested: a pooled point that spends the whole budget on one joint action leaves the product set
    q = np.broadcast_to(prob.nu[None], (1, 2, 2)).copy()
    pts = _pooled_points(prob, x, q, rng)
    inside_pooled, _ = in_pooled(prob, x, q, pts)
    inside_rect, excess = in_rectangular(prob, q, pts)
    assert inside_pooled.all()
    assert not inside_rect.all() and excess.max() > 0
    # ... but it lies in the union set of the proof (take q' = q)
    assert in_union(prob, x, q, pts, "pooled")[0].all()
    assert inclusion_verdict(int(inside_pooled.size), int(np.sum(~inside_rect)), 5, 0) == "fails"


def test_inequality_verdict_rules() -> None:
    z = np.zeros(4)
    assert inequality_verdict(np.array([0.0, 0.1, 0.2, 0.0]), np.array([0.0, 0.1, 0.2, 0.0]), 1e-9) == "holds"
    assert inequality_verdict(z, z, 1e-9) == "equality"
    assert inequality_verdict(np.array([-0.1, 0.1]), np.array([-0.05, 0.2]), 1e-9) == "fails"
    assert inequality_verdict(np.array([-0.1, 0.0]), np.array([0.1, 0.0]), 1e-9) == "inconclusive"


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_hierarchy_values_order(family: str) -> None:
    """V_seq ≥ V_rect (q* is one point of U_int) and V_union ≤ V_pooled ≤ V_rect (the sets grow)."""
    case = random_case(np.random.default_rng(9), (2, 2, 3), family)
    hv = hierarchy_values(case)
    tol = 1e-7
    assert np.all(hv.sequential >= hv.rectangular - tol)
    assert np.all(hv.pooled <= hv.rectangular + tol)
    assert np.all(hv.union_lower <= hv.union_upper + tol)
    assert np.all(hv.union_upper <= hv.pooled + tol)
    # the strategy behind the upper bound is feasible in the union set
    ok, _ = in_union(case.problem, case.x, hv.union_choice.q, hv.union_choice.pbar, "pooled", tol=1e-8)
    assert ok.all()
    # the pooled worst case is strictly below the product set's on this game
    assert np.any(hv.pooled < hv.rectangular - 1e-6)


def test_robust_evaluation_reduces_to_nominal_with_sources_off() -> None:
    g = games.make("two_state")
    pol = [np.full((2, 2), 0.5), np.array([[0.3, 0.7], [0.9, 0.1]])]
    prob = AgentProblem.from_game(g, pol, 0, UncertaintySpec.nominal())
    fp = robust_evaluation(prob, pol[0], "rectangular")
    # the nominal value by a linear solve
    from are_ref.game import Game

    assert isinstance(g, Game)
    view = g.agent_view(0)
    nu = view.joint_other(pol)
    r = np.einsum("sk,sb,skb->s", pol[0], nu, view.rewards)
    P = np.einsum("sk,sb,skbt->st", pol[0], nu, view.transitions)
    V = np.linalg.solve(np.eye(2) - g.gamma * P, r)
    assert np.allclose(fp.value, V, atol=1e-9)


# ------------------------------------------------------------------------------------------------------------
# Theorem 3.6


def test_equilibrium_certificate_on_matching_pennies() -> None:
    g = games.make("matching_pennies")
    spec = UncertaintySpec(family="kl", rho_int=0.3, rho_env=None)
    half = np.array([[0.5, 0.5]])
    # at the uniform profile each robust best response is the uniform play (by symmetry): exploitability 0
    assert exploitability_local(g, half, half, spec)[0] == pytest.approx(0.0, abs=1e-9)
    assert certify(g, [half, half], spec) == pytest.approx(0.0, abs=1e-7)
    # a pure profile is exploitable
    pure = np.array([[1.0, 0.0]])
    assert exploitability_local(g, pure, pure, spec)[0] > 0.1
    assert certify(g, [pure, pure], spec) > 0.1
    e, (x, y) = search_one_state(g, spec)
    assert e <= 1e-6 * 10


def test_search_certifies_a_random_one_state_game() -> None:
    g = games.make("random", n_states=1, n_actions=2, seed=5)
    spec = UncertaintySpec(family="entropy", rho_int=0.3, rho_env=None)
    e, (x, y) = search_one_state(g, spec)
    assert e <= 1e-6 * max(1.0, float(np.abs(g.rewards).max()) / (1 - g.gamma))
    assert certify(g, [x, y], spec) <= 1e-5


def test_safe_worst_case_repairs_an_infeasible_fast_solve() -> None:
    """A row on which are_ref.worst_case returned KL(p ‖ ν) = 5.07 > ρ = 0.181 (found by the audit)."""
    from are_ref.entropy import kl_divergence
    from are_ref.worst_case import worst_case_cvxpy
    from proofs_check.operators import safe_worst_case

    c = np.array([[1.15528909, 0.61704371]])
    nu = np.array([[0.99548369, 0.00451631]])
    rho = 0.18125292231352272
    res = safe_worst_case(c, nu, rho, "kl")
    assert kl_divergence(res.p, nu)[0] <= rho + 1e-9
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = worst_case_cvxpy(c, nu, rho, "kl")
    assert res.value[0] == pytest.approx(ref.value[0], abs=1e-7)


def test_candidate_profiles_enumerate_pure_policies() -> None:
    from proofs_check.equilibrium import _candidates

    g = games.make("two_state")  # S = 2, 2×2 actions: 4 pure policies per agent
    cands = _candidates(g, limit=16)
    assert cands[0][0] == "uniform" and len(cands) == 1 + 16
    pures = {tuple(tuple(np.argmax(p, axis=1)) for p in pol) for _, pol in cands[1:]}
    assert len(pures) == 16
    assert len(_candidates(g, limit=4)) == 1


def test_tabular_certificate_path_when_available() -> None:
    """With the project's solver present: matching pennies is certified, a pure profile is not."""
    from proofs_check.equilibrium import _best_certified, _certified_total, _tabular

    api = _tabular()
    assert api is not None, "tabular.solve_are / robust_exploitability must be importable"
    solve_are, robust_exploitability = api
    g = games.make("matching_pennies")
    spec = UncertaintySpec(family="kl", rho_int=0.3, rho_env=0.3, structure="rectangular")
    best = _best_certified(g, "mp", spec, solve_are, robust_exploitability)
    assert best.exploitability <= 1e-6 * 10
    pure = [np.array([[1.0, 0.0]]), np.array([[1.0, 0.0]])]
    assert _certified_total(robust_exploitability(g, pure, spec)) > 1.0
