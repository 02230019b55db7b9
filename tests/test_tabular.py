"""Tests of the tabular solvers: robust evaluation, robust best response, exploitability, solve_are.

Independent references: nashpy (support enumeration) for bimatrix games, pygambit (enumpoly, regret) for
three-player games, the cited golden equilibria of are_ref.games, a conic program (cvxpy, exponential cone)
for robust policy evaluation of a one-agent robust MDP with exhaustive policy enumeration, and the nominal
linear system of policy evaluation.
"""

from __future__ import annotations

import itertools

import cvxpy as cp
import nashpy
import numpy as np
import pytest
from gambit_check import assert_gambit_equilibrium
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import games, policies

from are_ref import UncertaintySpec, solve_stage_cvxpy
from are_ref import games as builtin
from are_ref.entropy import shannon_entropy
from are_ref.game import Game
from are_ref.spec import Family, Structure
from tabular import (
    robust_best_response,
    robust_evaluate,
    robust_exploitability,
    solve_are,
)

FAMILY_LIST: tuple[Family, ...] = ("kl", "entropy")
STRUCTURE_LIST: tuple[Structure, ...] = ("rectangular", "sequential", "pooled")
PROPS = settings(derandomize=True, deadline=None, max_examples=15)
ROBUST = UncertaintySpec("kl", 0.3, 0.2)


def random_policy(game: Game, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.dirichlet(np.ones(a), size=game.n_states) for a in game.action_counts]


def nominal_values(game: Game, policy: list[np.ndarray], agent: int) -> np.ndarray:
    """V = (I − γ P_π)⁻¹ r_π, the nominal policy evaluation as one linear system."""
    joint = policy[0]
    for p in policy[1:]:
        joint = (joint[..., None] * p.reshape(p.shape[0], *([1] * (joint.ndim - 1)), p.shape[1]))
    joint = joint.reshape(game.n_states, *game.action_counts)
    axes = tuple(range(1, game.n_agents + 1))
    r = np.sum(joint * game.rewards[agent], axis=axes)
    S = game.n_states
    Pp = np.einsum("sjt,sj->st", game.transitions.reshape(S, -1, S), joint.reshape(S, -1))
    return np.linalg.solve(np.eye(game.n_states) - game.gamma * Pp, r)


# ------------------------------------------------------------------------------------------------------------
# Robust evaluation


def test_evaluation_with_both_sources_off_is_the_nominal_linear_system() -> None:
    g = builtin.make("random", n_agents=3, n_states=4, n_actions=2, seed=4)
    pol = random_policy(g, 0)
    for i in range(3):
        ev = robust_evaluate(g, pol, i, UncertaintySpec.nominal())
        assert ev.converged
        np.testing.assert_allclose(ev.values, nominal_values(g, pol, i), atol=1e-9)


@pytest.mark.parametrize("structure", ["rectangular", "sequential", "pooled"])
def test_kl_radius_zero_equals_the_source_off(structure: Structure) -> None:
    g = builtin.make("two_state", gamma=0.8)
    pol = random_policy(g, 1)
    base = robust_evaluate(g, pol, 0, UncertaintySpec("kl", None, 0.3, structure)).values
    zero = robust_evaluate(g, pol, 0, UncertaintySpec("kl", 0.0, 0.3, structure)).values
    np.testing.assert_allclose(zero, base, atol=1e-9)
    base = robust_evaluate(g, pol, 1, UncertaintySpec("kl", 0.3, None, structure)).values
    zero = robust_evaluate(g, pol, 1, UncertaintySpec("kl", 0.3, 0.0, structure)).values
    np.testing.assert_allclose(zero, base, atol=1e-9)


@pytest.mark.parametrize("family", ["kl", "entropy"])
@pytest.mark.parametrize("structure", ["rectangular", "pooled"])
@pytest.mark.parametrize("own", [False, True])
def test_evaluation_is_a_fixed_point_within_its_bound(
    family: Family, structure: Structure, own: bool
) -> None:
    g = builtin.make("random", n_agents=2, n_states=3, n_actions=2, seed=2, gamma=0.7)
    pol = random_policy(g, 2)
    spec = UncertaintySpec(family, 0.3, 0.2, structure, own)
    ev = robust_evaluate(g, pol, 0, spec, tol=1e-11)
    assert ev.converged and ev.error_bound <= 1e-11
    # a tighter run agrees within the two bounds
    again = robust_evaluate(g, pol, 0, spec, tol=1e-12)
    assert again.converged
    np.testing.assert_allclose(ev.values, again.values, atol=2e-11)


# ------------------------------------------------------------------------------------------------------------
# Robust best response: the ε/2 guarantee, γ = 0, non-convergence reported


@pytest.mark.parametrize("spec", [ROBUST, UncertaintySpec("entropy", 0.2, 0.4),
                                  UncertaintySpec("kl", 0.3, 0.2, "pooled")], ids=["kl", "entropy", "pooled"])
def test_best_response_is_within_eps_over_two_of_the_fixed_point(spec: UncertaintySpec) -> None:
    g = builtin.make("random", n_agents=2, n_states=3, n_actions=2, seed=5, gamma=0.9)
    pol = random_policy(g, 5)
    exact = robust_best_response(g, pol, 0, spec, eps=1e-9)
    assert exact.certified
    eps = 1e-3
    br = robust_best_response(g, pol, 0, spec, eps=eps)
    assert br.certified and br.error_bound < eps / 2
    assert np.max(np.abs(br.values - exact.values)) <= eps / 2 + exact.error_bound
    # the greedy policy is ε-optimal
    ev = robust_evaluate(g, [br.policy, pol[1]], 0, spec, tol=1e-12)
    assert np.max(exact.values - ev.values) <= eps + exact.error_bound
    # the residual history is the one of a contraction: it ends below the stopping threshold
    assert len(br.residuals) == br.iterations
    assert 0.9 * br.residuals[-1] < eps * 0.1 / 2


def test_gamma_zero_is_one_stage_problem() -> None:
    g = builtin.make("random", n_agents=2, n_states=2, n_actions=3, seed=8, gamma=0.0)
    pol = random_policy(g, 8)
    br = robust_best_response(g, pol, 0, ROBUST)
    assert br.certified and br.iterations == 1
    view = g.agent_view(0)
    ref = solve_stage_cvxpy(view.rewards, view.joint_other(pol), 0.3, "kl")
    np.testing.assert_allclose(br.values, ref.value, atol=1e-6)


def test_budget_exhaustion_is_reported_not_hidden() -> None:
    g = builtin.make("random", n_agents=2, n_states=3, n_actions=2, seed=5, gamma=0.95)
    pol = random_policy(g, 5)
    spec = UncertaintySpec("kl", 0.3, 0.2, "sequential")
    br = robust_best_response(g, pol, 0, spec, max_iter=3)
    assert not br.converged and not br.certified
    assert br.iterations == 3 and len(br.residuals) == 3 and br.error_bound == np.inf
    ev = robust_evaluate(g, pol, 0, spec, max_iter=3)
    assert not ev.converged and ev.iterations == 3


# A sequential evaluation that does not converge: a 2-cycle (found by searching the greedy policies of
# sequential best responses on random(seed=1); the policies below are rounded to 6 decimals).
SEQ_X = np.array([[0.213927, 0.0, 0.786073], [0.0, 0.368403, 0.631597], [0.0, 0.275642, 0.724358]])


def test_sequential_evaluation_can_cycle_and_says_so() -> None:
    g = builtin.make("random", n_agents=2, n_states=3, n_actions=3, seed=1, gamma=0.9)
    other = random_policy(g, 0)[1]
    spec = UncertaintySpec("entropy", 0.3, 0.2, "sequential")
    ev = robust_evaluate(g, [SEQ_X, other], 0, spec, max_iter=300)
    assert not ev.converged
    assert ev.residual > 0.05  # the iteration is stuck in a cycle, far from any fixed point
    assert ev.error_bound == np.inf
    # the rectangular reading of the same sets converges at once
    rect = robust_evaluate(g, [SEQ_X, other], 0, UncertaintySpec("entropy", 0.3, 0.2))
    assert rect.converged


# ------------------------------------------------------------------------------------------------------------
# N = 1: a robust MDP, against exhaustive enumeration with a conic program per policy


def _robust_policy_value_cvxpy(
    game: Game, actions: tuple[int, ...], rho: float, family: Family
) -> np.ndarray:
    """The robust value of a deterministic policy of a one-agent game, (s, a)-rectangular environment sets.

    V^π is the largest V with V(s) ≤ r(s) + γ min_{p ∈ U(P_s)} p·V for every s; the minimum is written
    with its
    Lagrange dual (kl: max_λ −λ log E_P e^{−V/λ} − λρ; entropy: max_λ λ(H(P) − ρ) − λ log Σ e^{−V/λ}), whose
    epigraph is an exponential-cone constraint: λ log Σ_j w_j e^{−V_j/λ} ≤ t.
    """
    S, gamma = game.n_states, game.gamma
    V = cp.Variable(S)
    cons = []
    for s, a in enumerate(actions):
        P = game.transitions[s, a]
        r = game.rewards[0, s, a]
        lam = cp.Variable(nonneg=True)
        u = cp.Variable(S)
        if family == "kl":
            supp = np.flatnonzero(P > 0)
            # Σ_j P_j exp((−V_j − t)/λ) ≤ 1  ⇔  λ log E_P e^{−V/λ} ≤ t, with t = (r − V_s)/γ − λρ...
            # written as
            # V_s ≤ r + γ(−t − λρ)
            t = cp.Variable()
            cons += [cp.sum(u[supp]) <= lam]
            cons += [cp.ExpCone(-V[j] - t, lam, u[j] / P[j]) for j in supp]
            cons.append(V[s] <= r + gamma * (-t - lam * rho))
        else:
            t = cp.Variable()
            h = float(shannon_entropy(P)) - rho
            cons += [cp.sum(u) <= lam]
            cons += [cp.ExpCone(-V[j] - t, lam, u[j]) for j in range(S)]
            cons.append(V[s] <= r + gamma * (-t + lam * h))
    prob = cp.Problem(cp.Maximize(cp.sum(V)), cons)
    prob.solve(solver=cp.CLARABEL)
    return np.asarray(V.value)


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_one_agent_equals_the_best_robust_mdp_policy_by_enumeration(family: Family) -> None:
    g = builtin.make("random", n_agents=1, n_states=3, n_actions=2, seed=3, gamma=0.8)
    spec = UncertaintySpec(family, None, 0.4)
    res = solve_are(g, spec)
    assert res.method == "best_response" and res.converged
    values = {acts: _robust_policy_value_cvxpy(g, acts, 0.4, family)
              for acts in itertools.product(range(2), repeat=3)}
    best = np.max(np.stack(list(values.values())), axis=0)
    np.testing.assert_allclose(res.values[0], best, atol=1e-5)
    # and one deterministic policy attains the maximum at every state (rectangular sets)
    assert any(np.all(np.abs(v - best) < 1e-5) for v in values.values())


# ------------------------------------------------------------------------------------------------------------
# Reduces-to: Nash equilibria of one-state games


@pytest.mark.parametrize("seed", [0, 5, 10])
def test_nominal_bimatrix_games_reproduce_the_unique_nash_equilibrium(seed: int) -> None:
    rng = np.random.default_rng(seed)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    eqs = list(nashpy.Game(A, B).support_enumeration())
    assert len(eqs) == 1  # chosen so: a unique equilibrium (seeds 5 and 10 mixed, seed 0 pure)
    res = solve_are(builtin.matrix_game(np.stack([A, B]), gamma=0.5), UncertaintySpec.nominal())
    assert res.converged and res.method == "tracing"
    np.testing.assert_allclose(res.policy[0][0], eqs[0][0], atol=1e-8)
    np.testing.assert_allclose(res.policy[1][0], eqs[0][1], atol=1e-8)


def test_three_player_game_equilibrium_agrees_with_pygambit() -> None:
    rng = np.random.default_rng(21)
    pay = rng.normal(size=(3, 2, 2, 2))
    res = solve_are(builtin.matrix_game(pay, gamma=0.0), UncertaintySpec.nominal())
    assert res.converged
    assert_gambit_equilibrium(pay, res.policy)


@pytest.mark.parametrize("spec", [UncertaintySpec.nominal(), UncertaintySpec("kl", 0.5, 0.5),
                                  UncertaintySpec("entropy", 0.5, None)], ids=["nominal", "kl", "entropy"])
def test_golden_one_state_games_reproduce_their_cited_equilibria(spec: UncertaintySpec) -> None:
    """Matching pennies and RPS: uniform (von Neumann & Morgenstern 1944); biased RPS: (1, 10, 5)/16
    (Bosansky et al. 2016, §6.2). One state and zero-sum: the minimax pair stays an ARE under every
    interaction
    set (docs/tabular.md, "minimax"), and the environment cannot act on a single state."""
    for name, eq in [("matching_pennies", np.full(2, 0.5)), ("rps", np.full(3, 1 / 3)),
                     ("biased_rps", builtin.BIASED_RPS_EQUILIBRIUM)]:
        res = solve_are(builtin.make(name), spec)
        assert res.converged, (name, res.message)
        for i in range(2):
            np.testing.assert_allclose(res.policy[i][0], eq, atol=1e-8)
        np.testing.assert_allclose(res.values, 0.0, atol=1e-8)


# ------------------------------------------------------------------------------------------------------------
# The certificate is honest


def test_perturbing_an_equilibrium_makes_it_exploitable() -> None:
    g = builtin.make("biased_rps")
    eq = solve_are(g, ROBUST).policy
    base = robust_exploitability(g, eq, ROBUST)
    assert base.certified and abs(base.total) < 1e-9
    for delta in (1e-3, 1e-2):
        bent = [np.array([[1 / 16 + delta, 10 / 16 - delta, 5 / 16]]), eq[1]]
        cert = robust_exploitability(g, bent, ROBUST)
        assert cert.certified and cert.total > max(1e-7, 10 * cert.accuracy) and cert.per_agent[0] > 0
    wrong = [np.array([[1.0, 0.0, 0.0]]), eq[1]]
    cert = robust_exploitability(g, wrong, ROBUST)
    assert cert.total > 0.1 and cert.certified


def test_minimax_is_exact_without_the_environment_and_honest_with_it() -> None:
    rng = np.random.default_rng(0)
    r0 = rng.normal(size=(2, 3, 3))
    P = rng.dirichlet(np.ones(2), size=(2, 3, 3))
    g = Game(rewards=np.stack([r0, -r0]), transitions=P, gamma=0.8, initial=np.array([0.5, 0.5]))
    # environment off: the max-min pair is an ARE for any interaction set (docs/tabular.md, "minimax")
    no_env = (UncertaintySpec.nominal(), UncertaintySpec("kl", 0.5, None),
              UncertaintySpec("entropy", 0.5, None))
    for spec in no_env:
        res = solve_are(g, spec, method="minimax")
        assert res.converged and abs(res.exploitability.total) <= 1e-7, spec.label()
    # environment on: the robust game is not zero-sum; minimax is not an ARE here, and the result says so
    rob = solve_are(g, UncertaintySpec("kl", None, 0.5), method="minimax")
    assert rob.exploitability.certified
    assert not rob.converged and rob.exploitability.total > 0.1
    assert "not exact" in rob.message and "Not converged" in rob.message


def test_general_method_on_a_robust_markov_game() -> None:
    g = builtin.make("two_state", gamma=0.8)
    res = solve_are(g, ROBUST)
    assert res.converged and res.method == "tracing"
    assert res.exploitability.certified and res.exploitability.total <= 1e-6
    again = robust_exploitability(g, res.policy, ROBUST)
    np.testing.assert_allclose(again.total, res.exploitability.total, atol=1e-8)


def test_a_stalled_search_says_converged_false() -> None:
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    res = solve_are(builtin.matrix_game(np.stack([A, B]), gamma=0.9), UncertaintySpec("kl", 0.3, None),
                    method="homotopy", max_iter=20)
    assert not res.converged and "Not converged" in res.message
    assert res.exploitability.total > 1e-6


def test_homotopy_is_deterministic_given_the_seed() -> None:
    g = builtin.make("coordination")
    runs = [solve_are(g, UncertaintySpec.nominal(), method="homotopy", seed=s) for s in (0, 0, 3)]
    assert all(r.converged for r in runs)
    for a, b in zip(runs[0].policy, runs[1].policy, strict=True):
        np.testing.assert_array_equal(a, b)
    # an equilibrium of the coordination game (pure (A, A), (B, B), or the mixed one), whatever the seed
    mixed = builtin.coordination_mixed_equilibrium()
    for r in runs:
        x = r.policy[0][0]
        assert np.allclose(x, [1, 0]) or np.allclose(x, [0, 1]) or np.allclose(x, mixed, atol=1e-9)


def test_perturb_own_methods() -> None:
    g = builtin.make("two_state", gamma=0.5)
    ent = solve_are(g, UncertaintySpec("entropy", 0.3, 0.2, perturb_own=True))
    assert ent.method == "uniform" and ent.converged
    kl = solve_are(g, UncertaintySpec("kl", 0.3, 0.2, perturb_own=True))
    assert kl.method == "pure_search"
    assert all(np.all(np.isin(p, [0.0, 1.0])) for p in kl.policy)
    assert kl.converged == (kl.exploitability.certified and kl.exploitability.total <= 1e-6)


# ------------------------------------------------------------------------------------------------------------
# Invariances and monotonicity


def test_relabelling_states_and_actions_permutes_the_answer() -> None:
    g = builtin.make("random", n_agents=2, n_states=3, n_actions=(2, 3), seed=6, gamma=0.8)
    pol = random_policy(g, 6)
    sigma, tau0, tau1 = np.array([2, 0, 1]), np.array([1, 0]), np.array([2, 0, 1])
    h = g.relabel(state_perm=sigma, action_perms=[tau0, tau1])
    pol_h = [pol[0][sigma][:, tau0], pol[1][sigma][:, tau1]]
    for spec in (ROBUST, UncertaintySpec("entropy", 0.2, 0.3, "pooled")):
        ev_g = robust_evaluate(g, pol, 1, spec).values
        ev_h = robust_evaluate(h, pol_h, 1, spec).values
        np.testing.assert_allclose(ev_h, ev_g[sigma], atol=1e-9)
        br_g = robust_best_response(g, pol, 0, spec)
        br_h = robust_best_response(h, pol_h, 0, spec)
        np.testing.assert_allclose(br_h.values, br_g.values[sigma], atol=1e-8)


@PROPS
@given(data=st.data())
def test_affine_reward_changes_act_on_the_values(data: st.DataObject) -> None:
    """Property: adding c to every reward shifts robust values by c/(1 − γ); scaling rewards by a > 0 scales
    them by a (every set is a set of distributions, and the worst case of a linear cost is
    affine-equivariant)."""
    game = data.draw(games(max_agents=2, max_states=3, max_actions=2))
    pol = data.draw(policies(game))
    spec = UncertaintySpec(data.draw(st.sampled_from(FAMILY_LIST)), data.draw(st.floats(0.0, 1.0)),
                           data.draw(st.floats(0.0, 1.0)),
                           data.draw(st.sampled_from(STRUCTURE_LIST[::2])))
    c = data.draw(st.floats(-5.0, 5.0))
    a = data.draw(st.floats(0.1, 10.0))
    scale = 1.0 + float(np.abs(game.rewards).max()) / (1.0 - game.gamma)
    base = robust_evaluate(game, pol, 0, spec).values
    shifted = Game(rewards=game.rewards + c, transitions=game.transitions, gamma=game.gamma,
                   initial=game.initial)
    scaled = Game(rewards=game.rewards * a, transitions=game.transitions, gamma=game.gamma,
                  initial=game.initial)
    tol = 1e-8 * (scale + abs(c) / (1.0 - game.gamma))
    np.testing.assert_allclose(robust_evaluate(shifted, pol, 0, spec).values, base + c / (1.0 - game.gamma),
                               atol=tol)
    np.testing.assert_allclose(robust_evaluate(scaled, pol, 0, spec).values, a * base, atol=1e-8 * a * scale)


@PROPS
@given(data=st.data())
def test_robust_values_are_nonincreasing_in_each_kl_radius(data: st.DataObject) -> None:
    """Property: under kl, V_i^π and V_i^BR are non-increasing in ρ_int and in ρ_env (nested sets, monotone
    operators)."""
    game = data.draw(games(max_agents=2, max_states=2, max_actions=2))
    pol = data.draw(policies(game))
    r1, r2 = sorted(data.draw(st.lists(st.floats(0.0, 2.0), min_size=2, max_size=2)))
    scale = 1.0 + float(np.abs(game.rewards).max()) / (1.0 - game.gamma)
    for make in (lambda r: UncertaintySpec("kl", r, 0.3), lambda r: UncertaintySpec("kl", 0.3, r)):
        small = robust_evaluate(game, pol, 0, make(r1)).values
        large = robust_evaluate(game, pol, 0, make(r2)).values
        assert np.all(large <= small + 1e-9 * scale)
    br_small = robust_best_response(game, pol, 0, UncertaintySpec("kl", r1, r1), eps=1e-6).values
    br_large = robust_best_response(game, pol, 0, UncertaintySpec("kl", r2, r2), eps=1e-6).values
    assert np.all(br_large <= br_small + 1e-6 + 1e-9 * scale)


def test_solver_input_errors_name_the_problem() -> None:
    g = builtin.make("matching_pennies")
    with pytest.raises(ValueError, match="unknown method"):
        solve_are(g, ROBUST, method="magic")
    with pytest.raises(ValueError, match="zero-sum"):
        solve_are(builtin.make("coordination"), ROBUST, method="minimax")
    with pytest.raises(ValueError, match="agent"):
        robust_evaluate(g, [np.array([[0.5, 0.5]])] * 2, 2, ROBUST)
    with pytest.raises(ValueError, match="policy"):
        robust_best_response(g, [np.array([[0.5, 0.6]])] * 2, 0, ROBUST)
