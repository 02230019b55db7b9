r"""Entropies and divergences of the paper's uncertainty sets.

Categorical rows (the sets of Eq. 8 and 9, the interaction entropy of Eq. 25):

.. math::

    H(p) = -\sum_i p_i \log p_i, \qquad
    \mathrm{KL}(p \,\|\, \nu) = \sum_i p_i \log \frac{p_i}{\nu_i},

with the conventions 0 log 0 = 0 and KL = +inf when p puts mass where ν has none.

Gaussians (the environmental entropy of Eq. 23, from the probabilistic dynamics model of Eq. 24):

.. math::

    H(\mathcal{N}(\mu, \operatorname{diag}\sigma^2)) = \tfrac12 \log\big((2\pi e)^d \textstyle\prod_k \sigma_k^2\big).

Eq. 23 writes |σ²| for the determinant of the (diagonal) covariance; we read it so.

All functions act on the last axis and broadcast over any leading shape. Natural logarithms (nats) throughout.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["shannon_entropy", "kl_divergence", "gaussian_entropy", "xlogx"]


def xlogx(p: ArrayLike) -> NDArray[np.float64]:
    """Elementwise p·log p with 0·log 0 = 0. p ≥ 0, any shape."""
    p = np.asarray(p, dtype=np.float64)
    out = np.zeros_like(p)
    pos = p > 0
    out[pos] = p[pos] * np.log(p[pos])
    return out


def shannon_entropy(p: ArrayLike) -> NDArray[np.float64]:
    """Shannon entropy H(p) in nats of each row (last axis) of ``p``.

    Parameters
    ----------
    p : array (..., n), float64, rows on the probability simplex (not checked for normalisation here:
        callers validate; negative entries are an error).

    Returns
    -------
    array (...,) of entropies, in [0, log n] for rows on the simplex.
    """
    p = np.asarray(p, dtype=np.float64)
    if p.ndim == 0:
        raise ValueError("shannon_entropy: p must have at least one axis (the categories), got a scalar")
    if np.any(p < 0) or not np.all(np.isfinite(p)):
        raise ValueError("shannon_entropy: p has negative or non-finite entries")
    return -xlogx(p).sum(axis=-1)


def kl_divergence(p: ArrayLike, nu: ArrayLike) -> NDArray[np.float64]:
    """KL(p ‖ ν) in nats for each row (last axis); +inf where p charges a category that ν does not.

    Parameters
    ----------
    p, nu : arrays (..., n) broadcastable, float64, nonnegative.
    """
    p = np.asarray(p, dtype=np.float64)
    nu = np.asarray(nu, dtype=np.float64)
    if p.ndim == 0 or nu.ndim == 0:
        raise ValueError("kl_divergence: p and nu must have a category axis")
    if np.any(p < 0) or np.any(nu < 0):
        raise ValueError("kl_divergence: negative entries")
    p, nu = np.broadcast_arrays(p, nu)
    terms = np.zeros(p.shape)
    pos = p > 0
    with np.errstate(divide="ignore"):
        terms[pos] = p[pos] * (np.log(p[pos]) - np.log(nu[pos]))
    return terms.sum(axis=-1)


def gaussian_entropy(sigma2: ArrayLike) -> NDArray[np.float64]:
    """Differential entropy of a Gaussian with diagonal covariance diag(σ²), Eq. 23.

    H = ½ log((2πe)^d ∏_k σ_k²) = ½ Σ_k log(2πe σ_k²), computed as the sum (stable for large d).

    Parameters
    ----------
    sigma2 : array (..., d), float64, strictly positive variances (the last axis is the state dimension d).

    Returns
    -------
    array (...,) of entropies in nats (may be negative: this is a differential entropy).
    """
    s2 = np.asarray(sigma2, dtype=np.float64)
    if s2.ndim == 0:
        raise ValueError("gaussian_entropy: sigma2 must have a dimension axis (d,), got a scalar")
    if s2.shape[-1] == 0:
        raise ValueError("gaussian_entropy: the state dimension d is 0")
    if not np.all(np.isfinite(s2)) or np.any(s2 <= 0):
        raise ValueError("gaussian_entropy: variances must be finite and strictly positive")
    return 0.5 * np.sum(np.log(2.0 * np.pi * np.e * s2), axis=-1)
