r"""A smoothed tracing homotopy for AREs of general-sum robust Markov games (Def. 3.5, Eq. 13; issue 18).

For agent i at state s, with V_i its robust value and ν_i(s) = π_{−i}(· | s), the stage problem of Eq. 13 is

.. math::  \max_{x \in \Delta(A_i)} f_i(x), \qquad f_i(x) = \min_{q \in U(\nu_i(s), \rho_{int})} x^\top M_i(s)\, q,

with M_i(s) = Q̲_i(s) = R_i + γ min_{p ∈ U(P_ab, ρ_env)} p·V_i (``rectangular``, Eq. 9) or M_i(s) = Φ_i(s; λ)
with the pooled budget multiplier λ (``pooled``; :mod:`are_ref.bellman`). π is an ARE iff V_i = T_{π_i} V_i and
x_i = π_i(s) maximises f_i at every (i, s). Both U families are KL balls around a base m (``kl``: m = ν; ``entropy``:
m = uniform, radius ρ + KL(ν ‖ u)), so nature's answer is the Gibbs tilt q ∝ m e^{−c/λ}, c = M_iᵀ x, with λ the
multiplier of the divergence constraint, λ = 0 (a vertex or face of the simplex: the LP regime) where the ball
contains the minimising vertex. The exact best response is therefore non-smooth twice over: the agents' argmax
(supports) and nature's corners (λ = 0, ties in c). The earlier logit homotopy smoothed only the first and stalled
on the second.

**The smoothed game.** At temperature τ > 0 (relative to the value scale sc = 1 + ΔR/(1 − γ)) both players of each
stage are smoothed by entropy, as in the logarithmic/logit tracing procedure (Harsanyi 1975; Herings & Peeters
2004; the QRE homotopy of McKelvey & Palfrey 1995 and of ``sgamesolver``, Eibelshäuser & Poensgen 2023):

.. math::  q_\tau(c) = \arg\min_{q \in U} \; c \cdot q + \tau\, \mathrm{KL}(q \| m)
           \;=\; m\, e^{-c/t} / Z, \quad t = \max(\tau, \lambda(c)),

(Nesterov 2005 smoothing of f_i: f_{i,τ}(x) = min_U xᵀMq + τ KL(q ‖ m) is concave and differentiable, with gradient
g = M q_τ by Danskin's theorem; the closed form holds because KL(p_t ‖ m) decreases in t, so the constraint
binds iff its own multiplier λ exceeds τ), and the agent answers with the logit response x ∝ prior · e^{g/τ}.
The smoothed equilibrium is the solution of the square system, per (i, s),

.. math::  y_i = (g_{i,a} - g_{i,0})_{a \ge 1} / sc, \quad x_i = \mathrm{softmax}(y_i / \tau), \quad
           V_i = x_i^\top M_i q_\tau + \tau\, \mathrm{KL}(q_\tau \| m) \;[- \lambda \rho_{env}], \quad
           [\text{pooled: } x_i^\top d_i(\lambda_i)\, q_\tau = \rho_{env}],

with the pooled multiplier λ maximising the concave dual G(x, λ) over λ ≥ 0: the complementarity of λ ≥ 0 and
b(λ) = log(ρ_env / spent(λ)) ≥ 0 (spent = xᵀ d(λ) q, d = ∂Φ/∂λ, nonincreasing in λ) in Robinson's normal-map form
b(λ(θ)) + min(θ, 0) = 0 with λ = sc (e^θ − 1)⁺: continuous through the switch between a binding and a slack budget,
and nearly linear in θ for large λ (spent ≈ C λ⁻²). The environment rows are smoothed the same way (rectangular:
min_{p ∈ U(P_ab)} γ p·V + τ KL(p ‖ m); pooled: Φ at temperature λ + τ). No corner is left: q_τ is continuous in
(x, V) everywhere and smooth except on the surface λ(c) = τ, where only its derivative jumps. The path
(y, V, θ, log τ) is followed by pseudo-arclength continuation (predictor along the Jacobian's null vector,
Newton–Broyden corrector), from τ = 10 (π ≈ the prior) down. Its limit points as τ → 0 are AREs:
f_{i,τ} → f_i uniformly (|f_{i,τ} − f_i| ≤ τ r), and the logit response's entropy gap is at most τ log A_i.

**Tightening.** Every point below τ = 0.3 is *tightened*: the supports of x_i(s), nature's regime at (i, s)
(binding: λ(c) > τ, q is the exact tilt, a smooth function of (c, ν); slack: q is a mix on the face read off
q_τ, its own unknowns) are read off the point, and Newton's method solves the exact saddle-point conditions on
them: g equal on the agent's support, c = Mᵀx equal on nature's face, V_i = value, the pooled λ condition. A
solution with x ≥ 0, q ≥ 0, q ∈ U on slack faces, no off-support action better and no cheaper column for nature
is a stage saddle point at every (i, s), and it is passed to :func:`tabular.exploitability.robust_exploitability`,
which alone decides (computed from scratch, independently of this module). A tightened solution that is not a saddle
point is repaired (supports and faces pivoted, as in an active-set method) up to four times; path points below
τ = 1e-6, and the last point of a path that ends below τ = 1e-3, are also certified as they are. Under ``pooled``
the exact systems' budget rows are started at their own exact roots (the path's θ carries the smoothed rows' b(0))
and solved exactly again where Newton's method stalls on them alone (a budget binding at a tiny λ makes its row
steep); a near-solution (residual < 1e-3) still goes to the check and the certificate. For ``kl`` the pure AREs
are decided by the certified pure enumeration (:func:`pure_reduction_spec`) after the first path.

**Pooled is not concave in the agent's own mix.** At fixed nature q the pooled stage payoff
max_λ xᵀΦ(λ)q − λρ_env is a maximum of functions linear in x, hence convex: where nature has no room (kl with the
others pure at s, or a small ρ_int) the best response is pure, and a mixed x meeting the first-order conditions
this module solves (x optimal against Φ(λ*), λ* optimal for x) is a best response only where every support
action's own budget optimum is at the same λ* (or λ* = 0). The path then tracks stationary points that need not
be equilibria; the certificate's exact branch-and-bound best response tells them apart (``docs/tabular.md``).

**Guarantees.** None beyond the certificate: computing a general-sum equilibrium is PPAD-hard, and the path can in
principle turn back or be lost (the result then says so, with the best certified candidate). The first-order
conditions above are sufficient for robust best responses where x ↦ T_x V is concave (``rectangular``); for
``pooled`` the certificate's exact branch-and-bound best response checks them. Jacobians are forward differences
coloured by the system's sparsity (x_j(s) and λ_i(s) reach only state s, V_i only agent i's rows), so one costs
Σ_i (A_i − 1) + S + 2 system evaluations instead of one per unknown.

Applies to two or more agents, the ``rectangular`` and ``pooled`` structures (and ``sequential`` where one source
is off, which is rectangular), ``perturb_own`` off.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from are_ref.game import Game
from are_ref.spec import UncertaintySpec
from are_ref.worst_case import in_set
from tabular.continuation import coloured_jacobian, newton, pattern, tangent
from tabular.exploitability import ExploitabilityResult, robust_exploitability
from tabular.pure_enumeration import check_pure_reduction, enumerate_pure, one_hot
from tabular.tracing_model import TracingModel, lam_of, pooled_multipliers

__all__ = ["TracingResult", "pure_reduction_spec", "tracing_applies", "solve_tracing"]

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

_TAU_START = 10.0
_TAU_TIGHTEN = 0.3
_TAU_END = 1e-9
_THRESHOLDS = (1e-3, 3e-2, 0.2, 1e-6)  # 1e-6 last: at moderate τ it keeps weights the path is still driving to 0
_RCOND = 1e-9  # the exact systems' Newton steps: minimum-norm least squares (non-isolated solutions)
_REPAIRS = 4  # active-set pivots per tightening
_FLIPS = 1  # configurations at most this many flips from a read-off one are tried where Newton fails
_ATTEMPTS = 8  # exact systems solved per tightening
_TAU_FLIPS = 1e-3  # the flip search runs on path points below this τ only
_LOOSE = 1e-3  # an exact system's residual below which its unconverged solution still goes to the check
_BISECT_FINE = 70  # bisection steps of the budget rows' polish (θ to ~1e-19: the rows can be steep)
_RETRY = 0.1  # a configuration whose exact system failed is started again once τ is this factor smaller
_NEAR = 0.5  # a tightened point whose violations are below _NEAR · tol (1 − γ) is certified as it is
_CORRECTOR_TOL = 1e-9
_TAU_DIRECT = 1e-6  # path points below this τ (one per decade) are also certified as they are
_TAU_OFFER = 1e-3  # a path ending below this τ has its last point certified as it is
_FIRST_PATH = 0.5  # with the pure enumeration to follow (kl), the first path gets this share of the time budget
_PURE_LIMIT = 100_000  # the enumeration runs where the non-pivot agents have at most this many pure profiles


@dataclass(frozen=True)
class TracingResult:
    """The outcome of :func:`solve_tracing`.

    Attributes
    ----------
    policy : list of N float64 arrays (S, A_i)
        The certified equilibrium, or the best candidate found (least certified exploitability; else the last
        point of the path).
    certificate : ExploitabilityResult | None
        ``robust_exploitability`` of ``policy`` (None when no candidate was ever certified: the caller
        certifies).
    converged : bool
        The certificate is certified and its total ≤ tol.
    iterations : int
        Newton iterations (starts, correctors and tightenings) over all paths.
    paths : int
        Paths followed (the uniform prior first, then seeded priors while time is left).
    message : str
        What happened, in one sentence.
    pure_status : str
        The pure enumeration's outcome (:func:`tabular.pure_enumeration.enumerate_pure`, run for the kl family
        after the first path fails, see :func:`solve_tracing`): "pure_equilibrium" (``policy`` is the certified
        pure ARE it found), "no_pure_equilibrium" (certified: no pure profile is an ARE), "undecided",
        "too_large"; "" where it did not run.
    """

    policy: list[Array]
    certificate: ExploitabilityResult | None
    converged: bool
    iterations: int
    paths: int
    message: str
    pure_status: str = ""


def pure_reduction_spec(spec: UncertaintySpec) -> UncertaintySpec | None:
    """The ``perturb_own`` spec whose pure-profile reduction (:mod:`tabular.pure_enumeration`) also decides the
    pure AREs of ``spec`` (perturb_own off), or None where it does not apply.

    With the kl family and perturb_own off, at a pure profile agent i's interaction ball is the KL ball around the
    others' point mass δ_b, which is {δ_b}: nature has no interaction room, as with perturb_own (ball around
    δ_(a,b)). A pure deviation e_a leaves it none either, and the pooled budget on the one row δ_(a,b) is that
    row's rectangular ball, so V_i^π and the pure deviations' values are the reduced game's. A mixed deviation x
    is no better than the best pure one: with q = δ_b fixed the stage payoff is xᵀQ̲(s)δ_b (rectangular, linear
    in x) or max_λ Σ_a x_a Φ_ab(λ) − λρ_env (pooled, a maximum of functions linear in x: convex). So a pure
    profile's robust exploitability is the same under both specs, and the reduced game's pure equilibria are the
    pure AREs of ``spec`` (tested in ``tests/test_pooled_endgame.py``)."""
    if spec.perturb_own or not spec.interaction_on or not spec.set_family.base_is_nominal:
        return None
    if spec.structure not in ("rectangular", "pooled"):
        return None
    on = replace(spec, perturb_own=True)
    try:
        check_pure_reduction(on)
    except ValueError:
        return None
    return on


def tracing_applies(game: Game, spec: UncertaintySpec) -> bool:
    """True where :func:`solve_tracing` solves the right conditions: N ≥ 2, ``perturb_own`` off (or the
    interaction off), and a structure whose stage is the rectangular or pooled max-min."""
    if game.n_agents < 2:
        return False
    if spec.perturb_own and spec.interaction_on:
        return False
    both = spec.interaction_on and spec.environment_on
    return not (spec.structure == "sequential" and both)


# ----------------------------------------------------------------------------------------------------
# The smoothed system


class _Smoothed:
    """The smoothed equilibrium system H(z, log τ) = 0 (module docstring); z = (y, V/sc[, λ/sc])."""

    def __init__(self, model: TracingModel, log_prior: list[Array]) -> None:
        self.m = model
        self.log_prior = log_prior
        N, S, counts = model.N, model.S, model.counts
        # unknown layout: per state s, per agent i: y_i(s, 1..k_i−1) then λ_i(s) (pooled); then V (N, S)
        local_states: list[int] = []
        self.y_idx: list[IntArray] = []  # per agent (S, k−1) indices into z
        self.lam_idx = np.full((N, S), -1, dtype=np.intp)
        y_idx = [np.zeros((S, a - 1), dtype=np.intp) for a in counts]
        pos = 0
        for s in range(S):
            for i in range(N):
                y_idx[i][s] = np.arange(pos, pos + counts[i] - 1)
                pos += counts[i] - 1
                local_states += [s] * (counts[i] - 1)
                if model.pooled:
                    self.lam_idx[i, s] = pos
                    pos += 1
                    local_states.append(s)
        self.y_idx = y_idx
        self.V_idx = pos + np.arange(N * S).reshape(N, S)
        self.D = pos + N * S
        # residual rows in the same order as the unknowns (row of y_i(s, a) is (i, s), ...)
        row_state, row_agent = [], []
        for s in range(S):
            for i in range(N):
                n_rows = counts[i] - 1 + (1 if model.pooled else 0)
                row_state += [s] * n_rows
                row_agent += [i] * n_rows
        for i in range(N):
            row_state += list(range(S))
            row_agent += [i] * S
        # local columns: those before pos, the agent of each for rows only
        self.pattern = pattern(local_states, [i for i in range(N) for _ in range(S)],
                                [s for _ in range(N) for s in range(S)], row_state, row_agent)

    def policy(self, z: Array, tau: float) -> list[Array]:
        out = []
        for i in range(self.m.N):
            y = z[self.y_idx[i]]
            a = np.concatenate([np.zeros((y.shape[0], 1)), y], axis=1) / tau + self.log_prior[i]
            a -= a.max(axis=1, keepdims=True)
            e = np.exp(a)
            out.append(e / e.sum(axis=1, keepdims=True))
        return out

    def parts(self, z: Array, tau: float) -> tuple[list[Array], list[Array], list[Array], list[Array], list[Array],
                                                   list[Array], list[Array]]:
        """Policy, M, d, q, KL, nature's exact λ(c), and g for every agent at (z, τ)."""
        m = self.m
        pol = self.policy(z, tau)
        V = z[self.V_idx] * m.sc
        Ms, ds, cs, nus = [], [], [], []
        for i in range(m.N):
            # pooled: the environment rows at temperature λ + τ (the smoothing min_p γp·V + (λ + τ) d(p), which
            # removes the corner λ = 0 where nature may move every row to the cheapest state)
            lam = lam_of(z[self.lam_idx[i]], m.sc) + tau * m.sc if m.pooled else None
            M, d = m.stage_matrix(i, V[i], lam, tau * m.sc)
            Ms.append(M)
            ds.append(d if d is not None else np.zeros(0))
            cs.append(np.einsum("sab,sa->sb", M, pol[i]))
            nus.append(m.views[i].joint_other(pol))
        nat = m.nature_many(cs, nus, tau * m.sc)
        qs = [n_[0] for n_ in nat]
        Ds = [n_[1] for n_ in nat]
        lams = [n_[2] for n_ in nat]
        gs = [np.einsum("sab,sb->sa", M, q) for M, q in zip(Ms, qs, strict=True)]
        return pol, Ms, ds, qs, Ds, lams, gs

    def H(self, w: Array) -> Array:
        """The residual at w = (z, log τ); NaN where it is undefined (Newton's line search then backs off)."""
        if not np.all(np.isfinite(w)) or not -32.0 < w[-1] < 50.0:  # τ within (1e-14, e^50)
            return np.full(self.D, np.nan)
        try:
            return self._H(w)
        except ValueError:  # a non-finite cost from an overshooting iterate, refused by worst_case
            return np.full(self.D, np.nan)

    def _H(self, w: Array) -> Array:
        tau = math.exp(float(w[-1]))
        z = w[:-1]
        m = self.m
        pol, Ms, ds, qs, Ds, _, gs = self.parts(z, tau)
        out = np.empty(self.D)
        if m.pooled:
            spent = [np.einsum("sa,sab,sb->s", pol[i], ds[i], qs[i]) for i in range(m.N)]
            lam_rows = pooled_multipliers(m, z[self.lam_idx], spent)
        for i in range(m.N):
            g = gs[i] / m.sc
            out[self.y_idx[i]] = z[self.y_idx[i]] - (g[:, 1:] - g[:, :1])
            val = np.sum(pol[i] * gs[i], axis=1) + tau * m.sc * Ds[i]
            if m.pooled:
                out[self.lam_idx[i]] = lam_rows[i]
                val = val - lam_of(z[self.lam_idx[i]], m.sc) * m.rho_env
            out[self.V_idx[i]] = z[self.V_idx[i]] - val / m.sc
        return out

    def solve_lambda(self, z: Array, tau: float) -> None:
        """Set the pooled θ entries of z to the roots of their equations at z's policy and values (bisection in θ
        over [0, log 1e6], vectorised over states: the budget spent is nonincreasing in λ; θ = −b(0) where λ = 0
        leaves the budget slack): the start of Newton's method."""
        m = self.m
        pol = self.policy(z, tau)
        V = z[self.V_idx] * m.sc
        nus = [m.views[i].joint_other(pol) for i in range(m.N)]
        lo = np.zeros((m.N, m.S))
        hi = np.full((m.N, m.S), math.log(1e6))

        def spent(theta: Array) -> Array:
            out = np.empty((m.N, m.S))
            cs, ds = [], []
            for i in range(m.N):
                M, d = m.stage_matrix(i, V[i], lam_of(theta[i], m.sc) + tau * m.sc)
                assert d is not None
                cs.append(np.einsum("sab,sa->sb", M, pol[i]))
                ds.append(d)
            nat = m.nature_many(cs, nus, tau * m.sc, "bisect")
            for i in range(m.N):
                out[i] = np.einsum("sa,sab,sb->s", pol[i], ds[i], nat[i][0])
            return out

        spent0 = spent(lo)
        slack = spent0 <= m.rho_env
        for _ in range(45):
            mid = 0.5 * (lo + hi)
            above = spent(mid) > m.rho_env
            lo = np.where(above, mid, lo)
            hi = np.where(above, hi, mid)
        b0 = np.log(m.rho_env / np.maximum(spent0, 1e-300))
        z[self.lam_idx] = np.where(slack, -b0, 0.5 * (lo + hi))

    def steps(self, w: Array) -> Array:
        tau = math.exp(float(w[-1]))
        h = 1e-7 * np.maximum(1.0, np.abs(w))
        for i in range(self.m.N):
            h[self.y_idx[i]] = 1e-7 * min(1.0, max(tau, 1e-6))
        h[-1] = 1e-7
        return h

    def jac(self, w: Array, Hw: Array) -> Array:
        J, _ = coloured_jacobian(self.H, w, Hw, self.pattern, self.steps(w))
        return J


# ----------------------------------------------------------------------------------------------------
# Tightening: the exact conditions on given supports and nature regimes


class _Exact:
    """The exact saddle-point conditions on the supports σ_i(s) and nature's slack faces ς_i(s)."""

    def __init__(self, model: TracingModel, supports: list[NDArray[np.bool_]], faces: list[NDArray[np.bool_] | None]):
        self.m = model
        N, S = model.N, model.S
        self.sup = [[np.flatnonzero(supports[i][s]) for s in range(S)] for i in range(N)]
        self.face: list[list[IntArray | None]] = []
        for i in range(N):
            fi = faces[i]
            self.face.append([None if fi is None or not fi[s].any() else np.flatnonzero(fi[s]) for s in range(S)])
        local_states: list[int] = []
        row_state: list[int] = []
        row_agent: list[int] = []
        self.x_idx: list[list[IntArray]] = [[np.zeros(0, dtype=np.intp)] * S for _ in range(N)]
        self.q_idx: list[list[IntArray]] = [[np.zeros(0, dtype=np.intp)] * S for _ in range(N)]
        self.lam_idx = np.full((N, S), -1, dtype=np.intp)
        pos = 0
        for s in range(S):
            for i in range(N):
                nx = len(self.sup[i][s]) - 1
                self.x_idx[i][s] = np.arange(pos, pos + nx)
                pos += nx
                f = self.face[i][s]
                nq = 0 if f is None else len(f) - 1
                self.q_idx[i][s] = np.arange(pos, pos + nq)
                pos += nq
                n_loc = nx + nq
                if model.pooled:
                    self.lam_idx[i, s] = pos
                    pos += 1
                    n_loc += 1
                local_states += [s] * n_loc
                row_state += [s] * n_loc
                row_agent += [i] * n_loc
        self.V_idx = pos + np.arange(N * S).reshape(N, S)
        for i in range(N):
            row_state += list(range(S))
            row_agent += [i] * S
        self.D = pos + N * S
        self.pattern = pattern(local_states, [i for i in range(N) for _ in range(S)],
                                [s for _ in range(N) for s in range(S)], row_state, row_agent)

    def pack(self, pol: list[Array], qs: list[Array], V: Array, lam: Array | None) -> Array:
        z = np.zeros(self.D)
        for i in range(self.m.N):
            for s in range(self.m.S):
                ix = self.sup[i][s]
                xs = pol[i][s, ix] / pol[i][s, ix].sum()
                z[self.x_idx[i][s]] = xs[1:]
                f = self.face[i][s]
                if f is not None:
                    qf = qs[i][s, f] / max(qs[i][s, f].sum(), 1e-300)
                    z[self.q_idx[i][s]] = qf[1:]
                if self.m.pooled and lam is not None:
                    z[self.lam_idx[i, s]] = lam[i, s]
        z[self.V_idx] = V
        return z

    def policy(self, z: Array) -> list[Array]:
        out = []
        for i, a in enumerate(self.m.counts):
            x = np.zeros((self.m.S, a))
            for s in range(self.m.S):
                ix = self.sup[i][s]
                free = z[self.x_idx[i][s]]
                x[s, ix[1:]] = free
                x[s, ix[0]] = 1.0 - free.sum()
            out.append(x)
        return out

    def parts(self, z: Array) -> tuple[list[Array], list[Array], list[Array], list[Array], list[Array]]:
        """Policy, M, d, q and g at z (nature: the exact tilt where binding, the face mix where slack)."""
        m = self.m
        pol = self.policy(z)
        V = z[self.V_idx] * m.sc
        Ms, ds, cs, nus = [], [], [], []
        for i in range(m.N):
            lam = lam_of(z[self.lam_idx[i]], m.sc) if m.pooled else None
            M, d = m.stage_matrix(i, V[i], lam)
            nu = np.clip(m.views[i].joint_other(pol), 0.0, None)
            Ms.append(M)
            ds.append(d if d is not None else np.zeros(0))
            cs.append(np.einsum("sab,sa->sb", M, pol[i]))
            nus.append(nu / nu.sum(axis=1, keepdims=True))
        qs = [np.array(n_[0]) for n_ in m.nature_many(cs, nus, 0.0)]
        for i in range(m.N):
            for s in range(m.S):
                f = self.face[i][s]
                if f is not None:
                    free = z[self.q_idx[i][s]]
                    qs[i][s] = 0.0
                    qs[i][s, f[1:]] = free
                    qs[i][s, f[0]] = 1.0 - free.sum()
        gs = [np.einsum("sab,sb->sa", M, q) for M, q in zip(Ms, qs, strict=True)]
        return pol, Ms, ds, qs, gs

    def F(self, z: Array) -> Array:
        """The residual at z; NaN where it is undefined (Newton's line search then backs off)."""
        if not np.all(np.isfinite(z)):
            return np.full(self.D, np.nan)
        try:
            return self._F(z)
        except ValueError:  # a non-finite cost from an overshooting iterate, refused by worst_case
            return np.full(self.D, np.nan)

    def _F(self, z: Array) -> Array:
        m = self.m
        if any(np.any(p < -0.5) for p in self.policy(z)):  # negative weights are repaired by check()
            return np.full(self.D, np.nan)
        pol, Ms, ds, qs, gs = self.parts(z)
        out = np.empty(self.D)
        if m.pooled:
            spent = [np.einsum("sa,sab,sb->s", pol[i], ds[i], qs[i]) for i in range(m.N)]
            nus = []
            for i in range(m.N):
                nu = np.clip(m.views[i].joint_other(pol), 0.0, None)
                nus.append(nu / nu.sum(axis=1, keepdims=True))
            lam_rows = pooled_multipliers(m, z[self.lam_idx], spent)
        for i in range(m.N):
            g = gs[i] / m.sc
            c = np.einsum("sab,sa->sb", Ms[i], pol[i]) / m.sc
            for s in range(m.S):
                ix = self.sup[i][s]
                out[self.x_idx[i][s]] = g[s, ix[1:]] - g[s, ix[0]]
                f = self.face[i][s]
                if f is not None:
                    out[self.q_idx[i][s]] = c[s, f[1:]] - c[s, f[0]]
            val = np.sum(pol[i] * gs[i], axis=1)
            if m.pooled:
                out[self.lam_idx[i]] = lam_rows[i]
                val = val - lam_of(z[self.lam_idx[i]], m.sc) * m.rho_env
            out[self.V_idx[i]] = z[self.V_idx[i]] - val / m.sc
        return out

    def jac(self, z: Array, Fz: Array) -> Array:
        h = 1e-7 * np.maximum(1.0, np.abs(z))
        J, _ = coloured_jacobian(self.F, z, Fz, self.pattern, h)
        return J

    def solve_lambda(self, z: Array, iters: int = 40) -> Array:
        """z with every pooled θ_i(s) set to the root of its own (exact) budget equation at z's policy, values and
        faces: bisection on θ ∈ [−40, log 1e6], all (i, s) at once, since the row b(λ(θ)) + min(θ, 0) depends on
        θ_i(s) alone and is nondecreasing in it (spent is nonincreasing in λ). The path's θ is a poor start for
        the exact system: the path's environment rows sit at temperature λ + τ sc, so where its budget is slack
        (θ = −b(0) < 0) its b(0) is that of the smoothed rows, far from the exact one (the budget rows then
        dominated the exact systems' residuals, ≈ 1.8 against ≈ 4e-3 for the others, on kl/pooled 409380)."""
        idx = self.lam_idx.ravel()
        lo = np.full(idx.size, -40.0)
        hi = np.full(idx.size, math.log(1e6))
        w = z.copy()

        def rows(theta: Array) -> Array:
            w[idx] = theta
            return self.F(w)[idx]

        if not np.all(np.isfinite(rows(lo))) or not np.all(np.isfinite(rows(hi))):
            return z
        for _ in range(iters):
            mid = 0.5 * (lo + hi)
            r = rows(mid)
            if not np.all(np.isfinite(r)):
                return z
            lo = np.where(r < 0.0, mid, lo)
            hi = np.where(r < 0.0, hi, mid)
        out = z.copy()
        out[idx] = 0.5 * (lo + hi)
        return out

    def check(self, z: Array) -> tuple[list[Array], bool, list[NDArray[np.bool_]], list[NDArray[np.bool_] | None],
                                      float]:
        """Whether z is a stage saddle point at every (i, s) (see the module docstring), the policy at z, and the
        supports and faces repaired where it is not (one pivot per offending (i, s), as in an active-set method:
        a negative weight leaves its support, the best improving action or the cheapest outside column joins, a
        face whose mix leaves the ball becomes binding), and the largest violation in value units (an improving
        action's gain, a cheaper column's saving, a negative weight times sc; inf where a face's mix leaves the
        ball)."""
        m = self.m
        raw, Ms, _, qs, gs = self.parts(z)
        pol = [np.clip(p, 0.0, None) / np.clip(p, 0.0, None).sum(axis=1, keepdims=True) for p in raw]
        atol = 1e-9 * m.sc
        sup = [np.zeros((m.S, a), dtype=bool) for a in m.counts]
        faces: list[NDArray[np.bool_] | None] = []
        ok = True
        worst = 0.0
        for i in range(m.N):
            for s in range(m.S):
                sup[i][s, self.sup[i][s]] = True
            fc = None if m.rho_int is None else np.zeros((m.S, m.n_other[i]), dtype=bool)
            if fc is not None:
                for s in range(m.S):
                    f = self.face[i][s]
                    if f is not None:
                        fc[s, f] = True
            faces.append(fc)
        for i in range(m.N):
            g = gs[i]
            v = np.sum(pol[i] * g, axis=1)
            nu = m.views[i].joint_other(pol)
            c = np.einsum("sab,sa->sb", Ms[i], pol[i])
            for s in range(m.S):
                x = raw[i][s]
                if np.any(x < -1e-10):
                    ok = False
                    worst = max(worst, -float(np.min(x)) * m.sc)
                    if sup[i][s].sum() > 1:
                        sup[i][s, int(np.argmin(x))] = False
                    continue
                gain = np.where(sup[i][s], -np.inf, g[s] - v[s])
                if np.max(gain) > atol:
                    ok = False
                    worst = max(worst, float(np.max(gain)))
                    sup[i][s, int(np.argmax(gain))] = True
                f = self.face[i][s]
                fc = faces[i]
                if f is None or fc is None:
                    continue
                q = qs[i][s]
                if np.any(q < -1e-10):
                    ok = False
                    worst = max(worst, -float(np.min(q)) * m.sc)
                    if fc[s].sum() > 1:
                        fc[s, int(np.argmin(np.where(fc[s], q, np.inf)))] = False
                    continue
                qc = np.clip(q, 0.0, None)
                assert m.rho_int is not None
                if not bool(in_set(qc, nu[s], m.rho_int, m.spec.family, atol=1e-9)):
                    ok = False
                    worst = math.inf
                    fc[s] = False  # the face's mix leaves the ball: nature's constraint binds here
                    continue
                mb = m.base(nu[s:s + 1])[0] > 0
                cheaper = np.where(mb & ~fc[s], c[s] - float(c[s] @ qc), np.inf)
                if np.min(cheaper) < -atol:
                    ok = False
                    worst = max(worst, -float(np.min(cheaper)))
                    fc[s, int(np.argmin(cheaper))] = True
        return pol, ok, sup, faces, worst


# ----------------------------------------------------------------------------------------------------
# The solver


def _certify(game: Game, spec: UncertaintySpec, policy: list[Array], tol: float) -> tuple[ExploitabilityResult, bool]:
    # ε = tol/100: the certificate's accuracy stays a small fraction of tol, and the pooled best response (a branch
    # and bound whose inner tolerance has a floor) still meets its stopping rule, which ε = 1e-8 can ask it not to
    cert = robust_exploitability(game, policy, spec, eps=0.01 * tol, tol=min(1e-10, 0.01 * tol))
    return cert, bool(cert.certified and cert.total <= tol)


class _Search:
    """Book-keeping shared by the paths of one call: the best certified candidate, the tried keys, the clock."""

    def __init__(self, game: Game, spec: UncertaintySpec, tol: float, deadline: float) -> None:
        self.game, self.spec, self.tol, self.deadline = game, spec, tol, deadline
        self.best: tuple[list[Array], ExploitabilityResult] | None = None
        self.tried: dict[bytes, float] = {}  # configuration -> the smallest τ its exact system was started from
        self.iterations = 0
        self.certificates = 0
        self.flip_tau = _TAU_FLIPS

    def offer(self, policy: list[Array]) -> bool:
        cert, ok = _certify(self.game, self.spec, policy, self.tol)
        self.certificates += 1
        if self.best is None or cert.total < self.best[1].total:
            self.best = (policy, cert)
        return ok


def _faces(model: TracingModel, sm: _Smoothed, z: Array, tau: float, supports: list[NDArray[np.bool_]],
           qs0: list[Array], lams: list[Array], thr: float) -> list[NDArray[np.bool_] | None]:
    """Nature's slack faces for the exact system on ``supports``: nature's regime is classified by the exact problem
    at the *snapped* profile (off-support weights set to 0) as well as by the path's multiplier. Under ``kl`` the ball
    around ν is discontinuous at the simplex's boundary: a weight e^{−Δ/τ} on the path is in the base's support
    and makes nature's constraint bind there (the tilt toward that column), while at the snapped ν the ball holds
    the cheapest vertex and nature is slack (its answer a vertex or a face mix, which the exact system needs as
    its own unknowns). The face is read off q_τ (weights ≥ thr · max) on the snapped base's support, with the
    exact argmin always in it."""
    if model.rho_int is None:
        return [None] * model.N
    pol = [np.where(sp, p, 0.0) for sp, p in zip(supports, sm.policy(z, tau), strict=True)]
    pol = [p / p.sum(axis=1, keepdims=True) for p in pol]
    V = z[sm.V_idx] * model.sc
    cs, nus = [], []
    for i in range(model.N):
        lam = lam_of(z[sm.lam_idx[i]], model.sc) if model.pooled else None
        M, _ = model.stage_matrix(i, V[i], lam)
        cs.append(np.einsum("sab,sa->sb", M, pol[i]))
        nus.append(model.views[i].joint_other(pol))
    exact = model.nature_many(cs, nus, 0.0, "classify")
    faces: list[NDArray[np.bool_] | None] = []
    for i in range(model.N):
        exact_slack = exact[i][2] <= 0.0
        mb = model.base(nus[i]) > 0
        q = np.where(mb, qs0[i], 0.0)
        face = (q >= thr * q.max(axis=1, keepdims=True)) & mb
        face |= exact_slack[:, None] & (exact[i][0] >= 0.5 * exact[i][0].max(axis=1, keepdims=True))  # its argmin
        # slack where the exact problem says so, or where the path's multiplier is below τ (a small λ > 0 that
        # the exact system's check turns binding again if the face's mix leaves the ball)
        faces.append(face & (exact_slack | (lams[i] <= 0.0))[:, None])
    return faces


def _neighbours(pol: list[Array], qs: list[Array], supports: list[NDArray[np.bool_]],
                faces: list[NDArray[np.bool_] | None]) -> list[tuple[list[NDArray[np.bool_]],
                                                                 list[NDArray[np.bool_] | None]]]:
    """The configurations one flip away from (supports, faces), most plausible first: at one (i, s), the support's
    lightest action leaves (a weight the path drives to 0 only slowly, e.g. where nature exploits an opponent's
    vanishing weight under ``kl``), or the heaviest action outside joins; or the lightest column of a slack face
    leaves. Ordered by the weight of the flipped entry (small weights leaving, large weights joining first)."""
    out: list[tuple[float, list[NDArray[np.bool_]], list[NDArray[np.bool_] | None]]] = []
    for i, (p, sp) in enumerate(zip(pol, supports, strict=True)):
        for st in range(p.shape[0]):
            on = np.flatnonzero(sp[st])
            if on.size > 1:
                a = int(on[np.argmin(p[st, on])])
                new = [x.copy() for x in supports]
                new[i][st, a] = False
                out.append((float(p[st, a] / p[st].max()), new, faces))
            off = np.flatnonzero(~sp[st])
            if off.size:
                a = int(off[np.argmax(p[st, off])])
                new = [x.copy() for x in supports]
                new[i][st, a] = True
                out.append((1.0 - float(p[st, a] / p[st].max()), new, faces))
    for i, f in enumerate(faces):
        if f is None:
            continue
        for st in range(f.shape[0]):
            on = np.flatnonzero(f[st])
            if on.size > 1:
                b = int(on[np.argmin(qs[i][st, on])])
                newf = list(faces)
                fi = f.copy()
                fi[st, b] = False
                newf[i] = fi
                out.append((float(qs[i][st, b] / qs[i][st].max()), supports, newf))
    out.sort(key=lambda t: t[0])
    return [(a, b) for _, a, b in out]


def _stalled_on_budget(ex: _Exact, z: Array) -> bool:
    """Newton's method stopped where the pooled budget rows are the only residual above _LOOSE / 10."""
    r = ex.F(z)
    if not np.all(np.isfinite(r)):
        return False
    lam_rows = np.zeros(r.size, dtype=bool)
    lam_rows[ex.lam_idx.ravel()] = True
    return bool(np.max(np.abs(r[~lam_rows]), initial=0.0) <= 0.1 * _LOOSE < np.max(np.abs(r[lam_rows])))


def _small_residual(ex: _Exact, z: Array) -> bool:
    """The exact system's residual at z is below _LOOSE: close enough for the saddle-point check and the
    certificate, which alone decide (a budget row off by 1e-4 moves λ by ~1e-7 where it is steep)."""
    r = ex.F(z)
    return bool(np.all(np.isfinite(r)) and np.max(np.abs(r)) <= _LOOSE)


def _tighten(model: TracingModel, sm: _Smoothed, w: Array, search: _Search) -> bool:
    """Read supports and nature's faces off the path point w; solve the exact conditions, repairing supports and
    faces where the solution is not a saddle point, and trying the configurations one flip away where Newton's
    method finds no solution on the read-off one (a bounded local search over supports and faces, the
    support-enumeration endgame restricted to the path point's neighbourhood); certify the first valid one."""
    tau = math.exp(float(w[-1]))
    z = w[:-1]
    pol0, _, _, qs0, _, lams, _ = sm.parts(z, tau)
    V0 = z[sm.V_idx]
    lam0 = None
    if model.pooled:
        # the path's environment rows sit at temperature λ + τ sc; where the budget binds, the exact system's λ
        # starts at that temperature (λ alone under-prices the budget at τ ≈ λ / sc: the rows would overspend it)
        theta = z[sm.lam_idx]
        lam0 = np.where(theta > 0.0, np.log1p(lam_of(theta, model.sc) / model.sc + tau), theta)
    Start = tuple[list[Array], list[Array], Array, Array | None]
    Item = tuple[list[NDArray[np.bool_]], list[NDArray[np.bool_] | None], Start, int, int]
    queue: deque[Item] = deque()
    for thr in _THRESHOLDS:
        supports = [p >= thr * p.max(axis=1, keepdims=True) for p in pol0]
        queue.append((supports, _faces(model, sm, z, tau, supports, qs0, lams, thr), (pol0, qs0, V0, lam0), 0, 0))
    attempts = 0
    flip_tau = search.flip_tau
    while queue and attempts < _ATTEMPTS:
        supports, faces, (pol, qs, V, lam), repairs, flips = queue.popleft()
        key = b"".join(sp.tobytes() for sp in supports) + b"|" + b"".join(
            b"-" if f is None else f.tobytes() for f in faces)
        if tau > _RETRY * search.tried.get(key, math.inf):
            continue  # tried from a path point not much farther up the path
        search.tried[key] = tau
        attempts += 1
        ex = _Exact(model, supports, faces)
        z0 = ex.pack(pol, qs, V, lam)
        if model.pooled:
            z0 = ex.solve_lambda(z0)
        zt, ok, its = newton(ex.F, ex.jac, z0, 15, 1e-13, search.deadline, rcond=_RCOND)
        search.iterations += its
        if not ok and model.pooled and _stalled_on_budget(ex, zt):
            # the budget rows alone are off: where the exact budget binds at a tiny λ (the env rows' tilt moves on
            # the scale of V's gaps) the row is steep (slope ~1e4 in θ on kl/pooled 409380) and Newton stalls
            # there; solve those rows exactly and restart from that point
            zt, ok, its = newton(ex.F, ex.jac, ex.solve_lambda(zt, iters=_BISECT_FINE), 8, 1e-13, search.deadline,
                                 rcond=_RCOND)
            search.iterations += its
        if not ok and not _small_residual(ex, zt):
            if flips < _FLIPS and tau <= flip_tau:
                search.flip_tau = tau / 10.0  # the flip search runs once per decade of τ
                queue.extend((sp, fc, (pol0, qs0, V0, lam0), 0, flips + 1)
                             for sp, fc in _neighbours(pol0, qs0, supports, faces))
            continue
        tight, valid, rep_sup, rep_faces, worst = ex.check(zt)
        if valid or worst <= _NEAR * search.tol * (1.0 - model.gamma):
            # a saddle point, or one up to violations the certificate's tolerance absorbs (e_i ≤ gain / (1 − γ))
            if search.offer(tight):
                return True
            if valid:
                continue
        if repairs < _REPAIRS:
            # the repaired system, started from this solution, before anything else
            _, _, _, qt, _ = ex.parts(zt)
            queue.appendleft((rep_sup, rep_faces, (tight, qt, zt[ex.V_idx], zt[ex.lam_idx] if model.pooled else None),
                              repairs + 1, flips))
    return False


def _last_offer(search: _Search, last: list[Array], log_tau: float, why: str) -> tuple[bool, list[Array], str]:
    """A path that ends (lost, or a budget spent) below τ = _TAU_OFFER: its last point goes to the certificate
    as it is (kl/pooled 181498: the path was lost at τ = 5.3e-6, where its one-step gains were ≤ 7.5e-8 while every
    tightening failed)."""
    tau = math.exp(log_tau)
    if tau <= _TAU_OFFER and search.offer(last):
        return True, last, f"{why} at tau = {tau:.2g}, where its last point certified as it is"
    return False, last, f"{why} (reached tau = {tau:.2g})"


def _follow(model: TracingModel, search: _Search, seed: int, max_iter: int) -> tuple[bool, list[Array], str]:
    """One path from τ = 10 with the prior of ``seed`` (0: uniform). Returns (certified, last policy, why)."""
    S, counts = model.S, model.counts
    if seed == 0:
        log_prior = [np.zeros((S, a)) for a in counts]
    else:
        rng = np.random.default_rng(seed)
        log_prior = [np.log(rng.dirichlet(np.ones(a), size=S)) for a in counts]
    sm = _Smoothed(model, log_prior)
    mu = math.log(_TAU_START)
    # start: the prior's logit response at τ = 10; V from a few fixed-point sweeps of the smoothed system
    z = np.zeros(sm.D)
    for k in range(30 if model.pooled else 3):
        if model.pooled and k % 3 == 0:
            sm.solve_lambda(z, _TAU_START)
        r = sm.H(np.append(z, mu))
        if model.pooled:
            r[sm.lam_idx] = 0.0
        z = z - r  # H = z − (…) in the y and V rows: one Picard sweep per round
    z, ok, its = newton(lambda v: sm.H(np.append(v, mu)),
                         lambda v, Hv: sm.jac(np.append(v, mu), Hv)[:, :-1], z, 40, 1e-12, search.deadline)
    search.iterations += its
    last = sm.policy(z, _TAU_START)
    if not ok:
        return False, last, f"Newton failed at the start of the path (tau = {_TAU_START:g})"
    w = np.append(z, mu)
    Hw = sm.H(w)
    t_dir = tangent(sm.jac(w, Hw), None)
    step, step_max, step_min = 0.5, 3.0, 1e-5
    path_its = 0
    next_direct = _TAU_DIRECT
    last_sig, last_tau = b"", math.inf
    while True:
        if time.process_time() > search.deadline:
            return _last_offer(search, last, float(w[-1]), "time budget spent")
        if path_its >= max_iter:
            return _last_offer(search, last, float(w[-1]), "step budget spent")
        wp = w + step * t_dir

        def G(v: Array, wp: Array = wp, t_dir: Array = t_dir) -> Array:
            return np.append(sm.H(v), t_dir @ (v - wp))

        def GJ(v: Array, Gv: Array, t_dir: Array = t_dir) -> Array:
            return np.vstack([sm.jac(v, Gv[:-1]), t_dir[None, :]])

        wn, ok, its = newton(G, GJ, wp, 8, _CORRECTOR_TOL, search.deadline)
        search.iterations += its
        path_its += 1
        if not ok or abs(wn[-1] - w[-1]) > 3.0:
            step *= 0.5
            if step < step_min:
                return _last_offer(search, last, float(w[-1]), "the path was lost")
            continue
        Hn = sm.H(wn)
        t_new = tangent(sm.jac(wn, Hn), wn - w)
        w = wn
        t_dir = t_new
        step = min(step * (1.6 if its <= 4 else 1.0), step_max)
        tau = math.exp(float(w[-1]))
        last = sm.policy(w[:-1], tau)
        if tau < _TAU_END:
            return False, last, "reached tau = 1e-9 without a certified equilibrium"
        if tau <= _TAU_TIGHTEN:
            # tighten where the supports read off the path changed, or τ halved, since the last attempt
            sig = b"".join((p >= 3e-2 * p.max(axis=1, keepdims=True)).tobytes() for p in last)
            if sig != last_sig or tau <= 0.5 * last_tau:
                last_sig, last_tau = sig, tau
                if _tighten(model, sm, w, search):
                    return True, last, f"tightened at tau = {tau:.2g}"
        if tau <= next_direct:
            # deep on the path the smoothed equilibrium itself is within O(τ) of one: certify it as it is (the
            # tightening's supports can be wrong where an action's weight tends to 0 only slowly)
            next_direct = tau / 10.0
            if search.offer(last):
                return True, last, f"the path's point at tau = {tau:.2g} certified as it is"


def solve_tracing(
    game: Game,
    spec: UncertaintySpec,
    *,
    tol: float = 1e-6,
    max_iter: int = 500,
    seed: int = 0,
    time_limit: float = 40.0,
    max_paths: int = 4,
) -> TracingResult:
    """An ARE of ``game`` under ``spec`` by the smoothed tracing homotopy and exact tightening (module docstring).

    For the kl family (interaction on) the pure AREs are decided exactly by the certified pure enumeration
    (:func:`pure_reduction_spec`): where the first path (given at most half of ``time_limit``) does not certify,
    the enumeration runs; a pure ARE it finds is certified under ``spec`` and returned, otherwise the further
    paths follow (``pure_status`` says what the enumeration decided).

    Args:
        game: N ≥ 2 agents.
        spec: ``rectangular`` or ``pooled`` (or ``sequential`` with a source off), ``perturb_own`` off.
        tol: the certificate's total below which a candidate is accepted.
        max_iter: predictor-corrector steps per path (accepted or not).
        seed: the first path's prior (0: uniform; k > 0: Dirichlet(1) from ``default_rng(k)``); further paths use
            seed + 1, seed + 2, ... while time is left.
        time_limit: CPU seconds (``time.process_time``: the machine may be shared) for the whole call; the
            certificate of a candidate found just before the limit may run past it.
        max_paths: at most this many paths.

    Returns:
        :class:`TracingResult` (``converged`` False, with the best candidate and its certificate, when no
        path certified).

    Raises:
        ValueError: a game or spec this method does not apply to, or bad budgets.
    """
    if not tracing_applies(game, spec):
        raise ValueError("tracing: needs N >= 2, perturb_own off and a rectangular or pooled stage "
                         f"(got N = {game.n_agents}, {spec.label()})")
    if not (math.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit: must be positive, got {time_limit!r}")
    if isinstance(max_paths, bool) or not isinstance(max_paths, int) or max_paths < 1:
        raise ValueError(f"max_paths: must be an integer >= 1, got {max_paths!r}")
    model = TracingModel(game, spec)
    start = time.process_time()
    deadline = start + time_limit
    search = _Search(game, spec, tol, deadline)
    pure_spec = pure_reduction_spec(spec)
    pure_status, pure_note = "", ""
    why = ""
    last: list[Array] = [np.full((game.n_states, a), 1.0 / a) for a in game.action_counts]
    paths = 0
    for k in range(max_paths):
        if time.process_time() > deadline:
            break
        paths += 1
        # the first path may not use up the budget the pure enumeration is to get
        search.deadline = start + _FIRST_PATH * time_limit if (k == 0 and pure_spec is not None) else deadline
        ok, last, why = _follow(model, search, seed + k, max_iter)
        search.deadline = deadline
        if ok:
            assert search.best is not None
            pol, cert = search.best
            how = (", exact saddle-point conditions on its supports and nature's faces" if why.startswith("tightened")
                   else "")
            return TracingResult(pol, cert, True, search.iterations, paths,
                                 f"Smoothed tracing homotopy, path {paths} ({why}){how}, certified{pure_note}.",
                                 pure_status)
        if k == 0 and pure_spec is not None and time.process_time() < deadline:
            # kl: the pure AREs are the pure equilibria of the environment-robust game (pure_reduction_spec),
            # which the certified enumeration decides in well under a second on the benchmark's games; a path
            # that ends at a near-pure profile converges to it only slowly (docs/tabular.md)
            en = enumerate_pure(game, pure_spec, tol=tol, limit=_PURE_LIMIT,
                                time_limit=max(deadline - time.process_time(), 1e-3))
            pure_status = en.status
            if en.status == "pure_equilibrium":
                assert en.actions is not None
                pol_p = one_hot(game, en.actions)
                if search.offer(pol_p):  # certified under ``spec`` itself
                    assert search.best is not None
                    return TracingResult(search.best[0], search.best[1], True, search.iterations, paths,
                                         f"The first tracing path did not certify ({why}); the certified pure "
                                         f"enumeration found a pure ARE ({en.message}).", pure_status)
            pure_note = ("; the pure enumeration certified that no pure profile is an ARE"
                         if en.status == "no_pure_equilibrium" else f"; pure enumeration: {en.status}")
    if search.best is not None:
        pol, cert = search.best
        return TracingResult(pol, cert, False, search.iterations, paths,
                             f"Smoothed tracing homotopy: no path certified ({paths} path(s); last: {why}"
                             f"{pure_note}); the best tightened candidate is returned.", pure_status)
    return TracingResult(last, None, False, search.iterations, paths,
                         f"Smoothed tracing homotopy: no path certified ({paths} path(s); last: {why}"
                         f"{pure_note}); the last point of the path is returned.", pure_status)
