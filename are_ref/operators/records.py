"""The records of the Bellman operators (:mod:`are_ref.operators`): one application, and the environment's
worst case of every transition row."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from are_ref.shared_cost import SharedCostResult

__all__ = ["BellmanResult", "EnvironmentResult", "finish_result"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class BellmanResult:
    """One application of a Bellman operator for agent i, state by state.

    Attributes
    ----------
    values : (S,) float64
        The operator's value. Evaluation: exact (up to rounding, and for pooled up to the certified bracket).
        Optimality: the value the returned ``x`` guarantees (a lower bound on (TV)(s)).
    lower, upper : (S,) float64
        A certified bracket of the exact operator value (for the sequential search, ``upper`` is a certified
        upper bound and ``lower`` = ``values`` the value achieved by ``x``).
    x : (S, k) float64
        The agent's mixed action: the given one (evaluation) or the maximiser (optimality).
    q : (S, n) float64
        Nature's distribution of the others' joint action (the marginal of ``w``); ν when interaction is off.
    w : (S, k, n) float64
        The perturbed joint play; x ⊗ q, or nature's joint distribution when ``perturb_own``.
    kernel : (S, k, n, S) float64 or EnvironmentResult
        Nature's transition rows as given to the record: an array (the input kernel itself, not a copy, when the
        environment is off; the pooled solution for ``pooled``) or the environment's result, whose rows are
        formed only when ``p_bar`` is read.
    q_values : (S, k, n) float64
        R + γ P̄·V per joint action at nature's solution (so ``values`` = Σ w·q_values, up to the pooled
        multiplier term λ(Σ w d − ρ_env), which vanishes at the optimum).
    multiplier : (S,) float64
        The pooled budget multiplier λ (NaN for the other structures).
    env_multiplier : (S, k, n) float64
        The environment rows' multipliers (NaN where not computed); used to warm-start the next sweep.
    exact : bool
        False only where the operator was computed by the sequential search (``lower``, ``upper`` then
        bracket it but need not be close).
    """

    values: Array
    lower: Array
    upper: Array
    x: Array
    q: Array
    w: Array
    kernel: Array | EnvironmentResult
    q_values: Array
    multiplier: Array
    env_multiplier: Array
    exact: bool

    @cached_property
    def p_bar(self) -> Array:
        """(S, k, n, S) float64: nature's transition rows (formed on first access when the record holds them lazily)."""
        return self.kernel if isinstance(self.kernel, np.ndarray) else self.kernel.p_bar

    @property
    def gap(self) -> Array:
        """upper − lower ≥ 0: the certified width of the bracket, per state."""
        return self.upper - self.lower


@dataclass(frozen=True)
class EnvironmentResult:
    """The environment's worst case of every transition row (the inner problem of Eq. 9).

    Attributes
    ----------
    q_nominal : (S, k, n) float64
        Q_nom = R + γ P·V.
    q_robust : (S, k, n) float64
        Q̲ = R + γ min_{p ∈ U(P_ab, ρ_env)} p·V (equal to ``q_nominal`` when the source is off).
    q_robust_lower : (S, k, n) float64
        A certified lower bound on Q̲ (from the dual bound); ``q_robust`` is attained by ``p_bar`` (for rows solved
        from the moments, within ``rows.error``: at most :data:`~are_ref.shared_cost.ACCEPT_RTOL` · range(V)).
    rows : (S, k, n, S) float64 or SharedCostResult
        The minimising rows (P when off), or the shared-cost solver's result, from which ``p_bar`` forms them.
    multiplier : (S, k, n) float64
        The rows' multipliers λ (NaN when off).

    ``p_bar`` (S, k, n, S) is computed on first access (exactly: p ∝ m e^{−β V}, elementwise) and cached; a sweep
    that only needs Q̲ never forms it.
    """

    q_nominal: Array
    q_robust: Array
    q_robust_lower: Array
    rows: Array | SharedCostResult
    multiplier: Array

    @cached_property
    def p_bar(self) -> Array:
        """(S, k, n, S) float64: the minimising transition rows."""
        if isinstance(self.rows, np.ndarray):
            return self.rows
        return self.rows.kernel().reshape(*self.q_nominal.shape, -1)

    @property
    def gap(self) -> float:
        """max (q_robust − q_robust_lower) ≥ 0."""
        return float(np.max(self.q_robust - self.q_robust_lower, initial=0.0))


def finish_result(
    R: Array,
    gamma: float,
    V: Array,
    x: Array,
    w: Array,
    kernel: Array | EnvironmentResult,
    lower: Array,
    upper: Array,
    values: Array,
    lam: Array,
    env_lam: Array,
    exact: bool,
) -> BellmanResult:
    """The record of one operator application: q the marginal of w (S, n), q_values R + γ P̄·V."""
    q = w.sum(axis=1)
    q = np.clip(q, 0.0, None)
    q = q / q.sum(axis=1, keepdims=True)
    # R + γ P̄·V: the environment's Q̲ (its rows are not formed), or from the given rows
    qv = kernel.q_robust if isinstance(kernel, EnvironmentResult) else R + gamma * (kernel @ V)
    return BellmanResult(values, lower, upper, x, q, w, kernel, qv, lam, env_lam, exact)
