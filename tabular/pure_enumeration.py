r"""Pure stationary profiles of ``perturb_own`` games under the kl family: the reduced game, its batched exact
values, and the certified exhaustive enumeration (issue 18; ``docs/tabular.md``, "perturb_own under KL").

**The reduction.** At a pure profile π (every agent plays one action at every state) the joint action at s is a
point mass δ_(a,b), and for a family whose interaction ball is a KL ball around the nominal itself (kl:
U(m, ρ) = {w : KL(w ‖ m) ≤ ρ}), KL(w ‖ δ) < ∞ only for w = δ: interaction nature has no room. So agent i's robust
value of π is the environment-robust value of the pure rows,

.. math::  V_i^\pi(s) = \underline{Q}_i(s, \pi_i(s), b(s)), \qquad
           \underline{Q}_i(s, a, b) = R_i(s, a, b) + \gamma \min_{p \in U(P(\cdot|s,a,b), \rho_{env})} p \cdot V_i^\pi

(Eq. 9, each row in its own ball), b(s) the others' joint action. Its robust best response against the pure
π_{−i} is pure (with perturb_own the stage payoff f(x) is convex in x, ``docs/tabular.md``) and a pure deviation
again leaves nature no interaction room, so (T V)(s) = max_a Q̲_i(s, a, b(s)). Under ``pooled`` the budget
Σ w d ≤ ρ_env with w = δ_(a,b) is the rectangular ball of that one row. Hence the pure AREs of the game are
exactly the pure equilibria of one environment-robust stochastic game, the same for ``rectangular`` and
``pooled`` and independent of ρ_int; this module computes in that game, batched over many profiles, and every
equilibrium it reports is certified in the original game by :func:`tabular.exploitability.robust_exploitability`
(the definition), against which the reduction is tested.

**Certified values.** :func:`pure_values` runs policy iteration (Howard) for the agent, nature's policy
iteration for the evaluations (Newton's method on V = T_σ V), batched; each environment row is one
:func:`are_ref.worst_case.worst_case` problem, whose primal value (a feasible kernel) and dual value bracket the
row's minimum. With the bracket of T V (or T_σ V) at the returned V, the contraction gives
‖V − V*‖∞ ≤ ‖T V − V‖∞ / (1 − γ) =: ``bound``.

**The enumeration** (:func:`enumerate_pure`). Pick the pivot agent p with the most pure policies (A_p^S); for each
pure profile of the others (Π_{j≠p} A_j^S of them, batched), p's certified best-response values give, per state,
the actions that can be optimal: a is ruled out where max_a' Q_lo(s, a') − Q_hi(s, a) > tol, with Q_hi, Q_lo the
bracket of Q̲_p at V* (the row bracket widened by γ·bound). A profile with π_p(s) ruled out has e_p ≥
V_p*(s) − Q̲_p(s, π_p(s)) > tol (V_p^π ≤ T_π V_p* by monotonicity). The surviving profiles (usually one per
others' profile) are checked agent by agent: e_j ≥ max_{s,a} Q̲_j^π(s, a) − V_j^π(s) (one policy-improvement
step), bounded below with the evaluation's bound; a profile is refuted when that bound exceeds tol. What survives
goes to ``robust_exploitability``. So every pure profile is either certified an ARE (E ≤ tol), or certified to
have E > tol (``margin`` is the smallest lower bound used), or counted undecided.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from are_ref.game import Game
from are_ref.spec import UncertaintySpec
from are_ref.worst_case import worst_case
from tabular.exploitability import ExploitabilityResult, robust_exploitability

__all__ = [
    "EnumerationStatus",
    "PureBackup",
    "PureEnumerationResult",
    "PureValues",
    "check_pure_reduction",
    "enumerate_pure",
    "one_hot",
    "pure_backup",
    "pure_rows",
    "pure_values",
    "refute_bound",
]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

EnumerationStatus = Literal["pure_equilibrium", "no_pure_equilibrium", "undecided", "too_large"]

_ROW_ENTRIES = 2_000_000  # rows × next states per worst-case batch (memory of one chunk)


def check_pure_reduction(spec: UncertaintySpec) -> None:
    """ValueError unless the reduction holds: ``perturb_own`` on, interaction on, a family whose ball is a KL ball
    around the nominal itself (kl), and a ``rectangular`` or ``pooled`` structure."""
    if not (spec.perturb_own and spec.interaction_on and spec.set_family.base_is_nominal
            and spec.structure in ("rectangular", "pooled")):
        raise ValueError("the pure-profile reduction needs perturb_own with the interaction on, a family whose ball "
                         "is centred on the nominal (kl), and a rectangular or pooled structure; got "
                         f"{spec.label()}")


def one_hot(game: Game, actions: IntArray) -> list[Array]:
    """The policy list (N arrays (S, A_i), float64) of a pure profile ``actions`` (N, S) int."""
    act = np.asarray(actions)
    if act.shape != (game.n_agents, game.n_states):
        raise ValueError(f"actions: must have shape (N, S) = {(game.n_agents, game.n_states)}, got {act.shape}")
    return [np.eye(a)[act[i]] for i, a in enumerate(game.action_counts)]


def pure_rows(game: Game, agent: int, actions: IntArray) -> tuple[Array, Array]:
    """Agent ``agent``'s rows against a batch of pure profiles.

    Args:
        game: the game.
        agent: i in [0, N).
        actions: (B, N, S) int, B pure profiles (row ``agent`` is ignored).

    Returns:
        R (B, S, A_i) = R_i(s, a, b(s)) and P (B, S, A_i, S) = P(· | s, a, b(s)), float64, a ranging over agent
        i's actions and b(s) the others' actions of each profile.
    """
    act = np.asarray(actions)
    N, S = game.n_agents, game.n_states
    if act.ndim != 3 or act.shape[1:] != (N, S):
        raise ValueError(f"actions: must have shape (B, N, S) = (B, {N}, {S}), got {act.shape}")
    if not 0 <= agent < N:
        raise ValueError(f"agent: must be in [0, {N}), got {agent}")
    for j, a in enumerate(game.action_counts):
        if j != agent and (act[:, j].min(initial=0) < 0 or act[:, j].max(initial=0) >= a):
            raise ValueError(f"actions: agent {j}'s actions must lie in [0, {a})")
    B, k = act.shape[0], game.action_counts[agent]
    s_idx = np.arange(S)[None, :, None]  # (1, S, 1)
    own = np.arange(k)[None, None, :]  # (1, 1, k)
    idx: list[np.ndarray] = [np.broadcast_to(s_idx, (B, S, k))]
    for j in range(N):
        idx.append(np.broadcast_to(own if j == agent else act[:, j, :, None], (B, S, k)))
    R = np.asarray(game.rewards[agent][tuple(idx)], dtype=np.float64)
    P = np.asarray(game.transitions[tuple(idx)], dtype=np.float64)
    return R, P


@dataclass(frozen=True)
class PureBackup:
    """Q̲ = R + γ min_{p ∈ U(P_row, ρ_env)} p·V for a batch of rows, bracketed.

    Attributes
    ----------
    value : (...,) float64   R + γ × the primal value (a feasible kernel): an upper bound on Q̲ up to ``slack``.
    lower : (...,) float64   R + γ × the dual bound: a lower bound on Q̲.
    slack : float            added to ``value`` for an upper bound (the worst case's divergence tolerance).
    p_bar : (..., S) float64 the worst-case rows (the kernel itself with the environment off).
    """

    value: Array
    lower: Array
    slack: float
    p_bar: Array


def pure_backup(R: Array, P: Array, gamma: float, V: Array, spec: UncertaintySpec) -> PureBackup:
    """The environment-robust backup of rows R (B, S, ...) and P (B, S, ..., S) against V (B, S) (one V per batch
    entry; Eq. 9 with the family and ρ_env of ``spec``)."""
    V = np.asarray(V, dtype=np.float64)
    B, S = V.shape
    extra = P.ndim - 3
    Vb = V.reshape(B, *([1] * (extra + 1)), S)
    if spec.rho_env is None or gamma == 0.0:
        q = R + gamma * np.sum(P * Vb, axis=-1)
        return PureBackup(q, q, 4e-16 * (1.0 + float(np.max(np.abs(q), initial=0.0))), P)
    wc = worst_case(np.broadcast_to(Vb, P.shape), P, spec.rho_env, spec.family)
    span = float(np.max(np.ptp(V, axis=1), initial=0.0))
    # p is in the ball up to DIVERGENCE_RTOL·r, which moves the value by at most λ·1e-11·r ≤ 1e-11·span(V)
    # (the value is convex and decreasing in r, so λ r ≤ value(0) − value(r) ≤ span): slack 10x that
    return PureBackup(R + gamma * wc.value, R + gamma * np.minimum(wc.dual, wc.value), 1e-10 * (1.0 + span), wc.p)


@dataclass(frozen=True)
class PureValues:
    """Batched robust values of pure policies in the reduced game (:func:`pure_values`).

    Attributes
    ----------
    values : (B, S) float64   V (the policy's value, or the optimal value).
    bound : (B,) float64      ‖V − V_exact‖∞ ≤ bound (certified from the bracket of T V).
    policy : (B, S) int       the evaluated policy, or the optimal one found.
    iterations : int          outer iterations (policy iteration; nature's iterations for an evaluation).
    """

    values: Array
    bound: Array
    policy: IntArray
    iterations: int


def _solve(A: Array, b: Array) -> Array:
    return np.asarray(np.linalg.solve(A, b[..., None])[..., 0], dtype=np.float64)


def _evaluate(R: Array, P: Array, gamma: float, spec: UncertaintySpec, sigma: IntArray,
              V0: Array | None) -> tuple[Array, Array, int]:
    B, S, k = R.shape
    b_idx, s_idx = np.arange(B)[:, None], np.arange(S)[None, :]
    r = R[b_idx, s_idx, sigma]  # (B, S)
    rows = P[b_idx, s_idx, sigma]  # (B, S, S)
    scale = 1.0 + float(np.ptp(R)) / (1.0 - gamma)
    eye = np.eye(S)
    nominal = spec.rho_env is None or gamma == 0.0
    V: Array = _solve(eye - gamma * rows, r) if V0 is None or nominal else V0
    its = 1
    if not nominal:  # nature's policy iteration: V ← the value of the worst-case kernel at V
        prev = math.inf
        for its in range(1, 101):
            bk = pure_backup(r, rows, gamma, V, spec)
            res = float(np.max(np.abs(bk.value - V)))
            if res <= 1e-13 * scale or (its > 3 and res >= 0.5 * prev):  # converged, or at the rounding floor
                break
            prev = res
            V = _solve(eye - gamma * bk.p_bar, r)
    bk = pure_backup(r, rows, gamma, V, spec)
    err = np.maximum(np.max(bk.value + bk.slack - V, axis=1), np.max(V - bk.lower, axis=1))
    return V, np.maximum(err, 0.0) / (1.0 - gamma), its


def pure_values(R: Array, P: Array, gamma: float, spec: UncertaintySpec, policy: IntArray | None = None,
                ) -> PureValues:
    """Robust values in the reduced game, batched: the evaluation of ``policy`` (B, S) int, or (None) the optimal
    value by policy iteration, each with a certified bound.

    Args:
        R: (B, S, k) rewards of the rows; P: (B, S, k, S) their kernels (:func:`pure_rows`).
        gamma: the discount in [0, 1).
        spec: the family and ρ_env (the interaction plays no part, see the module docstring).
        policy: (B, S) int in [0, k), or None.
    """
    R = np.asarray(R, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    if R.ndim != 3 or P.shape != (*R.shape, R.shape[1]):
        raise ValueError(f"R must be (B, S, k) and P (B, S, k, S); got {R.shape} and {P.shape}")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma: must be in [0, 1), got {gamma!r}")
    B, S, k = R.shape
    if policy is not None:
        sigma = np.asarray(policy, dtype=np.int64)
        if sigma.shape != (B, S) or sigma.min(initial=0) < 0 or sigma.max(initial=0) >= k:
            raise ValueError(f"policy: must be (B, S) = {(B, S)} ints in [0, {k})")
        V, bound, its = _evaluate(R, P, gamma, spec, sigma, None)
        return PureValues(V, bound, sigma, its)
    scale = 1.0 + float(np.ptp(R)) / (1.0 - gamma)
    sigma = np.argmax(R, axis=2)
    V, _, _ = _evaluate(R, P, gamma, spec, sigma, None)
    b_idx, s_idx = np.arange(B)[:, None], np.arange(S)[None, :]
    its = 0
    while its < 200:
        its += 1
        bk = pure_backup(R, P, gamma, V, spec)
        new = np.argmax(bk.value, axis=2)
        keep = bk.value[b_idx, s_idx, sigma] >= bk.value.max(axis=2) - 1e-12 * scale  # no switch on ties
        new = np.where(keep, sigma, new)
        if np.array_equal(new, sigma):
            break
        sigma = new
        V, _, _ = _evaluate(R, P, gamma, spec, sigma, V)
    bk = pure_backup(R, P, gamma, V, spec)
    err = np.maximum(np.max(bk.value.max(axis=2) + bk.slack - V, axis=1), np.max(V - bk.lower.max(axis=2), axis=1))
    return PureValues(V, np.maximum(err, 0.0) / (1.0 - gamma), sigma, its)


@dataclass(frozen=True)
class PureEnumerationResult:
    """The outcome of :func:`enumerate_pure`.

    Attributes
    ----------
    status : "pure_equilibrium" | "no_pure_equilibrium" | "undecided" | "too_large"
        a certified pure ARE was found; every pure profile is certified to have robust exploitability > tol (no
        pure ARE, within tol); some profiles could be neither (or the time budget ran out); not attempted or
        abandoned after the first chunk (more than ``limit`` profiles of the others, or a projected time over
        ``time_limit``).
    actions : (N, S) int | None          the pure ARE, else the least-refuted profile checked (None if none).
    certificate : ExploitabilityResult | None   ``robust_exploitability`` of the pure ARE (None otherwise).
    profiles : int                       Π_i A_i^S, the pure profiles the statement covers.
    others : int                         profiles of the non-pivot agents enumerated.
    candidates : int                     profiles that survived the pivot's best-response pruning.
    undecided : int                      profiles neither refuted nor certified.
    margin : float                       every refuted profile's robust exploitability is ≥ margin (> tol); inf
                                         when none was refuted.
    message : str
    """

    status: EnumerationStatus
    actions: IntArray | None
    certificate: ExploitabilityResult | None
    profiles: int
    others: int
    candidates: int
    undecided: int
    margin: float
    message: str


def _other_profiles(game: Game, pivot: int, start: int, stop: int) -> IntArray:
    """Profiles start..stop-1 of the non-pivot agents (C order over agents, then states), as (B, N, S) with the
    pivot's row 0."""
    N, S = game.n_agents, game.n_states
    others = [j for j in range(N) if j != pivot]
    out = np.zeros((stop - start, N, S), dtype=np.int64)
    if not others:
        return out
    shape = tuple(game.action_counts[j] for j in others for _ in range(S))
    digits = np.unravel_index(np.arange(start, stop, dtype=np.int64), shape)
    for n, j in enumerate(others):
        for s in range(S):
            out[:, j, s] = digits[n * S + s]
    return out


def refute_bound(game: Game, spec: UncertaintySpec, agent: int, acts: IntArray) -> Array:
    """A certified lower bound on e_agent (the robust exploitability of ``agent``) for each pure profile of
    ``acts`` (B, N, S) int: max_{s,a} Q̲(s, a) − V^π(s) at the evaluation (one policy-improvement step), widened by
    the evaluation's bound. Returns (B,) float64."""
    R, P = pure_rows(game, agent, acts)
    ev = pure_values(R, P, game.gamma, spec, policy=acts[:, agent])
    bk = pure_backup(R, P, game.gamma, ev.values, spec)
    eps = ev.bound[:, None, None]
    gain = bk.lower - game.gamma * eps - (ev.values[:, :, None] + eps)
    return np.asarray(gain.reshape(len(acts), -1).max(axis=1), dtype=np.float64)


def enumerate_pure(
    game: Game,
    spec: UncertaintySpec,
    *,
    tol: float = 1e-6,
    limit: int = 100_000,
    time_limit: float = 60.0,
) -> PureEnumerationResult:
    """Decide whether the game has a pure ARE under ``spec`` (perturb_own, kl; rectangular or pooled), by the
    certified enumeration of the module docstring.

    Args:
        game: the game.
        spec: the specification (:func:`check_pure_reduction`).
        tol: the robust exploitability below which a profile counts as an ARE (as in ``solve_are``).
        limit: at most this many profiles of the non-pivot agents (Π_{j≠p} A_j^S), else ``too_large``.
        time_limit: CPU seconds (``time.process_time``) before giving up with ``undecided``; ``too_large`` as soon
            as the first chunk's time, times the number of chunks, exceeds it.

    Raises:
        ValueError: a spec the reduction does not cover, or bad budgets.
    """
    check_pure_reduction(spec)
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol: must be positive, got {tol!r}")
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
        raise ValueError(f"limit: must be a positive integer, got {limit!r}")
    if not (math.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit: must be positive, got {time_limit!r}")
    N, S, gamma = game.n_agents, game.n_states, game.gamma
    counts = game.action_counts
    pivot = int(np.argmax(counts))
    n_other = math.prod(counts[j] ** S for j in range(N) if j != pivot)
    total = n_other * counts[pivot] ** S
    if n_other > limit:
        return PureEnumerationResult("too_large", None, None, total, 0, 0, 0, math.inf,
                                     f"not enumerated: {n_other} profiles of the others > limit {limit}")
    deadline = time.process_time() + time_limit
    chunk = max(1, _ROW_ENTRIES // (S * S * max(counts)))
    margin = math.inf
    best: tuple[float, IntArray] | None = None
    n_cand = undecided = done = 0
    n_chunks = -(-n_other // chunk)
    t0 = time.process_time()
    for start in range(0, n_other, chunk):
        if time.process_time() > deadline:
            break
        if start == chunk and (time.process_time() - t0) * n_chunks > time_limit:  # it would not finish in time
            return PureEnumerationResult(
                "too_large", None, None, total, start, n_cand, undecided, math.inf,
                f"not enumerated: {n_other} profiles of the others would take about "
                f"{(time.process_time() - t0) * n_chunks:.0f} s CPU > {time_limit:g} s (projected from the first "
                f"{chunk}); no pure ARE among those")
        acts = _other_profiles(game, pivot, start, min(n_other, start + chunk))
        R, P = pure_rows(game, pivot, acts)
        br = pure_values(R, P, gamma, spec)
        bk = pure_backup(R, P, gamma, br.values, spec)
        eps = gamma * br.bound[:, None, None]
        q_hi, q_lo = bk.value + gamma * bk.slack + eps, bk.lower - eps
        gap = q_lo.max(axis=2, keepdims=True) - q_hi  # a lower bound on e_p when π_p(s) = a
        cand = gap <= tol
        if np.any(~cand):
            margin = min(margin, float(gap[~cand].min()))
        n_comb = cand.sum(axis=2).prod(axis=1)
        single = n_comb == 1
        cand_acts = [acts[single].copy()]
        cand_acts[0][:, pivot] = np.argmax(cand[single], axis=2)
        for b in np.flatnonzero(~single):
            lists = [np.flatnonzero(cand[b, s]) for s in range(S)]
            for combo in itertools.product(*lists):
                a = acts[b].copy()
                a[pivot] = combo
                cand_acts.append(a[None])
        alive = np.concatenate(cand_acts, axis=0)
        n_cand += len(alive)
        done = min(n_other, start + chunk)
        lower = np.full(len(alive), -math.inf)
        for j in [j for j in range(N) if j != pivot] + [pivot]:
            if not len(alive):
                break
            lb = refute_bound(game, spec, j, alive)
            out = lb > tol
            if np.any(out):
                margin = min(margin, float(lb[out].min()))
                lower_out = np.maximum(lower[out], lb[out])
                k = int(np.argmin(lower_out))
                if best is None or lower_out[k] < best[0]:
                    best = (float(lower_out[k]), alive[out][k].copy())
            lower = np.maximum(lower[~out], lb[~out])
            alive = alive[~out]
        for a in alive:  # neither ruled out: the definition decides
            cert = robust_exploitability(game, one_hot(game, a), spec, eps=0.01 * tol, tol=min(1e-10, 0.01 * tol))
            if cert.certified and cert.total <= tol:
                return PureEnumerationResult(
                    "pure_equilibrium", a.copy(), cert, total, done, n_cand, undecided, margin,
                    f"a certified pure ARE (robust exploitability {cert.total:.3g}), found after {done} of the "
                    f"{n_other} profiles of the others")
            if cert.certified and cert.total - cert.accuracy > tol:
                margin = min(margin, cert.total - cert.accuracy)
            else:
                undecided += 1
            if best is None:
                best = (math.inf, a.copy())
    best_acts = None if best is None else best[1]
    if done < n_other:
        return PureEnumerationResult("undecided", best_acts, None, total, done, n_cand, undecided, margin,
                                     f"time budget ({time_limit:g} s CPU) spent after {done} of {n_other} profiles "
                                     f"of the others; no pure ARE among them")
    if undecided:
        return PureEnumerationResult("undecided", best_acts, None, total, done, n_cand, undecided, margin,
                                     f"{undecided} pure profile(s) neither certified nor refuted; no pure ARE among "
                                     f"the rest of the {total}")
    return PureEnumerationResult(
        "no_pure_equilibrium", best_acts, None, total, done, n_cand, 0, margin,
        f"no pure ARE: each of the {total} pure profiles has certified robust exploitability >= {margin:.3g} "
        f"(> tol {tol:g}); {n_cand} survived the best-response pruning")
