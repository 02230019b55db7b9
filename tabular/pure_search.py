"""Pure best-response search with restarts for ``perturb_own`` with the kl family (issue 18).

With ``perturb_own`` and the kl family, agent i's stage payoff f(x) = min_{w ∈ U(x⊗ν)} ⟨Q̲, w⟩ is convex in x
(``docs/tabular.md``, "perturb_own"), so its robust best responses are pure, a mixed x is a best response only where
f is flat, and an ARE is (generically) a *pure* stationary profile in which every agent's policy is a robust best
response: it need not exist (matching pennies has none), and Thm 3.6's convexity assumption does not hold here.
Round-robin pure best-response dynamics (``method="best_response_dynamics"``) finds one when it converges; it can
cycle where one exists. This search runs the dynamics from the uniform profile (the existing method's start), then
from seeded random pure profiles, with the agents' update order shuffled each round, until a fixed point is
certified by :func:`tabular.exploitability.robust_exploitability` or the restarts or the CPU-time budget run out.
It proves nothing when it fails (no pure equilibrium was found, which does not mean none exists).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from are_ref.game import Game
from are_ref.spec import UncertaintySpec
from tabular.best_response import best_response_arrays
from tabular.exploitability import ExploitabilityResult, robust_exploitability

__all__ = ["PureSearchResult", "pure_search"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PureSearchResult:
    """The outcome of :func:`pure_search`.

    Attributes
    ----------
    policy : list of N float64 arrays (S, A_i)   the certified fixed point, or the least exploitable one seen
                                                  (else the last profile of the last start).
    certificate : ExploitabilityResult | None     its certificate (None when no start reached a fixed point).
    converged : bool                              certified and total ≤ tol.
    rounds : int                                  best-response rounds over all starts.
    starts : int                                  starts tried.
    message : str
    """

    policy: list[Array]
    certificate: ExploitabilityResult | None
    converged: bool
    rounds: int
    starts: int
    message: str


def _best_response(game: Game, policy: list[Array], i: int, spec: UncertaintySpec, tol: float) -> Array:
    view = game.agent_view(i)
    nu = view.joint_other(policy)
    return np.asarray(best_response_arrays(np.asarray(view.rewards), np.asarray(view.transitions), game.gamma, nu,
                                           spec, eps=min(1e-8, 0.01 * tol), max_iter=10_000).policy)


def pure_search(
    game: Game,
    spec: UncertaintySpec,
    *,
    tol: float = 1e-6,
    rounds: int = 30,
    restarts: int = 12,
    seed: int = 0,
    time_limit: float = 30.0,
) -> PureSearchResult:
    """Pure best-response dynamics from the uniform profile, then from ``restarts`` seeded random pure profiles
    (``numpy.random.default_rng(seed)``), each for at most ``rounds`` rounds; ``time_limit`` CPU seconds in all.

    Raises:
        ValueError: bad budgets.
    """
    for name, v in (("rounds", rounds), ("restarts", restarts)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (name == "rounds" and v < 1):
            raise ValueError(f"{name}: must be a non-negative integer (rounds >= 1), got {v!r}")
    if not (np.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit: must be positive, got {time_limit!r}")
    rng = np.random.default_rng(seed)
    deadline = time.process_time() + time_limit
    N, S = game.n_agents, game.n_states
    best: tuple[list[Array], ExploitabilityResult] | None = None
    total_rounds = 0
    starts = 0
    last = [np.full((S, a), 1.0 / a) for a in game.action_counts]
    for start in range(restarts + 1):
        if time.process_time() > deadline:
            break
        starts += 1
        if start == 0:
            policy = [np.full((S, a), 1.0 / a) for a in game.action_counts]
        else:
            policy = [np.eye(a)[rng.integers(0, a, size=S)] for a in game.action_counts]
        seen: set[bytes] = set()
        fixed = False
        for _ in range(rounds):
            total_rounds += 1
            changed = False
            order = range(N) if start == 0 else rng.permutation(N)
            for i in order:
                x = _best_response(game, policy, int(i), spec, tol)
                if not np.array_equal(x, policy[i]):
                    changed = True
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
        cert = robust_exploitability(game, policy, spec, eps=0.01 * tol, tol=min(1e-10, 0.01 * tol))
        if best is None or cert.total < best[1].total:
            best = ([p.copy() for p in policy], cert)
        if cert.certified and cert.total <= tol:
            return PureSearchResult(best[0], cert, True, total_rounds, starts,
                                    f"perturb_own with kl: pure best-response dynamics reached a fixed point from "
                                    f"start {starts} ({'uniform' if start == 0 else 'a random pure profile'}).")
    if best is not None:
        return PureSearchResult(best[0], best[1], False, total_rounds, starts,
                                f"perturb_own with kl: no certified pure fixed point in {starts} start(s); the least "
                                f"exploitable fixed point is returned.")
    why = (f"perturb_own with kl: best-response dynamics cycled from all {starts} start(s) (a pure ARE may not "
           f"exist: best responses are pure, so Thm 3.6 does not apply).")
    return PureSearchResult(last, None, False, total_rounds, starts, why)
