r"""Theorem 3.6: an ARE exists (Def. 3.5, Eq. 13), tested by certified search on a suite of games.

The proof (Appendix A.4) applies Kakutani's theorem to the robust best-response correspondence, which needs
the best-response sets to be convex: the agent's robust stage value must be concave (quasi-concave) in its own
mixed action x. That holds for the rectangular structure (a minimum of functions linear in x), but not
evidently for the sequential (q* depends on x) or pooled (the budget is weighted by x) structures, whose stage
values need not be concave in x. Existence there is an open question the audit can only probe.

Certificate: the robust exploitability Σ_i max_s (V_i^BR(s) − V_i^π(s)) of the returned joint policy, computed
by an independent robust evaluation; it is 0 exactly at an ARE. A search that returns exploitability ≤ tol
certifies an ARE of that game (up to tol); one that does not is *inconclusive* for that game (it does not show
that no ARE exists).

Two engines:

- ``tabular`` (the project's exact solver, :func:`tabular.solve_are`), with its certificate recomputed by this
  module's own operators where they apply;
- ``local`` (independent of :mod:`tabular`; the tests check the two engines against each other): one-state
  two-player 2×2 games only, where an ARE
  is a pair (x, y) of mixed actions with each a robust best response at the stage (the environment has nothing
  to perturb with one state). A grid over (x, y), zoomed around its best point, on the exact exploitability.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from are_ref import games
from are_ref.game import Game
from are_ref.spec import UncertaintySpec
from proofs_check.operators import (
    AUDIT_FAMILIES,
    AgentProblem,
    OperatorValue,
    apply_operator,
    fixed_point,
    rect_opt,
)
from proofs_check.verdict import Verdict
from tabular.are import solve_are
from tabular.exploitability import robust_exploitability

__all__ = [
    "EquilibriumCase",
    "exploitability_local",
    "search_one_state",
    "certify",
    "check_thm36",
    "CERT_TOL",
]

Array = NDArray[np.float64]

#: exploitability (in units of max|R|/(1 − γ)) below which a joint policy counts as a certified ARE
CERT_TOL = 1e-6


@dataclass(frozen=True)
class EquilibriumCase:
    """One game of the suite with the outcome of the search.

    Attributes:
        name: the game's label.
        game: the game.
        spec: the uncertainty spec (structure included).
        exploitability: the certified robust exploitability of the joint policy found.
        policy: the joint policy found.
        engine: "tabular" or "local".
        note: which candidate or method produced the policy.
        lower: the computed exploitability itself (a lower bound when the certificate is not certified).
    """

    name: str
    game: Game
    spec: UncertaintySpec
    exploitability: float
    policy: tuple[Array, ...]
    engine: str
    note: str = ""
    lower: float = 0.0


def _eval_value(game: Game, policy: list[Array], agent: int, spec: UncertaintySpec) -> Array:
    prob = AgentProblem.from_game(game, policy, agent, spec)
    x = policy[agent]
    return fixed_point(
        prob,
        x,
        lambda V: apply_operator(prob, spec.structure, V, x),
        method="vi" if spec.structure == "sequential" else "pi",
        max_iter=600,
    ).value


def _br_value(
    game: Game, policy: list[Array], agent: int, spec: UncertaintySpec, resolution: int = 40
) -> Array:
    """The robust best-response value of ``agent``.

    Rectangular: robust policy iteration (Iyengar 2005): x ← the greedy mixed action of T at V (the stage
    solver's maximiser), V ← the robust value of x (nature's policy iteration); V increases monotonically to
    the best-response value. Sequential and pooled: value iteration on T = max_x T_x over a grid of mixed
    actions (a lower bound on the best response).
    """
    prob = AgentProblem.from_game(game, policy, agent, spec)
    S = game.n_states
    scale = max(1.0, float(np.abs(game.rewards).max()) / (1.0 - game.gamma))
    V = np.zeros((1, S))
    if spec.structure == "rectangular":
        for _ in range(100):
            res = rect_opt(prob, V)
            if np.max(np.abs(res.value - V)) <= 1e-11 * scale:
                return res.value[0]
            assert res.x is not None
            x = res.x[0]

            def op(W: Array, x: Array = x) -> OperatorValue:
                return apply_operator(prob, "rectangular", W, x)

            Vx = fixed_point(prob, x, op, tol=1e-12).value
            V = Vx[None]  # ≥ the previous V from the second step on (T_x monotone, x greedy)
        return V[0]
    for _ in range(5000):
        TV = apply_operator(prob, spec.structure, V, None, resolution=resolution).value
        if np.max(np.abs(TV - V)) <= 1e-11 * scale:
            return TV[0]
        V = TV
    return V[0]


def certify(game: Game, policy: list[Array], spec: UncertaintySpec) -> float:
    """Robust exploitability Σ_i max_s (V_i^BR − V_i^π) with this module's operators (independent of tabular).

    Exact for the rectangular structure; for sequential and pooled the best response is over a grid of mixed
    actions, so the figure is a lower bound on the true exploitability (it can miss a better deviation).
    """
    total = 0.0
    for i in range(game.n_agents):
        total += float(np.max(_br_value(game, policy, i, spec) - _eval_value(game, policy, i, spec)))
    return total


# ----------------------------------------------------------------------------------------------------------
# local engine: one-state two-player games


def exploitability_local(game: Game, x: Array, y: Array, spec: UncertaintySpec) -> Array:
    """Exploitability of one-state two-player profiles (x_b, y_b) for a batch b: shapes (B, A_1), (B, A_2).

    With S = 1 the value is the stage value over (1 − γ) and the environment is inert; for agent 0, BR =
    max_x' min_{q ∈ U(y)} x'ᵀ R_0 q and eval = min_{q ∈ U(y)} xᵀ R_0 q (the structure's stage, rectangular).
    """
    if game.n_states != 1 or game.n_agents != 2:
        raise ValueError("the local engine handles one-state two-player games only")
    g = 1.0 / (1.0 - game.gamma)
    B = len(x)
    total = np.zeros(B)
    for agent, (own, other) in enumerate(((x, y), (y, x))):
        M = np.asarray(game.agent_view(agent).rewards[0])  # (k, n)
        k, n = M.shape
        # the batch of profiles plays the role of the states (the environment is inert with one state)
        prob = AgentProblem(
            np.broadcast_to(M, (B, k, n)).copy(),
            _unit_rows(B, k, n),
            game.gamma,
            np.asarray(other, dtype=np.float64),
            replace(spec, rho_env=None),
        )
        V0 = np.zeros((1, B))
        ev = apply_operator(prob, "rectangular", V0, np.asarray(own, dtype=np.float64)).value[0]
        # the best response depends on the other's play only: solve it once per distinct row
        uniq, inv = np.unique(np.asarray(other, dtype=np.float64), axis=0, return_inverse=True)
        U = len(uniq)
        pu = AgentProblem(
            np.broadcast_to(M, (U, k, n)).copy(),
            _unit_rows(U, k, n),
            game.gamma,
            uniq,
            replace(spec, rho_env=None),
        )
        br = rect_opt(pu, np.zeros((1, U))).value[0][np.ravel(inv)]
        total += g * (br - ev)
    return total


def _unit_rows(B: int, k: int, n: int) -> Array:
    """Transition rows (B, k, n, B) that stay put: unused (V = 0 and the environment is off)."""
    P = np.zeros((B, k, n, B))
    P[np.arange(B), :, :, np.arange(B)] = 1.0
    return P


def search_one_state(
    game: Game, spec: UncertaintySpec, *, grid: int = 21, rounds: int = 24, tol: float = CERT_TOL
) -> tuple[float, tuple[Array, Array]]:
    """Grid search on the exact exploitability of a one-state 2×2 game, zoomed around the best point.

    Each round evaluates an 11×11 grid spanning ± one previous spacing around the best profile (one batched
    call); stops when the exploitability is ≤ tol·max|R|/(1 − γ) or after ``rounds``.
    """
    if game.action_counts != (2, 2):
        raise ValueError("the local engine searches 2×2 games")
    scale = max(1.0, float(np.abs(game.rewards).max()) / (1.0 - game.gamma))

    def profiles(ta: Array, tb: Array) -> tuple[Array, Array]:
        A, B = np.meshgrid(np.clip(ta, 0, 1), np.clip(tb, 0, 1), indexing="ij")
        return (np.stack([A.ravel(), 1 - A.ravel()], axis=1), np.stack([B.ravel(), 1 - B.ravel()], axis=1))

    t = np.linspace(0.0, 1.0, grid)
    xs, ys = profiles(t, t)
    e = exploitability_local(game, xs, ys, spec)
    j = int(np.argmin(e))
    best, bx, by = float(e[j]), xs[j : j + 1], ys[j : j + 1]
    h = 1.0 / (grid - 1)
    for _ in range(rounds):
        if best <= tol * scale:
            break
        off = np.linspace(-h, h, 11)
        xs, ys = profiles(bx[0, 0] + off, by[0, 0] + off)
        e = exploitability_local(game, xs, ys, spec)
        j = int(np.argmin(e))
        if e[j] <= best:
            best, bx, by = float(e[j]), xs[j : j + 1], ys[j : j + 1]
        h *= 0.35
    return best, (bx, by)


# ----------------------------------------------------------------------------------------------------------


def _suite(quick: bool, seed: int) -> list[tuple[str, Game]]:
    out = [
        ("matching_pennies", games.make("matching_pennies")),
        ("coordination", games.make("coordination")),
        ("two_state", games.make("two_state")),
    ]
    if not quick:
        out += [
            ("biased_rps", games.make("biased_rps")),
            (f"random(S=2, 2x2, seed={seed})", games.make("random", n_states=2, n_actions=2, seed=seed)),
        ]
    return out


def _candidates(game: Game, limit: int = 16) -> list[tuple[str, list[Array]]]:
    """Cheap candidate profiles tried before the solver: uniform, then every pure profile (when ≤ limit)."""
    S = game.n_states
    out: list[tuple[str, list[Array]]] = [("uniform", [np.full((S, a), 1.0 / a) for a in game.action_counts])]
    per_agent = [a**S for a in game.action_counts]
    if int(np.prod(per_agent)) <= limit:
        for combo in itertools.product(*[range(m) for m in per_agent]):
            pol = []
            for a, code in zip(game.action_counts, combo, strict=True):
                pol.append(np.eye(a)[[int(v) for v in np.unravel_index(code, (a,) * S)]])
            out.append(("pure", pol))
    return out


def _tabular() -> tuple[Callable[..., Any], Callable[..., Any]] | None:
    """(solve_are, robust_exploitability) of the project's tabular package (imported directly: proofs_check
    sits above tabular in the layering)."""
    return solve_are, robust_exploitability


def _specs(family: str) -> list[UncertaintySpec]:
    return [
        UncertaintySpec(family=family, rho_int=0.3, rho_env=0.3, structure=s)
        for s in ("rectangular", "sequential", "pooled")
    ]


def check_thm36(*, quick: bool = False, seed: int = 0, out_dir: str | Path | None = None) -> list[Verdict]:
    """Theorem 3.6: certified ARE on a suite of games, per structure and family (tabular.solve_are when
    present)."""
    api = _tabular()
    if api is None:
        return _check_local(quick=quick, seed=seed, out_dir=out_dir)
    return _check_tabular(api, quick=quick, seed=seed, out_dir=out_dir)


def _check_local(*, quick: bool, seed: int, out_dir: str | Path | None) -> list[Verdict]:
    suite = [(n, g) for n, g in _suite(quick, seed) if g.n_states == 1 and g.action_counts == (2, 2)]
    extra = 1 if quick else 8
    for k in range(extra):
        suite.append(
            (
                f"random(S=1, 2x2, seed={seed + k})",
                games.make("random", n_states=1, n_actions=2, seed=seed + k),
            )
        )
    out: list[Verdict] = []
    for family in AUDIT_FAMILIES:
        spec = UncertaintySpec(family=family, rho_int=0.3, rho_env=None)
        results = [(name, *search_one_state(g, spec)) for name, g in suite]
        scales = [max(1.0, float(np.abs(g.rewards).max()) / (1.0 - g.gamma)) for _, g in suite]
        rel = [r[1] / sc for r, sc in zip(results, scales, strict=True)]
        worst = max(rel)
        certified = sum(e <= CERT_TOL for e in rel)
        kind = "holds" if certified == len(results) else "inconclusive"
        out.append(
            Verdict(
                "thm3.6",
                f"rectangular/{family} (local search, one-state 2×2)",
                kind,  # type: ignore[arg-type]
                worst,
                f"tabular.solve_are is not available; local zoomed-grid search on {len(results)} one-state "
                f"2×2 games ({', '.join(r[0] for r in results)}), interaction radius 0.3: {certified} "
                "certified "
                f"(exploitability ≤ {CERT_TOL:g}·max|R|/(1−γ)); largest relative exploitability left "
                f"{worst:.2e} "
                f"(evidence).",
                None,
            )
        )
    for structure in ("sequential", "pooled"):
        out.append(
            Verdict(
                "thm3.6",
                f"{structure} (not searched)",
                "inconclusive",
                0.0,
                "the local engine searches only the rectangular structure on one-state games (where "
                "sequential "
                "and pooled coincide with it: one state leaves the environment nothing to perturb); tabular."
                "solve_are is needed for the multi-state suite.",
                None,
            )
        )
    return out


def _check_tabular(
    api: tuple[Callable[..., Any], Callable[..., Any]], *, quick: bool, seed: int, out_dir: str | Path | None
) -> list[Verdict]:
    """Per structure and family: the best certified profile per game among cheap candidates and solve_are's.

    Candidates (uniform, pure profiles) are certified first, with ``tabular.robust_exploitability``; the
    solver runs when none certifies. The sequential structure's best response is a search, so its certificate
    is a lower bound and never certifies; it is run on a small suite only (its searches are slow).
    """
    solve_are, robust_exploitability = api
    out: list[Verdict] = []
    for family in AUDIT_FAMILIES:
        for spec in _specs(family):
            rows: list[EquilibriumCase] = []
            suite = _suite(quick, seed)
            if spec.structure == "sequential" and quick:
                out.append(
                    Verdict(
                        "thm3.6",
                        f"sequential/{family}",
                        "inconclusive",
                        0.0,
                        "not searched in the quick run (each sequential certificate is a search of several "
                        "seconds); in any case the sequential best response is a search over mixed actions, "
                        "so "
                        "its exploitability is only a lower bound and cannot certify an ARE.",
                        None,
                    )
                )
                continue
            if spec.structure == "sequential":
                suite = suite[:3]  # one candidate each (a sequential certificate is a search of seconds)
            for name, game in suite:
                rows.append(_best_certified(game, name, spec, solve_are, robust_exploitability, quick))
            out.append(_verdict(rows, spec, out_dir))
    return out


def _certified_total(cert: Any) -> float:
    """The certified upper bound total + accuracy of a tabular ExploitabilityResult (inf if not certified)."""
    if not bool(getattr(cert, "certified", False)):
        return float("inf")
    return float(cert.total) + float(getattr(cert, "accuracy", 0.0))


def _best_certified(
    game: Game,
    name: str,
    spec: UncertaintySpec,
    solve_are: Callable[..., Any],
    robust_exploitability: Callable[..., Any],
    quick: bool = False,
) -> EquilibriumCase:
    scale = max(1.0, float(np.abs(game.rewards).max()) / (1.0 - game.gamma))
    tol = CERT_TOL * scale
    best: EquilibriumCase | None = None
    # pure candidates are cheap to certify for rectangular only (a pooled best response is a branch and bound,
    # a sequential one a search): elsewhere only where there are at most 4 of them
    limit = {"rectangular": 16, "pooled": 4, "sequential": 1}[spec.structure]
    cands = _candidates(game, limit=limit)
    for label, pol in cands:
        cert = robust_exploitability(game, pol, spec)
        bound = _certified_total(cert)
        lower = float(cert.total)
        case = EquilibriumCase(
            name, game, spec, bound, tuple(pol), "tabular", f"{label} profile", lower=lower
        )
        if best is None or (case.exploitability, case.lower) < (best.exploitability, best.lower):
            best = case
        if bound <= tol:
            break
    assert best is not None
    if quick and best.exploitability > tol and game.n_states == 1 and game.action_counts == (2, 2):
        # quick run: the audit's own zoomed-grid search (seconds) before the solver's homotopy (tens of
        # seconds); with one state the environment is inert, so the rectangular stage is every structure's
        _, (x, y) = search_one_state(game, replace(spec, rho_env=None, structure="rectangular"))
        cert = robust_exploitability(game, [x, y], spec)
        case = EquilibriumCase(
            name,
            game,
            spec,
            _certified_total(cert),
            (x, y),
            "local",
            "the audit's zoomed-grid search",
            lower=float(cert.total),
        )
        if (case.exploitability, case.lower) < (best.exploitability, best.lower):
            best = case
    # the solver runs where no candidate certifies; not for sequential, whose certificate cannot certify
    if best.exploitability > tol and spec.structure != "sequential":
        res = solve_are(game, spec, tol=tol)
        cert = res.exploitability
        case = EquilibriumCase(
            name,
            game,
            spec,
            _certified_total(cert),
            tuple(np.asarray(p) for p in res.policy),
            "tabular",
            f"solve_are ({res.method})",
            lower=float(cert.total),
        )
        if (case.exploitability, case.lower) < (best.exploitability, best.lower):
            best = case
    return best


def _verdict(rows: list[EquilibriumCase], spec: UncertaintySpec, out_dir: str | Path | None) -> Verdict:
    reading = f"{spec.structure}/{spec.family}"
    scales = [max(1.0, float(np.abs(r.game.rewards).max()) / (1.0 - r.game.gamma)) for r in rows]
    rel = [r.exploitability / s for r, s in zip(rows, scales, strict=True)]
    low = [r.lower / s for r, s in zip(rows, scales, strict=True)]
    ok = [e <= CERT_TOL for e in rel]
    kind = "holds" if all(ok) else "inconclusive"
    how = "; ".join(f"{r.name}: {r.note}" for r, k in zip(rows, ok, strict=True) if k)
    left = [
        f"{r.name} (certified bound {'none' if not np.isfinite(e) else f'{e:.2e}'}, computed {lo:.2e})"
        for r, e, lo, k in zip(rows, rel, low, ok, strict=True)
        if not k
    ]
    finite = [e for e in rel if np.isfinite(e)]
    evidence = float(max(low)) if not finite or len(finite) < len(rel) else float(max(rel))
    seq = (
        " The sequential best response is a search over mixed actions, so its exploitability is only a lower "
        "bound and cannot certify."
        if spec.structure == "sequential"
        else ""
    )
    local = ""
    if spec.structure == "rectangular" and any(ok):
        j = max((j for j, k in enumerate(ok) if k), key=lambda j: rows[j].game.n_states)
        r = rows[j]
        mine = certify(r.game, list(r.policy), spec) / scales[j]
        local = f"; re-certified by the audit's own operators on {r.name}: {mine:.1e}"
    return Verdict(
        "thm3.6",
        reading,
        kind,  # type: ignore[arg-type]
        evidence,
        f"ρ_int = ρ_env = 0.3; {sum(ok)} of {len(rows)} games certified (robust exploitability + its "
        "accuracy ≤ "
        f"{CERT_TOL:g}·max|R|/(1−γ), tabular.robust_exploitability) [{how or 'none'}]"
        f"{'; not certified: ' + ', '.join(left) if left else ''}{local}. Evidence: the largest relative "
        f"exploitability left (the computed value where no certified bound exists).{seq}",
        None,
    )
