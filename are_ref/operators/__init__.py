r"""Robust Bellman operators of agent i, by structure (the paper, Eq. 5, 6 and 13; ``docs/formulation.md``).

Agent i's view of a finite game at state s (:class:`~are_ref.problem.AgentProblem`): its own action a ∈ A_i (k
of them), the others' joint action b ∈ A_{−i} (n of them), rewards R(s, a, b), kernel P(· | s, a, b), discount
γ, and ν(· | s) = π_{−i}(· | s), the others' nominal joint distribution (the product of their policies). For a
value V: S → ℝ,

.. math::

    Q_{\text{nom}}(s, a, b) = R(s, a, b) + \gamma\, P(\cdot \mid s, a, b) \cdot V, \qquad
    \underline{Q}(s, a, b) = R(s, a, b) + \gamma \min_{p \in U(P(\cdot \mid s, a, b),\,
    \rho_{\text{env}})} p \cdot V .

The operators act state by state (batched over s). Each comes in two forms: *evaluation* (x = π_i(· | s) held
fixed: the operator whose fixed point is agent i's robust value V_i^π; :func:`evaluate`) and *optimality* (the
max over x ∈ Δ(A_i): the robust best response, a robust MDP for agent i, Eq. 6; with the others' policies fixed
this is Eq. 13's inner max-min; :func:`optimise`). One module per structure, behind this dispatch
(:attr:`~are_ref.problem.AgentProblem.effective_structure`):

- nominal (both sources off) and ``rectangular`` (the product of the two sets): :mod:`are_ref.operators.rectangular`;
- ``sequential`` (the environment conditioned on the worst-case perturbed play, Eq. 9–10):
  :mod:`are_ref.operators.sequential`;
- ``pooled`` (Eq. 9 read as one conditional-entropy budget per state): :mod:`are_ref.operators.pooled`;

the environment's rows in :mod:`are_ref.operators.environment`, the records in :mod:`are_ref.operators.records`.

``perturb_own`` (nature perturbs the joint action x ⊗ ν within U(x ⊗ ν, ρ_int), Alg. 1 line 9). Evaluation: one
``worst_case`` over the joint action. Optimality: for kl, f(x) = min_{w ∈ U(x⊗ν)} ⟨Q̲, w⟩ =
max_μ −μ log Σ_ab x_a ν_b e^{−Q̲_ab/μ} − μρ is convex in x (a max of convex functions), so a pure action is
optimal: (TV)(s) = max_a min_{q ∈ U(ν)} Q̲(s, a, ·) q. For entropy, U(x ⊗ ν) = {w : H(w) ≥ H(x) + H(ν) − ρ}
depends on x only through H(x) and shrinks as H(x) grows, so f is nondecreasing in H(x) and the uniform x is
optimal. The family declares which (:attr:`~are_ref.sets.SetFamily.perturb_own_optimum`). (Neither is a
concavity argument: for kl the best-response set is made of vertices and need not be convex, so an equilibrium
with perturb_own may fail to exist.) The same two facts hold for the pooled structure (for fixed λ). The
sequential structure with perturb_own uses the search.

A source switched off (radius ``None``): interaction off ⇒ q = ν; environment off ⇒ P̄ = P.

The array form (:func:`evaluation_operator`, :func:`optimality_operator`, :func:`action_values`) validates its
inputs and prepares the problem on every call; loops prepare an :class:`~are_ref.problem.AgentProblem` once and
call :func:`evaluate`, :func:`optimise` and :func:`problem_action_values`.

References: Nilim & El Ghaoui (2005) and Iyengar (2005) (robust dynamic programming); Wiesemann, Kuhn & Rustem
(2013) (s-rectangular sets, mixed policies); Puterman (1994) §6.3 (the stopping rule), §6.5 (modified policy
iteration); Sion (1958).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.operators import pooled, rectangular, sequential
from are_ref.operators.environment import FAST_ENV_MIN_ENTRIES, environment_worst_case
from are_ref.operators.pooled import pooled_phi
from are_ref.operators.records import BellmanResult, EnvironmentResult
from are_ref.operators.rectangular import nominal_operator
from are_ref.problem import AgentProblem, check_spec, validate_operator_inputs
from are_ref.spec import UncertaintySpec

__all__ = [
    "FAST_ENV_MIN_ENTRIES",
    "BellmanResult",
    "EnvironmentResult",
    "action_values",
    "environment_worst_case",
    "evaluate",
    "evaluation_operator",
    "is_contraction",
    "nominal_operator",
    "optimality_operator",
    "optimise",
    "pooled_phi",
    "problem_action_values",
]

Array = NDArray[np.float64]


def is_contraction(spec: UncertaintySpec) -> bool:
    """Whether the operators for ``spec`` are γ-contractions in the sup norm (monotone and discounting).

    True for every structure except ``sequential`` with both sources on (its q* moves with V, so it is not
    monotone; environment or interaction off, it equals the rectangular operator).
    """
    return not (spec.structure == "sequential" and spec.interaction_on and spec.environment_on)


def evaluate(
    problem: AgentProblem, V: Array, x: Array, *, tol: float = 1e-13, warm: BellmanResult | None = None
) -> BellmanResult:
    """(T_x V)(s) of a prepared problem at validated V (S,) and x (S, k): the structure's evaluation operator."""
    structure = problem.effective_structure
    if structure == "nominal":
        return nominal_operator(problem.rewards, problem.transitions, problem.gamma, problem.nu, V, x, check=False)
    if structure == "pooled":
        return pooled.evaluate(problem, V, x, tol=tol)
    if structure == "sequential":
        return sequential.evaluate(problem, V, x, warm=warm)
    return rectangular.evaluate(problem, V, x, warm=warm)


def optimise(
    problem: AgentProblem, V: Array, *, tol: float = 1e-12, warm: BellmanResult | None = None
) -> BellmanResult:
    """(TV)(s) = max_x (T_x V)(s) of a prepared problem at a validated V (S,): the structure's optimality operator."""
    structure = problem.effective_structure
    if structure == "nominal":
        return nominal_operator(problem.rewards, problem.transitions, problem.gamma, problem.nu, V, check=False)
    if structure == "pooled":
        return pooled.optimise(problem, V, tol=tol, warm=warm)
    if structure == "sequential":
        return sequential.optimise(problem, V, warm=warm)
    return rectangular.optimise(problem, V, tol=tol, warm=warm)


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
    """The robust evaluation operator (T_x V)(s) of agent i for a fixed mixed action x (S, k) (Eq. 5, x = π_i).

    Shapes: rewards (S, k, n), transitions (S, k, n, S), nu (S, n) = π_{−i} joint, V (S,), x (S, k). ``tol``:
    the pooled multiplier search's target width (relative to 1 + |values|). Every structure, family and source
    switch; see the structure modules for each formula. ``check=False`` skips the validation of the inputs (for
    loops that validated them once on entry).
    """
    check_spec(spec)
    R, P, g, N, Vv, X = validate_operator_inputs(rewards, transitions, gamma, nu, V, x, check)
    assert X is not None
    return evaluate(AgentProblem(R, P, g, N, spec), Vv, X, tol=tol, warm=warm)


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
    check_spec(spec)
    R, P, g, N, Vv, _ = validate_operator_inputs(rewards, transitions, gamma, nu, V, None, check)
    return optimise(AgentProblem(R, P, g, N, spec), Vv, tol=tol, warm=warm)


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
    Sequential and perturb_own (q* moves with x): one-sided finite differences toward each vertex,
    g_a = (T_x V)(s) + [(T_{x + h(e_a − x)} V)(s) − (T_x V)(s)] / h. At an equilibrium of the stage problem
    every action in the support of x has the same g, and none has more (first-order conditions; sufficient
    when x ↦ T_x V is concave, as for rectangular). The logit homotopy of :mod:`tabular.are` responds to g.
    """
    check_spec(spec)
    R, P, g, N, Vv, X = validate_operator_inputs(rewards, transitions, gamma, nu, V, x, check)
    assert X is not None
    return problem_action_values(AgentProblem(R, P, g, N, spec), Vv, X, evaluation=evaluation, step=step)


def problem_action_values(
    problem: AgentProblem, V: Array, x: Array, *, evaluation: BellmanResult | None = None, step: float = 1e-7
) -> Array:
    """:func:`action_values` of a prepared problem at validated V (S,) and x (S, k)."""
    spec = problem.spec
    R, P, g, Vv, X = problem.rewards, problem.transitions, problem.gamma, V, x
    ev = evaluation if evaluation is not None else evaluate(problem, Vv, X)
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
        va = evaluate(problem, Vv, Xa).values
        out[:, a] = base + (va - base) / step
    return out
