r"""Theorem 3.2: is the robust Bellman operator a γ-contraction, under each structure and family?

The paper (Appendix A.1) asserts, citing He et al. (2023),

.. math::  \|T\bar V_1 - T\bar V_2\|_\infty \le \gamma \|\bar V_1 - \bar V_2\|_\infty

for the operator of Eq. 6. A minimum (nature) or maximum (the agent) of γ-Lipschitz maps is γ-Lipschitz, so
the bound holds whenever nature minimises an expression affine in V over a set that does not depend on V: the
rectangular and pooled structures. The sequential structure picks q* against Q_nom and then evaluates Q̲
at q*, which is not a minimum of anything, and q*(V) jumps where the columns of xᵀQ_nom tie; the audit
measures.

Measurement. For random games and value pairs (far apart, close together, constant shifts), the ratio r = ‖TV₁
− TV₂‖∞ / ‖V₁ − V₂‖∞ is computed together with its certified bracket from the solvers' error bounds (r ± (ε₁ +
ε₂)/‖V₁ − V₂‖∞). The pairs with the largest ratios are then *zoomed*: the segment is halved towards the half
with the larger ratio, which never lowers the ratio (‖TV₂ − TV₁‖ ≤ ‖TV₂ − TM‖ + ‖TM − TV₁‖), so a jump of T is
found and its ratio grows like 1/‖V₁ − V₂‖. Value iteration is run from V = 0 and said to settle when ‖TV −
V‖∞ ≤ 1e-7·max|R|/(1 − γ) within its budget.

Verdict: ``fails`` when some certified lower bound exceeds γ (the smallest such game is saved, with the pair
in its witness file); ``holds`` when none does and the largest measured ratio is ≤ γ(1 + 1e-6);
``inconclusive`` otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from are_ref.operators import evaluation_operator
from proofs_check.common import RandomCase, case_sizes, plt_module, random_case, save_counterexample, slug
from proofs_check.operators import AUDIT_FAMILIES, apply_operator
from proofs_check.verdict import Verdict

__all__ = [
    "ContractionResult",
    "VIResult",
    "measure_contraction",
    "value_iteration",
    "tie_pairs",
    "contraction_verdict",
    "check_thm32",
]

Array = NDArray[np.float64]
Operator = Callable[[Array], tuple[Array, Array]]

#: relative slack on γ below which a measured ratio counts as "≤ γ" (rounding)
RATIO_RTOL = 1e-6


@dataclass(frozen=True)
class ContractionResult:
    """All ratios measured for one operator.

    Attributes:
        gamma: the discount the ratios are compared with.
        distances: ‖V₁ − V₂‖∞ of each pair, shape (m,).
        ratios: the measured ratios, shape (m,).
        lower: certified lower bounds on the true ratios (ratio − error/distance), shape (m,).
        worst_pair: (V₁, V₂) of the pair with the largest certified lower bound.
        widest_violation: (V₁, V₂) of the farthest-apart pair whose certified ratio exceeds γ (None if none):
            the counterexample least sensitive to rounding and to how a solver breaks near-ties.
    """

    gamma: float
    distances: Array
    ratios: Array
    lower: Array
    worst_pair: tuple[Array, Array]
    widest_violation: tuple[Array, Array] | None = None

    @property
    def max_ratio(self) -> float:
        return float(np.max(self.ratios))

    @property
    def max_lower(self) -> float:
        return float(np.max(self.lower))

    @property
    def violated(self) -> bool:
        """A certified violation: some pair's true ratio is provably above γ."""
        return self.max_lower > self.gamma * (1.0 + 1e-9)


@dataclass(frozen=True)
class VIResult:
    """Value iteration from V = 0.

    Attributes:
        settled: the residual fell below the tolerance within the budget.
        iterations: iterations run.
        residuals: ‖T V_k − V_k‖∞ per iteration.
    """

    settled: bool
    iterations: int
    residuals: tuple[float, ...] = field(default=())


def _ratios(op: Operator, V1: Array, V2: Array) -> tuple[Array, Array, Array]:
    both = np.concatenate([V1, V2], axis=0)
    val, err = op(both)
    m = V1.shape[0]
    diff = np.max(np.abs(val[:m] - val[m:]), axis=1)
    dist = np.max(np.abs(V1 - V2), axis=1)
    e = err[:m] + err[m:]
    return diff / dist, (diff - e) / dist, dist


def measure_contraction(
    op: Operator,
    n_states: int,
    gamma: float,
    rng: np.random.Generator,
    *,
    scale: float = 1.0,
    n_pairs: int = 8,
    distances: tuple[float, ...] = (1.0, 1e-1, 1e-2, 1e-3, 1e-4),
    n_zoom: int = 2,
    zoom_steps: int = 12,
    min_distance: float = 1e-7,
    extra_pairs: tuple[Array, Array] | None = None,
) -> ContractionResult:
    """Ratios ‖op V₁ − op V₂‖∞ / ‖V₁ − V₂‖∞ over random pairs, then zoomed on the largest ones.

    ``op`` maps a batch of value functions (B, S) to (values (B, S), error bounds (B,)). Pairs: for each
    distance d, ``n_pairs`` random V₁ ~ scale·U(−1, 1)^S and V₂ = V₁ + d·scale·D with ‖D‖∞ = 1, plus a
    constant shift V₂ = V₁ + d·scale (for which every operator here has ratio exactly γ), plus ``extra_pairs``
    (targeted pairs, e.g. :func:`tie_pairs`).
    """
    V1s, V2s = [], []
    for d in distances:
        V1 = scale * rng.uniform(-1, 1, size=(n_pairs, n_states))
        D = rng.uniform(-1, 1, size=(n_pairs, n_states))
        D /= np.max(np.abs(D), axis=1, keepdims=True)
        V1s += [V1, V1[:1]]
        V2s += [V1 + d * scale * D, V1[:1] + d * scale]
    shift = np.zeros(sum(len(v) for v in V1s), dtype=bool)
    shift[np.cumsum([len(v) for v in V1s])[1::2] - 1] = True
    if extra_pairs is not None:
        V1s.append(extra_pairs[0])
        V2s.append(extra_pairs[1])
        shift = np.concatenate([shift, np.zeros(len(extra_pairs[0]), dtype=bool)])
    V1 = np.concatenate(V1s)
    V2 = np.concatenate(V2s)
    r, lo, dist = _ratios(op, V1, V2)
    all_r, all_lo, all_d = [r], [lo], [dist]
    pairs1, pairs2 = [V1], [V2]
    # zoom: a beam search over halves. Each segment's two halves are scored by their ratios and the best
    # n_zoom halves are kept (both halves of a segment may survive: the larger-ratio half need not be the one
    # holding a jump of T when the jump and the slope point in opposite directions).
    top = np.argsort(-np.where(shift, -np.inf, r))[:n_zoom]  # constant shifts have ratio γ exactly: skip
    A, Bv = V1[top].copy(), V2[top].copy()
    vA, eA = op(A)
    vB, eB = op(Bv)
    for _ in range(zoom_steps):
        if np.max(np.abs(A - Bv)) / 2 < min_distance * scale:
            break
        M = 0.5 * (A + Bv)
        vM, eM = op(M)
        cA = np.concatenate([A, M])
        cB = np.concatenate([M, Bv])
        cvA, cvB = np.concatenate([vA, vM]), np.concatenate([vM, vB])
        ceA, ceB = np.concatenate([eA, eM]), np.concatenate([eM, eB])
        d2 = np.max(np.abs(cA - cB), axis=1)
        diff = np.max(np.abs(cvA - cvB), axis=1)
        all_r.append(diff / d2)
        all_lo.append((diff - ceA - ceB) / d2)
        all_d.append(d2)
        pairs1.append(cA.copy())
        pairs2.append(cB.copy())
        keep = np.argsort(-(diff / d2))[: len(A)]
        A, Bv, vA, vB, eA, eB = cA[keep], cB[keep], cvA[keep], cvB[keep], ceA[keep], ceB[keep]
    ratios = np.concatenate(all_r)
    lower = np.concatenate(all_lo)
    dists = np.concatenate(all_d)
    P1 = np.concatenate(pairs1)
    P2 = np.concatenate(pairs2)
    w = int(np.argmax(lower))
    bad = lower > gamma * (1.0 + 1e-9)
    widest = None
    if np.any(bad):
        v = int(np.argmax(np.where(bad, dists, -np.inf)))
        widest = (P1[v], P2[v])
    return ContractionResult(gamma, dists, ratios, lower, (P1[w], P2[w]), widest)


def tie_pairs(
    case: RandomCase,
    rng: np.random.Generator,
    *,
    count: int,
    scale: float,
    distances: tuple[float, ...] = (0.5, 1e-2, 1e-4, 1e-6),
) -> tuple[Array, Array]:
    """Pairs that straddle a tie of two columns of xᵀQ_nom(s) (where the sequential q* jumps).

    For a random state s and columns b ≠ b′, xᵀQ_nom(s, b) − xᵀQ_nom(s, b′) = o + g·V is affine in V; a random
    V₀ is projected onto the hyperplane o + g·V = 0 and the pair is V_tie ± (distance·scale/2)·g/‖g‖∞.
    Each tie gets pairs at every ``distances`` (in units of ``scale``), all centred on the tie: a jump of T
    across the tie shows as a ratio growing like 1/distance. x is the case's own play.
    """
    prob = case.problem
    S, n = prob.n_states, prob.n
    V1, V2 = [], []
    for _ in range(count):
        s = int(rng.integers(S))
        b, b2 = rng.choice(n, size=2, replace=False)
        x = case.x[s]
        o = float(x @ (prob.rewards[s, :, b] - prob.rewards[s, :, b2]))
        g = prob.gamma * (x @ (prob.transitions[s, :, b] - prob.transitions[s, :, b2]))
        if np.max(np.abs(g)) < 1e-12:
            continue
        V0 = scale * rng.uniform(-1, 1, size=S)
        Vt = V0 - ((o + g @ V0) / (g @ g)) * g
        for distance in distances:
            step = 0.5 * distance * scale * g / np.max(np.abs(g))
            V1.append(Vt - step)
            V2.append(Vt + step)
    if not V1:
        return np.zeros((0, S)), np.zeros((0, S))
    return np.asarray(V1), np.asarray(V2)


def value_iteration(op: Operator, n_states: int, *, tol: float, max_iter: int) -> VIResult:
    """V_{k+1} = T V_k from V_0 = 0; settled when ‖T V_k − V_k‖∞ ≤ tol."""
    V = np.zeros((1, n_states))
    res: list[float] = []
    for it in range(1, max_iter + 1):
        TV, _ = op(V)
        r = float(np.max(np.abs(TV - V)))
        res.append(r)
        if r <= tol:
            return VIResult(True, it, tuple(res))
        V = TV
    return VIResult(False, max_iter, tuple(res))


def contraction_verdict(result: ContractionResult) -> str:
    """'fails' (certified violation), 'holds' (max ratio ≤ γ(1 + RATIO_RTOL)) or 'inconclusive'."""
    if result.violated:
        return "fails"
    if result.max_ratio <= result.gamma * (1.0 + RATIO_RTOL):
        return "holds"
    return "inconclusive"


# ----------------------------------------------------------------------------------------------------------


@dataclass
class _Acc:
    """Per-reading accumulator."""

    ratios: list[Array] = field(default_factory=list)
    dists: list[Array] = field(default_factory=list)
    lower: list[Array] = field(default_factory=list)
    vi_settled: int = 0
    vi_total: int = 0
    vi_iters: list[int] = field(default_factory=list)
    cases: int = 0
    violations: list[tuple[int, float, RandomCase, ContractionResult, str]] = field(default_factory=list)
    crosscheck: float | None = None


def _op_for(case: RandomCase, structure: str, mode: str, resolution: int) -> Operator:
    x = case.x if mode == "eval" else None

    def op(V: Array) -> tuple[Array, Array]:
        r = apply_operator(case.problem, structure, V, x, resolution=resolution)
        return r.value, r.error

    return op


def _bellman_crosscheck(case: RandomCase, structure: str, rng: np.random.Generator) -> float | None:
    """max |T_x V (this module) − T_x V (are_ref.operators.evaluation_operator)| on a few V."""
    p = case.problem
    spec = replace(case.spec, structure=structure)  # type: ignore[arg-type]
    scale = float(np.abs(case.game.rewards).max()) / (1.0 - case.game.gamma)
    worst = 0.0
    for _ in range(3):
        V = scale * rng.uniform(-1, 1, size=p.n_states)
        theirs = evaluation_operator(p.rewards, p.transitions, p.gamma, p.nu, V, case.x, spec).values
        mine = apply_operator(p, structure, V[None], case.x).value[0]
        worst = max(worst, float(np.max(np.abs(theirs - mine))))
    return worst


def _ratio_of(case: RandomCase, structure: str, mode: str, V1: Array, V2: Array) -> float:
    val, _ = _op_for(case, structure, mode, 20)(np.stack([V1, V2]))
    return float(np.max(np.abs(val[0] - val[1])) / np.max(np.abs(V1 - V2)))


def _bellman_ratio(case: RandomCase, structure: str, V1: Array, V2: Array) -> float | None:
    """The ratio of the pair (V1, V2) through are_ref.operators' evaluation operator."""
    p = case.problem
    spec = replace(case.spec, structure=structure)  # type: ignore[arg-type]
    t1 = evaluation_operator(p.rewards, p.transitions, p.gamma, p.nu, V1, case.x, spec).values
    t2 = evaluation_operator(p.rewards, p.transitions, p.gamma, p.nu, V2, case.x, spec).values
    return float(np.max(np.abs(t1 - t2)) / np.max(np.abs(V1 - V2)))


def check_thm32(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Theorem 3.2 (Appendix A.1): ‖TV₁ − TV₂‖∞ ≤ γ‖V₁ − V₂‖∞ for each structure and family.

    Readings ``{structure}/{family}``; each pools policy evaluation T_x (x random) and the optimal operator
    T = max_x T_x (rectangular: exact; sequential and pooled: over a grid of mixed actions; pooled's optimal
    operator only in the full run), on random two-agent games with γ = 0.7, both sources on.
    """
    rng = np.random.default_rng(seed)
    gamma = 0.7
    n_games = 3 if quick else 12
    n_pairs = 3 if quick else 6
    zoom = 10 if quick else 20
    n_zoom = 2 if quick else 3
    vi_iter = 80 if quick else 200
    out: list[Verdict] = []
    plot_data: dict[str, _Acc] = {}
    for family in AUDIT_FAMILIES:
        for structure in ("rectangular", "sequential", "pooled"):
            acc = _Acc()
            reading = f"{structure}/{family}"
            sizes = case_sizes(n_games)
            for gi, size in enumerate(sizes):
                case = random_case(rng, size, family, gamma=gamma)
                acc.cases += 1
                # the optimal operators cost a stage solve (rectangular) or a grid of pooled evaluations per
                # application: on the first games only
                modes = ["eval"]
                if (
                    structure == "sequential"
                    or gi < (2 if quick else 4)
                    and not (quick and structure == "pooled")
                ):
                    modes.append("opt")
                for mode in modes:
                    resolution = 20 if structure == "sequential" else 6
                    op = _op_for(case, structure, mode, resolution)
                    scale = float(np.abs(case.game.rewards).max()) / (1.0 - gamma)
                    ties = tie_pairs(case, rng, count=n_pairs, scale=scale)
                    res = measure_contraction(
                        op,
                        size[0],
                        gamma,
                        rng,
                        scale=scale,
                        n_pairs=n_pairs,
                        zoom_steps=zoom,
                        n_zoom=n_zoom,
                        extra_pairs=ties,
                    )
                    acc.ratios.append(res.ratios)
                    acc.dists.append(res.distances / scale)
                    acc.lower.append(res.lower)
                    if res.violated:
                        acc.violations.append((case.size, res.max_lower, case, res, mode))
                    if gi == 0 and mode == "eval":
                        acc.crosscheck = _bellman_crosscheck(case, structure, rng)
                    run_vi = structure == "sequential" or gi < (1 if quick else 4)
                    if run_vi and not (structure == "pooled" and mode == "opt"):
                        vi = value_iteration(op, size[0], tol=1e-7 * scale, max_iter=vi_iter)
                        acc.vi_total += 1
                        acc.vi_settled += int(vi.settled)
                        acc.vi_iters.append(vi.iterations)
            plot_data[reading] = acc
            out.append(_verdict_for(reading, acc, gamma, out_dir))
    if out_dir is not None:
        _plot(plot_data, gamma, Path(out_dir))
    return out


def _verdict_for(reading: str, acc: _Acc, gamma: float, out_dir: str | Path | None) -> Verdict:
    ratios = np.concatenate(acc.ratios)
    lower = np.concatenate(acc.lower)
    n = len(ratios)
    structure = reading.split("/")[0]
    vi = f"value iteration settled on {acc.vi_settled}/{acc.vi_total} runs"
    cross = (
        ""
        if acc.crosscheck is None
        else f"; T_x agrees with are_ref.bellman.evaluation_operator to {acc.crosscheck:.1e}"
    )
    if acc.violations:
        # smallest game first, then the largest certified ratio
        acc.violations.sort(key=lambda t: (t[0], -t[1]))
        size, lo, case, res, mode = acc.violations[0]
        V1z, V2z = res.worst_pair
        assert res.widest_violation is not None
        V1, V2 = res.widest_violation
        mine = _ratio_of(case, structure, mode, V1, V2)
        theirs = _bellman_ratio(case, structure, V1, V2) if mode == "eval" or case.problem.k == 1 else None
        path = save_counterexample(
            out_dir,
            f"thm3.2-{slug(reading)}",
            case.game,
            {
                "claim": "thm3.2",
                "reading": reading,
                "agent": 0,
                "operator": "T_x (x = policy[0] held fixed)" if mode == "eval" else "T = max_x T_x (grid)",
                "gamma": gamma,
                "V1": V1,
                "V2": V2,
                "ratio": mine,
                "ratio_with_are_ref_bellman": theirs,
                "V1_zoomed": V1z,
                "V2_zoomed": V2z,
                "certified_ratio_lower_bound_zoomed": lo,
                "recheck": "are_ref.bellman.evaluation_operator(view.rewards, view.transitions, gamma, nu, "
                "V, policy[0], spec) for V = V1, V2 (agent 0's view; nu = policy[1]); or "
                "proofs_check.operators.apply_operator(AgentProblem.from_game(game, policy, 0, spec), "
                "structure, V, policy[0])",
            },
            policy=case.policy,
            spec=replace(case.spec, structure=structure),  # type: ignore[arg-type]
        )
        dist = float(np.max(np.abs(V1 - V2)))
        rech = f"; its widest violating pair (‖V₁ − V₂‖∞ = {dist:.2g}) has ratio {mine:.4g}"
        rech += "" if theirs is None else f" ({theirs:.4g} through are_ref.bellman)"
        return Verdict(
            "thm3.2",
            reading,
            "fails",
            float(np.max(lower)),
            f"certified ratio {np.max(lower):.4g} > γ = {gamma} (evidence: the largest certified lower "
            "bound on "
            f"the ratio) in {len(acc.violations)} of the operators tested, over {n} pairs on {acc.cases} "
            "games; "
            f"T jumps where two columns of xᵀQ_nom tie (q* flips); smallest counterexample: S·|A| = {size}, "
            f"{mode} operator{rech}; {vi}{cross}.",
            path,
        )
    mx = float(np.max(ratios))
    kind = "holds" if mx <= gamma * (1 + RATIO_RTOL) else "inconclusive"
    return Verdict(
        "thm3.2",
        reading,
        kind,  # type: ignore[arg-type]
        mx,
        f"largest ratio {mx:.9g} against γ = {gamma} (evidence: the largest measured ratio) over {n} pairs "
        f"(distances 1e-7 to 1 in units of max|R|/(1−γ), zoomed) on {acc.cases} games; no certified "
        f"violation; {vi}{cross}.",
        None,
    )


def _plot(data: dict[str, _Acc], gamma: float, out_dir: Path) -> None:
    plt = plt_module()
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharex=True)
    for ax, (reading, acc) in zip(axes.ravel(), data.items(), strict=False):
        d = np.concatenate(acc.dists)
        r = np.concatenate(acc.ratios)
        ax.scatter(d, r / gamma, s=6, alpha=0.5)
        ax.axhline(1.0, color="red", lw=1, label="ratio = γ")
        ax.set_xscale("log")
        if np.max(r / gamma) > 10:
            ax.set_yscale("log")
        ax.set_title(reading)
        ax.set_xlabel("‖V₁ − V₂‖∞ (units of max|R|/(1−γ))")
        ax.set_ylabel("ratio / γ")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle("Theorem 3.2: ‖TV₁ − TV₂‖∞ / ‖V₁ − V₂‖∞ divided by γ (≤ 1 for a γ-contraction)")
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / "thm3.2-ratios.png", dpi=110)
    plt.close(fig)
