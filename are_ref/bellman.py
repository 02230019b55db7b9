r"""Robust Bellman operators of agent i (the paper, Eq. 5, 6 and 13; ``docs/tabular.md``, ``formulation.md``).

Agent i's view of a finite game at state s (:class:`~are_ref.game.AgentView`): its own action a ∈ A_i (k of
them), the others' joint action b ∈ A_{−i} (n of them), rewards R(s, a, b), kernel P(· | s, a, b), discount γ,
and ν(· | s) = π_{−i}(· | s), the others' nominal joint distribution (the product of their policies).
For a value
V: S → ℝ,

.. math::

    Q_{\text{nom}}(s, a, b) = R(s, a, b) + \gamma\, P(\cdot \mid s, a, b) \cdot V, \qquad
    \underline{Q}(s, a, b) = R(s, a, b) + \gamma \min_{p \in U(P(\cdot \mid s, a, b),\,
    \rho_{\text{env}})} p \cdot V .

The operators below act state by state (batched over s). Each comes in two forms: *evaluation* (x = π_i(· | s)
held fixed: the operator whose fixed point is agent i's robust value V_i^π) and *optimality* (the max over
x ∈ Δ(A_i): the robust best response, a robust MDP for agent i, Eq. 6; with the others' policies fixed this is
Eq. 13's inner max-min).

Nominal (both sources off; :func:`nominal_operator`):

.. math::   (T_x V)(s) = x^\top Q_{\text{nom}}(s)\, \nu(s), \qquad (TV)(s) = \max_a
(Q_{\text{nom}}(s)\, \nu(s))_a .

``rectangular`` (the product of the two sets; Eq. 5/6 with both minima independent):

.. math::   (TV)(s) = \max_{x \in \Delta} \min_{q \in U(\nu(s), \rho_{\text{int}})} x^\top
\underline{Q}(s)\, q,

the environment rows by :func:`~are_ref.worst_case.worst_case` (large sweeps, where every row shares the cost
V: by the Chebyshev moments of :func:`~are_ref.shared_cost.shared_cost_worst_case`), the max-min by
:func:`~are_ref.stage.solve_stage` (then polished, see :func:`stage_max_min`). A γ-contraction (monotone and
T(V + c) = TV + γc), with mixed x.

``sequential`` (the environment conditioned on the worst-case perturbed play, Eq. 9–10):

.. math::   q^*(x) = \arg\min_{q \in U(\nu, \rho_{\text{int}})} x^\top Q_{\text{nom}}\, q, \qquad
            (T_x V)(s) = x^\top \underline{Q}(s)\, q^*(x).

Ties in the first stage (a constant cost x^T Q_nom on the support, or a reachable argmin face, exactly as
:func:`~are_ref.worst_case.worst_case` classifies them) are broken against the agent: nature picks, among its
first-stage minimisers, the one minimising x^T Q̲ q (a lexicographic minimum; the face is again a KL ball, so
this is one more ``worst_case``). Evaluation is exact. The operator is not monotone (q* moves with V),
so it need
not contract. The optimality form max_x x^T Q̲ q*(x) is not a concave problem (q*(x) is a non-linear function
of x); it is computed exactly where it reduces (environment off: the rectangular stage; interaction
off: the best
pure action; k = 1) and otherwise by an honest search: every vertex and a simplex grid, then a pattern
search from
the three best points. Each candidate is evaluated exactly, so the returned value is a value that the
returned x
achieves (a lower bound on the operator); ``upper`` holds the certified bound
max_a (Q_nom q̃)_a ≥ max_x min_q x^T Q_nom q ≥ (TV)(s) at a feasible q̃, and ``exact`` is False.

``pooled`` (Eq. 9 read as one conditional-entropy budget per state): nature picks q ∈ U_int and rows P̄_ab with
Σ_ab w_ab d_ab(P̄_ab) ≤ ρ_env, w = x ⊗ q, with d_ab(p) = KL(p ‖ P_ab) (kl) or [H(P_ab) − H(p)]₊ (entropy). A
multiplier λ on the budget decouples the joint actions:

.. math::   \Phi_{ab}(\lambda) = R_{ab} + \min_p \big(\gamma\, p \cdot V + \lambda\, d_{ab}(p)\big), \qquad
            G(x, \lambda) = \min_{q \in U_{\text{int}}} x^\top \Phi(\lambda)\, q - \lambda \rho_{\text{env}},

    (T_x V)(s) = \max_{\lambda \ge 0} G(x, \lambda), \qquad
    (TV)(s) = \max_{\lambda \ge 0} \big[\mathrm{val}_{\text{int}}(\Phi(\lambda)) - \lambda
    \rho_{\text{env}}\big].

(Lagrange duality for the convex inner problem in P̄ at fixed (x, q), then Sion's theorem for min_q
max_λ, since
G is linear in q and concave in λ.) Closed forms: kl, Φ_ab(λ) = R_ab − λ log E_{P_ab} exp(−γV/λ); entropy,
Φ_ab(λ) − R_ab = D_ab(min(λ, μ*_ab)) with D_ab(μ) = μ H(P_ab) − μ log Σ_s' exp(−γV(s')/μ) and μ*_ab the
multiplier of the radius-0 entropy worst case (the dual function capped at its maximiser). Each Φ_ab is
concave
and nondecreasing in λ, and λ* ∈ [0, γ span(V)/ρ_env]. Evaluation: G(x, ·) is concave, maximised by
multisection
on its supergradient Σ_ab w_ab d_ab(p_ab(λ)) − ρ_env, with the tangent-line upper bound as certificate.
Optimality: val_int(Φ(λ)) − λρ is *not* concave in λ (a max over x of concave functions); it is maximised by a
branch and bound that uses only the monotonicity of Φ: on [λ1, λ2], val(Φ(λ)) − λρ ≤ val_hi(Φ(λ2)) − λ1 ρ. The
bound gap is certified (``upper``), and the returned x is then evaluated exactly. A γ-contraction.

``perturb_own`` (nature perturbs the joint action x ⊗ ν within U(x ⊗ ν, ρ_int), Alg. 1 line 9).
Evaluation: one
``worst_case`` over the joint action. Optimality: for kl, f(x) = min_{w ∈ U(x⊗ν)} ⟨Q̲, w⟩ =
max_μ −μ log Σ_ab x_a ν_b e^{−Q̲_ab/μ} − μρ is convex in x (a max of convex functions), so a pure action is
optimal: (TV)(s) = max_a min_{q ∈ U(ν)} Q̲(s, a, ·) q. For entropy, U(x ⊗ ν) = {w : H(w) ≥ H(x) + H(ν) − ρ}
depends on x only through H(x) and shrinks as H(x) grows, so f is nondecreasing in H(x) and the uniform x is
optimal. (Neither is a concavity argument: for kl the best-response set is made of vertices and need not be
convex, so an equilibrium with perturb_own may fail to exist.) The same two facts hold for the pooled
structure
(for fixed λ). The sequential structure with perturb_own uses the search.

A source switched off (radius ``None``): interaction off ⇒ q = ν; environment off ⇒ P̄ = P.

References: Nilim & El Ghaoui (2005) and Iyengar (2005) (robust dynamic programming); Wiesemann, Kuhn & Rustem
(2013) (s-rectangular sets, mixed policies); Puterman (1994) §6.3 (the stopping rule), §6.5 (modified policy
iteration); Sion (1958).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.entropy import shannon_entropy
from are_ref.shared_cost import SharedCostResult, shared_cost_worst_case
from are_ref.spec import UncertaintySpec
from are_ref.stage import _fast_stage, _polish_corner, solve_stage
from are_ref.worst_case import in_set, worst_case

__all__ = [
    "BellmanResult",
    "EnvironmentResult",
    "StageBound",
    "action_values",
    "environment_worst_case",
    "evaluation_operator",
    "is_contraction",
    "nominal_operator",
    "optimality_operator",
    "pooled_phi",
    "stage_max_min",
]

Array = NDArray[np.float64]
Index = NDArray[np.intp]
Mask = NDArray[np.bool_]

#: Above this many entries (rows × next states) the environment worst case uses the shared-cost (moment) solver.
FAST_ENV_MIN_ENTRIES = 10_000  # (measured: the moment solver is faster than worst_case from ~10^4 entries)
_PROB_ATOL = 1e-9


# ----------------------------------------------------------------------------------------------------
# Records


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


@dataclass(frozen=True)
class StageBound:
    """A batch of stage problems max_x min_{q ∈ U(ν, ρ)} xᵀMq with a certified bracket.

    Attributes
    ----------
    value : (B,) float64    min_{q ∈ U} xᵀMq at the returned x (what x guarantees; a lower bound).
    upper : (B,) float64    max_a (M q̂)_a at the feasible q̂ = ``q_dual``: an upper bound on the stage value.
    x : (B, k) float64      the maximiser.
    q : (B, n) float64      nature's response to x (attains ``value``).
    q_dual : (B, n) float64 the feasible q̂ certifying ``upper`` (nature's minimax strategy up to the gap).
    """

    value: Array
    upper: Array
    x: Array
    q: Array
    q_dual: Array


# ----------------------------------------------------------------------------------------------------
# Validation


def _arr(value: ArrayLike, name: str) -> Array:
    a = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: entries must be finite")
    return a


def _check_rows_simplex(a: Array, name: str) -> None:
    if np.any(a < 0) or np.any(np.abs(a.sum(axis=-1) - 1.0) > _PROB_ATOL):
        raise ValueError(f"{name}: rows must be probability distributions (>= 0, summing to 1 within 1e-9)")


def _validate(
    rewards: ArrayLike,
    transitions: ArrayLike,
    gamma: float,
    nu: ArrayLike,
    V: ArrayLike,
    x: ArrayLike | None = None,
    check: bool = True,
) -> tuple[Array, Array, float, Array, Array, Array | None]:
    if not check:
        X0 = None if x is None else np.asarray(x, dtype=np.float64)
        return (np.asarray(rewards, dtype=np.float64), np.asarray(transitions, dtype=np.float64),
                float(gamma), np.asarray(nu, dtype=np.float64), np.asarray(V, dtype=np.float64), X0)
    R = _arr(rewards, "rewards")
    if R.ndim != 3:
        raise ValueError(f"rewards: needs shape (S, A_i, A_-i), got {R.shape}")
    S, k, n = R.shape
    P = _arr(transitions, "transitions")
    if P.shape != (S, k, n, S):
        raise ValueError(f"transitions: needs shape (S, A_i, A_-i, S) = {(S, k, n, S)}, got {P.shape}")
    _check_rows_simplex(P, "transitions")
    if isinstance(gamma, bool) or not isinstance(gamma, int | float) or not 0.0 <= float(gamma) < 1.0:
        raise ValueError(f"gamma: must be a float in [0, 1), got {gamma!r}")
    N = _arr(nu, "nu")
    if N.shape != (S, n):
        raise ValueError(f"nu: needs shape (S, A_-i) = {(S, n)}, got {N.shape}")
    _check_rows_simplex(N, "nu")
    Vv = _arr(V, "V")
    if Vv.shape != (S,):
        raise ValueError(f"V: needs shape (S,) = ({S},), got {Vv.shape}")
    X = None
    if x is not None:
        X = _arr(x, "x")
        if X.shape != (S, k):
            raise ValueError(f"x: needs shape (S, A_i) = {(S, k)}, got {X.shape}")
        _check_rows_simplex(X, "x")
    return R, P, float(gamma), N, Vv, X


def _check_spec(spec: UncertaintySpec) -> None:
    if not isinstance(spec, UncertaintySpec):
        raise ValueError(f"spec: must be an UncertaintySpec, got {type(spec).__name__}")


def is_contraction(spec: UncertaintySpec) -> bool:
    """Whether the operators for ``spec`` are γ-contractions in the sup norm (monotone and discounting).

    True for every structure except ``sequential`` with both sources on (its q* moves with V, so it is not
    monotone; environment or interaction off, it equals the rectangular operator).
    """
    return not (spec.structure == "sequential" and spec.interaction_on and spec.environment_on)


# ----------------------------------------------------------------------------------------------------
# Family helpers


def _base_radius(nu: Array, rho: float | Array, family: str) -> tuple[Array, Array]:
    """The family's set U(ν, ρ) as a KL ball {p : KL(p ‖ m) ≤ r} (see :mod:`are_ref.worst_case`)."""
    rho_a = np.broadcast_to(np.asarray(rho, dtype=np.float64), nu.shape[:-1])
    if family == "kl":
        return nu, np.array(rho_a, dtype=np.float64)
    n = nu.shape[-1]
    r = rho_a + math.log(n) - shannon_entropy(nu)
    return np.full_like(nu, 1.0 / n), np.maximum(r, 0.0)


# ----------------------------------------------------------------------------------------------------
# Environment: the worst case of each transition row against V


def _kl_to_uniform(rows: Array) -> Array:
    """KL(P_r ‖ u) = Σ_j P_rj log(n P_rj) for each row of ``rows`` (B, n); 0 up to one rounding at P_r = u.

    In blocks of ≈ 16 MB through one reused buffer: a (B, n) temporary of a large kernel costs more in first
    touches of fresh memory than the logarithms themselves. Zero entries give 0 · log(tiny) = 0.
    """
    B, n = rows.shape
    out = np.empty(B)
    step = max(1, (1 << 21) // n)
    buf = np.empty((min(step, B), n))
    tiny = np.finfo(np.float64).tiny
    for i in range(0, B, step):
        blk = rows[i : i + step]
        w = buf[: blk.shape[0]]
        np.multiply(blk, float(n), out=w)
        np.maximum(w, tiny, out=w)
        np.log(w, out=w)
        out[i : i + step] = np.einsum("ij,ij->i", blk, w)
    return out


def environment_worst_case(
    rewards: ArrayLike,
    transitions: ArrayLike,
    gamma: float,
    V: ArrayLike,
    spec: UncertaintySpec,
    *,
    radius: float | None | str = "spec",
    warm_multiplier: Array | None = None,
    fast: bool | None = None,
) -> EnvironmentResult:
    """Q_nom and Q̲ = R + γ min_{p ∈ U(P_ab, ρ_env)} p·V for every (s, a, b) (Eq. 9, each row in its own set).

    Parameters
    ----------
    rewards : (S, k, n); transitions : (S, k, n, S); gamma in [0, 1); V : (S,).
    spec : the family and ρ_env (``radius`` overrides ρ_env when given; None = off).
    warm_multiplier : (S, k, n) multipliers of a previous call (warm start of the shared-cost solver).
    fast : use the shared-cost solver :func:`~are_ref.shared_cost.shared_cost_worst_case` (every row shares the
        cost V: one matrix product of the kernel with a Chebyshev basis of V, then O(L) per row and Newton step;
        rows it cannot certify go to ``worst_case``). Default: when S·k·n·S ≥ :data:`FAST_ENV_MIN_ENTRIES`;
        otherwise :func:`~are_ref.worst_case.worst_case` row by row, batched.

    The rows of the result (``p_bar``) are formed only when read.
    """
    _check_spec(spec)
    R = np.asarray(rewards, dtype=np.float64)
    P = np.asarray(transitions, dtype=np.float64)
    Vv = np.asarray(V, dtype=np.float64)
    rho = spec.rho_env if radius == "spec" else radius
    S = P.shape[0]
    rows = P.reshape(-1, S)
    use_fast = fast if fast is not None else rows.size >= FAST_ENV_MIN_ENTRIES
    if rho is None or gamma == 0.0 or not use_fast or spec.family != "kl":
        q_nom = R + gamma * (P @ Vv)
    if rho is None or gamma == 0.0:
        nan = np.full(R.shape, np.nan)
        return EnvironmentResult(q_nom, q_nom, q_nom, P, nan)  # p_bar is the (read-only) kernel itself
    rho_f = float(rho)
    shape = R.shape
    if use_fast:
        if spec.family == "kl":
            base, r = rows, np.full(rows.shape[0], rho_f)
        else:  # H(P_ab) − H(p) ≤ ρ ⇔ KL(p ‖ u) ≤ ρ + KL(P_ab ‖ u): one uniform base shared by every row
            base = np.full(S, 1.0 / S)
            r = np.maximum(rho_f + _kl_to_uniform(rows), 0.0)
        warm = None if warm_multiplier is None else np.asarray(warm_multiplier, dtype=np.float64).reshape(-1)
        sc = shared_cost_worst_case(Vv, base, r, warm_multiplier=warm, check=False)
        if spec.family == "kl":  # P·V from the same matrix product (the first Chebyshev moment)
            q_nom = R + gamma * sc.nominal.reshape(shape)
        return EnvironmentResult(
            q_nominal=q_nom,
            q_robust=R + gamma * sc.value.reshape(shape),
            q_robust_lower=R + gamma * np.minimum(sc.dual, sc.value).reshape(shape),
            rows=sc,
            multiplier=sc.multiplier.reshape(shape),
        )
    wc = worst_case(Vv, rows, rho_f, spec.family)
    return EnvironmentResult(
        q_nominal=q_nom,
        q_robust=R + gamma * wc.value.reshape(shape),
        q_robust_lower=R + gamma * np.minimum(wc.dual, wc.value).reshape(shape),
        rows=wc.p.reshape(P.shape),
        multiplier=wc.multiplier.reshape(shape),
    )


# ----------------------------------------------------------------------------------------------------
# The interaction stage: max_x min_{q ∈ U(ν, ρ)} xᵀ M q, polished


def _kkt_residual(
    M: Array, m: Array, r: Array, x: Array, u: Array, v: Array, S_mask: Array
) -> tuple[Array, Array]:
    """Residual and Jacobian of the stage KKT system in (x, u = log β, v) for scaled payoffs M ∈ [0, 1].

    With c = Mᵀx and nature's Gibbs response q ∝ m e^{−βc} (KL(q ‖ m) = r when the set binds):
    (Mq)_a = v on the support S, x_a = 0 off it, Σ x = 1, KL(q ‖ m) = r.
    """
    B, k, n = M.shape
    supp = m > 0
    beta = np.exp(np.minimum(u, 700.0))  # a diverging row gives a non-finite residual and is rejected
    c = np.einsum("bkn,bk->bn", M, x)
    cmin = np.min(np.where(supp, c, np.inf), axis=1)
    with np.errstate(under="ignore", over="ignore", invalid="ignore"):
        e = np.where(supp, m * np.exp(-beta[:, None] * np.where(supp, c - cmin[:, None], 0.0)), 0.0)
    Z = e.sum(axis=1)
    q = e / Z[:, None]
    cbar = np.sum(q * c, axis=1)
    dc = np.where(supp, c - cbar[:, None], 0.0)
    Sc = q * dc
    var = np.sum(Sc * dc, axis=1)
    Mq = np.einsum("bkn,bn->bk", M, q)
    MSc = np.einsum("bkn,bn->bk", M, Sc)
    kl = -beta * (cbar - cmin) - np.log(Z)
    A = M - Mq[:, :, None]
    AqA = np.einsum("bkn,bn,bjn->bkj", A, q, A)
    F = np.zeros((B, k + 2))
    F[:, :k] = np.where(S_mask, Mq - v[:, None], x)
    F[:, k] = x.sum(axis=1) - 1.0
    F[:, k + 1] = kl - r
    J = np.zeros((B, k + 2, k + 2))
    eye = np.broadcast_to(np.eye(k), (B, k, k))
    J[:, :k, :k] = np.where(S_mask[:, :, None], -beta[:, None, None] * AqA, eye)
    # ∂/∂u = β ∂/∂β
    J[:, :k, k] = np.where(S_mask, -MSc * beta[:, None], 0.0)
    J[:, :k, k + 1] = np.where(S_mask, -1.0, 0.0)
    J[:, k, :k] = 1.0
    J[:, k + 1, :k] = (beta**2)[:, None] * MSc
    J[:, k + 1, k] = beta * beta * var
    return F, J


def _polish_stage(M: Array, m: Array, r: Array, x0: Array, beta0: Array) -> tuple[Array, Mask]:
    """Newton on the stage KKT system from (x0, β0), adjusting the support (see :func:`_kkt_residual`).

    Rows are scaled payoffs (B, k, n) ∈ [0, 1]; returns x (B, k) and a mask of rows that converged with a
    consistent support. The caller certifies x with the closed-form inner problem.
    """
    B, k, n = M.shape
    x = np.clip(x0, 0.0, None)
    x = x / x.sum(axis=1, keepdims=True)
    S_mask = x > 1e-6
    S_mask[np.arange(B), np.argmax(x, axis=1)] = True
    x = np.where(S_mask, x, 0.0)
    x = x / x.sum(axis=1, keepdims=True)
    u = np.log(beta0)
    F, _ = _kkt_residual(M, m, r, x, u, np.zeros(B), S_mask)
    Mq = F[:, :k]
    v = np.max(np.where(S_mask, Mq, -np.inf), axis=1)
    ok = np.zeros(B, dtype=bool)
    active = np.ones(B, dtype=bool)
    for _round in range(6):
        for _it in range(40):
            act = np.flatnonzero(active)
            if act.size == 0:
                break
            F, J = _kkt_residual(M[act], m[act], r[act], x[act], u[act], v[act], S_mask[act])
            norm = np.max(np.abs(F), axis=1)
            conv = norm < 1e-13
            try:
                step = -np.linalg.solve(J, F[:, :, None])[:, :, 0]
            except np.linalg.LinAlgError:
                step = np.stack([np.linalg.lstsq(J[j], -F[j], rcond=None)[0] for j in range(act.size)])
            step = np.where(np.isfinite(step), step, 0.0)
            # limit the step in u (β changes by at most e^{±2} per iteration)
            du = np.clip(step[:, k], -2.0, 2.0)
            t = np.ones(act.size)
            accepted = conv.copy()
            xa, ua, va = x[act].copy(), u[act].copy(), v[act].copy()
            for _ls in range(12):
                todo = np.flatnonzero(~accepted)
                if todo.size == 0:
                    break
                xn = xa[todo] + t[todo, None] * step[todo, :k]
                un = ua[todo] + t[todo] * du[todo]
                vn = va[todo] + t[todo] * step[todo, k + 1]
                Fn, _ = _kkt_residual(M[act[todo]], m[act[todo]], r[act[todo]], xn, un, vn, S_mask[act[todo]])
                nn = np.max(np.abs(Fn), axis=1)
                good = np.isfinite(nn) & ((nn < (1.0 - 1e-4 * t[todo]) * norm[todo]) | (t[todo] < 1e-3))
                gi = todo[good]
                xa[gi], ua[gi], va[gi] = xn[good], un[good], vn[good]
                accepted[gi] = True
                t[todo[~good]] *= 0.5
            x[act], u[act], v[act] = xa, ua, va
            stalled = ~conv & (t < 1e-3)
            active[act[conv | stalled]] = False
            ok[act[conv]] = True
            ok[act[stalled]] = False
        # support check on the rows that converged
        F, _ = _kkt_residual(M, m, r, x, u, v, S_mask)
        beta = np.exp(np.minimum(u, 700.0))
        c = np.einsum("bkn,bk->bn", M, x)
        supp = m > 0
        cmin = np.min(np.where(supp, c, np.inf), axis=1)
        with np.errstate(under="ignore", over="ignore", invalid="ignore"):
            e = np.where(supp, m * np.exp(-beta[:, None] * np.where(supp, c - cmin[:, None], 0.0)), 0.0)
        q = e / e.sum(axis=1, keepdims=True)
        Mq = np.einsum("bkn,bn->bk", M, q)
        neg = S_mask & (x < -1e-13)
        viol = ~S_mask & (Mq > v[:, None] + 1e-12)
        change = ok & (np.any(neg, axis=1) | np.any(viol, axis=1))
        if not np.any(change):
            break
        for j in np.flatnonzero(change):
            if np.any(neg[j]):
                a = int(np.argmin(np.where(neg[j], x[j], np.inf)))
                S_mask[j, a] = False
                x[j, a] = 0.0
            else:
                a = int(np.argmax(np.where(viol[j], Mq[j], -np.inf)))
                S_mask[j, a] = True
            xj = np.clip(x[j], 0.0, None)
            if xj.sum() <= 0:
                xj = S_mask[j].astype(float)
            x[j] = np.where(S_mask[j], xj, 0.0) / np.where(S_mask[j], xj, 0.0).sum()
            if not np.isfinite(x[j]).all():
                x[j] = S_mask[j] / S_mask[j].sum()
            ok[j] = False
            active[j] = True
    x = np.clip(x, 0.0, None)
    x = x / x.sum(axis=1, keepdims=True)
    return x, ok


def _certify(
    M: Array, nu: Array, radius: Array, family: str, x: Array, q_alt: Array | None = None
) -> StageBound:
    """The closed-form certificate of a candidate x: nature's response and the best reply to a feasible q̂.

    q̂ is nature's response to x, or ``q_alt`` (rows with NaN skipped) where that is feasible and better.
    """
    wc = worst_case(np.einsum("bkn,bk->bn", M, x), nu, radius, family)
    q_dual = wc.p.copy()
    upper = np.max(np.einsum("bkn,bn->bk", M, q_dual), axis=1)
    if q_alt is not None:
        have = np.all(np.isfinite(q_alt), axis=1)
        if np.any(have):
            qa = np.where(have[:, None], q_alt, nu)
            feas = have & in_set(qa, nu, radius, family, atol=0.0)
            up_alt = np.max(np.einsum("bkn,bn->bk", M, qa), axis=1)
            use = feas & (up_alt < upper)
            q_dual[use] = qa[use]
            upper = np.where(use, up_alt, upper)
    # the exact min_q xᵀMq lies in [dual, value]; the smaller is what x certifiably guarantees
    value = np.minimum(wc.value, wc.dual)
    return StageBound(value=value, upper=np.maximum(upper, value), x=x, q=wc.p, q_dual=q_dual)


def _pick(a: StageBound, b: StageBound, use_b: Mask) -> StageBound:
    sel = use_b[:, None]
    return StageBound(
        value=np.where(use_b, b.value, a.value),
        upper=np.where(use_b, b.upper, a.upper),
        x=np.where(sel, b.x, a.x),
        q=np.where(sel, b.q, a.q),
        q_dual=np.where(sel, b.q_dual, a.q_dual),
    )


def _replace_rows(a: StageBound, idx: Index, value: Array, upper: Array, x: Array, q: Array,
                  q_dual: Array) -> StageBound:
    out = StageBound(value=a.value.copy(), upper=a.upper.copy(), x=a.x.copy(), q=a.q.copy(),
                     q_dual=a.q_dual.copy())
    out.value[idx], out.upper[idx], out.x[idx], out.q[idx], out.q_dual[idx] = value, upper, x, q, q_dual
    return out


def stage_max_min(
    M: ArrayLike,
    nu: ArrayLike,
    radius: float | None | ArrayLike,
    family: str,
    *,
    warm_x: ArrayLike | None = None,
    gap_target: float = 1e-12,
) -> StageBound:
    """max_{x ∈ Δ} min_{q ∈ U(ν, ρ)} xᵀ M q for a batch (B, k, n), with a certified bracket [value, upper].

    :func:`~are_ref.stage.solve_stage` (its active-set Newton method, started from ``warm_x``, a previous
    sweep's maximiser, where given) solves the batch to ``gap_target`` relative to range M. Its x is certified
    here by the closed-form inner problem (value = min(primal, dual) of min_q xᵀMq, upper = max_a (M q̂)_a at a
    feasible q̂). Rows whose gap still exceeds ``gap_target`` · (1 + range M) are polished: by Newton's method on
    the KKT system of the saddle point where nature's divergence constraint binds (support S of x; (Mq*)_a equal
    on S, q* nature's Gibbs response with KL(q* ‖ m) = r), and by the support linear solve of
    :func:`_polish_corner` where it is slack; the best certified candidate is kept. ``radius`` None:
    interaction off, exactly max_a (Mν)_a at a pure x.
    """
    Ma = np.asarray(M, dtype=np.float64)
    nu_a = np.asarray(nu, dtype=np.float64)
    if Ma.ndim != 3 or nu_a.shape != (Ma.shape[0], Ma.shape[2]):
        raise ValueError(f"M must be (B, k, n) and nu (B, n); got {Ma.shape} and {nu_a.shape}")
    B, k, n = Ma.shape
    if radius is None or n == 1:
        pay = np.einsum("bkn,bn->bk", Ma, nu_a)
        a = np.argmax(pay, axis=1)
        x = np.zeros((B, k))
        x[np.arange(B), a] = 1.0
        val = pay[np.arange(B), a]
        return StageBound(value=val, upper=val.copy(), x=x, q=nu_a.copy(), q_dual=nu_a.copy())
    rad = np.broadcast_to(np.asarray(radius, dtype=np.float64), (B,)).copy()
    if k == 1:
        wc = worst_case(Ma[:, 0, :], nu_a, rad, family)
        return StageBound(value=np.minimum(wc.value, wc.dual), upper=wc.value, x=np.ones((B, 1)), q=wc.p,
                          q_dual=wc.p)
    wx = None
    if warm_x is not None:
        wx = np.asarray(warm_x, dtype=np.float64)
        if wx.shape != (B, k):
            raise ValueError(f"warm_x must have shape {(B, k)}, got {wx.shape}")
        # a start needs a positive sum: rows that do not have one start from the uniform x
        wx = np.where((np.all(wx >= 0, axis=1) & (wx.sum(axis=1) > 0))[:, None], np.clip(wx, 0.0, None), 1.0)
    rng_M = np.ptp(Ma, axis=(1, 2))
    target = gap_target * (1.0 + rng_M)
    x0 = np.full((B, k), 1.0 / k) if wx is None else wx / wx.sum(axis=1, keepdims=True)
    st, _ = _fast_stage(Ma, nu_a, rad, family, gap_target, x0)
    best = _certify(Ma, nu_a, rad, family, st.x, st.dual_q)
    for attempt in ("polish", "paths"):
        need = np.flatnonzero((best.upper - best.value) > target)
        if not need.size:
            break
        if attempt == "polish":
            cand = _polish_rows(Ma[need], nu_a[need], rad[need], family, best.x[need], target[need])
        else:  # solve_stage with its central-path and LP fallbacks
            full = solve_stage(Ma[need], nu_a[need], rad[need], family, tol=gap_target, warm_x=best.x[need])
            cand = _certify(Ma[need], nu_a[need], rad[need], family, full.x, full.dual_q)
        use = (cand.upper - cand.value) < (best.upper[need] - best.value[need])
        best = _replace_rows(best, need[use], cand.value[use], cand.upper[use], cand.x[use], cand.q[use],
                             cand.q_dual[use])
    return best


def _polish_rows(Ma: Array, nu_a: Array, rad: Array, family: str, x0: Array, target: Array) -> StageBound:
    """Certify x0, its interior Newton polish and its slack-regime support solve; the best per row (B, k, n)."""
    B, k, n = Ma.shape
    rng_M = np.ptp(Ma, axis=(1, 2))
    m, r = _base_radius(nu_a, rad, family)
    lo = Ma.min(axis=(1, 2))
    Ms = (Ma - lo[:, None, None]) / np.where(rng_M > 0, rng_M, 1.0)[:, None, None]

    def better(a: StageBound, b: StageBound) -> Mask:
        return (b.upper - b.value) < (a.upper - a.value)

    wc = worst_case(np.einsum("bkn,bk->bn", Ms, x0), m, r, "kl")
    lam = wc.multiplier
    live = (r > 0) & (rng_M > 0)
    best_c = _certify(Ma, nu_a, rad, family, x0)
    interior = live & np.isfinite(lam) & (lam > 0)
    if np.any(interior):
        xi = x0.copy()
        xp, okp = _polish_stage(Ms[interior], m[interior], r[interior], x0[interior], 1.0 / lam[interior])
        xi[np.flatnonzero(interior)[okp]] = xp[okp]
        cand = _certify(Ma, nu_a, rad, family, xi)
        best_c = _pick(best_c, cand, better(best_c, cand))
    # where the interior polish did not close the gap, try the slack regime (λ = 0)
    slack = live & ((best_c.upper - best_c.value) > target)
    if np.any(slack):
        xs = x0.copy()
        q_alt = np.full((B, n), np.nan)
        xc, qc, okc = _polish_corner(Ms[slack], m[slack], r[slack], x0[slack])
        sel = np.flatnonzero(slack)[okc]
        xs[sel] = xc[okc]
        q_alt[sel] = qc[okc]
        cand = _certify(Ma, nu_a, rad, family, xs, q_alt)
        best_c = _pick(best_c, cand, better(best_c, cand))
    return best_c


# ----------------------------------------------------------------------------------------------------
# Nominal operator


def nominal_operator(
    rewards: ArrayLike,
    transitions: ArrayLike,
    gamma: float,
    nu: ArrayLike,
    V: ArrayLike,
    x: ArrayLike | None = None,
    *,
    check: bool = True,
) -> BellmanResult:
    """The nominal Bellman operator of agent i (both sources off; Eq. 3 with the others' policies fixed).

    (T_x V)(s) = xᵀ Q_nom(s) ν(s) for a given x (S, k); (TV)(s) = max_a (Q_nom(s) ν(s))_a (the first
    maximising
    pure action) when ``x`` is None. Shapes: rewards (S, k, n), transitions (S, k, n, S), nu (S, n), V (S,).
    """
    R, P, g, N, Vv, X = _validate(rewards, transitions, gamma, nu, V, x, check)
    S, k, n = R.shape
    Q = R + g * (P @ Vv)
    pay = np.einsum("sab,sb->sa", Q, N)
    if X is None:
        a = np.argmax(pay, axis=1)
        X = np.zeros((S, k))
        X[np.arange(S), a] = 1.0
    val = np.einsum("sa,sa->s", X, pay)
    w = X[:, :, None] * N[:, None, :]
    nan = np.full(S, np.nan)
    return BellmanResult(val, val.copy(), val.copy(), X, N.copy(), w, P, Q, nan,
                         np.full(R.shape, np.nan), True)


# ----------------------------------------------------------------------------------------------------
# Pooled structure


@dataclass(frozen=True)
class PooledPhi:
    """Φ(λ) of the pooled structure and its minimisers.

    Attributes: phi (..., k, n) = Φ_ab(λ); p (..., k, n, S) the minimising rows; d (..., k, n) = d_ab(p).
    """

    phi: Array
    p: Array
    d: Array


class _PooledEnv:
    """The per-sweep data of Φ_ab(λ) = R_ab + min_p (γ p·V + λ d_ab(p)) for one agent (module docstring)."""

    def __init__(self, R: Array, P: Array, gamma: float, V: Array, family: str) -> None:
        self.R, self.P, self.gamma, self.family = R, P, gamma, family
        c = gamma * V
        self.c = c
        S = V.shape[0]
        self.span = float(np.ptp(c)) if S > 1 else 0.0
        supp = P > 0
        self.supp = supp
        if family == "kl":
            self.cmin = np.min(np.where(supp, c, np.inf), axis=-1)  # (S, k, n)
            self.shift = np.where(supp, c - self.cmin[..., None], 0.0)
            at_min = supp & (self.shift == 0.0)
            self.p0 = np.where(at_min, P, 0.0)
            mass = self.p0.sum(axis=-1)
            self.p0 = self.p0 / mass[..., None]
            self.d0 = -np.log(mass)
        else:
            self.h = shannon_entropy(P)
            wc0 = worst_case(c, P.reshape(-1, S), 0.0, "entropy")
            shape = R.shape
            self.val0 = np.minimum(wc0.value, wc0.dual).reshape(shape)
            self.mu0 = wc0.multiplier.reshape(shape)
            self.pcap = wc0.p.reshape(P.shape)
            self.cmin_all = float(np.min(c))
            self.shift_all = c - self.cmin_all
            at = self.shift_all == 0.0
            self.p_at0 = at / at.sum()
            self.h_at0 = math.log(int(at.sum()))

    def phi(self, states: Index, lam: Array, need_p: bool = False) -> PooledPhi:
        """Φ for rows ``states`` (B,) at multipliers ``lam`` (B, K): arrays (B, K, k, n[, S])."""
        R = self.R[states][:, None]
        t = lam[:, :, None, None]
        if self.family == "kl":
            P = self.P[states][:, None]
            shift = self.shift[states][:, None]
            cmin = self.cmin[states][:, None]
            pos = t > 0
            ts = np.where(pos, t, 1.0)[..., None]
            with np.errstate(under="ignore"):
                e = np.where(self.supp[states][:, None], P * np.exp(-shift / ts), 0.0)
            Z = e.sum(axis=-1)
            # log Z with log1p for large t (small exponents): log(1 + Σ P (e^{−shift/t} − 1))
            with np.errstate(under="ignore"):
                zm1 = np.sum(np.where(self.supp[states][:, None], P * np.expm1(-shift / ts), 0.0), axis=-1)
            with np.errstate(divide="ignore"):  # log1p(−1) in the branch np.where does not select
                logZ = np.where(np.abs(zm1) < 0.5, np.log1p(zm1), np.log(Z))
            pe = e / Z[..., None]
            d = np.maximum(-np.sum(pe * shift, axis=-1) / np.where(pos, t, 1.0) - logZ, 0.0)
            env = cmin - np.where(pos, t, 0.0) * logZ
            env = np.where(pos, env, cmin)
            d = np.where(pos, d, self.d0[states][:, None])
            p = np.where(pos[..., None], pe, self.p0[states][:, None]) if need_p else pe[..., :0]
            return PooledPhi(phi=R + env, p=p, d=d)
        # entropy: Φ − R = D(min(λ, μ*)), D(μ) = μ h − μ log Σ exp(−c/μ)
        h = self.h[states][:, None]
        mu0 = self.mu0[states][:, None]
        below = t < mu0
        pos = t > 0
        ts = np.where(pos, t, 1.0)
        # the Gibbs distribution exp(−c/t) over all next states (shared across rows of a state for fixed t)
        ex = np.exp(-self.shift_all[None, None, :] / ts[..., 0, 0][..., None])  # (B, K, S)
        Zt = ex.sum(axis=-1)
        g = ex / Zt[..., None]
        Hg = shannon_entropy(g)
        D = t * h + self.cmin_all - t * np.log(Zt)[..., None, None]
        D = np.where(pos, D, self.cmin_all)
        Hg_b = np.where(pos[..., 0, 0], Hg, self.h_at0)  # λ = 0: uniform on the argmin of V
        d_gibbs = np.maximum(h - Hg_b[..., None, None], 0.0)
        env = np.where(below, D, self.val0[states][:, None])
        d = np.where(below, d_gibbs, 0.0)
        if need_p:
            gib = np.where(pos[..., 0, 0][..., None], g, self.p_at0[None, None, :])
            p = np.where(below[..., None], gib[:, :, None, None, :], self.pcap[states][:, None])
        else:
            p = np.zeros(d.shape + (0,))
        return PooledPhi(phi=R + env, p=p, d=d)


def pooled_phi(
    rewards: ArrayLike, transitions: ArrayLike, gamma: float, V: ArrayLike, lam: ArrayLike, family: str
) -> PooledPhi:
    """Φ_ab(λ) = R_ab + min_p (γ p·V + λ d_ab(p)) at one λ per state: rewards (S, k, n), transitions
    (S, k, n, S), V (S,), lam (S,) ≥ 0 → arrays (S, k, n[, S]). The closed forms are in the module
    docstring."""
    R = np.asarray(rewards, dtype=np.float64)
    P = np.asarray(transitions, dtype=np.float64)
    lam_a = np.asarray(lam, dtype=np.float64)
    if lam_a.shape != (R.shape[0],) or np.any(lam_a < 0) or not np.all(np.isfinite(lam_a)):
        raise ValueError(f"lam: needs shape (S,) = ({R.shape[0]},) with finite entries >= 0")
    env = _PooledEnv(R, P, float(gamma), np.asarray(V, dtype=np.float64), family)
    out = env.phi(np.arange(R.shape[0]), lam_a[:, None], need_p=True)
    return PooledPhi(phi=out.phi[:, 0], p=out.p[:, 0], d=out.d[:, 0])


def _inner_int(
    pay_joint: Array, x: Array, nu: Array, rho_int: float | None, family: str, perturb_own: bool
) -> tuple[Array, Array, Array]:
    """min over nature's interaction set of Σ w·pay, w the perturbed joint play.

    pay_joint (B, k, n); x (B, k); nu (B, n). Returns value (B,) (attained), dual (B,) (certified lower
    bound),
    w (B, k, n).
    """
    B, k, n = pay_joint.shape
    if rho_int is None:
        w = x[:, :, None] * nu[:, None, :]
        val = np.einsum("bkn,bkn->b", pay_joint, w)
        return val, val, w
    if perturb_own:
        nom = (x[:, :, None] * nu[:, None, :]).reshape(B, k * n)
        wc = worst_case(pay_joint.reshape(B, k * n), nom, rho_int, family)
        return wc.value, np.minimum(wc.dual, wc.value), wc.p.reshape(B, k, n)
    c = np.einsum("bkn,bk->bn", pay_joint, x)
    wc = worst_case(c, nu, rho_int, family)
    return wc.value, np.minimum(wc.dual, wc.value), x[:, :, None] * wc.p[:, None, :]


@dataclass(frozen=True)
class _PooledEval:
    lower: Array
    upper: Array
    lam: Array
    w: Array


def _pooled_evaluate(
    env: _PooledEnv,
    states: Index,
    x: Array,
    nu: Array,
    spec: UncertaintySpec,
    tol: Array,
    lam_max: Array,
) -> _PooledEval:
    """max_λ G(x, λ) for rows (state, x): G concave in λ; multisection on its supergradient
    G'(λ) = Σ_ab w_ab d_ab(p_ab(λ)) − ρ_env, then regula falsi for G'(λ̂) = 0. Nature's solution is the mixture
    θ w(l) + (1 − θ) w(u) of its responses at the ends of the final bracket that spends the budget exactly
    (complementary slackness); where nature's inner minimiser jumps at λ* (G has a kink there) that mixture is
    its optimal solution, where it does not the two ends coincide.

    Certificate: for a bracket [l, u] with G'(l) ≥ 0 ≥ G'(u), max G ≤ min(G(l) + G'(l)(u − l),
    G(u) − G'(u)(u − l)); outside the bracket G is below its value at the nearer end.
    """
    assert spec.rho_env is not None
    rho = spec.rho_env
    B = states.size
    K = 9

    def G_at(idx: Index, lams: Array) -> tuple[Array, Array, Array, Array]:
        """G upper/lower estimates, supergradient and w at lams (len(idx), K')."""
        Kp = lams.shape[1]
        ph = env.phi(states[idx], lams)
        rep = np.repeat(idx, Kp)
        pay = ph.phi.reshape(idx.size * Kp, *ph.phi.shape[2:])
        v, dl, w = _inner_int(pay, x[rep], nu[rep], spec.rho_int, spec.family, spec.perturb_own)
        lam_flat = lams.reshape(-1)
        G_hi = (v - lam_flat * rho).reshape(idx.size, Kp)
        G_lo = (dl - lam_flat * rho).reshape(idx.size, Kp)
        dG = (np.einsum("bkn,bkn->b", w, ph.d.reshape(pay.shape)) - rho).reshape(idx.size, Kp)
        return G_hi, G_lo, dG, w.reshape(idx.size, Kp, *w.shape[1:])

    lo = np.zeros(B)
    hi = lam_max.copy()
    d_lo = np.full(B, np.nan)
    d_hi = np.full(B, np.nan)
    best_lo = np.full(B, -np.inf)
    best_lam = np.zeros(B)
    upper = np.full(B, np.inf)
    bracket = np.zeros(B, dtype=bool)
    w_l: Array | None = None
    w_u: Array | None = None
    done = hi <= 0  # V constant: Φ does not depend on λ, the maximum is at 0
    if np.any(done):
        zi = np.flatnonzero(done)
        G_hi, G_lo, _, _ = G_at(zi, np.zeros((zi.size, 1)))
        best_lo[zi], upper[zi] = G_lo[:, 0], G_hi[:, 0]
    for _round in range(60):
        act = np.flatnonzero(~done)
        if act.size == 0:
            break
        grid = lo[act, None] + (hi[act] - lo[act])[:, None] * np.linspace(0.0, 1.0, K)[None, :]
        G_hi, G_lo, dG, w_grid = G_at(act, grid)
        if w_l is None or w_u is None:
            w_l = np.zeros((B, *w_grid.shape[2:]))
            w_u = np.zeros((B, *w_grid.shape[2:]))
        ar = np.arange(act.size)
        jbest = np.argmax(G_lo, axis=1)
        cand = G_lo[ar, jbest]
        better = cand > best_lo[act]
        best_lo[act] = np.where(better, cand, best_lo[act])
        best_lam[act] = np.where(better, grid[ar, jbest], best_lam[act])
        nonneg = dG >= 0
        last = np.where(nonneg.any(axis=1), K - 1 - np.argmax(nonneg[:, ::-1], axis=1), -1)
        at_lo = last < 0
        at_hi = last == K - 1
        l_idx = np.clip(last, 0, K - 2)
        new_lo, new_hi = grid[ar, l_idx], grid[ar, l_idx + 1]
        gl, gu = G_hi[ar, l_idx], G_hi[ar, l_idx + 1]
        dl_, du_ = dG[ar, l_idx], dG[ar, l_idx + 1]
        width = new_hi - new_lo
        ub = np.minimum(gl + np.maximum(dl_, 0.0) * width, gu + np.maximum(-du_, 0.0) * width)
        ub = np.where(at_lo, G_hi[:, 0], ub)
        ub = np.where(at_hi, G_hi[:, -1], ub)
        ub = np.maximum(ub, G_hi.max(axis=1))
        upper[act] = np.minimum(upper[act], ub)
        moved = ~(at_lo | at_hi)
        lo[act] = np.where(moved, new_lo, lo[act])
        hi[act] = np.where(moved, new_hi, hi[act])
        d_lo[act] = np.where(moved, dl_, d_lo[act])
        d_hi[act] = np.where(moved, du_, d_hi[act])
        mv = act[moved]
        w_l[mv] = w_grid[ar[moved], l_idx[moved]]
        w_u[mv] = w_grid[ar[moved], l_idx[moved] + 1]
        bracket[act] = bracket[act] | moved
        best_lam[act] = np.where(at_lo, grid[:, 0], np.where(at_hi, grid[:, -1], best_lam[act]))
        narrow = (hi[act] - lo[act]) <= 1e-13 * (1.0 + hi[act])
        fin = at_lo | at_hi | ((upper[act] - best_lo[act] <= tol[act]) & narrow)
        done[act[fin]] = True
    # regula falsi inside the final bracket: G'(λ̂) ≈ 0
    rf = np.flatnonzero(bracket & np.isfinite(d_lo) & np.isfinite(d_hi) & (d_lo >= 0) & (d_hi < 0))
    if rf.size:
        t = d_lo[rf] / (d_lo[rf] - d_hi[rf])
        lam_rf = lo[rf] + np.clip(t, 0.0, 1.0) * (hi[rf] - lo[rf])
        _, G_lo, _, _ = G_at(rf, lam_rf[:, None])
        use = G_lo[:, 0] >= best_lo[rf] - 1e-15 * (1.0 + np.abs(best_lo[rf]))
        best_lam[rf[use]] = lam_rf[use]
        best_lo[rf[use]] = np.maximum(best_lo[rf[use]], G_lo[use, 0])
    upper = np.maximum(upper, best_lo)
    _, _, _, w = G_at(np.arange(B), best_lam[:, None])
    w = w[:, 0]
    if rf.size and w_l is not None and w_u is not None:
        theta = np.clip(-d_hi[rf] / (d_lo[rf] - d_hi[rf]), 0.0, 1.0)
        shape = (-1,) + (1,) * (w.ndim - 1)
        w[rf] = theta.reshape(shape) * w_l[rf] + (1.0 - theta).reshape(shape) * w_u[rf]
    return _PooledEval(lower=best_lo, upper=upper, lam=best_lam, w=w)


def _quad_max01(alpha: Array, beta: Array, kappa: Array) -> Array:
    """max over t ∈ [0, 1] of α + βt + κt², elementwise (exact: endpoints and the vertex when κ < 0)."""
    best = np.maximum(alpha, alpha + beta + kappa)
    with np.errstate(divide="ignore", invalid="ignore"):
        tv = np.where(kappa < 0, -beta / (2.0 * kappa), -1.0)
    inside = (tv > 0) & (tv < 1)
    return np.where(inside, np.maximum(best, alpha + beta * tv + kappa * tv * tv), best)


def _interval_bounds(
    lam: Array, F_lo: Array, v_hi: Array, phi: Array, d: Array, q: Array, rho: float
) -> Array:
    """Certified upper bounds of F(λ) = val(Φ(λ)) − λρ on each interval [λ_j, λ_{j+1}] of sorted points.

    Three valid bounds, the smallest is kept:
    (1) monotone: Φ is nondecreasing, so F ≤ val_hi(Φ(λ_{j+1})) − λ_j ρ;
    (2), (3) tangent and interpolation: Φ is concave, so Φ(λ) ≤ Φ(λ_e) + (λ − λ_e) d(λ_e) entrywise at
    either end
        e; the interpolated q_t = (1 − t) q_j + t q_{j+1} is feasible (U is convex), and
        val(M) ≤ max_a (M q_t)_a; at λ = λ_j + tΔ this is a quadratic in t per action a, maximised exactly.
    (2)–(3) are tight to O(Δ²) where the stage solution moves smoothly. Shapes: lam, F_lo, v_hi (P,); phi, d
    (P, k, n); q (P, n). Returns (P − 1,).
    """
    lft, u = slice(0, -1), slice(1, None)
    delta = lam[u] - lam[lft]
    mono = v_hi[u] - lam[lft] * rho
    dq = q[u] - q[lft]
    Pl, Pu, Dl, Du = phi[lft], phi[u], d[lft], d[u]
    ql = q[lft]
    # tangent at the left end: M(t) = Φ_l + tΔ D_l
    a_l = np.einsum("pkn,pn->pk", Pl, ql) - (lam[lft] * rho)[:, None]
    b_l = np.einsum("pkn,pn->pk", Pl, dq) + delta[:, None] * (np.einsum("pkn,pn->pk", Dl, ql) - rho)
    k_l = delta[:, None] * np.einsum("pkn,pn->pk", Dl, dq)
    ub_l = np.max(_quad_max01(a_l, b_l, k_l), axis=1)
    # tangent at the right end: M(t) = Φ_u − (1 − t)Δ D_u
    base = Pu - delta[:, None, None] * Du
    a_u = np.einsum("pkn,pn->pk", base, ql) - (lam[lft] * rho)[:, None]
    b_u = np.einsum("pkn,pn->pk", base, dq) + delta[:, None] * (np.einsum("pkn,pn->pk", Du, ql) - rho)
    k_u = delta[:, None] * np.einsum("pkn,pn->pk", Du, dq)
    ub_u = np.max(_quad_max01(a_u, b_u, k_u), axis=1)
    ub = np.minimum(mono, np.minimum(ub_l, ub_u))
    return np.maximum(ub, np.maximum(F_lo[lft], F_lo[u]))


def _pooled_best_response(
    env: _PooledEnv, nu: Array, spec: UncertaintySpec, tol: Array, lam_max: Array, warm: BellmanResult | None
) -> tuple[Array, Array, Array]:
    """Branch and bound over λ of F(λ) = val_int(Φ(λ)) − λρ (interaction on, perturbing the others only).

    Points are evaluated exactly by :func:`stage_max_min`; intervals are bounded by :func:`_interval_bounds`
    and split where their bound exceeds the incumbent by more than ``tol``. λ > λ_max need not be searched:
    there F(λ) ≤ F(0). Returns x (S, k), lower (S,) (attained by x at the incumbent λ), upper (S,).
    """
    assert spec.rho_env is not None and spec.rho_int is not None
    rho = spec.rho_env
    S = nu.shape[0]
    k, n = env.R.shape[1:]
    J = 13
    grid = np.concatenate([np.zeros((S, 1)), lam_max[:, None] * np.geomspace(2.0**-10, 1.0, J - 1)[None, :]],
                          axis=1)
    if warm is not None and np.all(np.isfinite(warm.multiplier)):
        wl = np.clip(warm.multiplier, 0.0, lam_max)[:, None]
        grid = np.concatenate([grid, wl * (1.0 + np.array([-1e-4, 0.0, 1e-4]))[None, :]], axis=1)
    grid = np.clip(grid, 0.0, lam_max[:, None])
    store: list[dict[str, list]] = [{"lam": [], "F": [], "vh": [], "phi": [], "d": [], "q": [], "x": []}
                                    for _ in range(S)]

    def evaluate(states: Index, lams: Array, warm_x: Array | None) -> None:
        ph = env.phi(states, lams[:, None])
        sb = stage_max_min(ph.phi[:, 0], nu[states], spec.rho_int, spec.family, warm_x=warm_x,
                           gap_target=1e-13)
        for j, s in enumerate(states):
            st = store[int(s)]
            st["lam"].append(float(lams[j]))
            st["F"].append(float(sb.value[j] - lams[j] * rho))
            st["vh"].append(float(sb.upper[j]))
            st["phi"].append(ph.phi[j, 0])
            st["d"].append(ph.d[j, 0])
            st["q"].append(sb.q_dual[j])
            st["x"].append(sb.x[j])

    states0 = np.repeat(np.arange(S), grid.shape[1])
    wx0 = None if warm is None else warm.x[states0]
    evaluate(states0, grid.reshape(-1), wx0)
    lower = np.empty(S)
    upper = np.empty(S)
    x_best = np.empty((S, k))
    for _round in range(40):
        new_s: list[int] = []
        new_l: list[float] = []
        new_x: list[Array] = []
        for s in range(S):
            st = store[s]
            lam = np.asarray(st["lam"])
            order = np.argsort(lam, kind="stable")
            lam = lam[order]
            F = np.asarray(st["F"])[order]
            best = int(np.argmax(F))
            lower[s] = F[best]
            x_best[s] = st["x"][int(order[best])]
            if lam.size < 2:
                upper[s] = lower[s]
                continue
            ub = _interval_bounds(lam, F, np.asarray(st["vh"])[order], np.asarray(st["phi"])[order],
                                  np.asarray(st["d"])[order], np.asarray(st["q"])[order], rho)
            upper[s] = max(float(ub.max()), lower[s])
            if upper[s] - lower[s] <= tol[s]:
                continue
            cand = np.flatnonzero(ub > lower[s] + tol[s])
            cand = cand[np.argsort(-ub[cand])][:4]
            for j in cand:
                a, b = lam[j], lam[j + 1]
                if b - a <= 1e-14 * max(b, 1e-300):
                    continue
                xa = st["x"][int(order[j])]
                for t in (0.25, 0.5, 0.75):
                    new_s.append(s)
                    new_l.append(float(a + t * (b - a)))
                    new_x.append(xa)
        if not new_s:
            break
        evaluate(np.asarray(new_s), np.asarray(new_l), np.asarray(new_x))
    return x_best, lower, upper


# ----------------------------------------------------------------------------------------------------
# Sequential structure


def _sequential_rows(
    Q_nom: Array, Q_rob: Array, x: Array, nu: Array, rho_int: float, family: str, perturb_own: bool
) -> tuple[Array, Array]:
    """The sequential evaluation for rows (B, k, n): q* = argmin of the nominal stage cost, ties against the
    agent; returns value = Σ w*·Q̲ (B,) and w* (B, k, n)."""
    B, k, n = Q_nom.shape
    if perturb_own:
        nom = (x[:, :, None] * nu[:, None, :]).reshape(B, k * n)
        c1 = Q_nom.reshape(B, k * n)
        c2 = Q_rob.reshape(B, k * n)
    else:
        nom = nu
        c1 = np.einsum("bkn,bk->bn", Q_nom, x)
        c2 = np.einsum("bkn,bk->bn", Q_rob, x)
    first = worst_case(c1, nom, rho_int, family)
    q = first.p.copy()
    tie = first.multiplier == 0.0
    if np.any(tie):
        ti = np.flatnonzero(tie)
        m, r = _base_radius(nom[ti], rho_int, family)
        supp = m > 0
        cmin = np.min(np.where(supp, c1[ti], np.inf), axis=1)
        face = supp & (c1[ti] == cmin[:, None])
        mass = np.sum(np.where(face, m, 0.0), axis=1)
        mf = np.where(face, m, 0.0) / mass[:, None]
        rf = np.maximum(r + np.log(mass), 0.0)
        second = worst_case(c2[ti], mf, rf, "kl")
        q[ti] = second.p
    if perturb_own:
        w = q.reshape(B, k, n)
        return np.einsum("bkn,bkn->b", w, Q_rob), w
    w = x[:, :, None] * q[:, None, :]
    return np.einsum("bn,bn->b", c2, q), w


def _simplex_grid(k: int, budget: int = 200) -> tuple[Array, int]:
    """All points of the simplex Δ_k with coordinates in (1/R)ℤ, R as large as keeps the count ≤ budget."""
    R = 1
    while math.comb(R + 1 + k - 1, k - 1) <= budget:
        R += 1
    pts = []
    for bars in itertools.combinations(range(R + k - 1), k - 1):
        prev = -1
        comp = []
        for bpos in (*bars, R + k - 1):
            comp.append(bpos - prev - 1)
            prev = bpos
        pts.append(comp)
    return np.asarray(pts, dtype=np.float64) / R, R


def _sequential_search(
    Q_nom: Array, Q_rob: Array, nu: Array, spec: UncertaintySpec, warm_x: Array | None = None
) -> tuple[Array, Array]:
    """max_x of the sequential evaluation: every point of a simplex grid (vertices included) and ``warm_x``,
    then a pattern search (moves of mass h between two actions; h doubled after a success, quartered after a
    failure, down to 1e-8)
    from the three best. Returns x (S, k) and its exact value (S,)."""
    assert spec.rho_int is not None
    S, k, n = Q_nom.shape
    grid, resolution = _simplex_grid(k, 200 if warm_x is None else 60)
    G = grid.shape[0]

    rho_int = float(spec.rho_int)

    def f(states: Index, X: Array) -> Array:
        val, _ = _sequential_rows(Q_nom[states], Q_rob[states], X, nu[states], rho_int, spec.family,
                                  spec.perturb_own)
        return val

    st = np.repeat(np.arange(S), G)
    vals = f(st, np.tile(grid, (S, 1))).reshape(S, G)
    n_start = min(3, G)
    starts = np.argsort(-vals, axis=1)[:, :n_start]
    X = grid[starts].reshape(S * n_start, k)
    F = vals[np.arange(S)[:, None], starts].reshape(-1)
    rows = np.repeat(np.arange(S), n_start)
    h = np.full(rows.size, 0.5 / resolution)
    if warm_x is not None:
        X = np.concatenate([X, warm_x])
        F = np.concatenate([F, f(np.arange(S), warm_x)])
        rows = np.concatenate([rows, np.arange(S)])
        h = np.concatenate([h, np.full(S, 1e-3)])
        n_start += 1
    dirs = [(a, b) for a in range(k) for b in range(k) if a != b]
    h_max = h.copy()
    for _ in range(60):
        act = np.flatnonzero(h > 1e-8)
        if act.size == 0:
            break
        cand = []
        for a, b in dirs:
            step = np.minimum(h[act], X[act, b])
            Xn = X[act].copy()
            Xn[:, a] += step
            Xn[:, b] -= step
            cand.append(Xn)
        C = np.stack(cand, axis=1)
        D = len(dirs)
        fv = f(np.repeat(rows[act], D), C.reshape(-1, k)).reshape(act.size, D)
        j = np.argmax(fv, axis=1)
        best = fv[np.arange(act.size), j]
        imp = best > F[act] + 1e-14 * (1.0 + np.abs(F[act]))
        ii = act[imp]
        X[ii] = C[np.flatnonzero(imp), j[imp]]
        F[ii] = best[imp]
        h[ii] = np.minimum(2.0 * h[ii], h_max[ii])  # expand on success, shrink on failure
        h[act[~imp]] *= 0.25
    order = np.argsort(rows, kind="stable")
    Fr = F[order].reshape(S, n_start)
    Xr = X[order].reshape(S, n_start, k)
    jbest = np.argmax(Fr, axis=1)
    Xb = np.clip(Xr[np.arange(S), jbest], 0.0, None)
    Xb = Xb / Xb.sum(axis=1, keepdims=True)
    return Xb, f(np.arange(S), Xb)


# ----------------------------------------------------------------------------------------------------
# The operators


def _finish(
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
    q = w.sum(axis=1)
    q = np.clip(q, 0.0, None)
    q = q / q.sum(axis=1, keepdims=True)
    # R + γ P̄·V: the environment's Q̲ (its rows are not formed), or from the given rows
    qv = kernel.q_robust if isinstance(kernel, EnvironmentResult) else R + gamma * (kernel @ V)
    return BellmanResult(values, lower, upper, x, q, w, kernel, qv, lam, env_lam, exact)


def _lam_max(gamma: float, V: Array, rho_env: float) -> float:
    return gamma * float(np.ptp(V)) / rho_env if rho_env > 0 else 0.0


def evaluation_operator(
    rewards: ArrayLike,
    transitions: ArrayLike,
    gamma: float,
    nu: ArrayLike,
    V: ArrayLike,
    x: ArrayLike,
    spec: UncertaintySpec,
    *,
    tol: float = 1e-13,
    warm: BellmanResult | None = None,
    check: bool = True,
) -> BellmanResult:
    """The robust evaluation operator (T_x V)(s) of agent i for a fixed mixed action x (S, k) (Eq. 5, x
    = π_i).

    Shapes: rewards (S, k, n), transitions (S, k, n, S), nu (S, n) = π_{−i} joint, V (S,), x (S, k). ``tol``:
    the pooled multiplier search's target width (relative to 1 + |values|). Every structure, family and source
    switch; see the module docstring for each formula. ``check=False`` skips the validation of the inputs
    (for loops that validated them once on entry).
    """
    _check_spec(spec)
    R, P, g, N, Vv, X = _validate(rewards, transitions, gamma, nu, V, x, check)
    assert X is not None
    S, k, n = R.shape
    nan_s = np.full(S, np.nan)
    if not spec.interaction_on and not spec.environment_on:
        return nominal_operator(R, P, g, N, Vv, X, check=False)
    if spec.structure == "pooled" and spec.environment_on and spec.rho_env and g > 0:
        env = _PooledEnv(R, P, g, Vv, spec.family)
        lm = np.full(S, _lam_max(g, Vv, spec.rho_env))
        tol_a = tol * (1.0 + np.abs(R).max(axis=(1, 2)) + g * np.abs(Vv).max())
        pe = _pooled_evaluate(env, np.arange(S), X, N, spec, tol_a, lm)
        ph = env.phi(np.arange(S), pe.lam[:, None], need_p=True)
        return _finish(R, g, Vv, X, pe.w, ph.p[:, 0], pe.lower, pe.upper, pe.lower.copy(), pe.lam,
                       np.full(R.shape, np.nan), True)
    # pooled with ρ_env = 0 is the rectangular operator at radius 0 (every charged row keeps d_ab = 0)
    warm_env = None if warm is None else warm.env_multiplier
    envr = environment_worst_case(R, P, g, Vv, spec, warm_multiplier=warm_env)
    if spec.structure == "sequential" and spec.interaction_on and spec.environment_on:
        assert spec.rho_int is not None
        val, w = _sequential_rows(envr.q_nominal, envr.q_robust, X, N, spec.rho_int, spec.family,
                                  spec.perturb_own)
        return _finish(R, g, Vv, X, w, envr, val, val.copy(), val.copy(), nan_s, envr.multiplier, True)
    v_hi, v_lo, w = _inner_int(envr.q_robust, X, N, spec.rho_int, spec.family, spec.perturb_own)
    # the environment's certified lower bound enters the lower bracket (monotone, 1-Lipschitz)
    lower = v_lo - envr.gap
    return _finish(R, g, Vv, X, w, envr, lower, v_hi, v_hi.copy(), nan_s, envr.multiplier, True)


def optimality_operator(
    rewards: ArrayLike,
    transitions: ArrayLike,
    gamma: float,
    nu: ArrayLike,
    V: ArrayLike,
    spec: UncertaintySpec,
    *,
    tol: float = 1e-12,
    warm: BellmanResult | None = None,
    check: bool = True,
) -> BellmanResult:
    """The robust optimality operator (TV)(s) = max_{x ∈ Δ(A_i)} (T_x V)(s) of agent i (Eq. 6 / Eq. 13).

    Shapes as in :func:`evaluation_operator`. ``tol``: target certified gap relative to 1 + range of the stage
    payoffs (stage polish and pooled branch and bound). ``warm``: the previous sweep's result (its x, λ and
    environment multipliers start the solvers). Returns the maximiser x, nature's response to it, and a
    certified bracket [lower, upper] of (TV)(s); ``exact`` is False for the sequential search.
    ``check=False`` skips the validation of the inputs (for loops that validated them once on entry).
    """
    _check_spec(spec)
    R, P, g, N, Vv, _ = _validate(rewards, transitions, gamma, nu, V, None, check)
    S, k, n = R.shape
    nan_s = np.full(S, np.nan)
    if not spec.interaction_on and not spec.environment_on:
        return nominal_operator(R, P, g, N, Vv, check=False)
    int_trivial = (not spec.interaction_on) or (n == 1 and not spec.perturb_own)
    if spec.structure == "pooled" and spec.environment_on and spec.rho_env and g > 0:
        env = _PooledEnv(R, P, g, Vv, spec.family)
        lm = np.full(S, _lam_max(g, Vv, spec.rho_env))
        scale = 1.0 + np.ptp(R, axis=(1, 2)) + g * float(np.ptp(Vv))
        tol_a = tol * scale
        if int_trivial or spec.perturb_own:
            if spec.perturb_own and spec.family == "entropy" and not int_trivial:
                cands = np.full((S, 1, k), 1.0 / k)
            else:
                cands = np.broadcast_to(np.eye(k), (S, k, k))
            m_c = cands.shape[1]
            st = np.repeat(np.arange(S), m_c)
            pe = _pooled_evaluate(env, st, cands.reshape(-1, k), N[st], spec, np.repeat(tol_a, m_c), lm[st])
            lo = pe.lower.reshape(S, m_c)
            j = np.argmax(lo, axis=1)
            X = cands[np.arange(S), j]
            lower = lo[np.arange(S), j]
            upper = pe.upper.reshape(S, m_c).max(axis=1)
        else:
            X, lower, upper = _pooled_best_response(env, N, spec, tol_a, lm, warm)
        pe = _pooled_evaluate(env, np.arange(S), X, N, spec, tol_a, lm)
        lower = np.maximum(lower, pe.lower)
        upper = np.maximum(upper, lower)
        ph = env.phi(np.arange(S), pe.lam[:, None], need_p=True)
        return _finish(R, g, Vv, X, pe.w, ph.p[:, 0], pe.lower, upper, pe.lower.copy(), pe.lam,
                       np.full(R.shape, np.nan), True)
    warm_env = None if warm is None else warm.env_multiplier
    envr = environment_worst_case(R, P, g, Vv, spec, warm_multiplier=warm_env)
    Qr = envr.q_robust
    sequential = spec.structure == "sequential" and spec.interaction_on and spec.environment_on
    if sequential and k > 1:
        assert spec.rho_int is not None
        X, val = _sequential_search(envr.q_nominal, Qr, N, spec, None if warm is None else warm.x)
        val, w = _sequential_rows(envr.q_nominal, Qr, X, N, spec.rho_int, spec.family, spec.perturb_own)
        # certified upper bound: max_x min_q xᵀ Q_nom q (environment off), bounded at a feasible q
        if spec.perturb_own:
            ub = _own_best(envr.q_nominal, N, spec)[1]
        else:
            qf = w.sum(axis=1)
            ub = np.max(np.einsum("sab,sb->sa", envr.q_nominal, qf), axis=1)
        return _finish(R, g, Vv, X, w, envr, val, np.maximum(ub, val), val.copy(), nan_s,
                       envr.multiplier, False)
    if sequential:  # k == 1: x is fixed
        assert spec.rho_int is not None
        X = np.ones((S, 1))
        val, w = _sequential_rows(envr.q_nominal, Qr, X, N, spec.rho_int, spec.family, spec.perturb_own)
        return _finish(R, g, Vv, X, w, envr, val, val.copy(), val.copy(), nan_s, envr.multiplier, True)
    if int_trivial:
        sb = stage_max_min(Qr, N, None, spec.family)
        w = sb.x[:, :, None] * N[:, None, :]
        return _finish(R, g, Vv, sb.x, w, envr, sb.value - envr.gap, sb.upper, sb.value, nan_s,
                       envr.multiplier, True)
    if spec.perturb_own:
        X, val, w = _own_best(Qr, N, spec)
        return _finish(R, g, Vv, X, w, envr, val - envr.gap, val.copy(), val.copy(), nan_s,
                       envr.multiplier, True)
    sb = stage_max_min(Qr, N, spec.rho_int, spec.family, warm_x=None if warm is None else warm.x,
                       gap_target=tol)
    w = sb.x[:, :, None] * sb.q[:, None, :]
    return _finish(R, g, Vv, sb.x, w, envr, sb.value - envr.gap, sb.upper, sb.value, nan_s,
                   envr.multiplier, True)


def _own_best(Q: Array, nu: Array, spec: UncertaintySpec) -> tuple[Array, Array, Array]:
    """perturb_own optimality on the joint action (rectangular): kl → best pure action; entropy → uniform."""
    assert spec.rho_int is not None
    S, k, n = Q.shape
    if spec.family == "kl":
        wc = worst_case(Q.reshape(S * k, n), np.repeat(nu, k, axis=0), spec.rho_int, "kl")
        vals = wc.value.reshape(S, k)
        a = np.argmax(vals, axis=1)
        X = np.zeros((S, k))
        X[np.arange(S), a] = 1.0
    else:
        X = np.full((S, k), 1.0 / k)
    val, _, w = _inner_int(Q, X, nu, spec.rho_int, spec.family, True)
    return X, val, w


def action_values(
    rewards: ArrayLike,
    transitions: ArrayLike,
    gamma: float,
    nu: ArrayLike,
    V: ArrayLike,
    x: ArrayLike,
    spec: UncertaintySpec,
    *,
    evaluation: BellmanResult | None = None,
    step: float = 1e-7,
    check: bool = True,
) -> Array:
    """Agent i's robust action values g (S, k) at x: the supergradient of x ↦ (T_x V)(s).

    Rectangular and nominal: g = Q̲ q*, nature's response held fixed (Danskin). Pooled: g = Φ(λ*) q*.
    Sequential
    and perturb_own (q* moves with x): one-sided finite differences toward each vertex,
    g_a = (T_x V)(s) + [(T_{x + h(e_a − x)} V)(s) − (T_x V)(s)] / h. At an equilibrium of the stage problem
    every action in the support of x has the same g, and none has more (first-order conditions;
    sufficient when
    x ↦ T_x V is concave, as for rectangular). The logit homotopy of :mod:`tabular.are` responds to g.
    """
    _check_spec(spec)
    R, P, g, N, Vv, X = _validate(rewards, transitions, gamma, nu, V, x, check)
    assert X is not None
    ev = evaluation if evaluation is not None else evaluation_operator(R, P, g, N, Vv, X, spec, check=False)
    S, k, n = R.shape
    fd = spec.interaction_on and (spec.perturb_own or (
        spec.structure == "sequential" and spec.environment_on))
    if not fd:
        if spec.structure == "pooled" and spec.environment_on and spec.rho_env and g > 0:
            phi = pooled_phi(R, P, g, Vv, ev.multiplier, spec.family).phi
            return np.einsum("sab,sb->sa", phi, ev.q)
        return np.einsum("sab,sb->sa", ev.q_values, ev.q)
    out = np.empty((S, k))
    base = ev.values
    for a in range(k):
        Xa = (1.0 - step) * X
        Xa[:, a] += step
        va = evaluation_operator(R, P, g, N, Vv, Xa, spec, check=False).values
        out[:, a] = base + (va - base) / step
    return out
