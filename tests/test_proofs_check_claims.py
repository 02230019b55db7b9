"""Tests of the entropy and gradient checks (Eq. 7, 8–9, 17–19, 23, 27): each checker on a case where its
claim holds and on a constructed case where it fails."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import distributions, stochastic_kernels

from are_ref.entropy import gaussian_entropy
from proofs_check.entropy_claims import (
    action_identifying_game,
    entropy_mc_verdicts,
    eq7_terms,
    eq23_errors,
    mc_entropy_study,
    mc_estimator,
    plugin_estimator,
    radius_zero_gap,
)
from proofs_check.gradients import (
    MIXTURE_EPS,
    derivation_steps,
    exact_gradients,
    gradient_verdict,
    make_setup,
    objective,
    paper_eq17,
    paper_eq18,
    reinforce_eq19,
    relative_error,
)

PROPERTY = settings(derandomize=True, deadline=None, max_examples=40)


# ------------------------------------------------------------------------------------------------------------
# Eq. 7


@st.composite
def policy_and_kernel(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    """A joint-action distribution (S, A) and a kernel (S, A, S) with S, A ≤ 4."""
    S = draw(st.integers(1, 4))
    A = draw(st.integers(1, 4))
    pi = np.stack([draw(distributions(A)) for _ in range(S)])
    P = draw(stochastic_kernels((S, A), S))
    return pi, P


@given(policy_and_kernel())
@PROPERTY
def test_chain_rule_corrects_eq7(pk: tuple[np.ndarray, np.ndarray]) -> None:
    """Property: H(s'|s) + H(a|s,s') = E_a H(s'|s,a) + H(a|s) = H(a,s'|s) for any kernel and joint play.

    So Eq. 7's error, H(s'|s) − E_a H(s'|s,a) − H(a|s) = −H(a|s,s'), is never positive.
    """
    t = eq7_terms(*pk)
    assert np.allclose(t.lhs + t.h_a_given_next, t.rhs, atol=1e-12)
    assert np.allclose(t.rhs, t.joint, atol=1e-12)
    assert np.all(t.h_a_given_next >= -1e-12)


def test_eq7_holds_on_action_identifying_kernels_and_fails_on_random_ones() -> None:
    rng = np.random.default_rng(0)
    g = action_identifying_game(rng, 5, [2, 2])
    pi = rng.dirichlet(np.ones(4), size=5)
    t = eq7_terms(pi, g.transitions.reshape(5, 4, 5))
    assert np.max(np.abs(t.lhs - t.rhs)) <= 1e-12
    P = rng.dirichlet(np.ones(5), size=(5, 4))
    t = eq7_terms(pi, P)
    assert np.all(t.lhs - t.rhs < -1e-3)  # H(a|s,s') > 0: Eq. 7 overstates H(s'|s)
    with pytest.raises(ValueError, match="S ≥ |A|"):
        action_identifying_game(rng, 3, [2, 2])


# ------------------------------------------------------------------------------------------------------------
# Eq. 8–9


def test_radius_zero_reduces_kl_but_not_entropy() -> None:
    rng = np.random.default_rng(1)
    nu = rng.dirichlet(np.ones(4), size=50)
    c = rng.normal(size=(50, 4))
    assert np.max(np.abs(radius_zero_gap(c, nu, "kl"))) <= 1e-12
    gap = radius_zero_gap(c, nu, "entropy")
    assert np.all(gap > 1e-6)  # the entropy set at ρ = 0 reaches below the nominal value
    uniform = np.full((50, 4), 0.25)
    assert np.max(np.abs(radius_zero_gap(c, uniform, "entropy"))) <= 1e-12  # ... except at ν uniform


# ------------------------------------------------------------------------------------------------------------
# Eq. 23


def test_eq23_checker_accepts_the_determinant_and_rejects_a_wrong_formula() -> None:
    rng = np.random.default_rng(2)
    sig = [np.exp(rng.uniform(-3, 3, size=d)) for d in (1, 2, 5, 8)]
    assert eq23_errors(gaussian_entropy, sig).max() <= 1e-12

    def no_e(s2: np.ndarray) -> np.ndarray:  # ½ log((2π)^d |σ²|): the e dropped
        return 0.5 * np.sum(np.log(2 * np.pi * s2), axis=-1)

    assert eq23_errors(no_e, sig).min() >= 0.5 - 1e-12


# ------------------------------------------------------------------------------------------------------------
# Eq. 27


def test_eq27_checker_unbiased_mc_holds_and_biased_plugin_fails() -> None:
    policies = [np.array([0.5, 0.3, 0.2]), np.array([0.7, 0.3]), np.array([0.25, 0.25, 0.5])]
    study = mc_entropy_study(policies, (1, 4, 16, 64), 600, np.random.default_rng(3), mc_estimator)
    v_bias, v_rate = entropy_mc_verdicts(study)
    assert v_bias.verdict == "holds" and v_rate.verdict == "holds"
    assert study.slope == pytest.approx(-0.5, abs=0.06)
    # the plug-in entropy of the K sampled joint actions is biased low for small K
    plug = mc_entropy_study(policies, (1, 4, 16, 64), 600, np.random.default_rng(3), plugin_estimator)
    p_bias, _ = entropy_mc_verdicts(plug)
    assert p_bias.verdict == "fails"
    assert np.all(plug.bias < 0)


# ------------------------------------------------------------------------------------------------------------
# Eq. 17–19


def test_exact_gradients_match_finite_differences() -> None:
    setup = make_setup(np.random.default_rng(4), 2, (2, 2))
    g = exact_gradients(setup, "own-perturbed", "additive")
    _, leaves = objective(setup, "own-perturbed", "additive")
    h = 1e-6
    for key in ("theta", "omega", "xi"):
        base = leaves[key].detach().clone()
        fd = np.zeros(base.shape)
        for idx in np.ndindex(*base.shape):
            vals = []
            for sgn in (+1, -1):
                p = {k: v.detach().clone() for k, v in leaves.items()}
                p[key][idx] += sgn * h
                vals.append(float(objective(setup, "own-perturbed", "additive", params=p)[0]))
            fd[idx] = (vals[0] - vals[1]) / (2 * h)
        assert relative_error(g[key], fd) <= 1e-6, key


def test_eq17_exact_for_additive_delta_and_the_checker_catches_wrong_gradients() -> None:
    setup = make_setup(np.random.default_rng(5), 3, (2, 3))
    exact = exact_gradients(setup, "own-perturbed", "additive")["theta"]
    assert gradient_verdict(paper_eq17(setup, "own-perturbed", "additive"), exact) == "holds"
    # deliberately wrong: the ratio π/(π + δ) dropped
    wrong = paper_eq17(setup, "own-perturbed", "additive", ratio=False)
    assert gradient_verdict(wrong, exact) == "fails"
    # δ = ε(softmax(ω) − π) depends on θ: the estimator is off by exactly the factor 1/(1 − ε)
    ex_mix = exact_gradients(setup, "own-perturbed", "mixture")["theta"]
    est_mix = paper_eq17(setup, "own-perturbed", "mixture")
    assert np.allclose(est_mix * (1 - MIXTURE_EPS), ex_mix, atol=1e-12)
    assert relative_error(est_mix, ex_mix) == pytest.approx(MIXTURE_EPS / (1 - MIXTURE_EPS), rel=1e-9)
    # Eq. 15 (own action unperturbed): the ratio is spurious
    ex15 = exact_gradients(setup, "eq15", "additive")["theta"]
    assert gradient_verdict(paper_eq17(setup, "eq15", "additive"), ex15) == "fails"


def test_eq17_derivation_steps_do_not_hold() -> None:
    steps = derivation_steps(make_setup(np.random.default_rng(6), 3, (2, 2)))
    assert all(v > 1e-3 for v in steps.values())


def test_eq18_exact_and_zero_under_eq15() -> None:
    setup = make_setup(np.random.default_rng(7), 2, (3, 2))
    for kind in ("additive", "mixture"):
        exact = exact_gradients(setup, "own-perturbed", kind)["omega"]
        assert gradient_verdict(paper_eq18(setup, "own-perturbed", kind), exact) == "holds"
    assert np.all(exact_gradients(setup, "eq15", "additive")["omega"] == 0.0)
    assert np.linalg.norm(paper_eq18(setup, "eq15", "additive")) > 1e-3


def test_eq19_reinforce_is_unbiased_for_the_t_step_objective_and_a_wrong_score_is_caught() -> None:
    rng = np.random.default_rng(8)
    setup = make_setup(rng, 2, (2, 2))
    T = 6
    exact = exact_gradients(setup, "own-perturbed", "additive", horizon=T)["xi"]
    mean, se = reinforce_eq19(setup, "own-perturbed", "additive", T, 40000, rng)
    live = se > 0
    z = np.abs(mean - exact)[live] / se[live]
    assert z.max() <= 5.0
    # a deliberately wrong estimator: the gradient of the infinite-horizon J is not what T = 1 samples
    # estimate
    m1, s1 = reinforce_eq19(setup, "own-perturbed", "additive", 1, 40000, rng)
    z1 = np.abs(m1 - exact)[live] / np.maximum(s1[live], 1e-12)
    assert z1.max() > 5.0
