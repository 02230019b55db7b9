r"""The two entropy estimators of §3.4 that measure (and, in Alg. 1 lines 5–6, size) the uncertainty sets.

Environmental uncertainty, Eq. 23, from the probabilistic dynamics model φ of Eq. 24 (a diagonal Gaussian
N(μ(s, a), diag σ²(s, a)) over the next state):

.. math::  H(s' \mid s, a) = \tfrac12 \log\big((2\pi e)^d \, |\operatorname{diag}\sigma^2|\big)
           = \tfrac12 \sum_{k=1}^d \big(\log 2\pi e + \log \sigma_k^2\big).

Interaction uncertainty, Eq. 25–27: the joint action's entropy H(a | s) under the factorisation
P(a | s) = ∏_i P(a_i | o_i) (Eq. 26), estimated from K joint actions a^k sampled from that product,

.. math::  \hat H(a \mid s) = -\frac1K \sum_{k=1}^K \sum_{i} \log P(a_i^k \mid o_i).

:func:`joint_entropy_mc` returns the estimate for several *subsets* of agents from the same samples (agent i's
interaction set concerns the others, j ≠ i); the exact values — the sum of the per-agent entropies, since the
distribution factorises — are :func:`categorical_entropy` and :func:`gaussian_entropy_eq23`, and the tests check
that the estimator converges to them at the rate of its standard error.
"""

from __future__ import annotations

import math

import torch

__all__ = ["LOG_2PI_E", "categorical_entropy", "gaussian_entropy_eq23", "joint_entropy_mc", "sample_log_probs"]

LOG_2PI_E = math.log(2.0 * math.pi * math.e)


def gaussian_entropy_eq23(logvar: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. 23: ½ Σ_k (log 2πe + log σ_k²) over the last axis (only the coordinates in ``mask``, if given)."""
    terms = 0.5 * (LOG_2PI_E + logvar)
    if mask is not None:
        terms = terms * mask.to(terms.dtype)
    return terms.sum(dim=-1)


def categorical_entropy(logits: torch.Tensor) -> torch.Tensor:
    """H(p) of p = softmax(logits) over the last axis (−inf logits are absent categories)."""
    logp = torch.log_softmax(logits, dim=-1)
    p = logp.exp()
    return -torch.where(p > 0, p * logp, torch.zeros_like(p)).sum(dim=-1)


def sample_log_probs(
    *,
    logits: torch.Tensor | None = None,
    mean: torch.Tensor | None = None,
    logvar: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
    k: int,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """log P(a_i^k | o_i) of K samples from each agent's distribution: shape (K, n, B).

    Categorical: ``logits`` (n, B, A) (−inf = absent action). Gaussian: ``mean``, ``logvar`` (n, B, d) with
    ``mask`` (n, d) of the dimensions that exist (padding excluded).
    """
    if k < 1:
        raise ValueError(f"need at least one sample (K >= 1), got {k}")
    if logits is not None:
        logp = torch.log_softmax(logits, dim=-1)
        n, b, a = logp.shape
        flat = logp.exp().reshape(n * b, a)
        idx = torch.multinomial(flat, k, replacement=True, generator=generator)  # (n·B, K)
        lp = logp.reshape(n * b, a).gather(1, idx)
        return lp.t().reshape(k, n, b)
    if mean is None or logvar is None:
        raise ValueError("sample_log_probs: give logits, or mean and logvar")
    n, b, d = mean.shape
    eps = torch.randn((k, n, b, d), generator=generator, device=mean.device, dtype=mean.dtype)
    # log N(μ + σε; μ, σ²) = −½ (ε² + log 2π + log σ²)
    terms = -0.5 * (eps * eps + math.log(2.0 * math.pi) + logvar.unsqueeze(0))
    if mask is not None:
        terms = terms * mask.to(terms.dtype).unsqueeze(0).unsqueeze(2)
    return terms.sum(dim=-1)


def joint_entropy_mc(log_probs: torch.Tensor, subsets: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. 27 from per-agent sample log-probabilities (K, n, B).

    ``subsets`` (m, n) 0/1 rows select agents (e.g. row i = the others of agent i); None = all agents.
    Returns (m, B) (or (B,) for all agents): −(1/K) Σ_k Σ_{i in subset} log P(a_i^k | o_i).
    """
    if log_probs.dim() != 3:
        raise ValueError(f"log_probs must have shape (K, n, B), got {tuple(log_probs.shape)}")
    if subsets is None:
        return -log_probs.sum(dim=1).mean(dim=0)
    return -torch.einsum("mn,knb->mb", subsets.to(log_probs.dtype), log_probs) / log_probs.shape[0]
