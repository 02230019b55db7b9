"""The pure-profile solver for ``perturb_own`` with the kl family (issue 18; ``docs/tabular.md``, "perturb_own
under KL").

With ``perturb_own`` and the kl family, agent i's stage payoff f(x) = min_{w ∈ U(x⊗ν)} ⟨Q̲, w⟩ is convex in x, so
its robust best responses are pure and a mixed x is a best response only where f is constant on the face of its
support. An ARE need not exist (Thm 3.6's convexity assumption fails), and pure AREs are the pure equilibria of
the environment-robust game of :mod:`tabular.pure_enumeration`. :func:`pure_search`:

1. where the others have at most ``limit`` pure profiles, decides existence by the certified enumeration
   (:func:`tabular.pure_enumeration.enumerate_pure`): a certified pure ARE, or the certified statement that every
   pure profile has robust exploitability > tol (``status="no_pure_equilibrium"``);
2. on larger games, runs randomised better-response dynamics in the reduced game (:func:`random_better_response`):
   a batch of walkers from seeded random pure profiles, each sweep a random agent order; an agent that can
   improve takes its exact best response, or with probability ``noise`` a single improving switch at a random
   state; a walker that revisits a profile restarts from a fresh random one; a sweep with no change is certified;
3. when no pure ARE is found, also certifies the uniform profile (a mixed ARE wherever f is flat there, e.g.
   games symmetric under relabelling actions, such as matching pennies);
4. where the enumeration certified that no pure ARE exists, runs :func:`tabular.mixed_search.mixed_search`: the
   two-pair (vertex-type) mixed AREs, the generic kind (exhaustively under ``rectangular``, see that module), and
   returns a certified one as ``mixed_equilibrium``, else the least exploitable profile seen.

Whatever it returns is certified by :func:`tabular.exploitability.robust_exploitability`. Outside the reduction
(e.g. ``sequential``) it falls back to round-robin pure best-response dynamics with restarts
(:func:`_dynamics`), which proves nothing when it fails.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from are_ref.game import Game
from are_ref.spec import UncertaintySpec
from tabular.best_response import best_response_arrays
from tabular.exploitability import ExploitabilityResult, robust_exploitability
from tabular.mixed_search import MixedSearchResult, mixed_search
from tabular.pure_enumeration import (
    check_pure_reduction,
    enumerate_pure,
    one_hot,
    pure_backup,
    pure_rows,
    pure_values,
    refute_bound,
)

__all__ = ["PureSearchResult", "SearchStatus", "WalkResult", "pure_search", "random_better_response"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

SearchStatus = Literal["pure_equilibrium", "mixed_equilibrium", "no_pure_equilibrium", "undecided"]


@dataclass(frozen=True)
class PureSearchResult:
    """The outcome of :func:`pure_search`.

    Attributes
    ----------
    policy : list of N float64 arrays (S, A_i)   the certified ARE, or the least exploitable profile certified.
    certificate : ExploitabilityResult | None     its certificate (None when nothing was certified).
    converged : bool                              certified and total ≤ tol.
    status : "pure_equilibrium" | "mixed_equilibrium" | "no_pure_equilibrium" | "undecided"
        a certified pure ARE; a certified mixed one (the uniform profile, or one the mixed search found); every
        pure profile certified to have robust exploitability > tol, the uniform profile no ARE and no two-pair mixed
        ARE found (``mixed`` says whether that search was exhaustive; a mixed ARE with more mixing pairs is not
        excluded); not decided (the search found none, which proves nothing).
    profiles : int                                Π_i A_i^S, the pure profiles.
    enumerated : bool                             the enumeration covered them all.
    margin : float                                with ``no_pure_equilibrium``: every pure profile's robust
                                                  exploitability is ≥ margin; inf otherwise.
    rounds : int                                  sweeps of the search (0 when the enumeration decided).
    starts : int                                  walkers started (restarts included).
    message : str
    mixed : MixedSearchResult | None              the mixed search (step 4), where it ran.
    """

    policy: list[Array]
    certificate: ExploitabilityResult | None
    converged: bool
    status: SearchStatus
    profiles: int
    enumerated: bool
    margin: float
    rounds: int
    starts: int
    message: str
    mixed: MixedSearchResult | None = None


@dataclass(frozen=True)
class WalkResult:
    """The outcome of :func:`random_better_response`.

    Attributes
    ----------
    actions : (N, S) int | None        a pure profile no agent improves on by more than tol (certified below), or
                                       None.
    certificate : ExploitabilityResult | None   its ``robust_exploitability``.
    sweeps : int                       sweeps over all walkers.
    starts : int                       walkers started (restarts included).
    """

    actions: IntArray | None
    certificate: ExploitabilityResult | None
    sweeps: int
    starts: int


def _certify(game: Game, policy: list[Array], spec: UncertaintySpec, tol: float) -> ExploitabilityResult:
    return robust_exploitability(game, policy, spec, eps=0.01 * tol, tol=min(1e-10, 0.01 * tol))


def random_better_response(
    game: Game,
    spec: UncertaintySpec,
    *,
    tol: float = 1e-6,
    walkers: int = 16,
    noise: float = 0.3,
    seed: int = 0,
    time_limit: float = 30.0,
    max_sweeps: int = 10_000,
) -> WalkResult:
    """Randomised better-response dynamics on pure profiles in the reduced game (module docstring, step 2),
    ``walkers`` at a time (batched), from ``numpy.random.default_rng(seed)``; ``time_limit`` CPU seconds.

    A walker whose sweep changes nothing is checked with certified bounds (:func:`refute_bound`) and then by
    ``robust_exploitability``; the first certified ARE is returned.

    Raises:
        ValueError: a spec outside the reduction, or bad budgets.
    """
    check_pure_reduction(spec)
    if isinstance(walkers, bool) or not isinstance(walkers, int) or walkers < 1:
        raise ValueError(f"walkers: must be a positive integer, got {walkers!r}")
    if not 0.0 <= noise <= 1.0:
        raise ValueError(f"noise: must be in [0, 1], got {noise!r}")
    if not (np.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit: must be positive, got {time_limit!r}")
    rng = np.random.default_rng(seed)
    N, S, gamma = game.n_agents, game.n_states, game.gamma
    counts = np.array(game.action_counts)
    scale = 1.0 + float(np.ptp(game.rewards)) / (1.0 - gamma)
    deadline = time.process_time() + time_limit

    def fresh(n: int) -> IntArray:
        return np.asarray(rng.integers(0, counts[None, :, None], size=(n, N, S)), dtype=np.int64)

    acts = fresh(walkers)
    seen: list[set[bytes]] = [{a.tobytes()} for a in acts]
    starts = walkers
    sweeps = 0
    while sweeps < max_sweeps and time.process_time() < deadline:
        sweeps += 1
        changed = np.zeros(walkers, dtype=bool)
        for i in rng.permutation(N):
            R, P = pure_rows(game, int(i), acts)
            ev = pure_values(R, P, gamma, spec, policy=acts[:, i])
            gain = pure_backup(R, P, gamma, ev.values, spec).value - ev.values[:, :, None]
            better = gain > 1e-9 * scale
            movers = np.flatnonzero(better.any(axis=(1, 2)))
            if not movers.size:
                continue
            changed[movers] = True
            jump = rng.random(movers.size) < noise
            for w in movers[jump]:  # one improving switch at a random state
                s, a = np.argwhere(better[w])[rng.integers(0, int(better[w].sum()))]
                acts[w, i, s] = a
            full = movers[~jump]
            if full.size:
                acts[full, i] = pure_values(R[full], P[full], gamma, spec).policy
        for w in np.flatnonzero(~changed):
            lb = max(float(refute_bound(game, spec, j, acts[w][None])[0]) for j in range(N))
            if lb <= tol:
                cert = _certify(game, one_hot(game, acts[w]), spec, tol)
                if cert.certified and cert.total <= tol:
                    return WalkResult(acts[w].copy(), cert, sweeps, starts)
        for w in range(walkers):  # tabu: a walker back at a profile it has visited starts afresh
            key = acts[w].tobytes()
            if key in seen[w] or not changed[w]:
                acts[w] = fresh(1)[0]
                seen[w] = set()
                starts += 1
                key = acts[w].tobytes()
            seen[w].add(key)
    return WalkResult(None, None, sweeps, starts)


def _best_response(game: Game, policy: list[Array], i: int, spec: UncertaintySpec, tol: float) -> Array:
    view = game.agent_view(i)
    nu = view.joint_other(policy)
    return np.asarray(best_response_arrays(np.asarray(view.rewards), np.asarray(view.transitions), game.gamma, nu,
                                           spec, eps=min(1e-8, 0.01 * tol), max_iter=10_000).policy)


def _dynamics(game: Game, spec: UncertaintySpec, tol: float, rounds: int, restarts: int, seed: int,
              time_limit: float) -> PureSearchResult:
    """Round-robin pure best responses (the full operators) from the uniform profile, then from seeded random pure
    profiles with shuffled orders: the fallback where the reduction does not apply."""
    rng = np.random.default_rng(seed)
    deadline = time.process_time() + time_limit
    N, S = game.n_agents, game.n_states
    profiles = int(np.prod([float(a) ** S for a in game.action_counts]))
    best: tuple[list[Array], ExploitabilityResult] | None = None
    total_rounds = starts = 0
    last = [np.full((S, a), 1.0 / a) for a in game.action_counts]
    for start in range(restarts + 1):
        if time.process_time() > deadline:
            break
        starts += 1
        policy = ([np.full((S, a), 1.0 / a) for a in game.action_counts] if start == 0
                  else [np.eye(a)[rng.integers(0, a, size=S)] for a in game.action_counts])
        seen: set[bytes] = set()
        fixed = False
        for _ in range(rounds):
            total_rounds += 1
            changed = False
            for i in (range(N) if start == 0 else rng.permutation(N)):
                x = _best_response(game, policy, int(i), spec, tol)
                changed |= not np.array_equal(x, policy[int(i)])
                policy[int(i)] = x
            if not changed:
                fixed = True
                break
            key = b"".join(p.tobytes() for p in policy)
            if key in seen or time.process_time() > deadline:
                break
            seen.add(key)
        last = [p.copy() for p in policy]
        if not fixed:
            continue
        cert = _certify(game, policy, spec, tol)
        if best is None or cert.total < best[1].total:
            best = ([p.copy() for p in policy], cert)
        if cert.certified and cert.total <= tol:
            return PureSearchResult(best[0], cert, True, "pure_equilibrium", profiles, False, np.inf, total_rounds,
                                    starts, f"pure best-response dynamics reached a certified fixed point from start "
                                            f"{starts}.")
    if best is not None:
        return PureSearchResult(best[0], best[1], False, "undecided", profiles, False, np.inf, total_rounds, starts,
                                f"no certified pure fixed point in {starts} start(s); the least exploitable fixed "
                                f"point is returned.")
    return PureSearchResult(last, None, False, "undecided", profiles, False, np.inf, total_rounds, starts,
                            f"best-response dynamics cycled from all {starts} start(s) (this proves nothing).")


def pure_search(
    game: Game,
    spec: UncertaintySpec,
    *,
    tol: float = 1e-6,
    limit: int = 100_000,
    rounds: int = 30,
    restarts: int = 12,
    seed: int = 0,
    time_limit: float = 40.0,
) -> PureSearchResult:
    """The pure-profile solver of the module docstring: the certified enumeration where the others have at most
    ``limit`` pure profiles, else randomised better-response dynamics (seed ``seed``); ``time_limit`` CPU seconds
    for the enumeration and the search. ``rounds`` and ``restarts`` budget the fallback dynamics used outside the
    reduction.

    Raises:
        ValueError: bad budgets.
    """
    for name, v in (("rounds", rounds), ("restarts", restarts), ("limit", limit)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (name != "restarts" and v < 1):
            raise ValueError(f"{name}: must be a non-negative integer (rounds, limit >= 1), got {v!r}")
    if not (np.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit: must be positive, got {time_limit!r}")
    try:
        check_pure_reduction(spec)
    except ValueError:
        return _dynamics(game, spec, tol, rounds, restarts, seed, time_limit)
    c0 = time.process_time()
    en = enumerate_pure(game, spec, tol=tol, limit=limit, time_limit=time_limit)
    if en.status == "pure_equilibrium":
        assert en.actions is not None and en.certificate is not None
        return PureSearchResult(one_hot(game, en.actions), en.certificate, True, "pure_equilibrium", en.profiles,
                                True, np.inf, 0, 0, f"perturb_own with kl: {en.message}.")
    sweeps = starts = 0
    candidate = None if en.actions is None else one_hot(game, en.actions)
    why = en.message
    if en.status == "too_large":
        walk = random_better_response(game, spec, tol=tol, seed=seed,
                                      time_limit=max(1.0, time_limit - (time.process_time() - c0)))
        sweeps, starts = walk.sweeps, walk.starts
        if walk.actions is not None and walk.certificate is not None:
            return PureSearchResult(one_hot(game, walk.actions), walk.certificate, True, "pure_equilibrium",
                                    en.profiles, False, np.inf, sweeps, starts,
                                    f"perturb_own with kl: randomised better-response dynamics reached a certified "
                                    f"pure ARE after {sweeps} sweep(s) ({en.message}).")
        why = f"{en.message}; randomised better-response dynamics found none in {sweeps} sweep(s), {starts} starts"
    uniform = [np.full((game.n_states, a), 1.0 / a) for a in game.action_counts]
    cert_u = _certify(game, uniform, spec, tol)
    if cert_u.certified and cert_u.total <= tol:
        return PureSearchResult(uniform, cert_u, True, "mixed_equilibrium", en.profiles, en.status != "too_large",
                                np.inf, sweeps, starts,
                                f"perturb_own with kl: the uniform profile is a certified (mixed) ARE ({why}).")
    policy, cert = uniform, cert_u
    if candidate is not None:
        cert_c = _certify(game, candidate, spec, tol)
        if cert_c.total < cert_u.total:
            policy, cert = candidate, cert_c
    decided = en.status == "no_pure_equilibrium"
    mixed = None
    if decided:
        mixed = mixed_search(game, spec, tol=tol, time_limit=max(1.0, time_limit - (time.process_time() - c0)))
        if mixed.found and mixed.policy is not None and mixed.certificate is not None:
            return PureSearchResult(mixed.policy, mixed.certificate, True, "mixed_equilibrium", en.profiles, True,
                                    np.inf, sweeps, starts, f"perturb_own with kl: {why}; {mixed.message}.", mixed)
    tail = "" if mixed is None else f"; {mixed.message}"
    return PureSearchResult(policy, cert, False, "no_pure_equilibrium" if decided else "undecided", en.profiles,
                            decided, en.margin if decided else np.inf, sweeps, starts,
                            f"perturb_own with kl: {why}; the uniform profile is no ARE either "
                            f"(exploitability {cert_u.total:.3g}){tail}; the least exploitable of it and the "
                            f"least-refuted pure profile is returned.", mixed)
