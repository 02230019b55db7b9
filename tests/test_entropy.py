"""Tests of are_ref.entropy: Shannon entropy, KL divergence and the Gaussian entropy of Eq. 23, against golden
values, closed forms and scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import distributions, simplex_vectors, stochastic_kernels

from are_ref.entropy import gaussian_entropy, kl_divergence, shannon_entropy, xlogx

PROPERTY = settings(derandomize=True, deadline=None, max_examples=100)


# ------------------------------------------------------------------------------------------------------------
# Shannon entropy
# ------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 10, 1000])
def test_entropy_of_uniform_is_log_n(n: int) -> None:
    """Golden: H(u_n) = log n (Cover & Thomas, Thm 2.6.4)."""
    assert shannon_entropy(np.full(n, 1.0 / n)) == pytest.approx(np.log(n), rel=1e-14, abs=1e-15)


@pytest.mark.parametrize("n", [1, 2, 7])
def test_entropy_of_point_mass_is_zero(n: int) -> None:
    p = np.zeros(n)
    p[n - 1] = 1.0
    assert shannon_entropy(p) == 0.0


def test_entropy_golden_values() -> None:
    """Golden: H(½, ¼, ¼) = 1.5 log 2; the binary entropy at 0.1; zeros contribute 0 (0 log 0 = 0)."""
    assert shannon_entropy([0.5, 0.25, 0.25]) == pytest.approx(1.5 * np.log(2), abs=1e-15)
    assert shannon_entropy([0.1, 0.9]) == pytest.approx(-(0.1 * np.log(0.1) + 0.9 * np.log(0.9)), abs=1e-15)
    assert shannon_entropy([0.5, 0.0, 0.5, 0.0]) == pytest.approx(np.log(2), abs=1e-15)


@given(p=simplex_vectors(1, 40))
@PROPERTY
def test_entropy_bounds_and_scipy(p: np.ndarray) -> None:
    """Property: 0 ≤ H(p) ≤ log |supp p|, equal to scipy.stats.entropy, and invariant under permutation."""
    h = float(shannon_entropy(p))
    assert -1e-15 <= h <= np.log(np.count_nonzero(p)) + 1e-12
    assert h == pytest.approx(float(scipy.stats.entropy(p)), abs=1e-12)
    assert float(shannon_entropy(p[::-1])) == pytest.approx(h, abs=1e-13)


@given(p=stochastic_kernels(shape=(3, 4), n=5))
@settings(derandomize=True, deadline=None, max_examples=30)
def test_entropy_is_rowwise(p: np.ndarray) -> None:
    """Property: a (3, 4, n) array gives (3, 4) entropies, each that of its own row."""
    h = shannon_entropy(p)
    assert h.shape == (3, 4)
    assert h[2, 1] == pytest.approx(float(shannon_entropy(p[2, 1])), abs=1e-15)


def test_xlogx() -> None:
    x = np.array([0.0, 1.0, 0.5, np.e])
    np.testing.assert_allclose(xlogx(x), [0.0, 0.0, 0.5 * np.log(0.5), np.e], rtol=1e-15, atol=0)
    assert xlogx(np.zeros((2, 2))).shape == (2, 2)


@pytest.mark.parametrize(
    ("p", "message"),
    [(np.float64(0.5), "scalar"), ([0.5, -0.1, 0.6], "negative or non-finite"), ([0.5, np.nan], "finite")],
)
def test_entropy_bad_inputs(p: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        shannon_entropy(p)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------------------------
# KL divergence
# ------------------------------------------------------------------------------------------------------------


def test_kl_golden_values() -> None:
    """Golden: KL((½, ½) ‖ (¼, ¾)) = ½ log 2 + ½ log(2/3); KL(p ‖ u) = log n − H(p)."""
    golden = 0.5 * np.log(2) + 0.5 * np.log(2 / 3)
    assert kl_divergence([0.5, 0.5], [0.25, 0.75]) == pytest.approx(golden, abs=1e-15)
    p = np.array([0.7, 0.2, 0.1])
    assert kl_divergence(p, np.full(3, 1 / 3)) == pytest.approx(np.log(3) - shannon_entropy(p), abs=1e-15)


def test_kl_off_support_is_infinite() -> None:
    assert kl_divergence([0.5, 0.5, 0.0], [1.0, 0.0, 0.0]) == np.inf
    # mass of ν where p has none costs nothing
    assert kl_divergence([1.0, 0.0], [0.5, 0.5]) == pytest.approx(np.log(2), abs=1e-15)


@given(p=simplex_vectors(1, 30))
@PROPERTY
def test_kl_zero_at_equality(p: np.ndarray) -> None:
    """Property: KL(p ‖ p) = 0 exactly, for any p (point masses and zeros included)."""
    assert kl_divergence(p, p) == 0.0


@given(n=st.integers(1, 30).flatmap(lambda n: st.tuples(distributions(n), distributions(n))))
@PROPERTY
def test_kl_gibbs_inequality_and_scipy(n: tuple[np.ndarray, np.ndarray]) -> None:
    """Property: KL(p ‖ ν) ≥ 0 (Gibbs), +inf exactly when supp p ⊄ supp ν, equal to scipy's rel_entr sum."""
    p, nu = n
    d = float(kl_divergence(p, nu))
    off = np.any((p > 0) & (nu == 0))
    assert (d == np.inf) == off
    if not off:
        assert d >= -1e-12
        assert d == pytest.approx(float(np.sum(scipy.special.rel_entr(p, nu))), rel=1e-10, abs=1e-12)


def test_kl_broadcasts() -> None:
    p = np.array([[0.5, 0.5], [1.0, 0.0], [0.2, 0.8]])
    d = kl_divergence(p, [0.5, 0.5])
    assert d.shape == (3,)
    assert d[0] == 0.0 and d[1] == pytest.approx(np.log(2), abs=1e-15)


@pytest.mark.parametrize(
    ("p", "nu", "message"),
    [(np.float64(1.0), [1.0], "category axis"), ([1.0], np.float64(1.0), "category axis"),
     ([-0.5, 1.5], [0.5, 0.5], "negative"), ([0.5, 0.5], [1.5, -0.5], "negative")],
)
def test_kl_bad_inputs(p: object, nu: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        kl_divergence(p, nu)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------------------------
# Gaussian entropy (Eq. 23)
# ------------------------------------------------------------------------------------------------------------


@given(
    sigma2=st.integers(1, 12).flatmap(
        lambda d: st.lists(st.floats(1e-3, 1e3), min_size=d, max_size=d).map(np.array)
    )
)
@PROPERTY
def test_gaussian_entropy_matches_scipy(sigma2: np.ndarray) -> None:
    """Property: for a diagonal covariance, Eq. 23 equals scipy's multivariate_normal(0, diag σ²).entropy()
    and the closed form ½ log((2πe)^d ∏ σ²) written literally. (Variances in [1e-3, 1e3]: scipy treats a
    covariance with a condition number ≳ 1e9 as singular.)"""
    h = float(gaussian_entropy(sigma2))
    ref = float(scipy.stats.multivariate_normal(mean=np.zeros(sigma2.size), cov=np.diag(sigma2)).entropy())
    assert h == pytest.approx(ref, rel=1e-10, abs=1e-10)
    literal = 0.5 * np.log((2 * np.pi * np.e) ** sigma2.size * np.prod(sigma2))
    assert h == pytest.approx(literal, rel=1e-10, abs=1e-10)


def test_gaussian_entropy_golden_and_shapes() -> None:
    """Golden: the standard normal has H = ½ log(2πe) ≈ 1.4189385; d standard normals d times that; a batch
    of (2, 3) covariance diagonals gives (2, 3) entropies; a high dimension stays finite (a sum of logs, not
    the log of a product)."""
    assert gaussian_entropy([1.0]) == pytest.approx(1.4189385332046727, abs=1e-15)
    assert gaussian_entropy(np.ones(5)) == pytest.approx(5 * 1.4189385332046727, abs=1e-13)
    s2 = np.random.default_rng(0).uniform(0.1, 2.0, size=(2, 3, 4))
    h = gaussian_entropy(s2)
    assert h.shape == (2, 3)
    assert h[1, 2] == pytest.approx(float(gaussian_entropy(s2[1, 2])), abs=1e-15)
    big = gaussian_entropy(np.full(2000, 1e-200))  # ∏ σ² underflows; the sum of logs does not
    assert np.isfinite(big) and big == pytest.approx(1000 * np.log(2 * np.pi * np.e * 1e-200), rel=1e-12)
    assert gaussian_entropy([1e-3]) < 0  # a differential entropy may be negative


@pytest.mark.parametrize(
    ("sigma2", "message"),
    [(np.float64(1.0), "scalar"), (np.zeros((2, 0)), "dimension d is 0"), ([1.0, 0.0], "strictly positive"),
     ([1.0, -2.0], "strictly positive"), ([np.inf], "finite"), ([np.nan], "finite")],
)
def test_gaussian_entropy_bad_inputs(sigma2: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        gaussian_entropy(sigma2)  # type: ignore[arg-type]
