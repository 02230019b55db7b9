"""Tests of are_ref.sets: the family objects, their KL-ball reduction, the registry and radius validation, and a
toy family registered here (KL scaled by a constant) that the solvers take without any other change."""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from typing import Any, Literal

import numpy as np
import pytest

from are_ref import UncertaintySpec, games
from are_ref.bellman import evaluation_operator, optimality_operator
from are_ref.entropy import kl_divergence
from are_ref.sets import (
    FAMILIES,
    EntropyFamily,
    KLFamily,
    SetFamily,
    get_family,
    register_family,
    registered_families,
    unregister_family,
    validate_radii,
    validate_radius,
)
from are_ref.stage import solve_stage
from are_ref.worst_case import in_set, set_divergence, worst_case

SCALE = 2.5


class ScaledKL(SetFamily):
    """U(ν, ρ) = {p : KL(p ‖ ν) / SCALE ≤ ρ}: the KL ball around ν of radius SCALE·ρ."""

    name = "scaled_kl"
    perturb_own_optimum: Literal["pure", "uniform"] = "pure"
    base_is_nominal = True

    def divergence(self, p: Any, nominal: Any) -> np.ndarray:
        return kl_divergence(p, nominal) / SCALE

    def kl_ball(self, nominal: Any, rho: Any) -> tuple[np.ndarray, np.ndarray]:
        nu = np.asarray(nominal, dtype=np.float64)
        return nu, np.array(np.broadcast_to(SCALE * np.asarray(rho, dtype=np.float64), nu.shape[:-1]))

    def cvxpy_constraints(self, p: Any, nominal: np.ndarray, rho: float) -> tuple[Any, list[Any]]:
        import cvxpy as cp

        s = nominal > 0
        extra = [] if np.all(s) else [p[np.flatnonzero(~s)] == 0]
        return cp.sum(cp.rel_entr(p[np.flatnonzero(s)], nominal[s])) / SCALE <= rho, extra


@pytest.fixture
def scaled_kl() -> Iterator[str]:
    register_family(ScaledKL())
    try:
        yield ScaledKL.name
    finally:
        unregister_family(ScaledKL.name)


def _batch(seed: int, B: int = 12, n: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    nu = rng.dirichlet(np.full(n, 0.7), size=B)
    nu[0, 0] = 0.0  # one nominal row off the full support
    nu[0] /= nu[0].sum()
    c = rng.normal(size=(B, n)) * 3.0
    r = rng.choice([1e-4, 0.05, 0.3, 1.0, 4.0], size=B)
    return c, nu, r


def test_registry_names_and_errors() -> None:
    assert FAMILIES == ("entropy", "kl")
    assert registered_families()[: len(FAMILIES)] == FAMILIES
    assert isinstance(get_family("kl"), KLFamily) and isinstance(get_family("entropy"), EntropyFamily)
    with pytest.raises(ValueError, match="unknown uncertainty family 'tv': expected one of entropy, kl"):
        get_family("tv")
    with pytest.raises(ValueError, match="already registered"):
        register_family(KLFamily())
    with pytest.raises(ValueError, match="cannot be unregistered"):
        unregister_family("kl")
    with pytest.raises(ValueError, match="no uncertainty family named 'tv'"):
        unregister_family("tv")


@pytest.mark.parametrize("bad", [math.nan, -1e-12, -1.0, math.inf, -math.inf])
def test_validate_radius_rejects_nan_negative_and_inf(bad: float) -> None:
    with pytest.raises(ValueError, match="rho_env must be finite and ≥ 0"):
        validate_radius(bad, "rho_env")
    with pytest.raises(ValueError, match="radius must be finite and ≥ 0"):
        validate_radii(np.array([0.1, bad]), "radius")


@pytest.mark.parametrize("bad", [True, "0.5", None, np.array([0.5])])
def test_validate_radius_rejects_non_numbers(bad: object) -> None:
    with pytest.raises(ValueError, match="rho must be a float ≥ 0"):
        validate_radius(bad)


def test_validate_radius_accepts_numbers() -> None:
    assert validate_radius(0) == 0.0 and isinstance(validate_radius(0), float)
    assert validate_radius(np.float64(0.25), "rho_int") == 0.25


@pytest.mark.parametrize("family", FAMILIES)
def test_kl_ball_is_the_set(family: str) -> None:
    """The ball (m, r) describes the set: D(p, ν) − ρ = KL(p ‖ m) − r for every p (both are affine in the
    divergence of p), on a (3, 4) batch with a scalar and a per-row radius."""
    rng = np.random.default_rng(3)
    fam = get_family(family)
    nu = rng.dirichlet(np.ones(5), size=(3, 4))
    p = rng.dirichlet(np.ones(5), size=(3, 4))
    for rho in (0.2, rng.uniform(0.0, 1.0, size=(3, 4))):
        m, r = fam.kl_ball(nu, rho)
        assert m.shape == nu.shape and r.shape == (3, 4)
        np.testing.assert_allclose(m.sum(axis=-1), 1.0, atol=1e-12)
        lhs = fam.divergence(p, nu) - rho
        rhs = kl_divergence(p, m) - r
        np.testing.assert_allclose(lhs, rhs, atol=1e-12)


def test_entropy_env_ball_shares_the_uniform_base() -> None:
    rng = np.random.default_rng(4)
    rows = rng.dirichlet(np.ones(7), size=30)
    base, r = get_family("entropy").env_ball(rows, 0.3)
    m, r_ref = get_family("entropy").kl_ball(rows, 0.3)
    assert base.shape == (7,)
    np.testing.assert_allclose(np.broadcast_to(base, m.shape), m)
    np.testing.assert_allclose(r, r_ref, atol=1e-13)


def test_perturb_own_optimum_is_declared() -> None:
    assert get_family("kl").perturb_own_optimum == "pure"
    assert get_family("entropy").perturb_own_optimum == "uniform"


def test_toy_family_without_a_pooled_form_says_so(scaled_kl: str) -> None:
    R = np.zeros((1, 1, 1))
    P = np.ones((1, 1, 1, 1))
    with pytest.raises(ValueError, match="'scaled_kl' family has no closed form"):
        get_family(scaled_kl).pooled_rows(R, P, 0.9, np.zeros(1))


@pytest.mark.parametrize("seed", [0, 1])
def test_toy_family_worst_case_agrees_with_cvxpy(scaled_kl: str, seed: int) -> None:
    """A family registered at run time: worst_case solves it (by its ball) as the cvxpy definition does (its
    own constraint), the minimiser lies in its set, and the answer is the kl family's at radius SCALE·ρ."""
    c, nu, r = _batch(seed)
    fast = worst_case(c, nu, r, scaled_kl)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = worst_case(c, nu, r, scaled_kl, solver="cvxpy")
    span = np.ptp(c, axis=1)
    assert np.all(np.abs(fast.value - ref.value) <= 1e-6 * np.maximum(1.0, span))
    assert np.all(fast.gap >= -1e-9 * np.maximum(1.0, span))
    assert np.all(in_set(fast.p, nu, r, scaled_kl, atol=1e-9))
    np.testing.assert_allclose(set_divergence(fast.p, nu, scaled_kl), kl_divergence(fast.p, nu) / SCALE)
    kl = worst_case(c, nu, SCALE * r, "kl")
    np.testing.assert_array_equal(fast.value, kl.value)


def test_toy_family_solve_stage_agrees_with_cvxpy(scaled_kl: str) -> None:
    rng = np.random.default_rng(7)
    M = rng.normal(size=(6, 3, 5))
    nu = rng.dirichlet(np.ones(5), size=6)
    r = np.array([0.01, 0.05, 0.2, 0.5, 1.0, 3.0])
    fast = solve_stage(M, nu, r, scaled_kl)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = solve_stage(M, nu, r, scaled_kl, solver="cvxpy")
    span = np.ptp(M, axis=(1, 2))
    assert np.all(fast.gap <= 1e-8 * span)
    assert np.all(np.abs(fast.value - ref.value) <= 1e-6 * np.maximum(1.0, span))
    assert np.all(in_set(fast.q, nu, r, scaled_kl, atol=1e-9))


@pytest.mark.parametrize("structure", ["rectangular", "sequential"])
def test_toy_family_runs_through_the_operators(scaled_kl: str, structure: str) -> None:
    """The Bellman operators take the toy family through the spec: equal to kl at SCALE times the radii."""
    g = games.make("two_state")
    view = g.agent_view(0)
    pol = [np.full((g.n_states, a), 1.0 / a) for a in g.action_counts]
    nu = view.joint_other(pol)
    R, P = np.asarray(view.rewards), np.asarray(view.transitions)
    V = np.linspace(0.0, 1.0, g.n_states)
    toy = UncertaintySpec(family=scaled_kl, rho_int=0.1, rho_env=0.2, structure=structure)
    kl = UncertaintySpec(family="kl", rho_int=SCALE * 0.1, rho_env=SCALE * 0.2, structure=structure)
    ev_toy = evaluation_operator(R, P, g.gamma, nu, V, pol[0], toy)
    ev_kl = evaluation_operator(R, P, g.gamma, nu, V, pol[0], kl)
    np.testing.assert_allclose(ev_toy.values, ev_kl.values, atol=1e-12)
    op_toy = optimality_operator(R, P, g.gamma, nu, V, toy)
    op_kl = optimality_operator(R, P, g.gamma, nu, V, kl)
    np.testing.assert_allclose(op_toy.values, op_kl.values, atol=1e-12)
