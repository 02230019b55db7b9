r"""Lemma 3.3 (U_H ⊆ U_G) and Theorem 3.4 (inf over U_H ≥ inf over U_G), under each pairing of readings.

At a state s, for agent i playing x, nature's perturbations are pairs (q, P̄): q the others' perturbed joint
play, P̄ the perturbed transition rows. The sets compared (``docs/formulation.md``):

- U_G, rectangular (the product set): q ∈ U_int(ν), every row P̄_a ∈ U_env(P_a);
- U_G, union (the proof of Lemma 3.3, Appendix A.2): q ∈ U_int and P̄ ∈ ∪_{q' ∈ U_int} E(q'), where E(q') is
  the hierarchical environment set built on q' (not on q). It is not convex;
- U_H, sequential (Eq. 10 with q the worst case): {q*(V)} × ∏_a U_env(P_a), q* = argmin_{q∈U_int} xᵀQ_nom q;
- U_H, pooled (Eq. 9 read as a conditional entropy): q ∈ U_int, Σ_a x(a_i) q(b) d_a(P̄_a) ≤ ρ_env.

For the row-wise environment set of the sequential reading, E(q') does not depend on q', so its union set *is*
the product set: the sequential-vs-union pairing coincides with sequential-vs-rectangular.

Lemma 3.3 is tested by sampling points of U_H (nature's worst cases at random V, and random points of the set)
and testing membership in U_G exactly (:func:`are_ref.in_set` per component; for the union, the budget test
min_{q'∈U_int} Σ x q' d ≤ ρ, a worst case). Strictness: points of U_G are sampled and tested against U_H.

Theorem 3.4 is tested on the values of robust policy evaluation (the fixed points of T_x, x = π_i): gap =
V_H(s) − V_G(s), ≥ 0 by the theorem. The union set's value is bracketed: below by the rectangular value with
every row's radius inflated to ρ_env / (x(a_i)·min_{q'∈U_int} q'(b)) (a superset of the union), above by the
exact value of a fixed feasible nature strategy of the union set (improved by alternating minimisation from
the pooled worst case). Both brackets are valid fixed-point bounds: for T monotone, an operator L ≤ T that is
monotone has V_L ≤ V_T, and any fixed nature strategy's value is ≥ the robust value.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from are_ref.worst_case import set_divergence
from proofs_check.common import RandomCase, case_sizes, plt_module, random_case, save_counterexample, slug
from proofs_check.operators import (
    AUDIT_FAMILIES,
    AgentProblem,
    NatureChoice,
    OperatorValue,
    env_divergence,
    env_worst,
    evaluate_strategy,
    feasible_env_choice,
    fixed_point,
    int_worst,
    pooled_eval,
    q_nominal,
    robust_evaluation,
    safe_worst_case,
)
from proofs_check.verdict import Verdict

__all__ = [
    "PAIRINGS",
    "in_interaction",
    "in_rectangular",
    "in_pooled",
    "in_union",
    "union_lower_eval",
    "union_upper_choice",
    "HierarchyValues",
    "hierarchy_values",
    "inclusion_verdict",
    "inequality_verdict",
    "check_lemma33",
    "check_thm34",
]

Array = NDArray[np.float64]

#: (hierarchical, general) pairings of the audit
PAIRINGS: tuple[tuple[str, str], ...] = (
    ("sequential", "rectangular"),
    ("sequential", "union"),
    ("pooled", "rectangular"),
    ("pooled", "union"),
)

#: membership tolerance on divergences (nats)
SET_TOL = 1e-9
_BIG = 1e12


# ----------------------------------------------------------------------------------------------------------
# membership


def in_interaction(prob: AgentProblem, q: Array, tol: float = SET_TOL) -> NDArray[np.bool_]:
    """q(s) ∈ U_int(ν(s)) for q of shape (B, S, n) (always true when the source is off and q = ν)."""
    if prob.spec.rho_int is None:
        return np.all(np.abs(q - prob.nu[None]) <= 1e-12, axis=-1)
    simplex = np.all(q >= -tol, axis=-1) & (np.abs(q.sum(axis=-1) - 1.0) <= 1e-9)
    div = set_divergence(np.clip(q, 0.0, None), prob.nu[None], prob.spec.family)
    return simplex & (div <= prob.spec.rho_int + tol)


def _row_div(prob: AgentProblem, pbar: Array) -> Array:
    d = env_divergence(prob, np.clip(pbar, 0.0, None))
    return np.where(np.isfinite(d), d, _BIG)


def in_rectangular(
    prob: AgentProblem, q: Array, pbar: Array, tol: float = SET_TOL
) -> tuple[NDArray[np.bool_], Array]:
    """(q, P̄) ∈ U_int × ∏_a U_env(P_a) per (B, S), and the largest row excess d_a − ρ_env (B, S)."""
    rho = prob.spec.rho_env
    d = _row_div(prob, pbar)
    excess = np.max((d - (0.0 if rho is None else rho)).reshape(*d.shape[:2], -1), axis=-1)
    return in_interaction(prob, q, tol) & (excess <= tol), excess


def pooled_budget(prob: AgentProblem, x: Array, q: Array, pbar: Array) -> Array:
    """Σ_a x(a_i) q(b) d_a(P̄_a) per (B, S)."""
    return np.einsum("sk,Bsb,Bskb->Bs", x, q, _row_div(prob, pbar))


def in_pooled(
    prob: AgentProblem, x: Array, q: Array, pbar: Array, tol: float = SET_TOL
) -> tuple[NDArray[np.bool_], Array]:
    """(q, P̄) in the pooled set per (B, S), and the budget excess Σ w d − ρ_env."""
    excess = pooled_budget(prob, x, q, pbar) - float(prob.spec.rho_env or 0.0)
    return in_interaction(prob, q, tol) & (excess <= tol), excess


def in_union(
    prob: AgentProblem, x: Array, q: Array, pbar: Array, structure: str, tol: float = SET_TOL
) -> tuple[NDArray[np.bool_], Array]:
    """(q, P̄) ∈ U_int × ∪_{q' ∈ U_int} E(q') per (B, S), and the excess of the best q'.

    structure "sequential": E(q') is the product of row sets, the test is :func:`in_rectangular`. "pooled":
    min_{q' ∈ U_int} Σ_b q'(b) Σ_{a_i} x(a_i) d_a − ρ_env ≤ tol, the minimum being an exact worst case.
    """
    if structure == "sequential":
        return in_rectangular(prob, q, pbar, tol)
    D = np.einsum("sk,Bskb->Bsb", x, _row_div(prob, pbar))
    best, _, _ = int_worst(prob, D)
    excess = best - float(prob.spec.rho_env or 0.0)
    return in_interaction(prob, q, tol) & (excess <= tol), excess


# ----------------------------------------------------------------------------------------------------------
# the union set's value: bounds


def qmin_interaction(prob: AgentProblem) -> Array:
    """min_{q' ∈ U_int(ν(s))} q'(b), shape (S, n): each a worst case with cost e_b."""
    S, n = prob.n_states, prob.n
    if prob.spec.rho_int is None:
        return prob.nu.copy()
    costs = np.broadcast_to(np.eye(n)[:, None, :], (n, S, n))
    val, _, _ = int_worst(prob, costs)  # (n, S)
    return np.maximum(val.T, 0.0)


def union_lower_eval(prob: AgentProblem, x: Array, V: Array) -> OperatorValue:
    """A lower bound on the union set's T_x: rectangular with row radii ρ_env / (x(a_i) q'_min(b)).

    Every P̄ of ∪_{q'} E(q') has x(a_i) q'(b) d_a ≤ ρ_env for its q', hence d_a ≤ ρ_env / (x(a_i) q'_min(b));
    the product of these inflated row sets contains the union, so its minimum is lower.
    """
    rho = float(prob.spec.rho_env)  # type: ignore[arg-type]
    wmin = x[:, :, None] * qmin_interaction(prob)[:, None, :]  # (S, k, n)
    radius = np.where(wmin > 0, rho / np.where(wmin > 0, wmin, 1.0), _BIG)
    radius = np.minimum(radius, _BIG)
    q_low, pbar, err = env_worst(prob, V, radius[None])
    val, q, gap = int_worst(prob, np.einsum("sk,Bskb->Bsb", x, q_low))
    return OperatorValue(val, err + gap.reshape(len(err), -1).max(axis=1), NatureChoice(q, pbar))


def union_upper_choice(prob: AgentProblem, x: Array, V: Array, rounds: int = 3) -> tuple[NatureChoice, Array]:
    """A feasible nature choice of the union set at V, by alternating minimisation from the pooled worst case.

    Rounds: (B) q' = argmin_{q'∈U_int} Σ x q' d(P̄) (frees budget); (A) with q (objective) and q' (budget)
    fixed, the environment problem min Σ x q (R + γP̄V) s.t. Σ x q' d ≤ ρ (Lagrange dual in λ, rows at
    multiplier λ·w'(a)/w(a), then a feasible primal); (C) q = argmin_{q∈U_int} xᵀ(R + γP̄V) q. Each step keeps
    feasibility and does not increase the objective. Returns the choice and its one-step value (B, S).
    """
    start = pooled_eval(prob, x, V)
    assert start.choice is not None
    q, pbar = start.choice.q, start.choice.pbar

    def objective(q: Array, pbar: Array) -> Array:
        Q = prob.rewards[None] + prob.gamma * np.einsum("Bskbt,Bt->Bskb", pbar, V)
        return np.einsum("sk,Bskb,Bsb->Bs", x, Q, q)

    best = objective(q, pbar)
    best_q, best_p = q.copy(), pbar.copy()
    for _ in range(rounds):
        D = np.einsum("sk,Bskb->Bsb", x, _row_div(prob, pbar))
        _, q_prime, _ = int_worst(prob, D)
        w = x[None, :, :, None] * q[:, :, None, :]
        w_prime = x[None, :, :, None] * q_prime[:, :, None, :]
        ratio = np.minimum(np.where(w > 1e-300, w_prime / np.where(w > 1e-300, w, 1.0), _BIG), _BIG)
        _, pbar_new = feasible_env_choice(prob, V, x, q, q_prime, ratio)
        Q = prob.rewards[None] + prob.gamma * np.einsum("Bskbt,Bt->Bskb", pbar_new, V)
        _, q_new, _ = int_worst(prob, np.einsum("sk,Bskb->Bsb", x, Q))
        val = objective(q_new, pbar_new)
        better = val < best
        best = np.where(better, val, best)
        best_q = np.where(better[..., None], q_new, best_q)
        best_p = np.where(better[..., None, None, None], pbar_new, best_p)
        q, pbar = q_new, pbar_new
    return NatureChoice(best_q, best_p), best


# ----------------------------------------------------------------------------------------------------------
# values under each set


@dataclass(frozen=True)
class HierarchyValues:
    """Robust policy-evaluation values of one case under every set (each of shape (S,)).

    Attributes:
        rectangular, sequential, pooled: the fixed points of T_x.
        union_lower, union_upper: the bracket on the union set's value.
        sequential_settled: whether sequential value iteration settled.
        union_choice: the nature strategy behind ``union_upper`` (feasible in the union set).
    """

    rectangular: Array
    sequential: Array
    pooled: Array
    union_lower: Array
    union_upper: Array
    sequential_settled: bool
    union_choice: NatureChoice


def hierarchy_values(case: RandomCase, *, tol: float = 1e-11) -> HierarchyValues:
    """All the values of :class:`HierarchyValues` for agent 0 of ``case`` (x = its policy)."""
    prob, x = case.problem, case.x
    rect = robust_evaluation(prob, x, "rectangular", tol=tol)
    seq = robust_evaluation(prob, x, "sequential", tol=tol, max_iter=600)
    pooled = robust_evaluation(prob, x, "pooled", tol=tol)
    low = fixed_point(prob, x, lambda V: union_lower_eval(prob, x, V), tol=tol)
    V = pooled.value[None]
    upper = pooled.value.copy()
    choice = None
    for _ in range(3):
        ch, _ = union_upper_choice(prob, x, V)
        Vc = evaluate_strategy(prob, x, ch)
        if choice is None or np.all(Vc[0] <= upper + 1e-12):
            choice = ch
        upper = np.minimum(upper, Vc[0])
        V = Vc
    assert choice is not None
    return HierarchyValues(
        rectangular=rect.value,
        sequential=seq.value,
        pooled=pooled.value,
        union_lower=low.value,
        union_upper=upper,
        sequential_settled=seq.settled,
        union_choice=choice,
    )


# ----------------------------------------------------------------------------------------------------------
# verdict rules (the tests drive these with constructed cases)


def inclusion_verdict(n_h: int, h_outside: int, n_g: int, g_outside: int) -> str:
    """U_H ⊆ U_G: 'fails' if a point of U_H lies outside U_G; else 'equality' if no point of U_G lies outside
    U_H (the sets coincide, as far as sampled), else 'holds' (strict inclusion)."""
    if n_h == 0:
        return "inconclusive"
    if h_outside > 0:
        return "fails"
    return "equality" if g_outside == 0 else "holds"


def inequality_verdict(gap_lo: Array, gap_hi: Array, tol: float) -> str:
    """inf_{U_H} ≥ inf_{U_G} from brackets gap_lo ≤ V_H − V_G ≤ gap_hi (equal brackets for exact values).

    'fails' if some gap_hi < −tol (certainly negative); 'equality' if every |gap| ≤ tol; 'holds' if every
    gap_lo ≥ −tol and some gap_lo > tol (certainly strict somewhere); 'inconclusive' otherwise.
    """
    if np.any(gap_hi < -tol):
        return "fails"
    if np.all(gap_hi <= tol) and np.all(gap_lo >= -tol):
        return "equality"
    if np.all(gap_lo >= -tol) and np.any(gap_lo > tol):
        return "holds"
    return "inconclusive"


# ----------------------------------------------------------------------------------------------------------
# sampling points of the sets


def _random_int_points(prob: AgentProblem, rng: np.random.Generator, B: int) -> Array:
    """B random points of U_int per state (B, S, n): worst cases of random costs at random fractions of ρ."""
    if prob.spec.rho_int is None:
        return np.broadcast_to(prob.nu[None], (B, prob.n_states, prob.n)).copy()
    c = rng.normal(size=(B, prob.n_states, prob.n))
    frac = rng.uniform(0.0, 1.0, size=(B, prob.n_states))
    return safe_worst_case(c, prob.nu[None], prob.spec.rho_int * frac, prob.spec.family).p


def _random_rows(prob: AgentProblem, rng: np.random.Generator, radius: Array) -> Array:
    """Random rows P̄_a with d_a ≤ radius (B, S, k, n): worst cases of random costs at those radii."""
    B = radius.shape[0]
    c = rng.normal(size=(B, prob.n_states, prob.k, prob.n, prob.n_states))
    return safe_worst_case(c, prob.transitions[None], radius, prob.spec.family).p


def _pooled_points(prob: AgentProblem, x: Array, q: Array, rng: np.random.Generator) -> Array:
    """Random rows meeting the pooled budget for weights x ⊗ q: the budget split by a Dirichlet allocation."""
    B = q.shape[0]
    rho = float(prob.spec.rho_env)  # type: ignore[arg-type]
    beta = rng.dirichlet(np.ones(prob.k * prob.n), size=(B, prob.n_states)).reshape(
        B, prob.n_states, prob.k, prob.n
    )
    w = x[None, :, :, None] * q[:, :, None, :]
    target = np.where(w > 1e-300, rho * beta / np.where(w > 1e-300, w, 1.0), _BIG)
    return _random_rows(prob, rng, np.minimum(target, _BIG) * 0.999)


@dataclass
class _Membership:
    n_h: int = 0
    h_out: int = 0
    n_g: int = 0
    g_out: int = 0
    max_excess: float = -np.inf
    witnesses: list[tuple[int, float, RandomCase, dict[str, object]]] = field(default_factory=list)


def _membership_case(
    case: RandomCase, rng: np.random.Generator, n_points: int, acc: dict[str, _Membership]
) -> None:
    prob, x = case.problem, case.x
    S = prob.n_states
    scale = max(1.0, float(np.abs(prob.rewards).max()) / (1.0 - prob.gamma))
    Vs = scale * rng.uniform(-1, 1, size=(n_points, S))
    # sequential U_H at V: q*(V) against Q_nom, any rows in the row sets (worst cases and random points)
    c_nom = np.einsum("sk,Bskb->Bsb", x, q_nominal(prob, Vs))
    _, q_star, _ = int_worst(prob, c_nom)
    rho_env = float(prob.spec.rho_env)  # type: ignore[arg-type]
    rows_ws = env_worst(prob, Vs)[1]
    rows_rand = _random_rows(prob, rng, rho_env * rng.uniform(0, 1, size=(n_points, S, prob.k, prob.n)))
    seq_q = np.concatenate([q_star, q_star])
    seq_p = np.concatenate([rows_ws, rows_rand])
    # pooled U_H: nature's worst cases at V and random budget allocations on random q
    pooled_ch = pooled_eval(prob, x, Vs).choice
    assert pooled_ch is not None
    q_rand = _random_int_points(prob, rng, n_points)
    pool_q = np.concatenate([pooled_ch.q, q_rand])
    pool_p = np.concatenate([pooled_ch.pbar, _pooled_points(prob, x, q_rand, rng)])
    # points of the general sets (for strictness): product points, and union points (budget on another q')
    rect_q = _random_int_points(prob, rng, n_points)
    rect_p = rows_rand
    q_other = _random_int_points(prob, rng, n_points)
    union_q = _random_int_points(prob, rng, n_points)
    union_p = _pooled_points(prob, x, q_other, rng)

    def record(key: str, inside: NDArray[np.bool_], excess: Array, qs: Array, ps: Array, kind: str) -> None:
        m = acc.setdefault(key, _Membership())
        if kind == "H":
            m.n_h += inside.size
            m.h_out += int(np.sum(~inside))
            m.max_excess = max(m.max_excess, float(np.max(excess)))
            if np.any(~inside):
                b, s = np.unravel_index(int(np.argmax(np.where(inside, -np.inf, excess))), inside.shape)
                m.witnesses.append(
                    (case.size, float(excess[b, s]), case, {"state": int(s), "q": qs[b, s], "pbar": ps[b, s]})
                )
        else:
            m.n_g += inside.size
            m.g_out += int(np.sum(~inside))

    fam = prob.spec.family
    # sequential-vs-rectangular and sequential-vs-union (the same set for row-wise environments)
    ins, exc = in_rectangular(prob, seq_q, seq_p)
    for g in ("rectangular", "union"):
        record(f"sequential-vs-{g}/{fam}", ins, exc, seq_q, seq_p, "H")
        # a product point lies in U_H(V) only if its q equals q*(V)
        in_h = np.all(np.abs(rect_q - q_star) <= 1e-9, axis=-1) & in_rectangular(prob, rect_q, rect_p)[0]
        record(f"sequential-vs-{g}/{fam}", in_h, np.zeros_like(exc[: len(rect_q)]), rect_q, rect_p, "G")
    # pooled-vs-rectangular
    ins, exc = in_rectangular(prob, pool_q, pool_p)
    record(f"pooled-vs-rectangular/{fam}", ins, exc, pool_q, pool_p, "H")
    in_h, _ = in_pooled(prob, x, rect_q, rect_p)
    record(f"pooled-vs-rectangular/{fam}", in_h, np.zeros(in_h.shape), rect_q, rect_p, "G")
    # pooled-vs-union
    ins, exc = in_union(prob, x, pool_q, pool_p, "pooled")
    record(f"pooled-vs-union/{fam}", ins, exc, pool_q, pool_p, "H")
    in_h, _ = in_pooled(prob, x, union_q, union_p)
    in_g, _ = in_union(prob, x, union_q, union_p, "pooled")
    record(f"pooled-vs-union/{fam}", in_h | ~in_g, np.zeros(in_h.shape), union_q, union_p, "G")


def _cases(rng: np.random.Generator, family: str, count: int) -> list[RandomCase]:
    return [random_case(rng, size, family) for size in case_sizes(count)]


def check_lemma33(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Lemma 3.3 (Eq. 11, Appendix A.2): U_H ⊆ U_G, for each pairing of readings and each family."""
    rng = np.random.default_rng(seed + 33)
    n_cases = 4 if quick else 24
    n_points = 6 if quick else 24
    out: list[Verdict] = []
    for family in AUDIT_FAMILIES:
        acc: dict[str, _Membership] = {}
        for case in _cases(rng, family, n_cases):
            _membership_case(case, rng, n_points, acc)
        for h, g in PAIRINGS:
            reading = f"{h}-vs-{g}/{family}"
            m = acc[reading]
            kind = inclusion_verdict(m.n_h, m.h_out, m.n_g, m.g_out)
            note = (
                " (for row-wise environment sets the union set is the product set)"
                if h == "sequential" and g == "union"
                else ""
            )
            path = None
            if kind == "fails":
                m.witnesses.sort(key=lambda t: (t[0], -t[1]))
                size, exc, case, wit = m.witnesses[0]
                path = save_counterexample(
                    out_dir,
                    f"lemma3.3-{slug(reading)}",
                    case.game,
                    {
                        "claim": "lemma3.3",
                        "reading": reading,
                        "agent": 0,
                        **wit,
                        "excess": exc,
                        "meaning": "(q, pbar) at this state lies in U_H but a row's divergence exceeds "
                        "rho_env "
                        "by `excess` nats, so it is not in U_G",
                    },
                    policy=case.policy,
                    spec=case.spec,
                )
            detail = (
                f"{m.h_out} of {m.n_h} sampled points of U_H lie outside U_G (evidence: that fraction); "
                f"largest excess of a divergence over its radius {m.max_excess:.3g} nats; "
                f"{m.g_out} of {m.n_g} sampled points of U_G lie outside U_H{note}."
            )
            frac = m.h_out / max(m.n_h, 1)
            out.append(Verdict("lemma3.3", reading, kind, frac, detail, path))  # type: ignore[arg-type]
    return out


def check_thm34(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Theorem 3.4 (Eq. 12, Appendix A.3): V_H(s) ≥ V_G(s) for robust policy evaluation, every state."""
    rng = np.random.default_rng(seed + 34)
    n_cases = 4 if quick else 24
    out: list[Verdict] = []
    hist: dict[str, tuple[list[float], list[float]]] = {}
    for family in AUDIT_FAMILIES:
        rows: list[tuple[RandomCase, HierarchyValues]] = []
        for case in _cases(rng, family, n_cases):
            rows.append((case, hierarchy_values(case)))
        for h, g in PAIRINGS:
            reading = f"{h}-vs-{g}/{family}"
            lo_all: list[float] = []
            hi_all: list[float] = []
            worst: tuple[int, float, RandomCase, HierarchyValues] | None = None
            settled = 0
            for case, hv in rows:
                vh = hv.sequential if h == "sequential" else hv.pooled
                if g == "rectangular" or h == "sequential":
                    lo = hi = vh - hv.rectangular
                else:
                    lo, hi = vh - hv.union_upper, vh - hv.union_lower
                settled += int(hv.sequential_settled)
                lo_all += lo.tolist()
                hi_all += hi.tolist()
                if np.min(hi) < 0 and (worst is None or (case.size, np.min(hi)) < (worst[0], worst[1])):
                    worst = (case.size, float(np.min(hi)), case, hv)
            lo_a, hi_a = np.asarray(lo_all), np.asarray(hi_all)
            scale = 1.0 / (1.0 - 0.7)
            tol = 1e-7 * scale
            kind = inequality_verdict(lo_a, hi_a, tol)
            hist[reading] = (lo_all, hi_all)
            path = None
            if kind == "fails" and worst is not None:
                _, gmin, case, hv = worst
                path = save_counterexample(
                    out_dir,
                    f"thm3.4-{slug(reading)}",
                    case.game,
                    {
                        "claim": "thm3.4",
                        "reading": reading,
                        "agent": 0,
                        "V_hierarchical": hv.sequential if h == "sequential" else hv.pooled,
                        "V_general": hv.rectangular if g == "rectangular" else hv.union_lower,
                        "min_gap": gmin,
                        "meaning": "robust policy evaluation of policy[0] against policy[1]: the "
                        "hierarchical "
                        "set's worst-case value is below the general set's",
                    },
                    policy=case.policy,
                    spec=case.spec,
                )
            strict = float(np.mean(lo_a > tol)) if len(lo_a) else 0.0
            neg = float(np.mean(hi_a < -tol)) if len(hi_a) else 0.0
            bracket = "" if lo_all == hi_all else " (union value bracketed: gap in [lower, upper])"
            seq_note = (
                f"; sequential value iteration settled on {settled}/{len(rows)}" if h == "sequential" else ""
            )
            union_note = (
                " (the union set equals the product set here)" if h == "sequential" and g == "union" else ""
            )
            evidence = float(np.min(hi_a)) if kind == "fails" else float(np.min(lo_a))
            detail = (
                f"gap V_H − V_G over {len(lo_a)} states of {len(rows)} games{bracket}: {_summ(lo_a, hi_a)}; "
                f"certainly > 0 on {strict:.0%}, certainly < 0 on {neg:.0%} of states (evidence: the "
                "smallest "
                f"{'upper bound on the ' if bracket and kind == 'fails' else ''}gap){seq_note}{union_note}."
            )
            out.append(Verdict("thm3.4", reading, kind, evidence, detail, path))  # type: ignore[arg-type]
    if out_dir is not None:
        _plot(hist, Path(out_dir))
    return out


def _summ(lo: Array, hi: Array) -> str:
    if np.array_equal(lo, hi):
        return f"min {lo.min():.3g}, median {np.median(lo):.3g}, max {lo.max():.3g}"
    return f"lower bound min {lo.min():.3g} / median {np.median(lo):.3g}; upper bound max {hi.max():.3g}"


def _plot(hist: dict[str, tuple[list[float], list[float]]], out_dir: Path) -> None:
    plt = plt_module()
    keys = list(hist)
    ncol = 4
    nrow = (len(keys) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(14, 3.2 * nrow))
    for ax, key in zip(np.atleast_1d(axes).ravel(), keys, strict=False):
        lo, hi = hist[key]
        if lo == hi:
            ax.hist(lo, bins=20, color="C0")
        else:
            ax.hist(lo, bins=20, alpha=0.6, label="lower bound", color="C0")
            ax.hist(hi, bins=20, alpha=0.6, label="upper bound", color="C1")
            ax.legend(fontsize=7)
        ax.axvline(0.0, color="red", lw=1)
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("V_H(s) − V_G(s)")
    fig.suptitle("Theorem 3.4: worst-case value under U_H minus under U_G (≥ 0 by the theorem)")
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / "thm3.4-gaps.png", dpi=110)
    plt.close(fig)
