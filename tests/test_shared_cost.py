"""Tests of are_ref.shared_cost: the Chebyshev-moment worst case against its definition and the exact solver.

References: scipy.special.ive (the scaled Bessel values); the elementwise partition function evaluated in
extended precision (np.longdouble) for the error bound; are_ref.worst_case.worst_case (exact, elementwise) and
worst_case_cvxpy (CLARABEL, the convex program) for the solver.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import ive
from strategies import stochastic_kernels

from are_ref.entropy import kl_divergence
from are_ref.shared_cost import (
    ACCEPT_RTOL,
    CORNER,
    EXACT,
    MOMENTS,
    PLAIN,
    chebyshev_basis,
    moment_partition,
    partition_exact,
    scaled_bessel,
    shared_cost_worst_case,
)
from are_ref.worst_case import in_set, worst_case, worst_case_cvxpy

PROPS = settings(derandomize=True, deadline=None, max_examples=60)
#: agreement with the exact solver, relative to max(range(c), tiny): the brief's 1e-9
MATCH_RTOL = 1e-9


@st.composite
def costs(draw: st.DrawFn, n: int) -> np.ndarray:
    """A cost vector of length n: dense, with ties, constant, or with a few levels; any scale and offset."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(("dense", "ties", "constant", "levels")))
    c = rng.normal(size=n)
    if kind == "ties":
        c = np.round(2.0 * c) / 2.0
    elif kind == "constant":
        c = np.full(n, c[0])
    elif kind == "levels":
        c = rng.integers(0, 3, size=n).astype(np.float64)
    scale = 10.0 ** draw(st.integers(-3, 6))
    offset = draw(st.sampled_from((0.0, -7.5, 1e6)))
    return offset + scale * c


@st.composite
def radius_vectors(draw: st.DrawFn, B: int) -> np.ndarray:
    """Radii per row: 0, tiny, moderate, large, or beyond every row's reach (the corner)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kinds = rng.integers(0, 5, size=B)
    r = np.select([kinds == 0, kinds == 1, kinds == 2, kinds == 3],
                  [np.zeros(B), 10.0 ** rng.uniform(-6, -2, B), rng.uniform(0.01, 2.0, B), rng.uniform(2, 6, B)],
                  np.full(B, 50.0))
    return r


@st.composite
def cases(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = draw(st.integers(1, 40))
    B = draw(st.integers(1, 30))
    nu = draw(stochastic_kernels(shape=(B,), n=n))
    return draw(costs(n)), nu, draw(radius_vectors(B))


def _span(c: np.ndarray) -> float:
    return max(float(np.ptp(c)), 1e-300)


# ------------------------------------------------------------------------------------------------------------
# Building blocks


@pytest.mark.parametrize("L", [0, 3, 26, 87, 192])
def test_scaled_bessel_matches_scipy_ive(L: int) -> None:
    z = np.concatenate([[0.0, 1e-300, 1e-12, 1e-6], np.logspace(-3, np.log10(1500.0), 80)])
    E, one_minus_e0 = scaled_bessel(z, L)
    ref = ive(np.arange(L + 1)[None, :], z[:, None])
    big = ref > 1e-280
    # relative accuracy where the value is representable; below that it may be 0 or subnormal
    np.testing.assert_allclose(E[big], ref[big], rtol=2e-12, atol=0)
    assert np.all(np.abs(E[~big]) <= 1e-270)
    # 1 − e^{−z}I_0 = 2 Σ_{l≥1} e^{−z}I_l (no cancellation) against scipy's terms
    ref_om = 2.0 * ive(np.arange(1, 4000)[None, :], z[:, None]).sum(axis=1)
    np.testing.assert_allclose(one_minus_e0, ref_om, rtol=1e-12, atol=0)


def test_chebyshev_basis_is_cos_l_arccos() -> None:
    t = np.concatenate([np.linspace(-1, 1, 101), [1 - 1e-12, -1 + 1e-12]])
    T = chebyshev_basis(t, 40)
    ref = np.cos(np.arange(41)[None, :] * np.arccos(t)[:, None])
    np.testing.assert_allclose(T, ref, rtol=0, atol=200 * np.finfo(float).eps)


def _exact_partition_ld(c: np.ndarray, base: np.ndarray, beta: np.ndarray) -> tuple[np.ndarray, ...]:
    """Z/μ0 − 1 and N1/μ0 in extended precision (expm1: no cancellation at small β)."""
    cs = ((c - c.min()) / np.ptp(c)).astype(np.longdouble)
    m = base.astype(np.longdouble)
    bl = beta.astype(np.longdouble)[:, None]
    mass = m.sum(axis=1)
    zm1 = (m * np.expm1(-bl * cs[None, :])).sum(axis=1) / mass
    n1 = (m * cs[None, :] * np.exp(-bl * cs[None, :])).sum(axis=1) / mass
    return zm1.astype(np.float64), n1.astype(np.float64)


@PROPS
@given(data=st.data())
def test_moment_partition_is_within_its_error_bound(data: st.DataObject) -> None:
    """Property: Z and N1 = −Z' from the moments agree with the elementwise sums (extended precision) within
    the returned bounds, at every order and β up to the largest cap (the bound is honest); where Z is not tiny
    the bound is small."""
    n = data.draw(st.integers(2, 300))
    B = data.draw(st.integers(1, 20))
    base = data.draw(stochastic_kernels(shape=(B,), n=n))
    c = data.draw(costs(n))
    if np.ptp(c) == 0:
        c = c + np.arange(n)
    L = data.draw(st.sampled_from([10, 26, 47, 87, 192]))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    beta = np.concatenate([10.0 ** rng.uniform(-12, 0, B), rng.uniform(0, 2.0 * (L / 9.0) ** 2, B)])
    base = np.concatenate([base, base])
    t = np.clip(2.0 * (c - c.min()) / np.ptp(c) - 1.0, -1.0, 1.0)
    mu = base @ chebyshev_basis(t, L)
    mo = moment_partition(mu / mu[:, :1], beta)
    zm1, n1 = _exact_partition_ld(c, base, beta)
    assert np.all(np.abs(mo.zm1 - zm1) <= mo.err_z)
    assert np.all(np.abs(mo.n1 - n1) <= mo.err_n1)
    # the bound is tight enough to be useful: rounding level within the cold cap (z ≤ 6, order 26)
    if L >= 26:
        assert np.all(mo.err_z[0.5 * beta <= 6.0] <= 1e-13)
    # and the float64 definition agrees (it is the elementwise form the solver replaces)
    Z, N1 = partition_exact(c, base, beta)
    np.testing.assert_allclose(Z / base.sum(axis=1), 1.0 + zm1, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(N1 / base.sum(axis=1), n1, rtol=1e-12, atol=1e-15)


# ------------------------------------------------------------------------------------------------------------
# The solver against the exact one


def _check_against_exact(c: np.ndarray, nu: np.ndarray, rho: np.ndarray, family: str) -> None:
    if family == "kl":
        res = shared_cost_worst_case(c, nu, rho)
    else:
        n = c.shape[0]
        u = np.full(n, 1.0 / n)
        res = shared_cost_worst_case(c, u, np.maximum(rho + kl_divergence(nu, u), 0.0))
    ref = worst_case(c, nu, rho, family)
    span = _span(c)
    tol = MATCH_RTOL * span + 1e-12 * np.abs(c).max()
    np.testing.assert_allclose(res.value, ref.value, rtol=0, atol=tol)
    # the dual bound is a lower bound of the true minimum (and of the exact solver's value)
    assert np.all(res.dual <= ref.value + tol)
    assert np.all(res.gap >= -tol)
    assert np.all(res.gap <= 1e-9 * span + 1e-12 * np.abs(c).max())
    assert np.all(res.error <= ACCEPT_RTOL * span)
    # the rows, formed on demand: the exact tilt, in the set, attaining the value within the bound
    p = res.kernel()
    assert np.all(in_set(p, nu, rho, family, atol=1e-9))
    assert np.all(np.abs(p @ c - res.value) <= res.error + 1e-12 * (span + np.abs(c).max()))
    np.testing.assert_allclose(p, ref.p, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(res.kernel(np.array([0])), p[:1])


@PROPS
@given(case=cases(), family=st.sampled_from(("kl", "entropy")))
def test_matches_the_exact_worst_case(case: tuple[np.ndarray, np.ndarray, np.ndarray], family: str) -> None:
    """Property: for valid rows (zeros, point masses, uniform), costs with ties, constant costs, any scale
    (up to 1e6) and offset, and radii 0, tiny, moderate and beyond reach, the moment solver's value equals
    worst_case's to 1e-9 of range(c), its dual is a certified lower bound, and its rows (formed on demand)
    are in the set and attain the value."""
    c, nu, rho = case
    _check_against_exact(c, nu, rho, family)


@pytest.mark.parametrize("family", ["kl", "entropy"])
def test_matches_cvxpy_on_small_rows(family: str) -> None:
    rng = np.random.default_rng(5)
    n, B = 6, 5
    nu = rng.dirichlet(np.ones(n), size=B)
    nu[0, :2] = 0.0
    nu[0] /= nu[0].sum()
    c = rng.normal(size=n)
    rho = np.array([0.05, 0.3, 1.0, 0.2, 0.7])
    if family == "kl":
        res = shared_cost_worst_case(c, nu, rho)
    else:
        u = np.full(n, 1.0 / n)
        res = shared_cost_worst_case(c, u, np.maximum(rho + kl_divergence(nu, u), 0.0))
    ref = worst_case_cvxpy(c, nu, rho, family)
    np.testing.assert_allclose(res.value, ref.value, rtol=0, atol=1e-6)
    assert np.sum(res.method == MOMENTS) >= 3  # (a row near its corner may need the exact path)


def test_closed_forms_and_method_codes() -> None:
    c = np.array([0.0, 1.0, 2.0, 2.0])
    nu = np.array([[0.25, 0.25, 0.25, 0.25],  # radius 0: p = m
                   [0.0, 0.0, 0.5, 0.5],  # constant on the support: p = m
                   [0.5, 0.5, 0.0, 0.0],  # radius beyond −log m(argmin) = log 2: the corner
                   [0.1, 0.2, 0.3, 0.4]])  # a tilt
    rho = np.array([0.0, 0.3, 1.0, 0.1])
    res = shared_cost_worst_case(c, nu, rho)
    assert list(res.method) == [PLAIN, PLAIN, CORNER, MOMENTS]
    np.testing.assert_allclose(res.value[:3], [1.25, 2.0, 0.0], atol=1e-14)
    assert res.multiplier[0] == np.inf and res.multiplier[1] == 0.0 and res.multiplier[2] == 0.0
    np.testing.assert_allclose(res.kernel()[:3], [nu[0], nu[1], [1.0, 0.0, 0.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(res.nominal, nu @ c, atol=1e-14)
    const = shared_cost_worst_case(np.full(4, 3.0), nu, rho)
    np.testing.assert_allclose(const.value, 3.0)
    assert np.all(const.method == PLAIN)


def test_rows_the_bound_rejects_go_to_the_exact_solver_and_still_match() -> None:
    """A row whose support sits far above the global minimum has a tiny Z at large β: the relative bound
    fails and the exact path solves it; radii near the corner need large β and escalate the order."""
    rng = np.random.default_rng(2)
    n = 50
    c = np.sort(rng.normal(size=n))
    far = np.zeros(n)
    far[-5:] = rng.dirichlet(np.ones(5))  # support on the five largest costs only
    near = rng.dirichlet(np.ones(n))
    kl_max = -np.log(near[0])
    nu = np.stack([far, far, near, near])
    rho = np.array([1.0, 1.5, kl_max * (1 - 1e-6), kl_max * 0.999])
    res = shared_cost_worst_case(c, nu, rho)
    assert res.method[0] == EXACT or res.method[1] == EXACT
    assert res.order > 26  # escalated
    _check_against_exact(c, nu, rho, "kl")


def test_long_and_large_cost_vectors() -> None:
    """n = 10^6 next states, costs of size 1e6 with a range of 1: still 1e-9 of the range."""
    rng = np.random.default_rng(9)
    n = 1_000_000
    c = 1e6 + rng.random(n)
    nu = np.stack([rng.dirichlet(np.ones(n)), np.full(n, 1.0 / n)])
    rho = np.array([0.2, 0.05])
    res = shared_cost_worst_case(c, nu, rho)
    ref = worst_case(c, nu, rho, "kl")
    np.testing.assert_allclose(res.value, ref.value, rtol=0, atol=MATCH_RTOL)
    assert np.all(res.method == MOMENTS)


def test_warm_start_gives_the_same_answer() -> None:
    rng = np.random.default_rng(4)
    nu = rng.dirichlet(np.full(30, 0.5), size=40)
    c = rng.normal(size=30)
    rho = rng.uniform(0.01, 1.0, size=40)
    cold = shared_cost_worst_case(c, nu, rho)
    warm = shared_cost_worst_case(c + 1e-3 * rng.normal(size=30), nu, rho, warm_multiplier=cold.multiplier)
    ref = worst_case(c + 0.0, nu, rho, "kl")
    np.testing.assert_allclose(cold.value, ref.value, atol=1e-10)
    assert np.all(np.isfinite(warm.value))
    again = shared_cost_worst_case(c, nu, rho, warm_multiplier=warm.multiplier)
    np.testing.assert_allclose(again.value, cold.value, atol=1e-12)


def test_bad_inputs_are_rejected_with_a_named_problem() -> None:
    nu = np.full((2, 3), 1.0 / 3.0)
    with pytest.raises(ValueError, match="c:"):
        shared_cost_worst_case(np.array([0.0, np.nan, 1.0]), nu, np.ones(2))
    with pytest.raises(ValueError, match="base:"):
        shared_cost_worst_case(np.zeros(3), np.full((2, 3), 0.5), np.ones(2))
    with pytest.raises(ValueError, match="base:"):
        shared_cost_worst_case(np.zeros(4), nu, np.ones(2))
    with pytest.raises(ValueError, match="radius:"):
        shared_cost_worst_case(np.zeros(3), nu, np.array([1.0, -1.0]))
    with pytest.raises(ValueError, match="radius:"):
        shared_cost_worst_case(np.zeros(3), nu, np.ones(3))
    with pytest.raises(ValueError, match="z:"):
        scaled_bessel(np.array([-1.0]), 3)
    with pytest.raises(ValueError, match="t:"):
        chebyshev_basis(np.array([2.0]), 3)


def test_entropy_rows_near_the_corner_escalate_with_a_shared_base() -> None:
    """Entropy rows share the uniform base (no matrix product per row); radii approaching log n need large β:
    the order escalates and the rows beyond the largest order, or beyond the bound, are solved exactly."""
    rng = np.random.default_rng(3)
    n = 40
    c = np.sort(rng.normal(size=n))
    nu = rng.dirichlet(np.ones(n), size=8)
    u = np.full(n, 1.0 / n)
    target = np.log(n) * np.array([0.3, 0.5, 0.9, 0.99, 0.999, 0.9999, 1 - 1e-7, 0.97])
    rho = np.maximum(target - kl_divergence(nu, u), 0.0)
    res = shared_cost_worst_case(c, u, np.maximum(rho + kl_divergence(nu, u), 0.0))
    assert res.order > 26 and np.any(res.method == EXACT) and np.any(res.method == MOMENTS)
    _check_against_exact(c, nu, rho, "entropy")
    # a warm start from these multipliers (some very large β) still agrees
    warm = shared_cost_worst_case(c, u, np.maximum(rho + kl_divergence(nu, u), 0.0), warm_multiplier=res.multiplier)
    np.testing.assert_allclose(warm.value, res.value, rtol=0, atol=1e-12 * np.ptp(c))


def test_radius_zero_keeps_a_subnormal_nominal_entry() -> None:
    """At radius 0 the set is {m}: the row is m bit for bit, also when the argmin holds all but a subnormal share
    of m (there −log m* rounds to 0 and a corner test taken first would drop that share), as worst_case does."""
    base = np.array([[1.0, 2.2e-308, 0.0], [0.5, 0.5, 0.0]])
    c = np.array([0.0, 1.0, 2.0])
    res = shared_cost_worst_case(c, base, np.zeros(2))
    np.testing.assert_array_equal(res.kernel(), base)
    np.testing.assert_array_equal(res.kernel()[0], worst_case(c, base[0], 0.0, "kl").p)
