r"""Fictitious play of exact robust best responses, and the exact tightening of its average (issue 18,
``docs/tabular.md``, "What still fails: entropy/pooled 871712").

**Fictitious play** (Brown 1951; Robinson 1951): starting from the uniform profile π⁰, every agent computes its
exact robust best response βᵢᵏ = BRᵢ(π⁻ᵢᵏ) (:func:`tabular.best_response.robust_best_response`, mixed and certified
for every contracting structure, the pooled one by branch and bound over the budget's multiplier) and the profile
moves to the running average, πᵏ⁺¹ = πᵏ + (βᵏ − πᵏ)/(k + 2). There is no convergence theorem for general-sum games
(Shapley 1964's 3 × 3 counterexample cycles); it is used here because each step needs only the exact best response,
which is *global* in the pooled multiplier λ: under ``pooled`` the stage payoff f(x) = max_λ G(x, λ) is a maximum of
concave functions of the agent's own mix x (neither concave nor convex in general), so the first-order conditions
that the tracing path and its tightening solve (x optimal against Φ(λ), λ optimal for x) can hold at points that
are not best responses, while fictitious play's responses are best responses by construction.

**Tightening.** A profile near an ARE is then solved exactly: the supports are read off the last best responses
(weights ≥ ``threshold`` × the row's largest), nature's interaction answer is taken as binding everywhere, and
Newton's method solves the exact saddle-point conditions of the tracing solver's endgame (``tabular.tracing``: g
equal on the support, V = value, the pooled budget's complementarity), with its active-set repairs (a negative
weight leaves, the best improving action joins) up to ``repairs`` times. Every candidate goes to
:func:`tabular.exploitability.robust_exploitability` at ε = tol/100, which alone decides.

On entropy/pooled 871712 (``benchmarks/bench_are.py``'s case; every tracing path lost) 10 rounds and 4 exact systems
(repairs and best-response restarts included) certify an ARE in which every agent mixes at every state (tested,
``tests/test_pooled_existence.py``). :func:`tabular.are.solve_are` runs both under ``pooled`` where every tracing
path failed (``docs/tabular.md``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from are_ref.game import Game
from are_ref.spec import UncertaintySpec
from tabular.best_response import robust_best_response
from tabular.continuation import newton
from tabular.evaluate import robust_evaluate
from tabular.exploitability import ExploitabilityResult
from tabular.tracing import _certify, _Exact, tracing_applies
from tabular.tracing_model import TracingModel

__all__ = ["FictitiousPlayResult", "TightenResult", "fictitious_play", "tighten_profile"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FictitiousPlayResult:
    """Fictitious play's outcome.

    Attributes
    ----------
    policy : list of N arrays (S, A_i)     the average profile after the last round.
    responses : list of N arrays (S, A_i)  the exact best responses to the last round's average.
    gaps : (rounds, N) float64             max_s (V_i^BR − V_i^π) of the average at each round (the best
                                           responses' values at ε, the evaluations at tol 1e-10).
    """

    policy: list[Array]
    responses: list[Array]
    gaps: Array


@dataclass(frozen=True)
class TightenResult:
    """The tightened profile and its certificate.

    Attributes
    ----------
    policy : list of N arrays (S, A_i)   the last tightened profile.
    certificate : ExploitabilityResult   its robust exploitability (ε = tol/100).
    converged : bool                     certified and total ≤ tol.
    systems : int                        exact systems solved (1 + repairs).
    """

    policy: list[Array]
    certificate: ExploitabilityResult
    converged: bool
    systems: int


def fictitious_play(game: Game, spec: UncertaintySpec, rounds: int, *, eps: float = 1e-7,
                    time_limit: float | None = None) -> FictitiousPlayResult:
    """``rounds`` rounds of fictitious play of exact robust best responses from the uniform profile (module
    docstring). Every contracting structure (not ``sequential``, whose best response is a search).
    ``time_limit``: CPU seconds (``time.process_time``); no round starts after it is spent (at least one runs), and
    ``gaps`` then has the rounds that ran.

    Raises ValueError for rounds < 1, eps ≤ 0, a time_limit ≤ 0 or the sequential structure."""
    if time_limit is not None and not (time_limit > 0 and np.isfinite(time_limit)):
        raise ValueError(f"time_limit: needs a finite number > 0 or None, got {time_limit!r}")
    deadline = None if time_limit is None else time.process_time() + time_limit
    if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 1:
        raise ValueError(f"rounds: needs an int >= 1, got {rounds!r}")
    if not (eps > 0 and np.isfinite(eps)):
        raise ValueError(f"eps: needs a finite number > 0, got {eps!r}")
    if spec.structure == "sequential":
        raise ValueError("fictitious_play needs an exact best response: not the sequential structure")
    pol = [np.full((game.n_states, a), 1.0 / a) for a in game.action_counts]
    gaps = np.empty((rounds, game.n_agents))
    brs: list[Array] = []
    for k in range(rounds):
        if k > 0 and deadline is not None and time.process_time() > deadline:
            gaps = gaps[:k]
            break
        res = [robust_best_response(game, pol, i, spec, eps=eps) for i in range(game.n_agents)]
        brs = [np.asarray(r.policy, dtype=np.float64) for r in res]
        for i, r in enumerate(res):
            gaps[k, i] = float(np.max(r.values - robust_evaluate(game, pol, i, spec).values))
        step = 1.0 / (k + 2)
        pol = [(1.0 - step) * p + step * b for p, b in zip(pol, brs, strict=True)]
    return FictitiousPlayResult(policy=pol, responses=brs, gaps=gaps)


def tighten_profile(
    game: Game,
    spec: UncertaintySpec,
    policy: list[Array],
    responses: list[Array],
    tol: float,
    *,
    threshold: float = 0.05,
    repairs: int = 4,
    cpu_budget: float = 60.0,
) -> TightenResult:
    """Solve the exact saddle-point conditions on the supports of ``responses`` (N arrays (S, A_i): weights ≥
    ``threshold`` × the row's largest), starting from ``policy`` (N arrays (S, A_i)) and its robust values, with
    nature's interaction answer binding; repair and re-solve up to ``repairs`` times; certify (module docstring).
    Applies where the tracing solver does (N ≥ 2, rectangular or pooled, perturb_own off, interaction on).

    Raises ValueError where it does not apply, or for tol ≤ 0 or a threshold outside (0, 1]."""
    if not tracing_applies(game, spec) or spec.rho_int is None or spec.structure == "sequential":
        raise ValueError("tighten_profile: needs N >= 2, the rectangular or pooled structure, perturb_own off and "
                         "the interaction source on")
    if not (tol > 0 and np.isfinite(tol)):
        raise ValueError(f"tol: needs a finite number > 0, got {tol!r}")
    if not 0.0 < threshold <= 1.0:
        raise ValueError(f"threshold: needs 0 < threshold <= 1, got {threshold!r}")
    model = TracingModel(game, spec)
    pol = [np.asarray(p, dtype=np.float64) for p in policy]
    supports = [np.asarray(b) >= threshold * np.asarray(b).max(axis=1, keepdims=True) for b in responses]
    V = np.array([robust_evaluate(game, pol, i, spec).values for i in range(game.n_agents)]) / model.sc
    deadline = time.process_time() + cpu_budget
    lam: Array | None = None
    systems = 0
    while True:
        systems += 1
        ex = _Exact(model, supports, [None] * game.n_agents)
        z0 = ex.pack(pol, [np.zeros(0)] * game.n_agents, V, lam)
        if model.pooled:
            z0 = ex.solve_lambda(z0)
        z, _, _ = newton(ex.F, ex.jac, z0, 40, 1e-13, deadline, rcond=1e-9)
        tight, valid, supports, _, _ = ex.check(z)
        last = systems > repairs or time.process_time() > deadline
        if valid or last:
            cert, good = _certify(game, spec, tight, tol)
            if good or last:
                return TightenResult(policy=tight, certificate=cert, converged=good, systems=systems)
            # a saddle point of every stage at its own λ that is not an ARE: x optimal against Φ(λ) and λ optimal
            # for x, while the exact best response (global in λ) is elsewhere; restart the agents that gain from
            # their exact best responses, on those supports
            for i in np.flatnonzero(cert.per_agent > tol):
                br = np.asarray(cert.br_policies[i], dtype=np.float64)
                supports[i] = br >= threshold * br.max(axis=1, keepdims=True)
                tight[i] = br
        pol, V = tight, z[ex.V_idx]
        lam = z[ex.lam_idx] if model.pooled else None
