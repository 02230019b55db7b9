r"""Solving for an Aleatoric Robust Equilibrium on a finite game (Def. 3.5, Thm 3.6; ``docs/formulation.md``).

π is an ARE when every π_i is a robust best response to π_{−i} at every state (Eq. 13). Every result carries the
certificate of :func:`tabular.exploitability.robust_exploitability`, computed from scratch by robust best
responses and robust evaluations, independently of the method; ``converged`` is True only when that certificate
is certified and its total is ≤ ``tol``.

Methods
-------
``"best_response"`` (N = 1). The ARE is an optimal policy of agent 0's robust MDP: robust policy iteration
(:mod:`tabular.best_response`). Exact; converges for every structure that contracts.

``"minimax"`` (two agents, zero-sum nominal rewards R_1 = −R_0). Shapley's (1953) value iteration for each agent
against an unrestricted opponent, V_i(s) = max_x min_{y ∈ Δ} xᵀ Q̲_i(s) y, with Q̲_i agent i's environment-robust
stage payoffs (the free opponent is the interaction set U(uniform, log |A_{−i}|) = Δ, so solve_stage does it).
It returns each agent's robust max-min policy. *Exact* whenever the environment cannot act (ρ_env off, or one
state), for every interaction family and radius (without ``perturb_own``). Proof: let (x*, y*) be the saddle
point of Q*(s) = R_0 + γPV* at the Shapley value V*. Then x*ᵀQ* ≥ V*(s)·1, so x* guarantees V*(s) against every
q, and every x earns at most V*(s) against y* ∈ U(y*), so no x earns more against the worst q ∈ U(y*): V* is the
fixed point of agent 0's robust optimality operator against y* and of its evaluation operator for x* (and
symmetrically for agent 1), and the robust exploitability is 0. With the environment on it is *not* exact in
general, because the robust game is not zero-sum: agent 0's nature minimises V_0 and agent 1's nature minimises
V_1, so Q̲_1 ≠ −Q̲_0 and y* is minimax for the wrong game; the certificate then shows the gap.

``"homotopy"`` (N players, general sum). The logit (quantal-response) homotopy of McKelvey & Palfrey (1995),
carried to robust Markov games: at temperature τ, π_i(· | s) ∝ exp(g_i(s, ·)/τ) with g_i agent i's robust
action values at (π, V_i^π) (:func:`are_ref.operators.action_values`), solved with V_i = T_π V_i as one system
by Newton's method (finite-difference Jacobian, Broyden updates, backtracking), following τ down geometrically
from a large value (π ≈ uniform) with a warm start. Below τ = 0.2 (relative to the scale of the values) each
point of the path is *tightened to the exact stage solutions*: with the supports read off π, Newton's method on
the exact equilibrium conditions (every support action has the same robust action value, x sums to 1,
V_i = T_π V_i); when the result is a valid KKT point (x ≥ 0, no off-support action better) it is certified. No
global guarantee: computing a general-sum equilibrium is PPAD-hard, and for robust games the first-order
conditions are sufficient for best responses only where x ↦ T_x V is concave (rectangular). The equilibrium
returned is the first certified KKT point on the supports read off the path, which need not be the path's limit
(on the 2 × 2 coordination game it is the mixed equilibrium, while the logit limit is the payoff-dominant one);
``seed`` > 0 replaces the uniform prior of the logit response by a seeded random one (another path). It
reproduces the unique equilibria of nondegenerate bimatrix games and an equilibrium of three-player games
(tested against nashpy and gambit). Where nature's interaction constraint is slack on a face at the equilibrium (large
ρ_int: the robust action values have a kink there) the continuation can stall; the result then says
converged=False. Dense Newton makes it practical for games with at most a few hundred unknowns
Σ_i S (A_i − 1) + N S.

``perturb_own`` (nature perturbs the agent's own action as well, Alg. 1 line 9): for ``entropy`` with the
rectangular or pooled structure every agent's best-response set contains the uniform policy whatever the others
do (:mod:`are_ref.operators`; the family's :attr:`~are_ref.sets.SetFamily.perturb_own_optimum` is
``"uniform"``), so the uniform profile is an ARE (method ``"uniform"``); for ``kl`` (``"pure"``) best responses
are pure and the best-response sets need not be convex (an ARE may not exist), so ``"best_response_dynamics"``
iterates pure best responses round-robin and reports a cycle as non-convergence; ``"pure_search"``
(:mod:`tabular.pure_search`, what ``auto`` picks) decides whether a pure ARE exists by a certified enumeration
(:mod:`tabular.pure_enumeration`; a randomised search on larger games) and says so in ``existence``.

``"tracing"`` (N ≥ 2, rectangular or pooled, perturb_own off; :mod:`tabular.tracing`): the smoothed tracing
homotopy, both the agents (logit) and nature (entropy-smoothed answer on its set) smoothed at τ, followed down by
pseudo-arclength continuation; points below τ = 0.3 are tightened to the exact saddle-point conditions on the
supports and nature's faces read off the path, and certified.

``"auto"``: N = 1 → best_response; perturb_own as above; two-agent zero-sum → minimax, and when its
certificate exceeds ``tol`` (environment on) → tracing; otherwise → tracing where it applies (else homotopy).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from are_ref.game import Game
from are_ref.operators import BellmanResult, action_values, evaluation_operator
from are_ref.spec import UncertaintySpec
from tabular.best_response import best_response_arrays
from tabular.continuation import tangent
from tabular.evaluate import evaluate_arrays
from tabular.exploitability import ExploitabilityResult, robust_exploitability
from tabular.fictitious_play import fictitious_play, tighten_profile
from tabular.pure_search import pure_search
from tabular.tracing import solve_tracing, tracing_applies

__all__ = ["AREResult", "METHODS", "solve_are", "is_zero_sum"]

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]

METHODS: tuple[str, ...] = (
    "auto", "minimax", "homotopy", "tracing", "best_response", "best_response_dynamics", "pure_search", "uniform")


@dataclass(frozen=True)
class AREResult:
    """A candidate Aleatoric Robust Equilibrium with its certificate.

    Attributes
    ----------
    policy : list of N float64 arrays (S, A_i)
        The joint policy.
    values : (N, S) float64
        Each agent's robust value V_i^π (from the certificate's evaluations).
    exploitability : ExploitabilityResult
        The certificate (robust exploitability, computed independently of the method).
    iterations : int
        The method's iterations (homotopy: Newton iterations; minimax / best response: operator
        applications; best-response dynamics: rounds).
    method : str
        The method that produced ``policy`` (for "auto", the one it ended with).
    converged : bool
        ``exploitability.certified`` and ``exploitability.total`` ≤ tol.
    message : str
        What was done and why, in one or two sentences.
    existence : str
        ``pure_search`` (perturb_own with kl): its :attr:`~tabular.pure_search.PureSearchResult.status`
        ("pure_equilibrium", "mixed_equilibrium", "no_pure_equilibrium": certified, no pure profile is an ARE, or
        "undecided"). ``tracing`` with kl, where its pure enumeration ran and decided
        (:attr:`tabular.tracing.TracingResult.pure_status`): "pure_equilibrium" (method "pure_search"),
        "mixed_equilibrium" (no pure ARE, a certified mixed one), "no_pure_equilibrium" (no pure ARE, none
        found); "" otherwise.
    """

    policy: list[Array]
    values: Array
    exploitability: ExploitabilityResult
    iterations: int
    method: str
    converged: bool
    message: str
    existence: str = ""


def is_zero_sum(game: Game, atol: float = 1e-12) -> bool:
    """Two agents with R_1 = −R_0 (within ``atol`` times the reward scale)."""
    if game.n_agents != 2:
        return False
    scale = 1.0 + float(np.max(np.abs(game.rewards)))
    return bool(np.max(np.abs(game.rewards[0] + game.rewards[1])) <= atol * scale)


def _uniform(game: Game) -> list[Array]:
    return [np.full((game.n_states, a), 1.0 / a) for a in game.action_counts]


def _certify(
    game: Game, spec: UncertaintySpec, policy: list[Array], tol: float
) -> tuple[ExploitabilityResult, bool]:
    eps = min(1e-8, 0.01 * tol)
    cert = robust_exploitability(game, policy, spec, eps=eps, tol=min(1e-10, 0.01 * tol))
    return cert, bool(cert.certified and cert.total <= tol)


def _result(game: Game, spec: UncertaintySpec, policy: list[Array], tol: float, iterations: int, method: str,
            message: str, cert: ExploitabilityResult | None = None) -> AREResult:
    if cert is None:
        cert, ok = _certify(game, spec, policy, tol)
    else:
        ok = bool(cert.certified and cert.total <= tol)
    if not ok:
        why = ("the certificate is not certified (sequential best responses are searches)"
               if not cert.certified else f"robust exploitability {cert.total:.3g} > tol {tol:g}")
        message = f"{message} Not converged: {why}."
    return AREResult(policy=[np.array(p) for p in policy], values=cert.policy_values, exploitability=cert,
                     iterations=iterations, method=method, converged=ok, message=message)


# ----------------------------------------------------------------------------------------------------
# best response (N = 1), minimax, uniform, best-response dynamics


def _best_response_method(game: Game, spec: UncertaintySpec, tol: float, max_iter: int) -> AREResult:
    view = game.agent_view(0)
    nu = np.ones((game.n_states, 1))
    br = best_response_arrays(np.asarray(view.rewards), np.asarray(view.transitions), game.gamma, nu, spec,
                              eps=min(1e-8, 0.01 * tol), max_iter=max_iter)
    return _result(game, spec, [br.policy], tol, br.iterations, "best_response",
                   "One agent: the optimal policy of its robust MDP by robust policy iteration.")


def _minimax(game: Game, spec: UncertaintySpec, tol: float, max_iter: int, progress: bool) -> AREResult:
    policy: list[Array] = []
    its = 0
    for i in tqdm(range(2), desc="minimax", disable=not progress):
        view = game.agent_view(i)
        n = view.n_other_actions
        free = UncertaintySpec(spec.family, rho_int=math.log(n) if n > 1 else None, rho_env=spec.rho_env,
                               structure=spec.structure, perturb_own=False)
        nu = np.full((game.n_states, n), 1.0 / n)
        br = best_response_arrays(np.asarray(view.rewards), np.asarray(view.transitions), game.gamma, nu, free,
                                  eps=min(1e-8, 0.01 * tol), max_iter=max_iter)
        policy.append(br.policy)
        its += br.iterations
    exact = (not spec.environment_on or game.n_states == 1) and not spec.perturb_own
    how = ("exact here (the environment cannot act: the max-min pair is an ARE for any interaction set)"
           if exact else "not exact in general with the environment on (the robust game is not zero-sum); "
           "the certificate decides")
    return _result(game, spec, policy, tol, its, "minimax",
                   f"Shapley value iteration per agent against a free opponent, {how}.")


def _uniform_method(game: Game, spec: UncertaintySpec, tol: float) -> AREResult:
    return _result(game, spec, _uniform(game), tol, 0, "uniform",
                   "perturb_own with the entropy family: the uniform policy is a robust best response to any "
                   "play, so the uniform profile is an ARE.")


def _br_dynamics(game: Game, spec: UncertaintySpec, tol: float, max_iter: int, progress: bool) -> AREResult:
    policy = _uniform(game)
    seen: list[list[Array]] = []
    rounds = 0
    bar = tqdm(total=max_iter, desc="best-response dynamics", disable=not progress)
    for k in range(1, max_iter + 1):
        rounds = k
        changed = False
        for i in range(game.n_agents):
            view = game.agent_view(i)
            nu = view.joint_other(policy)
            x = best_response_arrays(np.asarray(view.rewards), np.asarray(view.transitions), game.gamma, nu, spec,
                                     eps=min(1e-8, 0.01 * tol), max_iter=10_000).policy
            if not np.array_equal(x, policy[i]):
                changed = True
            policy[i] = x
        bar.update(1)
        if not changed:
            break
        if any(all(np.array_equal(a, b) for a, b in zip(old, policy, strict=True)) for old in seen):
            break
        seen.append([p.copy() for p in policy])
    bar.close()
    return _result(game, spec, policy, tol, rounds, "best_response_dynamics",
                   "perturb_own with kl: best responses are pure; pure best responses iterated round-robin.")


# ----------------------------------------------------------------------------------------------------
# The logit homotopy and its tightening


class _System:
    """The joint system of every agent's policy and robust values, for Newton's method."""

    def __init__(self, game: Game, spec: UncertaintySpec) -> None:
        self.game, self.spec = game, spec
        self.N, self.S, self.gamma = game.n_agents, game.n_states, game.gamma
        self.counts = game.action_counts
        views = [game.agent_view(i) for i in range(self.N)]
        self.views = views
        self.R = [np.asarray(v.rewards) for v in views]
        self.P = [np.asarray(v.transitions) for v in views]
        self.scale = 1.0 + float(np.ptp(game.rewards)) / (1.0 - game.gamma)
        self.warm: list[BellmanResult | None] = [None] * self.N

    def evaluate(self, policy: list[Array], V: Array, warm: bool = False) -> tuple[Array, list[Array]]:
        """T_π V_i and the action values g_i (S, A_i) of every agent."""
        TV = np.empty_like(V)
        gs = []
        for i in range(self.N):
            nu = self.views[i].joint_other(policy)
            ev = evaluation_operator(self.R[i], self.P[i], self.gamma, nu, V[i], policy[i], self.spec,
                                     warm=self.warm[i] if warm else None, check=False)
            if warm:
                self.warm[i] = ev
            TV[i] = ev.values
            gs.append(action_values(self.R[i], self.P[i], self.gamma, nu, V[i], policy[i], self.spec,
                                    evaluation=ev, check=False))
        return TV, gs

    def values_of(self, policy: list[Array], tol: float = 1e-12) -> Array:
        V = np.empty((self.N, self.S))
        for i in range(self.N):
            nu = self.views[i].joint_other(policy)
            V[i] = evaluate_arrays(self.R[i], self.P[i], self.gamma, nu, policy[i], self.spec,
                                   tol=tol * self.scale, max_iter=2000).values
        return V


def _softmax(y: Array, tau: float, log_prior: Array | None = None) -> Array:
    """π ∝ prior · exp([0, y]/τ) row by row (y: the action values' differences to the first action)."""
    z = np.concatenate([np.zeros((y.shape[0], 1)), y], axis=1) / tau
    if log_prior is not None:
        z = z + log_prior
    z -= z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _newton(
    F: Callable[[Array], Array], z0: Array, h: float, max_iter: int, ftol: float
) -> tuple[Array, bool, int]:
    """Newton's method with a forward-difference Jacobian, Broyden updates and backtracking on ‖F‖₂."""
    z = z0.copy()
    Fz = F(z)
    J: Array | None = None
    its = 0
    for its in range(1, max_iter + 1):
        if not np.all(np.isfinite(Fz)):
            return z, False, its
        if np.max(np.abs(Fz)) <= ftol:
            return z, True, its
        if J is None:
            D = z.size
            J = np.empty((D, D))
            for j in range(D):
                dz = np.zeros(D)
                dz[j] = h * max(1.0, abs(z[j]))
                J[:, j] = (F(z + dz) - Fz) / dz[j]
        try:
            step = np.linalg.solve(J, -Fz)
        except np.linalg.LinAlgError:
            step = np.linalg.lstsq(J, -Fz, rcond=None)[0]
        norm0 = float(np.linalg.norm(Fz))
        t = 1.0
        accepted = False
        for _ in range(12):
            zn = z + t * step
            Fn = F(zn)
            if np.all(np.isfinite(Fn)) and np.linalg.norm(Fn) < (1.0 - 1e-4 * t) * norm0:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            if J is not None and its > 1:
                J = None  # refresh the Jacobian once before giving up
                continue
            return z, False, its
        s = zn - z
        y = Fn - Fz
        J = J + np.outer(y - J @ s, s) / float(s @ s)
        z, Fz = zn, Fn
    return z, bool(np.max(np.abs(Fz)) <= ftol), its


def _fd_jacobian(F: Callable[[Array], Array], w: Array, Fw: Array, h: float) -> Array:
    J = np.empty((Fw.size, w.size))
    for j in range(w.size):
        dw = np.zeros(w.size)
        dw[j] = h * max(1.0, abs(w[j]))
        J[:, j] = (F(w + dw) - Fw) / dw[j]
    return J


def _homotopy(game: Game, spec: UncertaintySpec, tol: float, max_iter: int, progress: bool,
              seed: int) -> AREResult:
    """The logit homotopy by pseudo-arclength continuation in (y, V, μ = log τ); see the module docstring."""
    sysm = _System(game, spec)
    N, S, counts, sc = sysm.N, sysm.S, sysm.counts, sysm.scale
    sizes_y = [S * (a - 1) for a in counts]
    n_unknowns = sum(sizes_y) + N * S
    if n_unknowns > 600:
        raise ValueError(f"homotopy: {n_unknowns} unknowns (sum_i S(A_i - 1) + N S) is beyond the dense "
                         f"Newton solver's reach (at most 600); use a smaller game, or method='minimax' for "
                         f"zero-sum games")
    D = n_unknowns

    def unpack_y(z: Array) -> tuple[list[Array], Array]:
        ys, off = [], 0
        for i, a in enumerate(counts):
            ys.append(z[off:off + sizes_y[i]].reshape(S, a - 1))
            off += sizes_y[i]
        return ys, z[off:off + N * S].reshape(N, S)

    def H(w: Array) -> Array:
        """The logit equilibrium system at τ = exp(w[-1]): y = g-differences, V = T_π V (scaled)."""
        tau = math.exp(w[-1])
        ys, V = unpack_y(w[:D])
        policy = [_softmax(y, tau, lp) for y, lp in zip(ys, log_prior, strict=True)]
        TV, gs = sysm.evaluate(policy, V * sc)
        parts = [(ys[i] - (gs[i][:, 1:] - gs[i][:, :1]) / sc).ravel() for i in range(N)]
        parts.append((V - TV / sc).ravel())
        return np.concatenate(parts)

    # the path's prior: uniform for seed 0 (McKelvey & Palfrey's principal branch), else a seeded Dirichlet(1)
    # draw (a different path, which may end at a different equilibrium)
    if seed == 0:
        log_prior = [np.zeros((S, a)) for a in counts]
    else:
        rng = np.random.default_rng(seed)
        log_prior = [np.log(rng.dirichlet(np.ones(a), size=S)) for a in counts]
    policy = _uniform(game)
    V0 = sysm.values_of(policy) / sc
    _, gs = sysm.evaluate(policy, V0 * sc)
    mu = math.log(10.0)
    z0 = np.concatenate([((g[:, 1:] - g[:, :1]) / sc).ravel() for g in gs] + [V0.ravel()])
    z, ok, total_its = _newton(lambda z_: H(np.append(z_, mu)), z0, 1e-7, 30, 1e-12)
    best_policy = policy
    best_cert: ExploitabilityResult | None = None
    if not ok:
        return _result(game, spec, best_policy, tol, total_its, "homotopy",
                       "Logit homotopy: Newton failed at the start (tau = 10).")
    w = np.append(z, mu)
    Fw = H(w)
    J = _fd_jacobian(H, w, Fw, 1e-7)
    t_dir = tangent(J, None)
    step, step_max, step_min = 1.0, 4.0, 1e-6
    message = "Logit homotopy"
    tried: set[tuple] = set()
    # the bar's total is the path in log tau, from tau = 10 to the stop at 1e-7, in percent (the path may turn
    # back; the bar shows the furthest point reached)
    mu_start, mu_stop = mu, math.log(1e-7)
    bar = tqdm(total=100, desc="homotopy (% of the path in log tau)", unit="%", disable=not progress)
    tau = math.exp(mu)
    while total_its < max_iter:
        wp = w + step * t_dir

        def G(v: Array, wp: Array = wp, t_dir: Array = t_dir) -> Array:
            return np.append(H(v), t_dir @ (v - wp))

        wn, ok, its = _newton(G, wp, 1e-7, 8, 1e-11)
        total_its += its
        if not ok or abs(wn[-1] - w[-1]) > 5.0:
            step *= 0.5
            if step < step_min:
                message = "Logit homotopy: the continuation stalled"
                break
            continue
        reached = min(100, int(100.0 * (mu_start - wn[-1]) / (mu_start - mu_stop)))
        if reached > bar.n:
            bar.update(reached - bar.n)
        Fn = H(wn)
        Jn = _fd_jacobian(H, wn, Fn, 1e-7)
        total_its += 1
        t_dir = tangent(Jn, wn - w)
        w = wn
        step = min(step * 1.5, step_max)
        tau = math.exp(w[-1])
        if tau < 1e-7:
            message = "Logit homotopy: reached tau = 1e-7 without a certified equilibrium"
            break
        if tau > 0.2:
            continue
        ys, Vz = unpack_y(w[:D])
        policy = [_softmax(y, tau, lp) for y, lp in zip(ys, log_prior, strict=True)]
        best_policy = policy
        for thresh in (1e-3, 3e-2, 0.2):
            supports = [p >= thresh * p.max(axis=1, keepdims=True) for p in policy]
            key = tuple(tuple(sp.ravel()) for sp in supports)
            if key in tried:
                continue
            tried.add(key)
            tight, valid, its = _tighten(sysm, policy, Vz * sc, supports)
            total_its += its
            if not valid:
                continue
            cert, ok_c = _certify(game, spec, tight, tol)
            best_policy, best_cert = tight, cert
            if ok_c:
                bar.close()
                return _result(game, spec, tight, tol, total_its, "homotopy",
                               f"Logit homotopy (pseudo-arclength) down to tau = {tau:.2g} (relative), "
                               f"tightened to the exact stage solutions on the supports it found.", cert)
    else:
        message = "Logit homotopy: iteration budget spent"
    bar.close()
    return _result(game, spec, best_policy, tol, total_its, "homotopy",
                   f"{message} (reached tau = {tau:.2g}).",
                   best_cert)


def _tighten(
    sysm: _System, policy: list[Array], V: Array, supports: list[Mask]
) -> tuple[list[Array], bool, int]:
    """Newton on the exact equilibrium conditions with the given supports; returns the policy and whether it is
    a valid KKT point (x ≥ 0, support actions tied, no off-support action better, V = T_π V).

    Unknowns: per (agent, state) the probabilities of the support actions but the first (the first takes the
    rest, so every iterate sums to one), and every V_i(s); equations: the support actions' robust action values
    equal the first one's, and V_i = T_π V_i.
    """
    N, S, counts, sc = sysm.N, sysm.S, sysm.counts, sysm.scale
    idx = [[np.flatnonzero(supports[i][s]) for s in range(S)] for i in range(N)]
    n_free = sum(len(ix) - 1 for row in idx for ix in row)

    def unpack(z: Array) -> tuple[list[Array], Array]:
        pols, off = [], 0
        for i, a in enumerate(counts):
            x = np.zeros((S, a))
            for s in range(S):
                ix = idx[i][s]
                free = z[off:off + len(ix) - 1]
                off += len(ix) - 1
                x[s, ix[1:]] = free
                x[s, ix[0]] = 1.0 - free.sum()
            pols.append(x)
        return pols, z[off:].reshape(N, S)

    def F(z: Array) -> Array:
        pols, Vz = unpack(z)
        if any(np.any(p < 0) for p in pols):
            return np.full(z.size, np.nan)
        TV, gs = sysm.evaluate(pols, Vz * sc)
        parts = []
        for i in range(N):
            for s in range(S):
                gsup = gs[i][s, idx[i][s]] / sc
                parts.append(gsup[1:] - gsup[0])
        parts.append((Vz - TV / sc).ravel())
        return np.concatenate(parts)

    free0 = []
    for i in range(N):
        for s in range(S):
            ix = idx[i][s]
            xs = policy[i][s, ix] / policy[i][s, ix].sum()
            free0.append(xs[1:])
    z0 = np.concatenate([*free0, (V / sc).ravel()])
    assert z0.size == n_free + N * S
    z, ok, its = _newton(F, z0, 1e-7, 12, 1e-12)
    pols, Vz = unpack(z)
    if not ok or any(np.any(p < 0) for p in pols):
        return pols, False, its
    _, gs = sysm.evaluate(pols, Vz * sc)
    for i in range(N):
        best_in = np.max(np.where(supports[i], gs[i], -np.inf), axis=1)
        if np.any(np.where(~supports[i], gs[i], -np.inf) > best_in[:, None] + 1e-9 * sc):
            return pols, False, its
    return pols, True, its


_FP_ROUNDS = 10
"""Fictitious-play rounds of the pooled fallback (:func:`_tracing`; 10 certify entropy/pooled 871712 after its
tightening, ``docs/tabular.md``)."""
_FP_TIME = 15.0
"""CPU seconds of the pooled fallback (fictitious play, then its tightening; after the paths' 40 s, so the call
stays under the benchmark's 60 s)."""


def _tracing(game: Game, spec: UncertaintySpec, tol: float, max_iter: int, seed: int) -> AREResult:
    """The smoothed tracing homotopy of :mod:`tabular.tracing`, certified here as every method is. Under
    ``pooled``, where no path certifies, fictitious play of the exact robust best responses and the exact
    tightening of its average (:mod:`tabular.fictitious_play`): the pooled stage payoff is a maximum over the
    budget's multiplier of concave functions of the own mix, so a path can end at first-order points that are not
    best responses, while fictitious play's responses are global in the multiplier (``docs/tabular.md``)."""
    tr = solve_tracing(game, spec, tol=tol, max_iter=max_iter, seed=seed)
    message = tr.message
    if not tr.converged and spec.structure == "pooled" and spec.rho_int is not None:
        start = time.process_time()
        fp = fictitious_play(game, spec, _FP_ROUNDS, time_limit=0.5 * _FP_TIME)
        left = max(_FP_TIME - (time.process_time() - start), 1.0)
        tp = tighten_profile(game, spec, fp.policy, fp.responses, tol, cpu_budget=left)
        if tp.converged:
            return _result(game, spec, tp.policy, tol, tr.iterations + len(fp.gaps), "tracing",
                           f"{tr.message} Then {len(fp.gaps)} rounds of fictitious play of the exact robust best "
                           f"responses and {tp.systems} exact system(s) on their supports: certified.",
                           tp.certificate)
        message = (f"{tr.message} The pooled fallback ({len(fp.gaps)} rounds of fictitious play, {tp.systems} exact "
                   f"system(s)) did not certify either (robust exploitability {tp.certificate.total:.3g}).")
    pure = tr.converged and tr.pure_status == "pure_equilibrium"
    res = _result(game, spec, tr.policy, tol, tr.iterations, "pure_search" if pure else "tracing", message,
                  tr.certificate)
    if pure:
        return replace(res, existence="pure_equilibrium")
    if tr.pure_status == "no_pure_equilibrium":
        return replace(res, existence="mixed_equilibrium" if res.converged else "no_pure_equilibrium")
    return res


# ----------------------------------------------------------------------------------------------------
# The entry point


def solve_are(
    game: Game,
    spec: UncertaintySpec,
    method: str = "auto",
    tol: float = 1e-6,
    max_iter: int = 500,
    progress: bool = False,
    seed: int = 0,
) -> AREResult:
    """Compute an Aleatoric Robust Equilibrium of ``game`` under ``spec``, with its certificate.

    Args:
        game: the game.
        spec: the uncertainty specification (every family, structure and source switch).
        method: one of :data:`METHODS` (see the module docstring for what each guarantees).
        tol: the robust exploitability (sum over agents of the sup-norm gaps) below which the result counts as
            an ARE.
        max_iter: the method's iteration budget (homotopy: Newton iterations over all levels; tracing:
            predictor-corrector steps per path; minimax and best response: operator applications per agent;
            best-response dynamics: rounds).
        progress: show a tqdm progress bar.
        seed: the homotopy's prior: 0 for the uniform prior (the principal branch of the logit correspondence),
            k > 0 for a Dirichlet(1) prior drawn from ``numpy.random.default_rng(k)``; a different prior follows
            a different path and may select a different equilibrium. Results are deterministic given the seed.

    Returns:
        :class:`AREResult`; ``converged`` False (with the certificate and a message) when tol is not reached.

    Raises:
        ValueError: an unknown method, a method that does not apply (minimax on a non-zero-sum game), or a bad
            tolerance or budget.
    """
    if not isinstance(game, Game):
        raise ValueError(f"game: must be an are_ref.Game, got {type(game).__name__}")
    if not isinstance(spec, UncertaintySpec):
        raise ValueError(f"spec: must be an UncertaintySpec, got {type(spec).__name__}")
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: expected one of {', '.join(METHODS)}")
    if not (isinstance(tol, int | float) and math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol: must be a positive number, got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"max_iter: must be an integer >= 1, got {max_iter!r}")
    own_special = spec.perturb_own and spec.interaction_on and spec.structure in ("rectangular", "pooled")
    if method == "auto":
        if game.n_agents == 1 and not own_special:
            method = "best_response"
        elif own_special:
            # where the family puts the perturb_own optimum: the uniform x is a best response to any play
            # (entropy), or best responses are pure (kl)
            uniform = spec.set_family.perturb_own_optimum == "uniform"
            method = "uniform" if uniform else "pure_search"
        elif is_zero_sum(game):
            res = _minimax(game, spec, tol, max_iter, progress)
            if res.converged:
                return res
            hom = (_tracing(game, spec, tol, max_iter, seed) if tracing_applies(game, spec)
                   else _homotopy(game, spec, tol, max_iter, progress, seed))
            if hom.converged or hom.exploitability.total <= res.exploitability.total:
                return AREResult(policy=hom.policy, values=hom.values, exploitability=hom.exploitability,
                                 iterations=res.iterations + hom.iterations, method=hom.method,
                                 converged=hom.converged,
                                 message=f"minimax was not an ARE here "
                                         f"(exploitability {res.exploitability.total:.3g}); {hom.message}")
            return res
        else:
            method = "tracing" if tracing_applies(game, spec) else "homotopy"
    if method == "tracing":
        if not tracing_applies(game, spec):
            raise ValueError("method 'tracing' needs N >= 2, perturb_own off and a rectangular or pooled stage "
                             f"(got N = {game.n_agents}, {spec.label()})")
        return _tracing(game, spec, tol, max_iter, seed)
    if method == "best_response":
        if game.n_agents != 1:
            raise ValueError(f"method 'best_response' needs a one-agent game, got N = {game.n_agents}")
        return _best_response_method(game, spec, tol, max_iter)
    if method == "minimax":
        if not is_zero_sum(game):
            raise ValueError("method 'minimax' needs a two-agent zero-sum game (rewards[1] = -rewards[0])")
        return _minimax(game, spec, tol, max_iter, progress)
    if method == "uniform":
        return _uniform_method(game, spec, tol)
    if method == "best_response_dynamics":
        return _br_dynamics(game, spec, tol, max_iter, progress)
    if method == "pure_search":
        ps = pure_search(game, spec, tol=tol, seed=seed)
        return replace(_result(game, spec, ps.policy, tol, ps.rounds, "pure_search", ps.message, ps.certificate),
                       existence=ps.status)
    if game.n_agents == 1:
        return _best_response_method(game, spec, tol, max_iter)
    return _homotopy(game, spec, tol, max_iter, progress, seed)
