"""Tests of are_ref.bellman: the robust Bellman operators of every structure against independent references.

References used: the nominal formula written out with einsum; are_ref.worst_case (the core inner solver) and
cvxpy programs written from the definitions (formulation.md); brute-force grids over the agent's mixed action.
"""

from __future__ import annotations

import itertools

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import games, policies

from are_ref import UncertaintySpec, solve_stage_cvxpy, worst_case, worst_case_cvxpy
from are_ref import games as builtin
from are_ref.bellman import (
    action_values,
    environment_worst_case,
    evaluation_operator,
    is_contraction,
    nominal_operator,
    optimality_operator,
    pooled_phi,
    stage_max_min,
)
from are_ref.entropy import shannon_entropy
from are_ref.game import Game
from are_ref.operators.sequential import sequential_rows as _sequential_rows
from are_ref.operators.sequential import simplex_grid as _simplex_grid
from are_ref.spec import Family, Structure
from are_ref.worst_case import in_set

FAMILY_LIST: tuple[Family, ...] = ("kl", "entropy")
STRUCTURE_LIST: tuple[Structure, ...] = ("rectangular", "sequential", "pooled")
PROPS = settings(derandomize=True, deadline=None, max_examples=20)


def view_inputs(game: Game, policy: list[np.ndarray], agent: int = 0):
    view = game.agent_view(agent)
    return np.asarray(view.rewards), np.asarray(view.transitions), game.gamma, view.joint_other(policy)


def small_case(seed: int = 1, n_states: int = 3, n_actions: int = 3, gamma: float = 0.9):
    g = builtin.make("random", n_agents=2, n_states=n_states, n_actions=n_actions, seed=seed, gamma=gamma)
    rng = np.random.default_rng(seed + 100)
    pol = [rng.dirichlet(np.ones(n_actions), size=n_states) for _ in range(2)]
    V = rng.normal(size=n_states)
    return g, pol, V


# ------------------------------------------------------------------------------------------------------------
# Nominal operator and reduces-to


def test_nominal_operator_is_the_expected_payoff_formula() -> None:
    g, pol, V = small_case()
    R, P, gamma, nu = view_inputs(g, pol)
    ev = nominal_operator(R, P, gamma, nu, V, pol[0])
    expect = np.einsum("sa,sb,sab->s", pol[0], nu, R + gamma * np.einsum("sabt,t->sab", P, V))
    np.testing.assert_allclose(ev.values, expect, rtol=0, atol=1e-12)
    opt = nominal_operator(R, P, gamma, nu, V)
    pay = np.einsum("sb,sab->sa", nu, R + gamma * np.einsum("sabt,t->sab", P, V))
    np.testing.assert_allclose(opt.values, pay.max(axis=1), atol=1e-12)
    assert np.all(opt.x.max(axis=1) == 1.0)


@PROPS
@given(data=st.data())
def test_robust_operators_reduce_to_nominal(data: st.DataObject) -> None:
    """Property: with both sources off, and with the kl family at radius 0 for either or both sources, every
    structure's evaluation and optimality operators equal the nominal operator."""
    game = data.draw(games(max_agents=2, max_states=3, max_actions=3))
    pol = data.draw(policies(game))
    R, P, gamma, nu = view_inputs(game, pol)
    V = np.random.default_rng(data.draw(st.integers(0, 2**31))).normal(size=game.n_states)
    scale = 1.0 + float(np.abs(R).max()) + float(np.abs(V).max())
    nom_e = nominal_operator(R, P, gamma, nu, V, pol[0])
    nom_o = nominal_operator(R, P, gamma, nu, V)
    structure: Structure = data.draw(st.sampled_from(STRUCTURE_LIST))
    for rho_int, rho_env in [(None, None), (0.0, None), (None, 0.0), (0.0, 0.0)]:
        spec = UncertaintySpec("kl", rho_int, rho_env, structure)
        ev = evaluation_operator(R, P, gamma, nu, V, pol[0], spec)
        np.testing.assert_allclose(ev.values, nom_e.values, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(ev.q, nu, atol=1e-9)
        op = optimality_operator(R, P, gamma, nu, V, spec)
        np.testing.assert_allclose(op.values, nom_o.values, rtol=0, atol=1e-8 * scale)


def test_environment_off_keeps_the_kernel_and_interaction_off_keeps_nu() -> None:
    g, pol, V = small_case()
    R, P, gamma, nu = view_inputs(g, pol)
    for structure in STRUCTURE_LIST:
        env_off = evaluation_operator(R, P, gamma, nu, V, pol[0], UncertaintySpec("kl", 0.4, None, structure))
        np.testing.assert_array_equal(env_off.p_bar, P)
        spec = UncertaintySpec("entropy", None, 0.4, structure)
        int_off = evaluation_operator(R, P, gamma, nu, V, pol[0], spec)
        np.testing.assert_allclose(int_off.q, nu, atol=1e-12)


# ------------------------------------------------------------------------------------------------------------
# Environment worst case and the stage solver


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_shared_cost_solver_matches_the_core_worst_case(family: Family) -> None:
    rng = np.random.default_rng(7)
    n, B = 40, 300
    base = rng.dirichlet(np.full(n, 0.3), size=B)
    base[:20, :5] = 0.0  # rows with zeros
    base = base / base.sum(axis=1, keepdims=True)
    c = rng.normal(size=n)
    c[3] = c[4]  # a tie
    spec = UncertaintySpec(family, None, 0.3)
    fast = environment_worst_case(np.zeros((B, 1, 1)), _embed(base), 1.0, _pad(c, B, n), spec, fast=True)
    ref = environment_worst_case(np.zeros((B, 1, 1)), _embed(base), 1.0, _pad(c, B, n), spec, fast=False)
    np.testing.assert_allclose(fast.q_robust, ref.q_robust, rtol=0, atol=1e-10)
    assert np.all(fast.q_robust_lower <= fast.q_robust + 1e-15)
    assert fast.gap < 1e-9
    # warm start from the multipliers gives the same answer
    warm = environment_worst_case(np.zeros((B, 1, 1)), _embed(base), 1.0, _pad(c, B, n), spec, fast=True,
                                  warm_multiplier=fast.multiplier)
    np.testing.assert_allclose(warm.q_robust, ref.q_robust, rtol=0, atol=1e-10)


def _embed(base: np.ndarray) -> np.ndarray:
    """Rows (B, n) as a transition kernel of a game with S = B states and next-state axis n (padded)."""
    B, n = base.shape
    P = np.zeros((B, 1, 1, B))
    P[:, 0, 0, :n] = base
    return P


def _pad(c: np.ndarray, B: int, n: int) -> np.ndarray:
    V = np.zeros(B)
    V[:n] = c
    V[n:] = c.max() + 1.0  # never charged (zero probability)
    return V


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_environment_rows_are_formed_lazily_and_attain_q_robust(family: Family) -> None:
    """The fast path's p_bar (formed on access) is the exact tilt: in each row's set, attaining Q̲ to within the
    solver's error bound, and the Bellman record hands the same rows on without forming them in the sweep."""
    g, pol, V = small_case(seed=4, n_states=30, n_actions=3)
    R, P, gamma, nu = view_inputs(g, pol)
    spec = UncertaintySpec(family, 0.3, 0.4)
    env = environment_worst_case(R, P, gamma, V, spec, fast=True)
    assert "p_bar" not in env.__dict__  # not formed yet
    pb = env.p_bar
    assert pb.shape == P.shape
    np.testing.assert_allclose(R + gamma * (pb @ V), env.q_robust, rtol=0, atol=1e-11 * (1 + np.ptp(V)))
    rows = pb.reshape(-1, P.shape[-1])
    assert np.all(in_set(rows, P.reshape(-1, P.shape[-1]), 0.4, family, atol=1e-9))
    ref = environment_worst_case(R, P, gamma, V, spec, fast=False)
    np.testing.assert_allclose(pb, ref.p_bar, rtol=0, atol=1e-8)
    res = evaluation_operator(R, P, gamma, nu, V, pol[0], spec)
    assert "p_bar" not in res.__dict__
    np.testing.assert_allclose(res.q_values, R + gamma * (res.p_bar @ V), rtol=0, atol=1e-11 * (1 + np.ptp(V)))


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_stage_max_min_brackets_the_cvxpy_value(family: Family) -> None:
    rng = np.random.default_rng(11)
    M = rng.normal(size=(6, 3, 3)) * 3.0
    nu = rng.dirichlet(np.ones(3), size=6)
    sb = stage_max_min(M, nu, 0.4, family)
    ref = solve_stage_cvxpy(M, nu, 0.4, family)
    assert np.all(sb.upper - sb.value <= 1e-9 * (1 + np.ptp(M, axis=(1, 2))))
    assert np.all(sb.value <= ref.value + 1e-6) and np.all(ref.value <= sb.upper + 1e-6)
    # warm-started from a perturbed point: the same certified answer
    warm = stage_max_min(M, nu, 0.4, family, warm_x=0.9 * sb.x + 0.1 / 3)
    np.testing.assert_allclose(warm.value, sb.value, atol=1e-9)


# ------------------------------------------------------------------------------------------------------------
# Rectangular: contraction, brute force, action values


@PROPS
@given(data=st.data())
def test_rectangular_operator_is_a_gamma_contraction(data: st.DataObject) -> None:
    """Property: ‖TV₁ − TV₂‖∞ ≤ γ‖V₁ − V₂‖∞ for the rectangular optimality operator (both families), up to the
    operators' certified brackets."""
    game = data.draw(games(max_agents=2, max_states=3, max_actions=3))
    pol = data.draw(policies(game))
    R, P, gamma, nu = view_inputs(game, pol)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    scale = 1.0 + float(np.abs(R).max())
    V1 = rng.normal(size=game.n_states) * scale
    V2 = V1 + rng.normal(size=game.n_states) * scale * data.draw(st.sampled_from([1e-3, 1.0]))
    family: Family = data.draw(st.sampled_from(FAMILY_LIST))
    spec = UncertaintySpec(family, data.draw(st.floats(0.01, 2.0)), data.draw(st.floats(0.01, 2.0)))
    T1 = optimality_operator(R, P, gamma, nu, V1, spec)
    T2 = optimality_operator(R, P, gamma, nu, V2, spec)
    slack = float(T1.gap.max() + T2.gap.max()) + 1e-12 * scale
    assert np.max(np.abs(T1.values - T2.values)) <= gamma * np.max(np.abs(V1 - V2)) + slack


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_rectangular_optimality_beats_every_grid_point_and_certifies(family: Family) -> None:
    g, pol, V = small_case()
    R, P, gamma, nu = view_inputs(g, pol)
    spec = UncertaintySpec(family, 0.3, 0.2)
    op = optimality_operator(R, P, gamma, nu, V, spec)
    grid, _ = _simplex_grid(3, 60)
    best = np.max([evaluation_operator(R, P, gamma, nu, V, np.tile(x, (3, 1)), spec).values for x in grid],
                  axis=0)
    assert np.all(op.values >= best - 1e-10)
    assert np.all(op.gap <= 1e-9)
    at_x = evaluation_operator(R, P, gamma, nu, V, op.x, spec)
    np.testing.assert_allclose(at_x.values, op.values, atol=1e-10)


def test_action_values_are_directional_derivatives() -> None:
    g, pol, V = small_case()
    R, P, gamma, nu = view_inputs(g, pol)
    spec = UncertaintySpec("kl", 0.3, 0.2)
    x = pol[0]
    gval = action_values(R, P, gamma, nu, V, x, spec)
    base = evaluation_operator(R, P, gamma, nu, V, x, spec).values
    h = 1e-6
    for a in range(3):
        xa = (1 - h) * x
        xa[:, a] += h
        fd = (evaluation_operator(R, P, gamma, nu, V, xa, spec).values - base) / h
        # directional derivative toward e_a = g_a − x·g
        np.testing.assert_allclose(fd, gval[:, a] - np.einsum("sa,sa->s", x, gval), atol=1e-5)


def test_is_contraction_flags_only_sequential_with_both_sources() -> None:
    assert is_contraction(UncertaintySpec("kl", 0.1, 0.1, "rectangular"))
    assert is_contraction(UncertaintySpec("kl", 0.1, 0.1, "pooled"))
    assert not is_contraction(UncertaintySpec("kl", 0.1, 0.1, "sequential"))
    assert is_contraction(UncertaintySpec("kl", None, 0.1, "sequential"))


# ------------------------------------------------------------------------------------------------------------
# perturb_own


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_perturb_own_evaluation_is_the_joint_worst_case(family: Family) -> None:
    g, pol, V = small_case()
    R, P, gamma, nu = view_inputs(g, pol)
    spec = UncertaintySpec(family, 0.3, None, perturb_own=True)
    ev = evaluation_operator(R, P, gamma, nu, V, pol[0], spec)
    Q = R + gamma * np.einsum("sabt,t->sab", P, V)
    joint = (pol[0][:, :, None] * nu[:, None, :]).reshape(3, -1)
    ref = worst_case_cvxpy(Q.reshape(3, -1), joint, 0.3, family)
    np.testing.assert_allclose(ev.values, ref.value, atol=1e-6)


def test_perturb_own_best_response_is_pure_for_kl_and_uniform_for_entropy() -> None:
    g, pol, V = small_case()
    R, P, gamma, nu = view_inputs(g, pol)
    grid, _ = _simplex_grid(3, 60)
    for family in FAMILY_LIST:
        spec = UncertaintySpec(family, 0.3, 0.2, perturb_own=True)
        op = optimality_operator(R, P, gamma, nu, V, spec)
        vals = np.array([evaluation_operator(R, P, gamma, nu, V, np.tile(x, (3, 1)), spec).values
                         for x in grid])
        assert np.all(op.values >= vals.max(axis=0) - 1e-10), family
        if family == "kl":
            assert np.all(np.isin(op.x, [0.0, 1.0]))
            # convex in x: the value along a segment between two vertices lies below the chord
            e0, e1 = np.tile(np.eye(3)[0], (3, 1)), np.tile(np.eye(3)[1], (3, 1))
            f0 = evaluation_operator(R, P, gamma, nu, V, e0, spec).values
            f1 = evaluation_operator(R, P, gamma, nu, V, e1, spec).values
            fm = evaluation_operator(R, P, gamma, nu, V, 0.5 * (e0 + e1), spec).values
            assert np.all(fm <= 0.5 * (f0 + f1) + 1e-12)
        else:
            np.testing.assert_allclose(op.x, 1.0 / 3.0)


# ------------------------------------------------------------------------------------------------------------
# Sequential


def _sequential_reference(Qn: np.ndarray, Qr: np.ndarray, x: np.ndarray, nu: np.ndarray, rho: float,
                          family: Family) -> np.ndarray:
    """Two stages written out with cvxpy: q* = argmin x·Q_nom q over U, then the value x·Q̲ q* (unique q*)."""
    out = []
    for s in range(x.shape[0]):
        ref = worst_case_cvxpy(x[s] @ Qn[s], nu[s], rho, family)
        out.append(x[s] @ Qr[s] @ ref.p)
    return np.asarray(out)


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_sequential_evaluation_matches_the_two_stage_definition(family: Family) -> None:
    g, pol, V = small_case()
    R, P, gamma, nu = view_inputs(g, pol)
    spec = UncertaintySpec(family, 0.3, 0.2, "sequential")
    ev = evaluation_operator(R, P, gamma, nu, V, pol[0], spec)
    env = environment_worst_case(R, P, gamma, V, spec)
    ref = _sequential_reference(env.q_nominal, env.q_robust, pol[0], nu, 0.3, family)
    np.testing.assert_allclose(ev.values, ref, atol=1e-5)
    # between the rectangular value and the environment-off value (Lemma 3.3 / Thm 3.4 ordering)
    rect = evaluation_operator(R, P, gamma, nu, V, pol[0], UncertaintySpec(family, 0.3, 0.2))
    no_env = evaluation_operator(R, P, gamma, nu, V, pol[0], UncertaintySpec(family, 0.3, None))
    assert np.all(rect.values <= ev.values + 1e-12) and np.all(ev.values <= no_env.values + 1e-12)


def test_sequential_ties_are_broken_against_the_agent() -> None:
    # x·Q_nom constant across the others' actions: every q in U is a first-stage minimiser
    Qn = np.array([[[1.0, 1.0]]])
    Qr = np.array([[[0.0, 1.0]]])
    nu = np.array([[0.5, 0.5]])
    val, w = _sequential_rows(Qn, Qr, np.ones((1, 1)), nu, 0.2, "kl", False)
    ref = worst_case(np.array([0.0, 1.0]), nu[0], 0.2, "kl")
    np.testing.assert_allclose(val, ref.value, atol=1e-12)
    assert w[0, 0, 0] > 0.5


def test_sequential_search_is_honest_about_its_bracket() -> None:
    g, pol, V = small_case()
    R, P, gamma, nu = view_inputs(g, pol)
    spec = UncertaintySpec("kl", 0.3, 0.2, "sequential")
    op = optimality_operator(R, P, gamma, nu, V, spec)
    assert op.exact is False
    grid, _ = _simplex_grid(3, 60)
    vals = np.array([evaluation_operator(R, P, gamma, nu, V, np.tile(x, (3, 1)), spec).values for x in grid])
    assert np.all(op.values >= vals.max(axis=0) - 1e-12)
    assert np.all(op.upper >= op.values)
    at_x = evaluation_operator(R, P, gamma, nu, V, op.x, spec)
    np.testing.assert_allclose(at_x.values, op.values, atol=1e-12)


# ------------------------------------------------------------------------------------------------------------
# Pooled


def _phi_reference(R: np.ndarray, P: np.ndarray, gamma: float, V: np.ndarray, lam: float,
                   family: Family) -> np.ndarray:
    """Φ_ab(λ) = R_ab + min_p (γ p·V + λ d_ab(p)) as cvxpy programs."""
    out = np.empty(R.shape)
    for idx in itertools.product(*(range(d) for d in R.shape)):
        row = P[idx]
        p = cp.Variable(row.size, nonneg=True)
        if family == "kl":
            d = cp.sum(cp.rel_entr(p, row))
            obj = gamma * (V @ p) + lam * d
            cons = [cp.sum(p) == 1]
        else:
            t = cp.Variable(nonneg=True)
            cons = [cp.sum(p) == 1, t >= float(shannon_entropy(row)) - cp.sum(cp.entr(p))]
            obj = gamma * (V @ p) + lam * t
        prob = cp.Problem(cp.Minimize(obj), cons)
        prob.solve(solver=cp.CLARABEL)
        out[idx] = R[idx] + prob.value
    return out


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_pooled_phi_closed_form_matches_its_definition(family: Family) -> None:
    g, pol, V = small_case(n_states=2, n_actions=2)
    R, P, gamma, nu = view_inputs(g, pol)
    for lam in (0.0, 0.07, 0.9):
        phi = pooled_phi(R, P, gamma, V, np.full(2, lam), family)
        for s in range(2):
            ref = _phi_reference(R[s], P[s], gamma, V, lam, family)
            np.testing.assert_allclose(phi.phi[s], ref, atol=1e-6)


def _pooled_cvxpy(R: np.ndarray, P: np.ndarray, gamma: float, nu: np.ndarray, V: np.ndarray, x: np.ndarray,
                  rho_int: float, rho_env: float, family: Family) -> float:
    """Nature's pooled problem at fixed x as one convex program in (q, y = w ⊗ P̄) (perspective form)."""
    k, n, S = P.shape
    q = cp.Variable(n, nonneg=True)
    cons = [cp.sum(q) == 1]
    if family == "kl":
        cons.append(cp.sum(cp.rel_entr(q, nu)) <= rho_int)
    else:
        cons.append(cp.sum(cp.entr(q)) >= float(shannon_entropy(nu)) - rho_int)
    obj = 0
    budget = 0
    for a in range(k):
        for b in range(n):
            y = cp.Variable(S, nonneg=True)
            wab = x[a] * q[b]
            cons.append(cp.sum(y) == wab)
            obj = obj + R[a, b] * wab + gamma * (V @ y)
            if family == "kl":
                budget = budget + cp.sum(cp.rel_entr(y, wab * P[a, b]))
            else:
                t = cp.Variable(nonneg=True)
                h = float(shannon_entropy(P[a, b]))
                cons.append(t >= h * wab + cp.sum(cp.rel_entr(y, cp.hstack([wab] * S))))
                budget = budget + t
    cons.append(budget <= rho_env)
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=cp.CLARABEL)
    return float(prob.value)


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_pooled_evaluation_matches_a_direct_convex_program(family: Family) -> None:
    g, pol, V = small_case(n_states=2, n_actions=2)
    R, P, gamma, nu = view_inputs(g, pol)
    spec = UncertaintySpec(family, 0.3, 0.2, "pooled")
    ev = evaluation_operator(R, P, gamma, nu, V, pol[0], spec)
    assert np.all(ev.gap <= 1e-10)
    for s in range(2):
        ref = _pooled_cvxpy(R[s], P[s], gamma, nu[s], V, pol[0][s], 0.3, 0.2, family)
        assert abs(ev.values[s] - ref) <= 1e-5, (s, ev.values[s], ref)
    # nature's solution spends the budget (complementary slackness at λ > 0)
    d = pooled_phi(R, P, gamma, V, ev.multiplier, family).d
    spent = np.einsum("sab,sab->s", ev.w, d)
    pos = ev.multiplier > 1e-8
    np.testing.assert_allclose(spent[pos], 0.2, atol=1e-7)


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_pooled_best_response_is_certified_and_beats_the_grid(family: Family) -> None:
    g, pol, V = small_case(n_states=2, n_actions=2)
    R, P, gamma, nu = view_inputs(g, pol)
    spec = UncertaintySpec(family, 0.3, 0.2, "pooled")
    op = optimality_operator(R, P, gamma, nu, V, spec, tol=1e-10)
    assert np.all(op.gap <= 1e-9)
    grid = np.linspace(0.0, 1.0, 21)
    vals = np.array([evaluation_operator(R, P, gamma, nu, V, np.tile([t, 1 - t], (2, 1)), spec).values
                     for t in grid])
    assert np.all(op.values >= vals.max(axis=0) - 1e-9)
    assert np.all(op.upper >= vals.max(axis=0) - 1e-12)
    # the pooled budget is weaker for nature than a per-row budget of the same size: pooled ≤ rectangular
    rect = optimality_operator(R, P, gamma, nu, V, UncertaintySpec(family, 0.3, 0.2))
    assert np.all(op.values <= rect.values + 1e-9)


def test_pooled_at_zero_budget_is_rectangular_at_zero_radius() -> None:
    g, pol, V = small_case()
    R, P, gamma, nu = view_inputs(g, pol)
    for family in FAMILY_LIST:
        a = evaluation_operator(R, P, gamma, nu, V, pol[0], UncertaintySpec(family, 0.3, 0.0, "pooled"))
        b = evaluation_operator(R, P, gamma, nu, V, pol[0], UncertaintySpec(family, 0.3, 0.0))
        np.testing.assert_allclose(a.values, b.values, atol=1e-12)


# ------------------------------------------------------------------------------------------------------------
# Monotonicity and validation


@PROPS
@given(data=st.data())
def test_kl_evaluation_is_nonincreasing_in_each_radius(data: st.DataObject) -> None:
    """Property: under kl the robust evaluation operator is non-increasing in ρ_int and in ρ_env (the sets are
    nested), for the rectangular and pooled structures."""
    game = data.draw(games(max_agents=2, max_states=3, max_actions=3))
    pol = data.draw(policies(game))
    R, P, gamma, nu = view_inputs(game, pol)
    V = np.random.default_rng(data.draw(st.integers(0, 2**31))).normal(size=game.n_states)
    scale = 1.0 + float(np.abs(R).max()) + float(np.abs(V).max())
    structure: Structure = data.draw(st.sampled_from(STRUCTURE_LIST[::2]))
    r1, r2 = sorted(data.draw(st.lists(st.floats(0.0, 3.0), min_size=2, max_size=2)))
    other = data.draw(st.sampled_from([None, 0.5]))
    for make in (lambda r: UncertaintySpec("kl", r, other, structure),
                 lambda r: UncertaintySpec("kl", other, r, structure)):
        small = evaluation_operator(R, P, gamma, nu, V, pol[0], make(r1)).values
        large = evaluation_operator(R, P, gamma, nu, V, pol[0], make(r2)).values
        assert np.all(large <= small + 1e-10 * scale)


def test_bad_inputs_are_rejected_with_a_named_problem() -> None:
    g, pol, V = small_case()
    R, P, gamma, nu = view_inputs(g, pol)
    spec = UncertaintySpec("kl", 0.1, 0.1)
    with pytest.raises(ValueError, match="V: needs shape"):
        evaluation_operator(R, P, gamma, nu, V[:2], pol[0], spec)
    with pytest.raises(ValueError, match="x: rows must be probability"):
        evaluation_operator(R, P, gamma, nu, V, pol[0] * 2, spec)
    with pytest.raises(ValueError, match="gamma"):
        optimality_operator(R, P, 1.0, nu, V, spec)
    with pytest.raises(ValueError, match="spec"):
        optimality_operator(R, P, gamma, nu, V, "kl")  # type: ignore[arg-type]


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 300), zeros=st.booleans())
@settings(derandomize=True, deadline=None, max_examples=30)
def test_kl_to_uniform_matches_the_definition(seed: int, n: int, zeros: bool) -> None:
    """Property: the blocked KL(P ‖ u) of the entropy environment radii equals log n − H(P) (the definition,
    are_ref.entropy) on kernels with and without zero entries, and is 0 up to one rounding on uniform rows."""
    from are_ref.entropy import shannon_entropy
    from are_ref.sets import kl_to_uniform as _kl_to_uniform

    rng = np.random.default_rng(seed)
    rows = rng.dirichlet(np.full(n, 0.7), size=3000)  # more rows than one block when n is large
    if zeros:
        rows[rng.random(rows.shape) < 0.3] = 0.0
        rows[:, 0] += 1e-3
        rows /= rows.sum(axis=1, keepdims=True)
    got = _kl_to_uniform(rows)
    want = np.log(n) - shannon_entropy(rows)
    assert np.allclose(got, want, rtol=0, atol=1e-12)
    assert np.all(np.abs(_kl_to_uniform(np.full((5, n), 1.0 / n))) <= 4 * np.finfo(float).eps)
