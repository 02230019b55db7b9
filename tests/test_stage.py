"""Tests of are_ref.stage: the stage game max_x min_{q ∈ U} xᵀMq, its certificate, the cvxpy definition,
golden games and reduces-to facts, regressions and input validation.

Instance counts (both families together, counted on a full run): 480 stage games solved by both the fast
solver and cvxpy/CLARABEL (30 examples × 8 games per family), 2,310 for the certificate property, 654 solved
alone and in their batch, 1,182 for affine invariance, 3,332 for the radius-0 and k = 1 reduces-to facts and
305 against scipy's HiGHS LP (the large-set reduces-to fact); ~8,300 fast stage games in all.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq, linprog
from strategies import stochastic_kernels

from are_ref.entropy import shannon_entropy
from are_ref.sets import kl_ball as _base_and_radius
from are_ref.stage import STAGE_TOL, StageResult, solve_stage, solve_stage_cvxpy
from are_ref.stage import fast_stage as _fast_stage
from are_ref.stage_newton import active_set_newton as _active_set_newton
from are_ref.worst_case import in_set, worst_case

FAMILIES = ("entropy", "kl")
PROPERTY = settings(derandomize=True, deadline=None, max_examples=40)

#: agreement of the fast solver with cvxpy, relative to the range of M
CVXPY_RTOL = 1e-7

Batch = tuple[np.ndarray, np.ndarray, np.ndarray]


def payoff_range(M: np.ndarray) -> np.ndarray:
    """max M − min M per stage game: the unit of the certificate (STAGE_TOL · range)."""
    return np.ptp(M.reshape(*M.shape[:-2], -1), axis=-1)


def game_value(M: np.ndarray) -> float:
    """Value of the zero-sum matrix game max_x min_j (xᵀM)_j by scipy's HiGHS LP (an independent solver)."""
    k, n = M.shape
    cost = np.r_[np.zeros(k), -1.0]  # maximise v
    a_ub = np.c_[-M.T, np.ones(n)]  # v − (xᵀM)_j ≤ 0
    a_eq = np.r_[np.ones(k), 0.0][None, :]
    tight = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
    res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(n), A_eq=a_eq, b_eq=[1.0],
                  bounds=[(0, None)] * k + [(None, None)], method="highs", options=tight)
    assert res.status == 0, res.message
    return float(-res.fun)


# ------------------------------------------------------------------------------------------------------------
# Strategies: valid batches of stage games
# ------------------------------------------------------------------------------------------------------------


def _payoffs(rng: np.random.Generator, kind: str, shape: tuple[int, ...]) -> np.ndarray:
    if kind == "ties":  # small integers: degenerate games, ties in the best replies
        return rng.integers(-2, 3, size=shape).astype(np.float64)
    if kind == "scaled":
        return rng.normal(size=shape) * 10.0 ** rng.uniform(-2, 3)
    if kind == "shifted":
        return rng.uniform(0, 1, size=shape) * 1e3 + rng.choice([-1e6, 1e6])
    return rng.uniform(-1, 1, size=shape)


def _solver_friendly_rows(rng: np.random.Generator, b: int, n: int) -> np.ndarray:
    """Nominal rows for the cvxpy comparison: dense, sparse, point-mass or uniform, no positive entry below
    ~1e-4 (CLARABEL fails on entries like 1e-300, which :func:`strategies.stochastic_kernels` draws)."""
    rows = np.empty((b, n))
    for i, kind in enumerate(rng.integers(0, 4, size=b)):
        if kind == 0:
            rows[i] = 0.0
            rows[i, rng.integers(n)] = 1.0
        elif kind == 1:
            rows[i] = 1.0 / n
        else:
            w = rng.uniform(0.01, 1.0, size=n)
            if kind == 3:
                w[rng.random(n) < 0.5] = 0.0
                if not np.any(w > 0):
                    w[rng.integers(n)] = 1.0
            rows[i] = w / w.sum()
    return rows


@st.composite
def stage_batches(
    draw: st.DrawFn,
    rows: int | None = None,
    max_rows: int = 64,
    min_k: int = 1,
    max_k: int = 6,
    max_n: int = 30,
    min_radius: float = 1e-3,
    with_zero: bool = False,
    solver_friendly: bool = False,
) -> Batch:
    """(M (B, k, n), nominal (B, n), radius (B,)) with one (k, n) per batch, 1 ≤ k ≤ 6, 1 ≤ n ≤ 30.

    Payoffs uniform, small integers (ties), scaled normal or shifted by 1e6; nominal rows from
    :func:`strategies.stochastic_kernels` (point masses, zeros, entries down to subnormals) or, if
    ``solver_friendly``, :func:`_solver_friendly_rows`; radii log-uniform in [min_radius, 3] with the large
    radii 5 and 10 (where the KL constraint goes slack) mixed in, and 0 if ``with_zero``.
    """
    k = draw(st.integers(min_k, max_k))
    n = draw(st.integers(1, max_n))
    b = rows if rows is not None else draw(st.integers(1, max_rows))
    kind = draw(st.sampled_from(["uniform", "ties", "scaled", "shifted"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    M = _payoffs(rng, kind, (b, k, n))
    if solver_friendly:
        nominal = _solver_friendly_rows(rng, b, n)
    else:
        nominal = draw(stochastic_kernels(shape=(b,), n=n))
    radius = np.exp(rng.uniform(np.log(min_radius), np.log(3.0), size=b))
    u = rng.random(b)
    radius[u < 0.2] = rng.choice([5.0, 10.0], size=int(np.sum(u < 0.2)))
    if with_zero:
        radius[u > 0.9] = 0.0
    return M, nominal, radius


# ------------------------------------------------------------------------------------------------------------
# The certificate and the definition
# ------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("family", FAMILIES)
@given(batch=stage_batches(with_zero=True))
@PROPERTY
def test_certificate(family: str, batch: Batch) -> None:
    """Property: the gap is ≤ STAGE_TOL·range(M) and ≥ 0 up to rounding; x is on the simplex; q and the
    certifying q̂ are in the set (by its definition); the value is the primal bound min_{q∈U} xᵀMq recomputed
    by worst_case, and the dual bound is max_k (M q̂)_k recomputed."""
    M, nu, r = batch
    res = solve_stage(M, nu, r, family)
    B, k, n = M.shape
    assert res.value.shape == res.dual_bound.shape == res.gap.shape == (B,)
    assert res.x.shape == (B, k) and res.q.shape == res.dual_q.shape == (B, n)
    rng = payoff_range(M)
    scale = np.maximum(rng, 1e-300)
    i = int(np.argmax(res.gap / scale))
    assert np.all(res.gap <= STAGE_TOL * rng), (res.gap[i] / scale[i], r[i], nu[i], M[i])
    assert np.all(res.gap >= -1e-12 * np.maximum(rng, np.abs(M).max(axis=(1, 2))))
    assert np.all(res.x >= 0.0)
    np.testing.assert_allclose(res.x.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.all(in_set(res.q, nu, r, family))
    assert np.all(in_set(res.dual_q, nu, r, family))
    primal = worst_case(np.einsum("bkn,bk->bn", M, res.x), nu, r, family)
    np.testing.assert_allclose(res.value, primal.value, rtol=0, atol=1e-12 * np.abs(M).max())
    np.testing.assert_allclose(res.q, primal.p, rtol=0, atol=1e-12)
    dual = np.max(np.einsum("bkn,bn->bk", M, res.dual_q), axis=1)
    np.testing.assert_allclose(res.dual_bound, dual, rtol=0, atol=1e-12 * np.abs(M).max())
    assert isinstance(res.iterations, int) and res.iterations >= 0


@pytest.mark.parametrize("family", FAMILIES)
@given(batch=stage_batches(rows=8, solver_friendly=True))
@settings(derandomize=True, deadline=None, max_examples=30)
def test_matches_cvxpy(family: str, batch: Batch) -> None:
    """Property: the fast value equals the conic program's to 1e-7·range(M), and each side's value is bounded
    by the other's dual bound (weak duality across independent solvers, to 1e-8·range for CLARABEL's
    feasibility tolerance)."""
    M, nu, r = batch
    fast = solve_stage(M, nu, r, family)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # CLARABEL's "inaccurate" at its 1e-11 tolerances
        ref = solve_stage_cvxpy(M, nu, r, family)
    rng = np.maximum(payoff_range(M), 1e-300)
    err = np.abs(fast.value - ref.value) / rng
    i = int(np.argmax(err))
    assert np.all(err <= CVXPY_RTOL), (err[i], r[i], nu[i], M[i])
    assert np.all(fast.value <= ref.dual_bound + 1e-8 * rng)
    assert np.all(ref.value <= fast.dual_bound + 1e-8 * rng)
    assert np.all(ref.x >= 0) and np.allclose(ref.x.sum(axis=1), 1.0)


@pytest.mark.parametrize("family", FAMILIES)
@given(batch=stage_batches(max_rows=16, max_k=4, max_n=12))
@settings(derandomize=True, deadline=None, max_examples=25)
def test_rows_do_not_interact(family: str, batch: Batch) -> None:
    """Property: a stage game's solution does not depend on the other games of its batch.

    Regression: one singular Newton system in a batch switched every row to a least-squares solve, which
    truncated the small singular values of the others' systems and stalled their paths (gaps up to 3e-4).
    """
    M, nu, r = batch
    together = solve_stage(M, nu, r, family)
    for b in range(M.shape[0]):
        alone = solve_stage(M[b], nu[b], r[b], family)
        assert alone.value.shape == () and alone.x.shape == (M.shape[1],)
        scale = max(1.0, float(np.abs(M[b]).max()))
        assert alone.value == pytest.approx(float(together.value[b]), abs=1e-12 * scale)
        assert alone.gap <= STAGE_TOL * np.ptp(M[b])


@pytest.mark.parametrize("family", FAMILIES)
@given(
    batch=stage_batches(max_rows=32, min_radius=1e-2), a=st.floats(1e-2, 1e3), b=st.sampled_from([0.0, 1e6])
)
@settings(derandomize=True, deadline=None, max_examples=20)
def test_affine_invariance(family: str, batch: Batch, a: float, b: float) -> None:
    """Property: value(a·M + b) = a·value(M) + b for a > 0 (payoffs of size 1e6 are as accurate as unit
    ones)."""
    M, nu, r = batch
    base = solve_stage(M, nu, r, family)
    moved = solve_stage(a * M + b, nu, r, family)
    rng = payoff_range(M)
    tol = 2 * STAGE_TOL * a * rng + 1e-15 * (abs(b) + a * np.abs(M).max(axis=(1, 2)))
    assert np.all(np.abs(moved.value - (a * base.value + b)) <= tol)


@pytest.mark.parametrize("family", FAMILIES)
@given(batch=stage_batches(max_rows=32, with_zero=True), mix=st.floats(0.0, 1.0), seed=st.integers(0, 2**16))
@settings(derandomize=True, deadline=None, max_examples=25)
def test_warm_start_gives_the_cold_answer(family: str, batch: Batch, mix: float, seed: int) -> None:
    """Property: started from any x (a mix of the cold solution and a random point of the simplex, some of its
    entries 0), the solver returns the cold value to 2·STAGE_TOL·range(M), with its own certified gap."""
    M, nu, r = batch
    cold = solve_stage(M, nu, r, family)
    rng = np.random.default_rng(seed)
    other = rng.dirichlet(np.ones(M.shape[1]), size=M.shape[0])
    other[rng.random(other.shape) < 0.3] = 0.0
    start = mix * cold.x + (1 - mix) * other
    start[start.sum(axis=1) <= 0] = 1.0
    warm = solve_stage(M, nu, r, family, warm_x=start)
    scale = payoff_range(M)
    assert np.all(warm.gap <= STAGE_TOL * scale)
    assert np.all(np.abs(warm.value - cold.value) <= 2 * STAGE_TOL * scale)
    assert np.all(in_set(warm.dual_q, nu, r, family))


@pytest.mark.parametrize("family", FAMILIES)
def test_warm_start_near_the_optimum_takes_few_steps(family: str) -> None:
    """From the optimum of slightly different payoffs (a sweep's previous x) Newton needs at most 5 steps, and
    from the uniform x at most 15, on random games whose KL constraint binds (the fast path's regime)."""
    rng = np.random.default_rng(5)
    M = rng.normal(size=(200, 5, 25))
    nu = rng.dirichlet(np.ones(25), size=200)
    r = np.exp(rng.uniform(np.log(0.01), 0.0, size=200))
    cold = solve_stage(M, nu, r, family)
    assert cold.iterations <= 15
    warm = solve_stage(M + 1e-4 * rng.normal(size=M.shape), nu, r, family, warm_x=cold.x)
    assert warm.iterations <= 5
    assert np.all(warm.gap <= STAGE_TOL * payoff_range(M))


@pytest.mark.parametrize("family", FAMILIES)
def test_newton_certifies_games_with_a_binding_constraint(family: str) -> None:
    """The active-set Newton method alone (no fallback) on random games with radii in [0.01, 1]: every row it
    reports converged is certified to STAGE_TOL by the closed form, and the rows it leaves to the fallback are
    the LP regime (nature's multiplier at solve_stage's optimum below 1e-6 of the payoff range: its constraint
    slack), a few percent of them."""
    rng = np.random.default_rng(8)
    B, k, n = 300, 4, 12
    M = rng.normal(size=(B, k, n))
    nu = rng.dirichlet(np.ones(n), size=B)
    r = np.exp(rng.uniform(np.log(0.01), 0.0, size=B))
    m, rad = _base_and_radius(nu, r, family)
    lo = M.min(axis=(1, 2))
    Ms = (M - lo[:, None, None]) / payoff_range(M)[:, None, None]
    res = _active_set_newton(Ms, m, rad, np.full((B, k), 1.0 / k), STAGE_TOL)
    assert np.mean(res.converged) >= 0.95
    rest = ~res.converged
    opt = solve_stage(M[rest], nu[rest], r[rest], family)
    lam_opt = worst_case(np.einsum("bkn,bk->bn", Ms[rest], opt.x), m[rest], rad[rest], "kl").multiplier
    assert np.all(lam_opt < 1e-6)
    ok = res.converged
    inner = worst_case(np.einsum("bkn,bk->bn", M[ok], res.x[ok]), nu[ok], r[ok], family)
    upper = np.max(np.einsum("bkn,bn->bk", M[ok], inner.p), axis=1)
    assert np.all(upper - inner.value <= STAGE_TOL * payoff_range(M[ok]))


@pytest.mark.parametrize("family", FAMILIES)
def test_fast_path_certifies_the_lp_regime(family: str) -> None:
    """Square random games (k = n = 5, the tabular sweeps' stages) at radii where nature's constraint is often
    slack at the optimum (λ* = 0): the fast path (Newton, then the support solve and HiGHS) certifies all but a
    few percent without the central paths, and its values agree with solve_stage's."""
    rng = np.random.default_rng(3)
    B = 200
    M = rng.normal(size=(B, 5, 5))
    nu = rng.dirichlet(np.ones(5), size=B)
    r = np.full(B, 0.5)
    res, miss = _fast_stage(M, nu, r, family, STAGE_TOL, np.full((B, 5), 0.2))
    assert np.mean(miss) <= 0.03
    ok = ~miss
    scale = payoff_range(M)
    assert np.all(res.dual_bound[ok] - res.value[ok] <= STAGE_TOL * scale[ok])
    assert np.all(in_set(res.dual_q, nu, r, family))
    full = solve_stage(M, nu, r, family)
    assert np.all(np.abs(full.value - res.value)[ok] <= 2 * STAGE_TOL * scale[ok])


# ------------------------------------------------------------------------------------------------------------
# Reduces-to facts
# ------------------------------------------------------------------------------------------------------------


@given(batch=stage_batches(max_rows=64))
@PROPERTY
def test_kl_radius_zero_is_best_reply_to_nominal(batch: Batch) -> None:
    """Property: kl at radius 0 pins q at ν, so the value is max_k (Mν)_k and x mixes only best replies."""
    M, nu, _ = batch
    res = solve_stage(M, nu, 0.0, "kl")
    pay = np.einsum("bkn,bn->bk", M, nu)
    scale = np.maximum(1.0, np.abs(M).max(axis=(1, 2)))
    np.testing.assert_allclose(res.value, pay.max(axis=1), rtol=0, atol=1e-12 * scale.max())
    np.testing.assert_array_equal(res.q, nu)
    assert np.all(np.abs(res.gap) <= 1e-15 * scale)  # exact up to the rounding of two sums
    off_best = pay < pay.max(axis=1, keepdims=True) - 1e-12 * scale[:, None]
    assert np.all(res.x[off_best] == 0.0)


@pytest.mark.parametrize("family", FAMILIES)
@given(batch=stage_batches(max_rows=64, max_k=1, with_zero=True))
@PROPERTY
def test_single_action_is_worst_case(family: str, batch: Batch) -> None:
    """Property: with k = 1 the agent has no choice: the value is worst_case(M[0]) and x = (1,)."""
    M, nu, r = batch
    res = solve_stage(M, nu, r, family)
    inner = worst_case(M[:, 0, :], nu, r, family)
    np.testing.assert_array_equal(res.x, 1.0)
    np.testing.assert_allclose(res.value, inner.value, rtol=0, atol=1e-12 * max(1.0, np.abs(M).max()))
    assert res.iterations == 0


@pytest.mark.parametrize("family", FAMILIES)
@given(batch=stage_batches(max_rows=12, min_k=2, max_k=5, max_n=10))
@settings(derandomize=True, deadline=None, max_examples=25)
def test_large_set_is_the_matrix_game(family: str, batch: Batch) -> None:
    """Property: a set that holds every point mass of its support is the whole face Δ(supp): for kl when
    ρ ≥ −log min_{supp} ν (and it never leaves supp ν), for entropy when ρ ≥ H(ν) (every p then has
    H(ν) − H(p) ≤ ρ). The stage value is then the value of the matrix game M[:, supp] (resp. M), computed
    independently by scipy's linprog."""
    M, nu, _ = batch
    if family == "kl":
        supp = nu > 0
        reach = -np.log(np.where(supp, nu, 1.0).min(axis=1))  # KL(δ_j ‖ ν) = −log ν_j
    else:
        supp = np.ones_like(nu, dtype=bool)
        reach = shannon_entropy(nu)
    r = reach * 1.01 + 1e-3
    res = solve_stage(M, nu, r, family)
    for b in range(M.shape[0]):
        v = game_value(M[b][:, supp[b]])
        rng = max(float(np.ptp(M[b])), 1e-300)
        assert abs(res.value[b] - v) <= 1e-8 * rng, (b, res.value[b], v)


# ------------------------------------------------------------------------------------------------------------
# Golden games: mixing beats every pure action
# ------------------------------------------------------------------------------------------------------------

PENNIES = np.array([[1.0, -1.0], [-1.0, 1.0]])
UNIFORM2 = np.array([0.5, 0.5])


@pytest.mark.parametrize("family", FAMILIES)
def test_matching_pennies_radius_zero(family: str) -> None:
    """Matching pennies against a uniform ν at radius 0 (for entropy the set is still {u}: nothing is more
    entropic than uniform): x = (1/2, 1/2) and the value is 0. Here every x earns 0 (q is pinned), so the
    mixed action is *not* strictly better; the tie is broken towards the uniform mix."""
    res = solve_stage(PENNIES, UNIFORM2, 0.0, family)
    np.testing.assert_allclose(res.x, [0.5, 0.5], rtol=0, atol=1e-15)
    assert abs(res.value) <= 1e-15 and res.gap <= 1e-15
    for k in range(2):
        assert worst_case(PENNIES[k], UNIFORM2, 0.0, family).value == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("radius", [1e-3, 0.05, 0.3])
def test_matching_pennies_robust(family: str, radius: float) -> None:
    """With ρ > 0 nature exploits any pure action: it earns −2δ with KL((½ − δ, ½ + δ) ‖ u) = ρ (golden, by
    brentq; the two families coincide for a uniform ν), while the uniform mix guarantees 0 whatever q is."""
    res = solve_stage(PENNIES, UNIFORM2, radius, family)
    np.testing.assert_allclose(res.x, [0.5, 0.5], rtol=0, atol=1e-8)
    assert abs(res.value) <= 1e-9 and res.gap <= STAGE_TOL * 2

    def kl_half(delta: float) -> float:
        p = np.array([0.5 - delta, 0.5 + delta])
        return float(np.sum(p * np.log(2 * p)))

    delta = brentq(lambda d: kl_half(d) - radius, 0.0, 0.5 - 1e-15, xtol=1e-15)
    for k in range(2):
        pure = worst_case(PENNIES[k], UNIFORM2, radius, family).value
        assert pure == pytest.approx(-2 * delta, abs=1e-10)
        assert pure < res.value - delta  # strictly worse than mixing


@pytest.mark.parametrize("family", FAMILIES)
def test_mixing_is_strictly_better_when_robust(family: str) -> None:
    """An asymmetric coordination game M = [[3, 0], [0, 1]] against ν = (1/3, 2/3) at ρ = 0.2: nature
    punishes either pure action by moving q away from it, the robust optimum mixes, and it earns strictly more
    than both pure actions (checked against cvxpy)."""
    M = np.array([[3.0, 0.0], [0.0, 1.0]])
    nu = np.array([1 / 3, 2 / 3])
    res = solve_stage(M, nu, 0.2, family)
    pure = [float(worst_case(M[k], nu, 0.2, family).value) for k in range(2)]
    assert 0.05 < res.x[0] < 0.95
    assert res.value > max(pure) + 0.05
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        ref = solve_stage_cvxpy(M, nu, 0.2, family)
    assert res.value == pytest.approx(float(ref.value), abs=1e-8)
    np.testing.assert_allclose(res.x, ref.x, rtol=0, atol=1e-5)


def test_rock_paper_scissors_is_uniform_at_every_radius() -> None:
    """Rock-paper-scissors (value 0, unique equilibrium uniform) against uniform play: the uniform mix
    guarantees 0 at every radius and nothing guarantees more, since nature may keep q uniform."""
    rps = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])
    for family in FAMILIES:
        res = solve_stage(np.broadcast_to(rps, (4, 3, 3)), np.full(3, 1 / 3), [0.0, 0.01, 1.0, 10.0], family)
        np.testing.assert_allclose(res.value, 0.0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(res.x, 1 / 3, rtol=0, atol=1e-6)


# ------------------------------------------------------------------------------------------------------------
# Edge cases and regressions
# ------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("family", FAMILIES)
def test_constant_payoffs(family: str) -> None:
    """Constant M: the value is the constant, the gap 0, and no Newton iteration is needed."""
    res = solve_stage(np.full((3, 4), -2.5), np.array([0.1, 0.2, 0.3, 0.4]), 0.5, family)
    assert res.value == -2.5 and res.gap == 0.0 and res.iterations == 0
    np.testing.assert_allclose(res.x.sum(), 1.0)


@pytest.mark.parametrize("family", FAMILIES)
def test_point_mass_nominal_pins_nature(family: str) -> None:
    """kl with ν a point mass: the ball {q : KL(q ‖ ν) ≤ ρ} is {ν} at every radius, so the agent mixes its best
    replies to ν (here actions 0 and 2 tie)."""
    M = np.array([[1.0, 3.0, -1.0], [0.0, 5.0, 2.0], [1.0, -4.0, 0.5]])
    nu = np.array([1.0, 0.0, 0.0])
    res = solve_stage(M, nu, 0.7, "kl")
    np.testing.assert_allclose(res.x, [0.5, 0.0, 0.5], rtol=0, atol=1e-15)
    assert float(res.value) == 1.0 and res.gap == 0.0
    np.testing.assert_array_equal(res.q, nu)


@pytest.mark.parametrize("family", FAMILIES)
def test_single_column(family: str) -> None:
    """n = 1: q = (1,); the agent picks the best row."""
    res = solve_stage(np.array([[0.5], [2.0], [-1.0]]), np.array([1.0]), 0.3, family)
    assert res.value == pytest.approx(2.0, abs=1e-9) and res.gap <= STAGE_TOL * 3
    np.testing.assert_allclose(res.q, [1.0])


@pytest.mark.parametrize("family", FAMILIES)
def test_batch_shapes_and_broadcasting(family: str) -> None:
    """Leading shapes (2, 3) come back as (2, 3); radius (3,) and one nominal row broadcast."""
    rng = np.random.default_rng(2)
    M = rng.normal(size=(2, 3, 4, 5))
    nu = rng.dirichlet(np.ones(5))
    r = np.array([0.0, 0.1, 2.0])
    res = solve_stage(M, nu, r, family)
    assert isinstance(res, StageResult)
    assert res.value.shape == res.gap.shape == res.dual_bound.shape == (2, 3)
    assert res.x.shape == (2, 3, 4) and res.q.shape == res.dual_q.shape == (2, 3, 5)
    assert res.primal_bound is res.value
    one = solve_stage(M[1, 2], nu, r[2], family)
    assert float(one.value) == pytest.approx(float(res.value[1, 2]), abs=1e-12)


def test_cvxpy_solver_switch() -> None:
    """solver="cvxpy" routes to the definition and returns the same record."""
    M = np.array([[1.0, 0.0, 2.0], [0.0, 1.5, 0.5]])
    nu = np.array([0.2, 0.5, 0.3])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        ref = solve_stage(M, nu, 0.2, "kl", solver="cvxpy")
    assert isinstance(ref, StageResult) and ref.value.shape == () and ref.iterations == 0
    assert float(ref.value) == pytest.approx(float(solve_stage(M, nu, 0.2, "kl").value), abs=1e-8)


# Found by a random search over small integer games (24 of 400 failed before the fixes, none after).
REGRESSIONS = [
    # kl, a nominal entry of 5.8e-301: 1/q_j² overflowed in nature's Newton system → nan gap
    ("kl", [[0.0, 2.0, 2.0], [1.0, 0.0, -1.0]],
     [0.43477167821415774, 5.7514149206416975e-301, 0.5652283217858421], 2.0),
    ("kl", [[2.0, 0.0, -1.0, -1.0], [0.0, 0.0, 1.0, 2.0], [-2.0, 2.0, 0.0, -1.0]],
     [0.4902343385458568, 0.0, 0.5097656614541431, 8.57758094481085e-301], 0.5),
    # entropy, ν nearly a point mass (6.4e-323), the whole simplex in the set: nature's Newton system is
    # singular at the end of the path → LinAlgError
    ("entropy", [[2.0, 0.0, 0.0], [0.0, 2.0, 2.0], [0.0, -2.0, -1.0]], [0.0, 1.0, 6.4e-323], 10.0),
    ("entropy", [[-1.0, -1.0, -2.0, 0.0], [0.0, -2.0, -2.0, 0.0], [-2.0, 1.0, 1.0, 1.0]],
     [0.4108530942008454, 0.30331759787281803, 0.28582930792633654, 5e-324], 10.0),
]


@pytest.mark.parametrize(("family", "M", "nu", "radius"), REGRESSIONS)
def test_regressions_tiny_nominal_entries(family: str, M: list, nu: list, radius: float) -> None:
    """Nominal entries near the subnormal range: finite, certified results (nan or LinAlgError before)."""
    Ma, nua = np.array(M), np.array(nu)
    res = solve_stage(Ma, nua, radius, family)
    assert np.isfinite(res.value) and 0.0 <= res.gap <= STAGE_TOL * np.ptp(Ma)
    assert in_set(res.q, nua, radius, family) and in_set(res.dual_q, nua, radius, family)
    if family == "entropy":  # ρ ≥ H(ν): the set is the whole simplex, the value the matrix game's
        assert float(res.value) == pytest.approx(game_value(Ma), abs=1e-8 * np.ptp(Ma))


def test_regression_slack_constraint_line_search() -> None:
    """Entropy, radius 10 (the set is the whole simplex): the agent's path used to accept a step of size
    < 1e-12 that lowered its barrier by 1e8 (a direction of rounding noise at λ ~ 1e-11), ending 5% of the
    range below the game value (gap 4.9e-2)."""
    M = np.array([
        [-1, 0, 0, -2, 0, -1, 2, 0, -2, 0, 0, 2, -1, -2, 1, 1, 0, -2],
        [1, 1, 2, 1, -2, 0, 2, 1, 2, 0, -2, -1, 0, -2, -1, 0, 0, -2],
        [-2, 0, -1, -1, 1, 2, -1, 0, 2, -1, -2, -2, 1, 1, 0, -1, 0, 1],
        [0, 2, -2, 2, 0, 1, -1, 1, -2, 2, -2, 0, -1, 1, 0, 2, -1, 2],
        [0, 2, 2, 2, 1, 0, 1, -2, 1, -1, 0, -2, 1, -2, -2, 2, -1, 0],
    ], dtype=np.float64)
    nu = np.zeros(18)
    nu[[3, 6, 8, 9, 10, 11, 13, 14, 15]] = [0.148, 0.173, 1.9e-10, 0.082, 0.135, 0.091, 0.115, 0.107, 0.149]
    nu /= nu.sum()
    res = solve_stage(M, nu, 10.0, "entropy")
    assert float(res.value) == pytest.approx(game_value(M), abs=1e-8)  # −0.8
    assert res.gap <= STAGE_TOL * np.ptp(M)


# ------------------------------------------------------------------------------------------------------------
# Bad inputs
# ------------------------------------------------------------------------------------------------------------

GOOD_M = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, -1.0]])
GOOD_NU = np.array([0.2, 0.3, 0.5])


@pytest.mark.parametrize("fn", [solve_stage, solve_stage_cvxpy])
@pytest.mark.parametrize(
    ("M", "nominal", "radius", "family", "message"),
    [
        (np.array([1.0, 2.0, 3.0]), GOOD_NU, 0.1, "kl", r"M must have shape \(\.\.\., k, n\)"),
        (GOOD_M, np.array([0.5, 0.5]), 0.1, "kl", r"nominal_q must have shape \(\.\.\., 3\)"),
        (GOOD_M, np.float64(1.0), 0.1, "kl", "nominal_q must have shape"),
        (np.zeros((0, 3)), GOOD_NU, 0.1, "kl", "empty action axis"),
        (np.zeros((2, 0)), np.zeros(0), 0.1, "kl", "empty action axis"),
        (np.array([[1.0, np.nan, 0], [0, 0, 0]]), GOOD_NU, 0.1, "kl", r"non-finite entry at index \(0, 1\)"),
        (np.array([[1.0, 0.0, 0.0], [0.0, np.inf, 0]]), GOOD_NU, 0.1, "entropy", "M has a non-finite entry"),
        (np.zeros((2, 2, 3)), np.full((3, 3), 1 / 3), 0.1, "kl", "batch shapes do not broadcast"),
        (np.zeros((2, 2, 3)), GOOD_NU, np.array([0.1, 0.2, 0.3]), "kl", "batch shapes do not broadcast"),
        (GOOD_M, np.array([0.2, 0.3, 0.6]), 0.1, "kl", "sums to"),
        (GOOD_M, np.array([0.7, -0.2, 0.5]), 0.1, "kl", "nominal has a negative or non-finite entry"),
        (GOOD_M, GOOD_NU, -0.5, "kl", "radius must be finite and ≥ 0"),
        (GOOD_M, GOOD_NU, np.nan, "entropy", "radius must be finite"),
        (GOOD_M, GOOD_NU, 0.1, "wasserstein", "unknown uncertainty family 'wasserstein'"),
    ],
)
def test_bad_inputs(fn, M, nominal, radius, family, message) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=message):
        fn(M, nominal, radius, family)


@pytest.mark.parametrize(
    ("warm", "message"),
    [
        (np.array([0.5, 0.2, 0.3]), "warm_x must broadcast"),
        (np.array([0.5, -0.5]), "warm_x rows must be finite"),
        (np.array([0.0, 0.0]), "positive sum"),
        (np.array([np.nan, 1.0]), "warm_x rows must be finite"),
    ],
)
def test_bad_warm_start(warm: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        solve_stage(GOOD_M, GOOD_NU, 0.1, "kl", warm_x=warm)


def test_unknown_solver() -> None:
    with pytest.raises(ValueError, match="unknown solver 'lp': expected 'fast' or 'cvxpy'"):
        solve_stage(GOOD_M, GOOD_NU, 0.1, "kl", solver="lp")


@pytest.mark.parametrize("tol", [0.0, -1e-9, np.nan, np.inf])
def test_bad_tolerance(tol: float) -> None:
    with pytest.raises(ValueError, match="tol must be positive"):
        solve_stage(GOOD_M, GOOD_NU, 0.1, "kl", tol=tol)
