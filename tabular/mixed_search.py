r"""Mixed AREs of ``perturb_own`` games under the kl family: where they can be, and a search for the generic ones
(issue 18; ``docs/tabular.md``, "perturb_own under KL").

**Where a mixed best response can be.** With ``perturb_own`` and kl, agent i's stage payoff at s,

.. math::  f(x) = \min_{w \in U(x \otimes \nu, \rho_{int})} \langle \underline{Q}_i(s), w \rangle
           = \max_{\mu \ge 0} g_x(\mu), \quad g_x(\mu) = -\mu \log \sum_a x_a Z_a(\mu) - \mu \rho_{int},
           \quad Z_a(\mu) = \sum_b \nu_b e^{-\underline{Q}_i(s,a,b)/\mu}

(Q̲ the environment-robust rows, Eq. 9; ν the others' joint mix at s), is convex in the agent's own mix x (each
g_x(μ) is, −log being convex), so a mix x with support F is a best response only if f is constant on the face F
(a convex function reaching its maximum at a relative-interior point of a segment is constant on it). By
Jensen, g_x(μ) ≤ Σ_a x_a g_a(μ), with equality iff the Z_a(μ) agree on F; so f is flat on F iff one μ* maximises
every g_a (a ∈ F) at one value: μ* > 0 ("binding") or μ* → 0 ("vertex": the minima c_a = min_{b ∈ supp ν}
Q̲(s, a, b) tie over F and nature reaches each row's cheapest cell, ν(b*_a) ≥ e^{−ρ_int}). When the others play a
pure action b at s (ν = δ_b) the binding case is impossible (Z_a = e^{−c_a/μ}) and flatness is the single tie
Q̲_i(s, a, b) equal for a ∈ F (:func:`own_stage_value`, :func:`is_flat_vertex`; tested against grids).

**Two mixing pairs, proved.** Take a profile π in which agent i mixes over F = {a0, a1} at s, agent j ≠ i over
{b0, b1} at s′ ≠ s, and every other (agent, state) plays a pure action; write p, q for the two mixing weights.

1. *Each agent's tie is met only by the other's mix.* At s agent i faces a pure ν, so x_i(s) is a best response
   only if Q̲_i(s, a0, b) = Q̲_i(s, a1, b) =: c at V_i^π. Then V_i^π(s) = f(x) = c for every x on F, so V_i^π is
   also the value of the profile with i playing a0 at s: the tie H_i(p, q) = 0 holds for every p or for none, and
   reads H_i(0, q) = 0, an equation in q alone. Symmetrically j's tie is an equation in p alone. (With one mixing
   pair the tie is an equation in nothing: a condition on the game, which a game drawn from a density meets with
   probability zero; the same holds when i and j mix at the same state, where the vertex case collapses V_i to a
   pure profile's value and the binding case brings two equations per pair.)
2. *The tie as a function of one scalar.* V_i^π on the states ≠ s′ is the value of i's MDP with s′ clamped at
   t = V_i^π(s′) (all other states see pure play, where kl leaves interaction nature no room). Writing H̃_i(t)
   for the tie there: the clamped values are nondecreasing and concave in t (nature minimises over kernels that
   do not depend on t, each giving an affine function), so every Q̲_i(s, a)(t) is concave with a supergradient
   γ p̄·h at each t (h the discounted probability of reaching s′ under nature's kernel, the envelope theorem).
3. *Bracket (rectangular).* t lies between the two pure corners' values t0 = V_i(s′) with j playing b0 and t1 with
   b1 at s′ (each Q̲_i(s′, a_i, b)(t) − t is strictly decreasing, and the rectangular V_i(s′) lies between
   min_b and max_b of Q̲_i(s′, a_i, b)).

Between two points where the values and supergradients are known, each Q̲(t) lies above the chord and below the
tangents: the tie and every pure action's optimality (gains ≤ tol at the other states and at s for actions
outside F) become linear inequalities in t, an interval. :func:`mixed_search` applies this to the four pure
corners of every pattern (batched over all pure profiles), then branches on t (clamped evaluations at the
midpoint of what is left) until the interval shrinks to the tie's root, for i and for j; the third agent's
values lie in the box of its corner values (the same monotonicity argument) and prune too. Each root t* gives the
other agent's weight y by Brent's method on the fixed-point condition (T_π V)(s′) = t* at the clamped values V
(:func:`are_ref.operators.evaluate`, the structure's own operator; y = 0 and 1 are the corners, which bracket t*);
a candidate is dropped when one certified improvement step refutes it, and otherwise goes to
:func:`tabular.exploitability.robust_exploitability`, which alone certifies.

**What is exhaustive.** Under ``rectangular`` the search covers *every* profile with exactly two mixing pairs of
two different agents at two different states, support size 2 (every action pair for A = 3), the rest pure: an
exact mixed ARE of that form (robust exploitability 0: the ties hold exactly, the pure actions' gains are ≤ tol)
satisfies every inequality used, so it is found (up to the floating-point slack of the bounds, which carries each
evaluation's certified error). Near-ARE profiles whose ties fail by O(tol) are not searched for. It does not
cover three or more mixing pairs (square systems again, so such AREs are not excluded on an
open set of games), support size 3, or the non-generic patterns of point 1. Under ``pooled`` the stage payoff is
convex too (a max over the budget's multiplier λ of convex functions), but at a pure-ν state flatness needs the
rows' multipliers to agree as well (Φ_a(λ) − λρ_env maximised at one λ* for every a ∈ F), two equations per
mixing pair against one unknown: with the environment on, generic pooled games have no two-pair mixed ARE except
where nature's environment answer sits at its vertex (λ* = 0). The pooled mixed value at s′ can lie below the
rectangular corners (one row may take the whole budget), so point 3 does not hold: the pooled search uses the
same bracket and is *not* exhaustive there.

**Cost.** Every pure profile's values for every agent (Π_i A_i^S of them, ``max_profiles``), then the corner bounds
(vectorised per pattern) and the branching (batched by agent and clamped state). Measured (CPU, 2-core machine
under load): N = 3, S = 5, A = 2 (32 768 profiles, 491 520 candidates) 8–19 s; N = 2, S = 5, A = 3 (59 049
profiles) ≈ 25 s; N = 3, S = 4 about 1–11 s; smaller games well under a second.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

from are_ref.game import Game
from are_ref.operators import evaluate
from are_ref.problem import AgentProblem
from are_ref.spec import UncertaintySpec
from are_ref.worst_case import worst_case
from tabular.evaluate import robust_evaluate
from tabular.exploitability import ExploitabilityResult, robust_exploitability
from tabular.pure_enumeration import check_pure_reduction, pure_backup, pure_rows, pure_values

__all__ = ["MixedSearchResult", "is_flat_vertex", "mixed_search", "own_stage_value"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


def own_stage_value(M: Array, x: Array, nu: Array, rho: float) -> float:
    """f(x) = min_{w ∈ KL-ball(x ⊗ ν, ρ)} ⟨M, w⟩: agent i's perturb_own stage payoff under kl (module docstring).

    Args:
        M: (k, n) float64, Q̲_i(s, a, b) over own actions a and the others' joint actions b.
        x: (k,) own mix; nu: (n,) the others' joint mix; rho: the interaction radius ≥ 0.
    """
    M = np.asarray(M, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    nu = np.asarray(nu, dtype=np.float64)
    if M.ndim != 2 or x.shape != (M.shape[0],) or nu.shape != (M.shape[1],):
        raise ValueError(f"M must be (k, n), x (k,) and nu (n,); got {M.shape}, {x.shape}, {nu.shape}")
    return float(worst_case(M.reshape(-1), np.outer(x, nu).reshape(-1), rho, "kl").value)


def is_flat_vertex(M: Array, nu: Array, support: tuple[int, ...], rho: float, *, atol: float = 1e-12) -> bool:
    """The vertex case of the module docstring: the minima c_a = min_{b ∈ supp ν} M[a, b] tie over ``support``
    (within atol) and ν puts mass ≥ e^{−ρ} on each row's cheapest cells. Then f is constant (= c) on the face.

    Args:
        M: (k, n) float64; nu: (n,) the others' mix; support: own actions (the face); rho: radius ≥ 0.
    """
    M = np.asarray(M, dtype=np.float64)
    nu = np.asarray(nu, dtype=np.float64)
    if M.ndim != 2 or nu.shape != (M.shape[1],) or not support:
        raise ValueError("M must be (k, n), nu (n,) and support non-empty")
    on = nu > 0
    c = np.array([M[a, on].min() for a in support])
    if np.ptp(c) > atol:
        return False
    reach = [nu[on][M[a, on] <= c[n] + atol].sum() for n, a in enumerate(support)]
    return bool(min(reach) >= math.exp(-rho) * (1.0 - 1e-12))


@dataclass(frozen=True)
class MixedSearchResult:
    """The outcome of :func:`mixed_search`.

    Attributes
    ----------
    policy : list of N float64 arrays (S, A_i) | None   a certified mixed ARE, or None.
    certificate : ExploitabilityResult | None   its ``robust_exploitability`` (None when none was found).
    found : bool                 a certified mixed ARE (total ≤ tol) was found.
    exhaustive : bool            the whole class of the module docstring was searched and the class is proved to
                                 hold every two-pair mixed ARE (rectangular, within the budget): with
                                 ``found`` False, no such ARE exists (up to the bounds' slack).
    candidates : int             (pattern, pure assignment) pairs in the class.
    survivors : int              those left by the corner bounds.
    roots : int                  candidates with both ties solved (each certified).
    best_total : float           the least robust exploitability among the candidates certified (inf if none).
    message : str
    """

    policy: list[Array] | None
    certificate: ExploitabilityResult | None
    found: bool
    exhaustive: bool
    candidates: int
    survivors: int
    roots: int
    best_total: float
    message: str


def _profiles(counts: tuple[int, ...], S: int) -> tuple[IntArray, IntArray]:
    """Every pure profile (B, N, S) in C order over (agent, state), and the strides of each (agent, state) digit."""
    shape = tuple(counts[i] for i in range(len(counts)) for _ in range(S))
    B = math.prod(shape)
    digits = np.unravel_index(np.arange(B, dtype=np.int64), shape)
    acts = np.stack(digits, axis=1).reshape(B, len(counts), S).astype(np.int64)
    strides = np.array([math.prod(shape[k + 1:]) for k in range(len(shape))], dtype=np.int64)
    return acts, strides


@dataclass(frozen=True)
class _Point:
    """Agent data at a batch of points t: Q̲ (n, S, A) and its slope dQ̲/dt (n, S, A) for one clamped state, the
    values V (n, S) (V(clamp) = t), and err (n,) ≥ the error of Q̲ (the evaluation's certified bound, times γ, plus
    the backup's bracket)."""

    t: Array
    q: Array
    slope: Array
    values: Array
    err: Array


def _slopes(p_bar: Array, sigma_rows: Array, gamma: float, clamp: int) -> Array:
    """dQ̲(s, a)/dt = γ p̄(s, a)·h for nature's kernel p̄ (n, S, A, S), h solving h(clamp) = 1 and
    h = γ P̄_σ h elsewhere (P̄_σ: sigma_rows (n, S, S))."""
    n, S = sigma_rows.shape[:2]
    M = np.eye(S)[None] - gamma * sigma_rows
    M[:, clamp, :] = 0.0
    M[:, clamp, clamp] = 1.0
    rhs = np.zeros((n, S, 1))
    rhs[:, clamp, 0] = 1.0
    h = np.linalg.solve(M, rhs)[..., 0]
    return np.asarray(gamma * np.einsum("nsaj,nj->nsa", p_bar, h), dtype=np.float64)


def _clamped(game: Game, spec: UncertaintySpec, agent: int, acts: IntArray, clamp: int, t: Array) -> _Point:
    """Agent ``agent``'s MDP against the pure profiles ``acts`` (n, N, S) with state ``clamp`` held at value t (n,):
    Q̲ at every state and its slope in t. The values are nature's policy iteration on the clamped rows (Newton on
    V = T_σ V, run to the rounding floor: far from the profile's own value the residual can stall for a step, so
    there is no early stop), with the certified bound of :func:`tabular.pure_enumeration.pure_values`."""
    R, P = pure_rows(game, agent, acts)
    n, S, gamma = len(acts), game.n_states, game.gamma
    b_idx, s_idx = np.arange(n)[:, None], np.arange(S)[None, :]
    sigma = acts[:, agent]
    r = R[b_idx, s_idx, sigma].copy()
    rows = P[b_idx, s_idx, sigma].copy()
    r[:, clamp] = (1.0 - gamma) * t
    rows[:, clamp, :] = 0.0
    rows[:, clamp, clamp] = 1.0  # absorbing at value t (a point-mass row has no kl ball to move in)
    eye = np.eye(S)
    V: Array = np.asarray(np.linalg.solve(eye - gamma * rows, r[..., None])[..., 0], dtype=np.float64)
    floor = 1e-13 * (1.0 + float(np.max(np.abs(V), initial=0.0)))
    for _ in range(60):
        bk = pure_backup(r, rows, gamma, V, spec)
        if float(np.max(np.abs(bk.value - V))) <= floor:
            break
        V = np.asarray(np.linalg.solve(eye - gamma * bk.p_bar, r[..., None])[..., 0], dtype=np.float64)
    bk = pure_backup(r, rows, gamma, V, spec)
    bound = np.maximum(np.max(bk.value + bk.slack - V, axis=1), np.max(V - bk.lower, axis=1)).clip(0.0) / (1 - gamma)
    full = pure_backup(R, P, gamma, V, spec)
    prow = full.p_bar[b_idx, s_idx, sigma]
    err = gamma * bound + np.max(full.value - full.lower, axis=(1, 2)) + full.slack
    return _Point(t, full.value, _slopes(full.p_bar, prow, gamma, clamp), V, err)


def _feasible(a: _Point, b: _Point, own: IntArray, smix: IntArray, F: IntArray, check: NDArray[np.bool_], tol: float,
              slack: float) -> tuple[Array, Array]:
    """The t-interval [lo, hi] between a.t and b.t where agent's tie at its mixing state and every pure action's
    optimality can hold (chords below, tangents above; module docstring); lo > hi where none can.

    Per row: ``own`` (n, S) the agent's actions (F[:, 0] at smix), ``smix`` (n,) its mixing state, ``F`` (n, 2) its
    support, ``check`` (n, S, A) the cells whose gain over the own action must be ≤ tol."""
    n, S, A = a.q.shape
    r = np.arange(n)
    row_slack = slack + 2.0 * np.maximum(a.err, b.err)  # each comparison: two values, each within err
    dt = b.t - a.t
    d0, d1 = a.slope * dt[:, None, None], b.slope * dt[:, None, None]
    alphas: list[Array] = []
    betas: list[Array] = []

    def le(x0: Array, x1: Array, h0: Array, h1: Array, hd0: Array, hd1: Array, off: float) -> None:
        # chord(x)(u) − tangent piece(h)(u) ≤ off, for both tangent pieces; u ∈ [0, 1], t = a.t + u dt
        sl = row_slack if x0.ndim == 1 else row_slack[:, None, None]
        alphas.extend([x0 - h0 - off - sl, x0 - (h1 - hd1) - off - sl])
        betas.extend([(x1 - x0) - hd0, (x1 - x0) - hd1])

    for u, v in ((F[:, 0], F[:, 1]), (F[:, 1], F[:, 0])):
        le(a.q[r, smix, u], b.q[r, smix, u], a.q[r, smix, v], b.q[r, smix, v], d0[r, smix, v], d1[r, smix, v], 0.0)
    al_t, be_t = np.stack(alphas, axis=1), np.stack(betas, axis=1)
    alphas, betas = [], []
    own_a = np.take_along_axis(a.q, own[:, :, None], axis=2)
    own_b = np.take_along_axis(b.q, own[:, :, None], axis=2)
    od0 = np.take_along_axis(d0, own[:, :, None], axis=2)
    od1 = np.take_along_axis(d1, own[:, :, None], axis=2)
    le(a.q, b.q, own_a, own_b, od0, od1, tol)
    al = np.concatenate([al_t] + [np.where(check, x, -np.inf).reshape(n, -1) for x in alphas], axis=1)
    be = np.concatenate([be_t] + [np.where(check, x, 0.0).reshape(n, -1) for x in betas], axis=1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        root = -al / be
    hi = np.min(np.where(be > 0, root, np.where((be == 0) & (al > 0), -1.0, 1.0)), axis=1, initial=1.0)
    lo = np.max(np.where(be < 0, root, 0.0), axis=1, initial=0.0)
    ta, tb = a.t + lo * dt, a.t + hi * dt
    ok = lo <= hi
    return np.where(ok, np.minimum(ta, tb), np.inf), np.where(ok, np.maximum(ta, tb), -np.inf)


def _cat(x: _Point, y: _Point) -> _Point:
    return _Point(*(np.concatenate([u, v]) for u, v in zip((x.t, x.q, x.slope, x.values, x.err),
                                                           (y.t, y.q, y.slope, y.values, y.err), strict=True)))


def _roots(game: Game, spec: UncertaintySpec, agent: int, clamp: int, acts: IntArray, smix: IntArray, F: IntArray,
           check: NDArray[np.bool_], lo: Array, hi: Array, tol: float, slack: float, deadline: float,
           max_nodes: int = 20_000) -> tuple[list[list[float]], bool]:
    """Branch on t over [lo, hi] for a batch of one agent's subproblems with one clamped state: the roots of its tie
    (module docstring, points 2–3). Per row: ``acts`` (n, N, S) with the agent playing F[:, 0] at ``smix`` (n,),
    ``check`` as in :func:`_feasible`. Each round re-evaluates a node at the ends of what the bounds leave of it
    (Newton-like: the chord–tangent gap is quadratic in the width), and splits it at the midpoint when that did not
    halve it. Returns, per row, the roots found (one per 1e-6 of the value scale), and whether the branching
    finished (False: the time or node budget ran out)."""
    scale = 1.0 + float(np.ptp(game.rewards)) / (1.0 - game.gamma)
    out: list[list[float]] = [[] for _ in range(len(acts))]
    idx = np.flatnonzero(lo <= hi)
    if not idx.size:
        return out, True
    a = _clamped(game, spec, agent, acts[idx], clamp, lo[idx])
    b = _clamped(game, spec, agent, acts[idx], clamp, hi[idx])
    for _ in range(200):
        if time.process_time() > deadline:
            return out, False
        flo, fhi = _feasible(a, b, acts[idx, agent], smix[idx], F[idx], check[idx], tol, slack)
        keep = flo <= fhi
        width, old = fhi - flo, np.abs(b.t - a.t)
        done = keep & (width <= 1e-9 * scale)
        for k in np.flatnonzero(done):
            t = 0.5 * (flo[k] + fhi[k])
            if all(abs(r - t) > 1e-6 * scale for r in out[idx[k]]):  # one root (the bounds' slack blurs it)
                out[idx[k]].append(float(t))
        go = np.flatnonzero(keep & ~done)
        if not go.size:
            return out, True
        if go.size > max_nodes:
            return out, False
        split = width[go] > 0.5 * old[go]
        lo_pt = _clamped(game, spec, agent, acts[idx[go]], clamp, flo[go])
        hi_pt = _clamped(game, spec, agent, acts[idx[go]], clamp, fhi[go])
        sp, ns = np.flatnonzero(split), np.flatnonzero(~split)
        if sp.size:
            g = go[sp]
            m = _clamped(game, spec, agent, acts[idx[g]], clamp, 0.5 * (flo[g] + fhi[g]))
            a = _cat(_take(lo_pt, ns), _cat(_take(lo_pt, sp), m))
            b = _cat(_take(hi_pt, ns), _cat(m, _take(hi_pt, sp)))
            idx = np.concatenate([idx[go[ns]], idx[g], idx[g]])
        else:
            a, b, idx = lo_pt, hi_pt, idx[go]
    return out, False


def _take(x: _Point, k: IntArray) -> _Point:
    return _Point(x.t[k], x.q[k], x.slope[k], x.values[k], x.err[k])


def _weight(game: Game, spec: UncertaintySpec, pure: IntArray, agent: int, mixer: int, state: int,
            pair: tuple[int, int], values: Array) -> float | None:
    """The weight y on pair[1] of ``mixer`` at ``state`` with (T_π V)(state) = V(state) for the agent's candidate
    values V (S,) (V = the clamped values at the root t* = V(state); π: ``pure`` with that one entry mixed): the
    fixed-point condition of V_agent^π at the clamped state, by Brent's method on [0, 1] with the structure's own
    evaluation operator. None without a sign change."""
    view = game.agent_view(agent)
    R, P = np.asarray(view.rewards), np.asarray(view.transitions)
    base = [np.eye(a)[pure[i]] for i, a in enumerate(game.action_counts)]

    def gap(y: float) -> float:
        pol = [p.copy() for p in base]
        pol[mixer][state] = 0.0
        pol[mixer][state, pair[0]] = 1.0 - y
        pol[mixer][state, pair[1]] = y
        problem = AgentProblem(R, P, game.gamma, view.joint_other(pol), spec)
        return float(evaluate(problem, values, pol[agent], tol=1e-13).values[state] - values[state])

    g0, g1 = gap(0.0), gap(1.0)
    if np.sign(g0) == np.sign(g1) and g0 != 0.0:
        return None
    if g0 == 0.0 or g1 == 0.0:
        return 0.0 if g0 == 0.0 else 1.0
    return float(brentq(gap, 0.0, 1.0, xtol=1e-14, rtol=1e-15, maxiter=200))


def _check_mask(n: int, S: int, A: int, smix: int, clamp: int, F: tuple[int, int]) -> NDArray[np.bool_]:
    """(n, S, A): the cells whose gain must be ≤ tol: every action at the states outside the pattern, the actions
    outside F at the mixing state."""
    m = np.ones((S, A), dtype=bool)
    m[clamp] = False
    m[smix, list(F)] = False
    return np.broadcast_to(m, (n, S, A))


def _refuted(game: Game, spec: UncertaintySpec, policy: list[Array], tol: float) -> bool:
    """A certified refutation before the certificate: e_k ≥ max_{s,a} (T_{σ_a} V_k^π)(s) − V_k^π(s), σ_a the policy
    with action a at every state (one improvement step; V^BR ≥ V^σ′ ≥ T_σ′ V^π by monotonicity), less twice the
    evaluation's error bound."""
    for k in range(game.n_agents):
        ev = robust_evaluate(game, policy, k, spec, tol=min(1e-10, 0.01 * tol))
        if not ev.converged:
            continue
        problem = AgentProblem.from_game(game, policy, k, spec)
        for a in range(game.action_counts[k]):
            x = np.zeros_like(policy[k])
            x[:, a] = 1.0
            step = evaluate(problem, ev.values, x, tol=1e-13)
            if float(np.max(step.lower - ev.values)) - 2.0 * ev.error_bound > tol:
                return True
    return False


def mixed_search(
    game: Game,
    spec: UncertaintySpec,
    *,
    tol: float = 1e-6,
    time_limit: float = 30.0,
    max_profiles: int = 60_000,
) -> MixedSearchResult:
    """Search the two-pair mixed AREs of a perturb_own/kl game (module docstring): every pattern (i, s, F_i),
    (j, s′, F_j) with i ≠ j, s ≠ s′, |F| = 2, and every pure assignment of the other (agent, state) entries.

    Args:
        game: the game (N ≥ 2 for a non-empty class).
        spec: perturb_own, kl, rectangular or pooled (:func:`tabular.pure_enumeration.check_pure_reduction`).
        tol: the robust exploitability below which a profile counts as an ARE.
        time_limit: CPU seconds (``time.process_time``); the result is not exhaustive when it runs out.
        max_profiles: the search needs every pure profile's values; above this many it is not attempted.

    Raises:
        ValueError: a spec outside the reduction, or bad budgets.
    """
    check_pure_reduction(spec)
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol: must be positive, got {tol!r}")
    if not (math.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit: must be positive, got {time_limit!r}")
    if isinstance(max_profiles, bool) or not isinstance(max_profiles, int) or max_profiles < 1:
        raise ValueError(f"max_profiles: must be a positive integer, got {max_profiles!r}")
    c0 = time.process_time()
    deadline = c0 + time_limit
    N, S, gamma = game.n_agents, game.n_states, game.gamma
    counts = game.action_counts
    rect = spec.structure == "rectangular"
    B = math.prod(a ** S for a in counts)
    if N < 2 or S < 2:
        return MixedSearchResult(None, None, False, rect, 0, 0, 0, math.inf,
                                 "no two-pair pattern (it needs two agents and two states)")
    if B > max_profiles:
        return MixedSearchResult(None, None, False, False, 0, 0, 0, math.inf,
                                 f"not searched: {B} pure profiles > max_profiles {max_profiles}")
    acts, strides = _profiles(counts, S)
    scale = 1.0 + float(np.ptp(game.rewards)) / (1.0 - gamma)
    Q: list[Array] = []
    V: list[Array] = []
    slope: list[Array] = []  # (B, clamp, S, A)
    E: list[Array] = []
    for i in range(N):
        R, P = pure_rows(game, i, acts)
        ev = pure_values(R, P, gamma, spec, policy=acts[:, i])
        bk = pure_backup(R, P, gamma, ev.values, spec)
        E.append(gamma * ev.bound + np.max(bk.value - bk.lower, axis=(1, 2)) + bk.slack)
        prow = bk.p_bar[np.arange(B)[:, None], np.arange(S)[None, :], acts[:, i]]
        Q.append(bk.value)
        V.append(ev.values)
        slope.append(np.stack([_slopes(bk.p_bar, prow, gamma, c) for c in range(S)], axis=1))
        if time.process_time() > deadline:
            return MixedSearchResult(None, None, False, False, 0, 0, 0, math.inf,
                                     f"time budget ({time_limit:g} s CPU) spent on the pure profiles' values")
    slack = 1e-11 * scale

    def point(ag: int, cc: IntArray, clamp: int) -> _Point:
        return _Point(V[ag][cc, clamp], Q[ag][cc], slope[ag][cc, clamp], V[ag][cc], E[ag][cc])

    n_cand = 0
    complete = True
    # phase 1: the corner bounds for every pattern, batched over its pure assignments
    surv: list[tuple[int, int, int, int, tuple[int, int], tuple[int, int], IntArray, list[tuple[Array, Array]]]] = []
    for i, j in itertools.combinations(range(N), 2):
        for s, s2 in itertools.permutations(range(S), 2):
            for F, G in itertools.product(itertools.combinations(range(counts[i]), 2),
                                          itertools.combinations(range(counts[j]), 2)):
                base = np.flatnonzero((acts[:, i, s] == F[0]) & (acts[:, j, s2] == G[0]))
                n = len(base)
                n_cand += n
                di, dj = (F[1] - F[0]) * strides[i * S + s], (G[1] - G[0]) * strides[j * S + s2]
                c = {(0, 0): base, (0, 1): base + dj, (1, 0): base + di, (1, 1): base + di + dj}
                others = [x for x in range(S) if x not in (s, s2)]
                ok = np.ones(n, dtype=bool)
                bounds = []
                for ag, smix, cl, Fa, pairs in (
                        (i, s, s2, F, ((c[0, 0], c[0, 1]), (c[1, 0], c[1, 1]))),
                        (j, s2, s, G, ((c[0, 0], c[1, 0]), (c[0, 1], c[1, 1])))):
                    chk = _check_mask(n, S, counts[ag], smix, cl, Fa)
                    tlo, thi = np.full(n, -np.inf), np.full(n, np.inf)
                    for cA, cB in pairs:
                        lo, hi = _feasible(point(ag, cA, cl), point(ag, cB, cl), acts[cA, ag], np.full(n, smix),
                                           np.tile(Fa, (n, 1)), chk, tol, slack)
                        tlo, thi = np.maximum(tlo, lo), np.minimum(thi, hi)
                    ok &= tlo <= thi
                    bounds.append((tlo, thi))
                if rect and others:  # the third agents: gains at the states outside the pattern
                    for k in range(N):
                        if k in (i, j):
                            continue
                        T = np.stack([V[k][c[key]][:, [s, s2]] for key in c])  # (4, n, 2)
                        box_lo, box_hi = T.min(axis=0), T.max(axis=0)
                        for m, key in enumerate(c):
                            reach = np.maximum(T[m] - box_lo, box_hi - T[m]).max(axis=1)
                            gain = (Q[k][c[key]][:, others].max(axis=2) - V[k][c[key]][:, others]).max(axis=1)
                            ok &= gain - tol <= gamma * reach + 2.0 * E[k][c[key]] + slack
                sel = np.flatnonzero(ok)
                if sel.size:
                    surv.append((i, j, s, s2, F, G, base[sel], [(lo[sel], hi[sel]) for lo, hi in bounds]))
        if time.process_time() > deadline:
            return MixedSearchResult(None, None, False, False, n_cand, 0, 0, math.inf,
                                     f"time budget ({time_limit:g} s CPU) spent on the corner bounds")
    n_surv = sum(len(x[6]) for x in surv)
    # phase 2: each side's tie, batched by (agent, clamped state)
    roots: list[list[list[float]]] = [[[] for _ in x[6]] for x in surv]
    roots_j: list[list[list[float]]] = [[[] for _ in x[6]] for x in surv]
    for side in (0, 1):
        groups: dict[tuple[int, int], list[tuple[int, IntArray]]] = {}
        for n_, (i, j, s, s2, _, _, base, _) in enumerate(surv):
            rows: IntArray = (np.arange(len(base), dtype=np.int64) if side == 0 else
                              np.array([k for k, r in enumerate(roots[n_]) if r], dtype=np.int64))
            if rows.size:
                groups.setdefault((i, s2) if side == 0 else (j, s), []).append((n_, rows))
        for (ag, cl), members in groups.items():
            acts_b, smix_b, F_b, chk_b, lo_b, hi_b = [], [], [], [], [], []
            for n_, rows in members:
                i, j, s, s2, F, G, base, bnd = surv[n_]  # noqa: B007
                smix, Fa = (s, F) if side == 0 else (s2, G)
                acts_b.append(acts[base[rows]])
                smix_b.append(np.full(rows.size, smix))
                F_b.append(np.tile(Fa, (rows.size, 1)))
                chk_b.append(_check_mask(rows.size, S, counts[ag], smix, cl, Fa))
                lo_b.append(bnd[side][0][rows])
                hi_b.append(bnd[side][1][rows])
            found, fin = _roots(game, spec, ag, cl, np.concatenate(acts_b), np.concatenate(smix_b),
                                np.concatenate(F_b), np.concatenate(chk_b), np.concatenate(lo_b),
                                np.concatenate(hi_b), tol, slack, deadline)
            complete &= fin
            k = 0
            for n_, rows in members:
                for r in rows:
                    (roots if side == 0 else roots_j)[n_][r] = found[k]
                    k += 1
    # phase 3: the weights from the roots, then the certificate
    n_roots = 0
    best: tuple[float, list[Array], ExploitabilityResult] | None = None
    for n_, (i, j, s, s2, F, G, base, _) in enumerate(surv):
        for r in range(len(base)):
            if len(roots[n_][r]) > 2 or len(roots_j[n_][r]) > 2:
                complete = False  # more than two roots on a side: only the first two are tried
            for ti, tj in itertools.product(roots[n_][r][:2], roots_j[n_][r][:2]):
                if time.process_time() > deadline:
                    complete = False
                    break
                n_roots += 1
                pure = acts[base[r]]
                vi = _clamped(game, spec, i, pure[None], s2, np.array([ti])).values[0]
                vj = _clamped(game, spec, j, pure[None], s, np.array([tj])).values[0]
                q = _weight(game, spec, pure, i, j, s2, G, vi)
                p = _weight(game, spec, pure, j, i, s, F, vj)
                if p is None or q is None:
                    continue
                pol = [np.eye(a)[pure[x]] for x, a in enumerate(counts)]
                pol[i][s] = 0.0
                pol[i][s, F[0]], pol[i][s, F[1]] = 1.0 - p, p
                pol[j][s2] = 0.0
                pol[j][s2, G[0]], pol[j][s2, G[1]] = 1.0 - q, q
                if _refuted(game, spec, pol, tol):
                    continue
                cert = robust_exploitability(game, pol, spec, eps=0.01 * tol, tol=min(1e-10, 0.01 * tol))
                if best is None or cert.total < best[0]:
                    best = (cert.total, pol, cert)
                if cert.certified and cert.total <= tol:
                    return MixedSearchResult(
                        pol, cert, True, rect and complete, n_cand, n_surv, n_roots, cert.total,
                        f"a certified mixed ARE (robust exploitability {cert.total:.3g}): agent {i} mixes {F} at "
                        f"state {s} ({1 - p:.6g}, {p:.6g}), agent {j} mixes {G} at state {s2} ({1 - q:.6g}, "
                        f"{q:.6g})")
    total = math.inf if best is None else best[0]
    exhaustive = rect and complete
    what = ("exhaustive over the class" if exhaustive else
            "not exhaustive (pooled: the corner bracket is not proved)" if complete else
            f"not exhaustive (time budget {time_limit:g} s CPU spent)")
    return MixedSearchResult(None, None, False, exhaustive, n_cand, n_surv, n_roots, total,
                             f"no two-pair mixed ARE found among {n_cand} candidates ({n_surv} left by the corner "
                             f"bounds, {n_roots} root pairs refuted or certified, least exploitability "
                             f"{total:.3g}); {what}")
