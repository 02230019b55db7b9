"""Tests of are_ref.worst_case: the fast inner problem against its definition (cvxpy), its certificate, its
reduces-to facts, its edge cases and its input validation.

Instance counts (both families together, counted on a full run): 1,440 rows solved by both the fast solver and
cvxpy/CLARABEL in the property test (60 examples × 12 rows per family; ~5 ms each here) and 31 more in named
tests; ~22,600 rows for the fast-only certificate and optimality-condition properties, ~30,000 (row, radius)
pairs for monotonicity, ~7,900 for affine invariance; ~65,000 fast rows in all.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import distributions, stochastic_kernels

from are_ref.entropy import kl_divergence, shannon_entropy
from are_ref.kl_ball import gibbs_tilt as _tilt
from are_ref.kl_ball import newton_moments as _newton_moments
from are_ref.kl_ball import solve_beta as _solve_beta
from are_ref.worst_case import (
    DIVERGENCE_RTOL,
    SET_ATOL,
    WorstCaseResult,
    in_set,
    set_divergence,
    worst_case,
    worst_case_cvxpy,
)

FAMILIES = ("entropy", "kl")
PROPERTY = settings(derandomize=True, deadline=None, max_examples=60)

#: agreement of the fast solver with cvxpy, relative to max(1, range of costs)
CVXPY_RTOL = 1e-7
#: the fast solver's own certificate, relative to max(1, range of costs)
GAP_RTOL = 1e-9


def cost_scale(c: np.ndarray) -> np.ndarray:
    """max(1, range of the costs) per row: the unit of every tolerance below."""
    return np.maximum(1.0, np.ptp(c, axis=-1))


def _definition_rescaled(c: np.ndarray, nu: np.ndarray, r: float, family: str) -> tuple[float, np.ndarray]:
    """The set's definition as a CLARABEL program with the divergence constraint divided by the radius.

    Used only where :func:`worst_case_cvxpy` raises SolverError: CLARABEL stalls ("InsufficientProgress") on
    some valid instances, e.g. kl, ν uniform on 89 categories, ρ = 8.8e-4; the same constraint divided by ρ
    solves. Returns (value, p).
    """
    import cvxpy as cp

    n = c.size
    p = cp.Variable(n, nonneg=True)
    cs = (c - c.min()) / max(float(np.ptp(c)), 1e-300)
    if family == "entropy":
        h = float(shannon_entropy(nu))
        div = h - cp.sum(cp.entr(p))
    else:
        s = np.flatnonzero(nu > 0)
        div = cp.sum(cp.rel_entr(p[s], nu[s]))
    cons = [cp.sum(p) == 1, div / r <= 1.0]
    if family == "kl" and np.any(nu == 0):
        cons.append(p[np.flatnonzero(nu == 0)] == 0)
    prob = cp.Problem(cp.Minimize(cs @ p), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11, max_iter=400)
    pv = np.clip(np.asarray(p.value, dtype=np.float64), 0.0, None)
    return float(c.min() + np.ptp(c) * prob.value), pv / pv.sum()


def solve_cvxpy(c: np.ndarray, nu: np.ndarray, r: np.ndarray, family: str) -> WorstCaseResult:
    """:func:`worst_case_cvxpy` row by row on (B, n) inputs; the rescaled program where CLARABEL fails."""
    import cvxpy as cp

    c2 = np.atleast_2d(c)
    nu2 = np.broadcast_to(nu, c2.shape)
    r2 = np.broadcast_to(r, c2.shape[:1])
    values, ps = np.empty(c2.shape[0]), np.empty(c2.shape)
    with warnings.catch_warnings():
        # CLARABEL flags "inaccurate" when it stops at its tight 1e-11 tolerances; the values are checked
        warnings.simplefilter("ignore", UserWarning)
        for b in range(c2.shape[0]):
            try:
                row = worst_case_cvxpy(c2[b], nu2[b], r2[b], family)
                values[b], ps[b] = row.value, row.p
            except cp.error.SolverError:
                values[b], ps[b] = _definition_rescaled(c2[b], nu2[b], float(r2[b]), family)
    slack = r2 - set_divergence(ps, nu2, family)
    nan = np.full_like(values, np.nan)
    return WorstCaseResult(value=values, p=ps, dual=values, multiplier=nan, slack=slack)


# ------------------------------------------------------------------------------------------------------------
# Strategies: valid batches only
# ------------------------------------------------------------------------------------------------------------


def _costs(rng: np.random.Generator, kind: str, shape: tuple[int, ...]) -> np.ndarray:
    if kind == "ties":  # small integers: many ties in the argmin
        return rng.integers(-2, 3, size=shape).astype(np.float64)
    if kind == "scaled":  # normal costs on a scale from 1e-3 to 1e3
        return rng.normal(size=shape) * 10.0 ** rng.uniform(-3, 3)
    if kind == "shifted":  # unit costs far from 0
        return rng.uniform(0, 1, size=shape) + rng.choice([-1e6, 1e3, 1e6])
    return rng.uniform(-1, 1, size=shape)


def _nominal_rows(rng: np.random.Generator, b: int, n: int) -> np.ndarray:
    """b distributions of length n: dense, sparse, point-mass, uniform or skewed (entries down to ~e^-10/n).

    No entry is positive and below ~1e-6: CLARABEL cannot represent rel_entr(p, 1e-300) accurately (it fails
    or stops 1e-3 off), so the comparison with cvxpy draws its nominal rows here; the fast-only properties use
    :func:`strategies.stochastic_kernels`, whose rows may hold entries like 1e-300.
    """
    rows = np.empty((b, n))
    for i, kind in enumerate(rng.integers(0, 5, size=b)):
        if kind == 0:  # point mass
            rows[i] = 0.0
            rows[i, rng.integers(n)] = 1.0
            continue
        if kind == 1:
            rows[i] = 1.0 / n
            continue
        w = rng.uniform(0.01, 1.0, size=n) if kind != 4 else np.exp(rng.uniform(-10.0, 0.0, size=n))
        if kind == 3:  # sparse
            w[rng.random(n) < 0.5] = 0.0
            if not np.any(w > 0):
                w[rng.integers(n)] = 1.0
        rows[i] = w / w.sum()
    return rows


@st.composite
def batches(
    draw: st.DrawFn,
    rows: int | None = None,
    max_rows: int = 256,
    max_n: int = 100,
    min_radius: float = 1e-4,
    with_zero: bool = False,
    solver_friendly: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(costs (B, n), nominal (B, n), radius (B,)): one n per batch, 1 ≤ n ≤ max_n.

    Costs are uniform, integer (ties), scaled normal or shifted by up to 1e6; nominal rows are a mixture of
    dense, sparse, point-mass and uniform distributions (:func:`strategies.stochastic_kernels`, or
    :func:`_nominal_rows` if ``solver_friendly``); radii are log-uniform in [min_radius, 5], with large radii
    (10, 50: beyond the reach of most sets) and, if ``with_zero``, exact zeros mixed in.
    """
    n = draw(st.integers(1, max_n))
    b = rows if rows is not None else draw(st.integers(1, max_rows))
    kind = draw(st.sampled_from(["uniform", "ties", "scaled", "shifted"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    costs = _costs(rng, kind, (b, n))
    nominal = _nominal_rows(rng, b, n) if solver_friendly else draw(stochastic_kernels(shape=(b,), n=n))
    radius = np.exp(rng.uniform(np.log(min_radius), np.log(5.0), size=b))
    special = rng.random(b)
    radius[special < 0.1] = rng.choice([10.0, 50.0], size=int(np.sum(special < 0.1)))
    if with_zero:
        radius[special > 0.9] = 0.0
    return costs, nominal, radius


@st.composite
def single_instances(draw: st.DrawFn, max_n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """(costs (n,), nominal (n,)) with costs drawn element-wise by Hypothesis."""
    n = draw(st.integers(1, max_n))
    costs = np.array(draw(st.lists(st.floats(-10.0, 10.0), min_size=n, max_size=n)), dtype=np.float64)
    return costs, draw(distributions(n))


# ------------------------------------------------------------------------------------------------------------
# The fast solver against the definition
# ------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("family", FAMILIES)
@given(batch=batches(rows=12, solver_friendly=True))
@PROPERTY
def test_fast_matches_cvxpy(family: str, batch: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Property: the fast worst case equals the convex program's optimum to 1e-7·max(1, range(c)), and the
    fast dual bound obeys weak duality at cvxpy's minimiser p': dual ≤ c·p' + λ·(D(p') − r), which holds for
    every p' in Δ(supp m) whether or not CLARABEL left it slightly outside the set."""
    c, nu, r = batch
    fast = worst_case(c, nu, r, family)
    ref = solve_cvxpy(c, nu, r, family)
    scale = cost_scale(c)
    err = np.abs(fast.value - ref.value) / scale
    i = int(np.argmax(err))
    assert np.all(err <= CVXPY_RTOL), (err[i], r[i], fast.value[i], ref.value[i])
    lam = np.where(np.isfinite(fast.multiplier), fast.multiplier, 0.0)
    with np.errstate(invalid="ignore"):  # 0·inf where p' strays off the support and λ = 0
        lagrangian = np.sum(c * ref.p, axis=1) - np.where(lam > 0, lam * ref.slack, 0.0)
    excess = (fast.dual - lagrangian) / scale
    i = int(np.argmax(excess))
    assert np.all(excess <= 1e-9), (excess[i], r[i], fast.dual[i], lagrangian[i], ref.slack[i])


@pytest.mark.parametrize("tiny", [1e-300, 5e-324])
@given(c=st.lists(st.floats(-10.0, 10.0), min_size=2, max_size=2), log_r=st.floats(-8.0, 2.0))
@settings(derandomize=True, deadline=None, max_examples=60)
def test_kl_tiny_nominal_entry(tiny: float, c: list[float], log_r: float) -> None:
    """Property: a nominal entry of 1e-300 or the smallest subnormal 5e-324 (where CLARABEL fails) is handled:
    on a two-point support the worst case is p = (p₀, 1 − p₀) with KL(p ‖ ν) = r, found here independently by
    scipy's brentq. (Regression: p = m·e^{log(p/m)} overflowed to nan for subnormal m.)"""
    from scipy.optimize import brentq

    costs = np.array([*c, -50.0])  # the third category is off the support: never used
    nu = np.array([tiny, 1.0, 0.0])
    r = float(np.exp(log_r))
    res = worst_case(costs, nu, r, "kl")
    assert res.p[2] == 0.0
    if costs[0] >= costs[1]:  # the cheap category is the likely one: p = ν
        assert res.value == pytest.approx(costs[1], abs=1e-12)
        return

    def excess(p0: float) -> float:
        return p0 * (np.log(p0) - np.log(tiny)) + (1 - p0) * np.log1p(-p0) - r

    p0 = brentq(excess, 1e-300, 1.0 - 1e-16 if excess(1.0 - 1e-16) > 0 else 1.0, xtol=1e-300, rtol=1e-15)
    expected = costs[0] * p0 + costs[1] * (1 - p0)
    assert res.value == pytest.approx(expected, abs=1e-10 * max(1.0, costs[1] - costs[0]))
    assert abs(res.gap) <= GAP_RTOL * max(1.0, costs[1] - costs[0])


@pytest.mark.parametrize("family", FAMILIES)
@given(batch=batches(min_radius=1e-12, with_zero=True))
@PROPERTY
def test_certificate(family: str, batch: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Property: p is on the simplex and in the set (by the definition of the set), its slack is ≥ −1e-9, the
    dual bound closes the gap to 1e-9·max(1, range(c)) and value = c·p."""
    c, nu, r = batch
    res = worst_case(c, nu, r, family)
    scale = cost_scale(c)
    assert res.value.shape == res.dual.shape == res.slack.shape == res.multiplier.shape == r.shape
    assert np.all(res.p >= 0.0)
    np.testing.assert_allclose(res.p.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.all(in_set(res.p, nu, r, family))
    assert np.all(res.slack >= -1e-9)
    # the slack is the definition's: radius − divergence of p
    np.testing.assert_allclose(res.slack, r - set_divergence(res.p, nu, family), rtol=0, atol=1e-9)
    assert np.all(np.abs(res.gap) <= GAP_RTOL * scale)
    assert np.all(np.abs(res.value - np.sum(res.p * c, axis=1)) <= 1e-12 * scale + 1e-15 * np.abs(c).max())
    assert np.all(res.multiplier >= 0.0)


@pytest.mark.parametrize("family", FAMILIES)
@given(batch=batches(min_radius=1e-6))
@PROPERTY
def test_optimality_conditions(family: str, batch: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Property: complementarity (λ > 0 only where the divergence constraint is tight, to 1e-9 relative to the
    radius) and stationarity (log(p/m) + c/λ constant on the support of p, m the base measure of the set)."""
    c, nu, r = batch
    res = worst_case(c, nu, r, family)
    lam = res.multiplier
    tight = np.abs(res.slack) <= 1e-9 * np.maximum(1.0, r)
    assert np.all(tight | (lam == 0.0))
    base = nu if family == "kl" else np.full_like(nu, 1.0 / nu.shape[1])
    inner = np.isfinite(lam) & (lam > 0)
    for i in np.flatnonzero(inner):
        on = res.p[i] > 1e-250
        z = np.log(res.p[i, on] / base[i, on]) + c[i, on] / lam[i]
        bound = 1e-9 * max(1.0, float(np.max(np.abs(c[i] - c[i].min()) / lam[i])))
        assert np.ptp(z) <= bound, (i, np.ptp(z))


@pytest.mark.parametrize("family", FAMILIES)
@given(batch=batches(max_rows=64, min_radius=1e-8))
@PROPERTY
def test_monotone_in_radius(family: str, batch: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Property: for each (c, ν), the worst-case value is non-increasing as the radius grows (the sets are
    nested), checked on 8 radii from 0 to 50 per row."""
    c, nu, _ = batch
    radii = np.array([0.0, 1e-8, 1e-4, 0.01, 0.1, 1.0, 5.0, 50.0])
    res = worst_case(c[:, None, :], nu[:, None, :], radii, family)
    assert res.value.shape == (c.shape[0], radii.size)
    steps = np.diff(res.value, axis=1)
    assert np.all(steps <= 1e-10 * cost_scale(c)[:, None])


@pytest.mark.parametrize("family", FAMILIES)
@given(
    batch=batches(max_rows=64, min_radius=1e-6, with_zero=True),
    a=st.floats(1e-3, 1e3),
    b=st.sampled_from([0.0, -3.5, 1e6, -1e6]),
)
@PROPERTY
def test_affine_invariance(
    family: str, batch: tuple[np.ndarray, np.ndarray, np.ndarray], a: float, b: float
) -> None:
    """Property: value(a·c + b) = a·value(c) + b for a > 0, and the minimiser is unchanged up to the digits that
    forming a·c + b in float64 loses (:func:`affine_rounding_atol`)."""
    c, nu, r = batch
    base = worst_case(c, nu, r, family)
    moved = worst_case(a * c + b, nu, r, family)
    scale = a * cost_scale(c) + 1e-15 * (abs(b) + a * np.abs(c).max())
    assert np.all(np.abs(moved.value - (a * base.value + b)) <= 1e-9 * np.maximum(scale, 1.0 if b else scale))
    excess = np.abs(moved.p - base.p) - (1e-6 + affine_rounding_atol(c, base, a, b))
    assert np.all(excess <= 0), f"p moved {excess.max():.3g} beyond 1e-6 + the rounding bound"


def affine_rounding_atol(c: np.ndarray, base: WorstCaseResult, a: float, b: float) -> np.ndarray:
    """Per-entry bound on how far the minimiser moves because a·c + b is rounded (first order in the rounding).

    Forming a·cⱼ + b and subtracting its minimum in float64 perturbs each cost by at most
    2u(|b| + a‖c‖∞) (u = 2⁻⁵³), i.e. by ε = 2u(|b| + a‖c‖∞)/a in the units of c. The minimiser is the tilt
    pⱼ ∝ mⱼ e^{−βcⱼ} (β = 1/λ) at the fixed radius KL(p ‖ m) = r, so a perturbation δ moves it by
    d log pⱼ = −β(δⱼ − E_p δ) − (cⱼ − E_p c) dβ with dβ = −β Cov_p(c, δ) / Var_p(c) (from d KL = 0, using
    ∂KL/∂β = β Var_p(c) and ∂KL/∂δ = β² Cov_p(c, ·)); with |Cov_p(c, δ)| ≤ sd_p(c)‖δ‖∞ this gives
    |dpⱼ| ≤ pⱼ β ε (2 + |cⱼ − E_p c| / sd_p(c)). Rows at radius 0 (λ = ∞: p = m whatever c) and at the corner
    (λ = 0: uniform on the argmin set) do not move.
    """
    eps = np.finfo(np.float64).eps * (abs(b) + a * np.abs(c).max(axis=-1, keepdims=True)) / a
    p = base.p
    lam = np.asarray(base.multiplier)[..., None]
    beta = np.where((lam > 0) & np.isfinite(lam), 1.0 / np.where(lam > 0, lam, 1.0), 0.0)
    mean = np.sum(p * c, axis=-1, keepdims=True)
    sd = np.sqrt(np.maximum(np.sum(p * (c - mean) ** 2, axis=-1, keepdims=True), 0.0))
    ratio = np.abs(c - mean) / np.where(sd > 0, sd, np.inf)
    return p * beta * eps * (2.0 + ratio)


@pytest.mark.parametrize("family", FAMILIES)
@given(instance=single_instances())
@settings(derandomize=True, deadline=None, max_examples=100)
def test_bounds_on_value(family: str, instance: tuple[np.ndarray, np.ndarray]) -> None:
    """Property: min c (over the support of ν for kl) ≤ value ≤ c·ν whenever ν is in the set, i.e. always for
    kl and, for entropy, at every radius (ν itself has H(ν) − H(ν) = 0)."""
    c, nu = instance
    for r in (0.0, 0.05, 1.0):
        res = worst_case(c, nu, r, family)
        lo = c[nu > 0].min() if family == "kl" else c.min()
        assert lo - 1e-9 * cost_scale(c) <= res.value <= float(c @ nu) + 1e-9 * cost_scale(c)


# ------------------------------------------------------------------------------------------------------------
# Radius 0: the reduces-to facts (CLARABEL is not accurate there, so no cvxpy)
# ------------------------------------------------------------------------------------------------------------


@given(batch=batches(max_rows=64))
@PROPERTY
def test_kl_radius_zero_is_nominal(batch: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Property: kl at radius 0 returns the nominal exactly (p = ν bit for bit, value = c·ν, gap 0)."""
    c, nu, _ = batch
    res = worst_case(c, nu, 0.0, "kl")
    np.testing.assert_array_equal(res.p, nu)
    scale = cost_scale(c).max()
    np.testing.assert_allclose(res.value, np.sum(c * nu, axis=1), rtol=1e-13, atol=1e-13 * scale)
    np.testing.assert_array_equal(res.gap, 0.0)
    np.testing.assert_array_equal(res.slack, 0.0)


@given(c=st.integers(1, 150).flatmap(lambda n: st.lists(st.floats(-1e3, 1e3), min_size=n, max_size=n)))
@settings(derandomize=True, deadline=None, max_examples=150)
def test_entropy_radius_zero_uniform_nominal_is_uniform(c: list[float]) -> None:
    """Property: entropy at radius 0 with ν uniform returns the uniform distribution (the set is {u}: no p has
    more entropy than log n), for every n up to 150."""
    costs = np.array(c)
    n = costs.size
    u = np.full(n, 1.0 / n)
    res = worst_case(costs, u, 0.0, "entropy")
    np.testing.assert_allclose(res.p, u, rtol=0, atol=1e-14)
    assert abs(res.value - costs.mean()) <= 1e-12 * max(1.0, float(np.abs(costs).max()))


def test_entropy_radius_zero_is_not_anchored() -> None:
    """Eq. 8 at ρ = 0 admits every p with H(p) ≥ H(ν), e.g. the permutation of ν that favours low costs: the
    value lies strictly below c·ν (formulation.md, "not anchored")."""
    nu = np.array([0.7, 0.2, 0.1])
    c = np.array([3.0, 2.0, 1.0])
    permuted = nu[::-1]
    assert in_set(permuted, nu, 0.0, "entropy")
    res = worst_case(c, nu, 0.0, "entropy")
    assert res.value <= c @ permuted + 1e-12  # 1.4
    assert res.value < c @ nu - 0.5  # c·ν = 2.6
    assert in_set(res.p, nu, 0.0, "entropy")
    # and the kl set at radius 0 is anchored
    assert worst_case(c, nu, 0.0, "kl").value == pytest.approx(2.6, abs=1e-15)


def test_entropy_radius_zero_matches_cvxpy_on_permutation_example() -> None:
    """The example above against the definition (its entropy radius log 3 − H(ν) is far from 0, so CLARABEL is
    accurate there)."""
    nu = np.array([0.7, 0.2, 0.1])
    c = np.array([3.0, 2.0, 1.0])
    fast = worst_case(c, nu, 0.0, "entropy")
    ref = solve_cvxpy(c, nu, np.array(0.0), "entropy")
    assert abs(fast.value - ref.value) <= 1e-8


# ------------------------------------------------------------------------------------------------------------
# Edge cases
# ------------------------------------------------------------------------------------------------------------


def test_ties_in_argmin() -> None:
    """A tied argmin, reachable: entropy puts the uniform distribution on the argmin set, kl the nominal
    restricted to it; the multiplier is 0 (slack constraint) and the gap is 0."""
    c = np.array([0.0, 1.0, 0.0, 2.0])
    nu = np.array([0.1, 0.4, 0.3, 0.2])
    ent = worst_case(c, nu, 10.0, "entropy")
    np.testing.assert_allclose(ent.p, [0.5, 0.0, 0.5, 0.0], rtol=0, atol=1e-15)
    kl = worst_case(c, nu, 10.0, "kl")
    np.testing.assert_allclose(kl.p, [0.25, 0.0, 0.75, 0.0], rtol=0, atol=1e-15)
    for res in (ent, kl):
        assert res.value == 0.0 and res.multiplier == 0.0 and res.gap == 0.0 and res.slack > 0
    # exactly at the reach of the kl set: KL(ν|argmin ‖ ν) = −log 0.4
    edge = worst_case(c, nu, -np.log(0.4), "kl")
    np.testing.assert_allclose(edge.p, [0.25, 0.0, 0.75, 0.0], rtol=0, atol=1e-12)
    # just inside: the tilt keeps the tie (equal costs get equal likelihood ratios)
    inside = worst_case(c, nu, 0.5, "kl")
    assert inside.p[2] / inside.p[0] == pytest.approx(3.0, rel=1e-12)
    assert inside.value > 0 and abs(inside.slack) <= 1e-11


@pytest.mark.parametrize("radius", [0.0, 1e-3, 0.5, 100.0])
def test_point_mass_nominal(radius: float) -> None:
    """A point-mass ν: the kl set is {ν} at every radius; the entropy set is the whole simplex (H(ν) = 0)."""
    c = np.array([2.0, -1.0, 5.0, 0.5])
    nu = np.array([0.0, 0.0, 1.0, 0.0])
    kl = worst_case(c, nu, radius, "kl")
    np.testing.assert_array_equal(kl.p, nu)
    assert kl.value == 5.0 and kl.gap == 0.0
    ent = worst_case(c, nu, radius, "entropy")
    np.testing.assert_allclose(ent.p, [0.0, 1.0, 0.0, 0.0], rtol=0, atol=1e-15)
    assert ent.value == -1.0 and ent.gap == 0.0


def test_zero_nominal_entries() -> None:
    """kl never puts mass where ν has none, however cheap; entropy may (Eq. 8 is not support-preserving)."""
    c = np.array([1.0, 1.0, -100.0, 2.0])
    nu = np.array([0.5, 0.25, 0.0, 0.25])
    for r in (0.0, 1e-6, 0.3, 1e3):
        kl = worst_case(c, nu, r, "kl")
        assert kl.p[2] == 0.0
        assert kl.value >= 1.0 - 1e-12
        assert kl_divergence(kl.p, nu) <= r + 1e-9
    ent = worst_case(c, nu, 0.0, "entropy")
    assert ent.p[2] > 0.0
    assert ent.value < 0.0
    assert in_set(ent.p, nu, 0.0, "entropy")


@pytest.mark.parametrize("family", FAMILIES)
def test_zero_nominal_entries_against_cvxpy(family: str) -> None:
    """The example above with a positive radius against the definition."""
    c = np.array([1.0, 1.0, -100.0, 2.0, 0.5])
    nu = np.array([0.5, 0.2, 0.0, 0.2, 0.1])
    r = np.array([1e-3, 0.1, 1.0])
    fast = worst_case(np.broadcast_to(c, (3, 5)), nu, r, family)
    ref = solve_cvxpy(np.broadcast_to(c, (3, 5)), np.broadcast_to(nu, (3, 5)), r, family)
    np.testing.assert_allclose(fast.value, ref.value, rtol=0, atol=CVXPY_RTOL * np.ptp(c))


def test_radius_beyond_reach() -> None:
    """Beyond the set's reach the worst case is the minimum cost: over supp(ν) for kl (reach −log ν(argmin)),
    over all categories for entropy (reach: H(ν) − log |argmin|)."""
    c = np.array([3.0, 0.0, 1.0, -2.0])
    nu = np.array([0.1, 0.6, 0.3, 0.0])
    kl = worst_case(c, nu, -np.log(0.6) + 1e-9, "kl")
    assert kl.value == 0.0 and kl.p[1] == 1.0 and kl.multiplier == 0.0
    ent = worst_case(c, nu, float(shannon_entropy(nu)), "entropy")
    assert ent.value == -2.0 and ent.p[3] == 1.0 and ent.multiplier == 0.0
    # just short of the reach, the value is above the minimum
    assert worst_case(c, nu, -np.log(0.6) - 1e-3, "kl").value > 0.0
    assert worst_case(c, nu, float(shannon_entropy(nu)) - 1e-3, "entropy").value > -2.0


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("radius", [0.0, 0.1, 10.0])
def test_constant_costs(family: str, radius: float) -> None:
    """Constant costs: value = the constant, p = the set's base (ν for kl, uniform for entropy), λ = 0."""
    c = np.full(5, 7.25)
    nu = np.array([0.1, 0.2, 0.3, 0.4, 0.0])
    res = worst_case(c, nu, radius, family)
    assert res.value == 7.25 and res.dual == 7.25 and res.multiplier == 0.0
    expected = nu if family == "kl" else np.full(5, 0.2)
    np.testing.assert_allclose(res.p, expected, rtol=0, atol=1e-15)
    assert in_set(res.p, nu, radius, family)


def test_constant_costs_on_the_support() -> None:
    """kl: costs constant on supp(ν) but lower elsewhere are constant for the set; p = ν."""
    res = worst_case([1.0, -5.0, 1.0], [0.5, 0.0, 0.5], 2.0, "kl")
    np.testing.assert_array_equal(res.p, [0.5, 0.0, 0.5])
    assert res.value == 1.0 and res.gap == 0.0


@pytest.mark.parametrize("family", FAMILIES)
def test_large_costs(family: str) -> None:
    """Costs of size 1e6 and costs shifted by 1e6 are solved as accurately as unit costs (relative to their
    range), and agree with cvxpy."""
    rng = np.random.default_rng(11)
    c = rng.uniform(0, 1, size=(6, 20))
    nu = rng.dirichlet(np.ones(20), size=6)
    r = np.array([1e-4, 1e-3, 0.01, 0.1, 1.0, 3.0])
    unit = worst_case(c, nu, r, family)
    big = worst_case(1e6 * c, nu, r, family)
    shifted = worst_case(c + 1e6, nu, r, family)
    np.testing.assert_allclose(big.value, 1e6 * unit.value, rtol=1e-12, atol=0)
    np.testing.assert_allclose(shifted.value, unit.value + 1e6, rtol=0, atol=1e-9)
    assert np.all(np.abs(big.gap) <= GAP_RTOL * 1e6)
    assert np.all(np.abs(shifted.gap) <= GAP_RTOL)
    ref = solve_cvxpy(1e6 * c, nu, r, family)
    np.testing.assert_allclose(big.value, ref.value, rtol=0, atol=CVXPY_RTOL * 1e6)
    ref = solve_cvxpy(c + 1e6, nu, r, family)
    np.testing.assert_allclose(shifted.value, ref.value, rtol=0, atol=CVXPY_RTOL)


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("radius", [0.0, 0.3, 100.0])
def test_single_category(family: str, radius: float) -> None:
    """n = 1: the set is {(1,)} and the value is the only cost."""
    res = worst_case([[-4.5], [2.0]], [[1.0]], radius, family)
    np.testing.assert_array_equal(res.p, [[1.0], [1.0]])
    np.testing.assert_array_equal(res.value, [-4.5, 2.0])
    np.testing.assert_array_equal(res.gap, [0.0, 0.0])


@pytest.mark.parametrize("family", FAMILIES)
def test_batch_shapes_and_broadcasting(family: str) -> None:
    """Leading shapes (2, 3) come back as (2, 3); radius (3,) and a single nominal row broadcast; each entry
    is the solve of its own row."""
    rng = np.random.default_rng(3)
    c = rng.normal(size=(2, 3, 6))
    nu = rng.dirichlet(np.ones(6))
    r = np.array([0.0, 0.1, 1.0])
    res = worst_case(c, nu, r, family)
    assert res.value.shape == res.dual.shape == res.slack.shape == res.multiplier.shape == (2, 3)
    assert res.p.shape == (2, 3, 6) and res.gap.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            one = worst_case(c[i, j], nu, r[j], family)
            assert one.value.shape == () and one.p.shape == (6,)
            assert res.value[i, j] == pytest.approx(float(one.value), abs=1e-14)
            np.testing.assert_allclose(res.p[i, j], one.p, rtol=0, atol=1e-14)
    # nominal (3, n) against costs (2, 3, n), scalar radius
    nus = rng.dirichlet(np.ones(6), size=3)
    res2 = worst_case(c, nus, 0.2, family)
    assert res2.value.shape == (2, 3)
    assert res2.value[1, 2] == pytest.approx(float(worst_case(c[1, 2], nus[2], 0.2, family).value), abs=1e-14)
    # one cost row against a batch of radii (radius sets the batch shape)
    res3 = worst_case(c[0, 0], nu, np.array([[0.1], [0.2]]), family)
    assert res3.value.shape == (2, 1) and res3.p.shape == (2, 1, 6)
    # an empty batch
    empty = worst_case(np.zeros((0, 4)), np.full(4, 0.25), 0.1, family)
    assert empty.value.shape == (0,) and empty.p.shape == (0, 4)


def test_cvxpy_solver_switch() -> None:
    """solver="cvxpy" routes to the definition and returns the same record."""
    c = np.array([0.3, -0.2, 1.0])
    nu = np.array([0.2, 0.5, 0.3])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # CLARABEL's "inaccurate" at its 1e-11 tolerances
        a = worst_case(c, nu, 0.2, "kl", solver="cvxpy")
    b = worst_case(c, nu, 0.2, "kl")
    assert isinstance(a, WorstCaseResult)
    assert a.value.shape == () and a.p.shape == (3,)
    assert abs(a.value - b.value) <= 1e-8


def test_set_divergence_and_in_set() -> None:
    """The set's definition: entropy H(ν) − H(p), kl KL(p ‖ ν); membership on the simplex with tolerance."""
    nu = np.array([0.5, 0.5, 0.0])
    p = np.array([0.25, 0.25, 0.5])
    assert set_divergence(p, nu, "entropy") == pytest.approx(np.log(2) - 1.5 * np.log(2), abs=1e-15)
    assert set_divergence(p, nu, "kl") == np.inf
    q = np.array([0.25, 0.75, 0.0])
    assert set_divergence(q, nu, "kl") == pytest.approx(0.25 * np.log(0.5) + 0.75 * np.log(1.5), abs=1e-15)
    assert in_set(p, nu, 0.0, "entropy")  # more entropic than ν
    assert not in_set(p, nu, 1e3, "kl")  # off the support
    assert not in_set(np.array([0.3, 0.3, 0.3]), nu, 10.0, "entropy")  # off the simplex
    assert not in_set(np.array([-0.1, 1.1, 0.0]), nu, 10.0, "entropy")
    kl_q = float(set_divergence(q, nu, "kl"))
    assert in_set(q, nu, kl_q, "kl") and not in_set(q, nu, kl_q - 1e-6, "kl")
    np.testing.assert_array_equal(in_set(np.stack([p, q]), nu, [0.0, 0.0], "entropy"), [True, False])
    with pytest.raises(ValueError, match="unknown uncertainty family"):
        set_divergence(p, nu, "tv")


def test_divergence_accuracy_constant() -> None:
    """The documented accuracy of the returned p's divergence: |D(p) − r| ≤ DIVERGENCE_RTOL·r where the
    constraint is tight."""
    rng = np.random.default_rng(5)
    c = rng.normal(size=(500, 30))
    nu = rng.dirichlet(np.ones(30), size=500)
    r = np.exp(rng.uniform(np.log(1e-8), np.log(1.0), size=500))
    res = worst_case(c, nu, r, "kl")
    tight = res.multiplier > 0
    assert tight.all()
    # the slack is computed by a different formula from the solver's, so allow a few ulps of the divergence
    assert np.all(np.abs(res.slack) <= 10 * DIVERGENCE_RTOL * r + 1e-15)


# ------------------------------------------------------------------------------------------------------------
# Bad inputs: every ValueError path
# ------------------------------------------------------------------------------------------------------------

GOOD_C = np.array([1.0, 2.0, 3.0])
GOOD_NU = np.array([0.2, 0.3, 0.5])


@pytest.mark.parametrize("fn", [worst_case, worst_case_cvxpy])
@pytest.mark.parametrize(
    ("costs", "nominal", "radius", "family", "message"),
    [
        (np.array([1.0, np.nan, 3.0]), GOOD_NU, 0.1, "kl", r"costs has a non-finite entry at index \(1,\)"),
        (np.array([[1.0, 2, 3], [0, 0, np.inf]]), GOOD_NU, 0.1, "kl", r"non-finite entry at index \(1, 2\)"),
        (np.array([1.0, -np.inf, 3.0]), GOOD_NU, 0.1, "entropy", "costs has a non-finite entry"),
        (GOOD_C, np.array([0.5, -0.1, 0.6]), 0.1, "kl", r"nominal has a negative .* at index \(1,\)"),
        (GOOD_C, np.array([0.5, np.nan, 0.5]), 0.1, "kl", "nominal has a negative or non-finite entry"),
        (GOOD_C, np.array([[0.2, 0.3, 0.5], [0.2, 0.3, 0.6]]), 0.1, "kl", r"row \(1,\) sums to .*1\.1"),
        (GOOD_C, np.array([0.2, 0.3, 0.4]), 0.1, "entropy", r"nominal row \(0,\) sums to .*0\.9"),
        (GOOD_C, GOOD_NU, -0.1, "kl", "radius must be finite and ≥ 0"),
        (GOOD_C, GOOD_NU, np.array([0.1, -1e-12]).reshape(2, 1)[:, 0], "kl", "radius must be finite"),
        (GOOD_C, GOOD_NU, np.nan, "entropy", "radius must be finite"),
        (GOOD_C, GOOD_NU, np.inf, "kl", "radius must be finite"),
        (GOOD_C, np.array([0.5, 0.5]), 0.1, "kl", "costs have 3 categories but nominal has 2"),
        (np.float64(1.0), np.array([1.0]), 0.1, "kl", "category axis"),
        (np.zeros((2, 0)), np.zeros(0), 0.1, "kl", r"empty \(n = 0\)"),
        (np.zeros((2, 3)), np.full((3, 3), 1 / 3), 0.1, "kl", "batch shapes do not broadcast"),
        (np.zeros((2, 3)), GOOD_NU, np.array([0.1, 0.2, 0.3]), "kl", "batch shapes do not broadcast"),
        (GOOD_C, GOOD_NU, 0.1, "tv", "unknown uncertainty family 'tv'"),
    ],
)
def test_bad_inputs(fn, costs, nominal, radius, family, message) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=message):
        fn(costs, nominal, radius, family)


def test_unknown_solver() -> None:
    with pytest.raises(ValueError, match=re.escape("unknown solver 'scipy': expected 'fast' or 'cvxpy'")):
        worst_case(GOOD_C, GOOD_NU, 0.1, "kl", solver="scipy")


def test_nominal_tolerance_is_set_atol() -> None:
    """Rows within SET_ATOL of summing to 1 are accepted; just beyond it they are not."""
    nu = GOOD_NU.copy()
    nu[0] += 0.5 * SET_ATOL
    worst_case(GOOD_C, nu, 0.1, "kl")
    nu[0] += 2 * SET_ATOL
    with pytest.raises(ValueError, match="not 1"):
        worst_case(GOOD_C, nu, 0.1, "kl")


def test_regression_newton_unsettled_row_stays_in_the_set() -> None:
    """Found by the audit (proofs_check): Newton did not settle on this row and the last iterate was returned,
    outside the set (KL 5.07 > ρ). cvxpy/CLARABEL gives p ≈ (0.912, 0.088)."""
    c = np.array([1.15528909, 0.61704371])
    nu = np.array([0.99548369, 0.00451631])
    res = worst_case(c, nu, 0.18125292, "kl")
    ref = worst_case_cvxpy(c, nu, 0.18125292, "kl")
    assert res.slack >= -1e-9
    assert abs(float(res.value) - float(ref.value)) < 1e-7
    assert abs(float(res.gap)) < 1e-9


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 60), log_r_lo=st.floats(-12.0, -1.0))
@settings(derandomize=True, deadline=None, max_examples=40)
def test_moment_newton_matches_bracketed_newton(seed: int, n: int, log_r_lo: float) -> None:
    """Property: the fast path (:func:`_newton_moments`, β from the tilt's moments) and the reference path
    (:func:`_solve_beta` with the cancellation-free tilt) find the same β and p on every row the fast path
    accepts; the rows it declines are those where its divergence would cancel (tiny radii), never silently
    wrong ones, and its divergence D = −β E_p c − log Z equals KL(p ‖ m) computed from p."""
    rng = np.random.default_rng(seed)
    B = 64
    c = rng.normal(size=(B, n))
    m = rng.dirichlet(np.full(n, 0.5), size=B)
    m = np.maximum(m, 1e-12)
    m /= m.sum(axis=1, keepdims=True)
    r = np.exp(rng.uniform(log_r_lo, np.log(2.0), size=B))
    cs = (c - c.min(axis=1, keepdims=True)) / np.ptp(c, axis=1, keepdims=True)
    kl_max = -np.log(np.sum(np.where(cs == 0.0, m, 0.0), axis=1))
    inside = r < kl_max
    cs, m, r = cs[inside], m[inside], r[inside]
    if r.size == 0:
        return
    beta, p, _, mean, d, done = _newton_moments(cs, m, r)
    supp = m > 0
    ref_beta = _solve_beta(cs, np.log(m), supp, r)
    ref_p, _, _, _ = _tilt(cs, np.log(m), supp, ref_beta, need_var=False)
    assert np.all(np.abs(beta[done] - ref_beta[done]) <= 1e-8 * ref_beta[done])
    assert np.allclose(p[done], ref_p[done], rtol=0, atol=1e-10)
    assert np.allclose(mean[done], np.sum(ref_p[done] * cs[done], axis=1), rtol=0, atol=1e-10)
    assert np.all(np.abs(d[done] - kl_divergence(p[done], m[done])) <= 1e-9 * r[done] + 1e-15)
    # every row declined is one whose divergence cancels: its rounding bound 4ε(β E_p c + |log Z| + D) is, at the
    # reference solution, within a factor 10 of the acceptance threshold 0.01·DIVERGENCE_RTOL·r (or beyond it)
    no = ~done
    z = np.sum(m[no] * np.exp(-ref_beta[no, None] * cs[no]), axis=1)
    mu = np.sum(ref_p[no] * cs[no], axis=1)
    rounding = 4 * np.finfo(float).eps * (ref_beta[no] * mu + np.abs(np.log(z)) + r[no])
    assert np.all(rounding > 0.1 * 0.01 * DIVERGENCE_RTOL * r[no])
