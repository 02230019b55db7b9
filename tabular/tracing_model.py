"""The stage pieces of the smoothed tracing homotopy (:mod:`tabular.tracing`): per agent and state, the stage matrix
(rectangular: Q̲ of the environment's worst case; pooled: Φ at the budget multiplier), the interaction ball of the
family (:mod:`are_ref.sets`), and nature's answer smoothed at temperature τ,

.. math::  q_\tau(c) = \arg\\min_{q \\in U} c \\cdot q + \tau\\,\\mathrm{KL}(q \\| m) = m\\, e^{-c/t} / Z,
           \\quad t = \\max(\tau, \\lambda(c)),

with its exact limit at τ = 0 (:func:`are_ref.worst_case.worst_case`'s problem, warm-started). The module docstring
of :mod:`tabular.tracing` derives it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from are_ref.game import Game
from are_ref.operators import environment_worst_case, pooled_phi
from are_ref.spec import UncertaintySpec
from are_ref.worst_case import worst_case

__all__ = ["TracingModel", "kl_rows", "lam_of", "tilt_newton"]

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

SOFT_SWITCH = True
"""Nature's (and the environment rows') temperature is a C¹ blend of max(τ, λ) (else the max itself)."""



class TracingModel:
    """Per-agent arrays and the stage pieces: M_i(V, λ), nature's (smoothed or exact) answer."""

    def __init__(self, game: Game, spec: UncertaintySpec) -> None:
        self.game, self.spec = game, spec
        self.N, self.S, self.gamma = game.n_agents, game.n_states, float(game.gamma)
        self.counts = tuple(game.action_counts)
        self.views = [game.agent_view(i) for i in range(self.N)]
        self.R = [np.asarray(v.rewards, dtype=np.float64) for v in self.views]
        self.P = [np.asarray(v.transitions, dtype=np.float64) for v in self.views]
        self.n_other = [int(r.shape[2]) for r in self.R]
        self.sc = 1.0 + float(np.ptp(game.rewards)) / (1.0 - self.gamma)
        self.pooled = bool(spec.structure == "pooled" and spec.environment_on and spec.rho_env
                           and self.gamma > 0)
        self.rho_env = float(spec.rho_env) if spec.rho_env is not None else 0.0
        self.rho_int = spec.rho_int
        self._cache: list[dict[tuple[bytes, bytes, float], tuple[Array, Array | None]]] = [
            {} for _ in range(self.N)]
        self._t_warm: dict[tuple[str, int, int], Array] = {}  # nature's last tilt temperatures, per batch shape

    def stage_matrix(self, i: int, V: Array, lam: Array | None, tau_abs: float = 0.0) -> tuple[Array, Array | None]:
        """M_i (S, k, n) at agent i's value V (S,) (absolute units) and, for pooled, λ (S,); with d = ∂Φ/∂λ.

        ``tau_abs`` > 0 (rectangular, environment on): the smoothed environment, each row's
        min_{p ∈ U(P_ab, ρ_env)} γ p·V + τ KL(p ‖ m) (the same smoothing as nature's, so that the path also
        crosses the rows' corners, a vertex of the simplex inside a large ball, without a kink)."""
        key = (V.tobytes(), b"" if lam is None else lam.tobytes(), tau_abs)
        cache = self._cache[i]
        hit = cache.get(key)
        if hit is not None:
            return hit
        out: tuple[Array, Array | None]
        if self.pooled:
            assert lam is not None
            ph = pooled_phi(self.R[i], self.P[i], self.gamma, V, np.maximum(lam, 0.0), self.spec.family)
            out = (ph.phi, ph.d)
        elif self.spec.environment_on and self.rho_env > 0.0 and self.gamma > 0.0:
            # each row's worst case (τ = 0: exact, as environment_worst_case, warm-started) or its smoothing
            rows = self.P[i].reshape(-1, self.S)
            cost = np.broadcast_to(self.gamma * V, rows.shape)
            p, d, _ = self.smooth_min(cost, rows, self.rho_env, tau_abs, f"env{i}")
            smin = np.sum(p * cost, axis=1) + tau_abs * d
            out = (self.R[i] + smin.reshape(self.R[i].shape), None)
        else:
            env = environment_worst_case(self.R[i], self.P[i], self.gamma, V, self.spec)
            out = (env.q_robust, None)
        if len(cache) >= 16:
            cache.clear()
        cache[key] = out
        return out

    def base(self, nu: Array) -> Array:
        """The KL ball's base m of the family's set around ν (ν for kl, uniform for entropy; are_ref.sets)."""
        return self.spec.set_family.kl_ball(nu, 0.0)[0]

    def radius(self, nu: Array, rho: float | None = None) -> tuple[Array, Array]:
        """The KL ball (base m (B, n), radius r (B,)) of the family's set of radius ρ (default ρ_int) around ν."""
        rho_v = self.rho_int if rho is None else rho
        if rho_v is None:
            raise ValueError("radius: the interaction source is off, so there is no interaction ball")
        return self.spec.set_family.kl_ball(nu, rho_v)

    def nature(self, c: Array, nu: Array, tau_abs: float, slot: str = "main") -> tuple[Array, Array, Array]:
        """q_τ (B, n), KL(q_τ ‖ m) (B,) and t − τ ≥ 0 (B,) for costs c (B, n) and nominal ν; τ = 0: the exact
        answer of :func:`are_ref.worst_case.worst_case` (then the third output is its multiplier λ(c))."""
        if self.rho_int is None:
            B = c.shape[0]
            return nu, np.zeros(B), np.zeros(B)
        return self.smooth_min(c, nu, self.rho_int, tau_abs, slot)

    def exact_min(self, c: Array, nu: Array, rho: float, slot: str) -> tuple[Array, Array, Array]:
        """argmin_{q ∈ U(ν, ρ)} c·q (``worst_case``'s problem), its KL and the multiplier λ, warm-started.

        Slack rows (r ≥ −log m(argmin c): the ball holds the argmin face) get m restricted to the argmin set and
        λ = 0, as in ``worst_case``; binding rows the tilt with KL = r by Newton's method in log λ from the previous
        call's λ (the tightening's Jacobians re-evaluate nearly the same rows many times); rows without a warm
        start, or where Newton does not meet |KL − r| ≤ 1e-13 r, are solved by ``worst_case``."""
        B = c.shape[0]
        m, r = self.radius(nu, rho)
        supp = m > 0
        cmin = np.min(np.where(supp, c, np.inf), axis=1, keepdims=True)
        at = supp & (c == cmin)
        mass = np.sum(np.where(at, m, 0.0), axis=1)
        slack = r >= -np.log(np.maximum(mass, 1e-300))
        q = np.where(at, m, 0.0) / np.maximum(mass, 1e-300)[:, None]
        lam = np.zeros(B)
        bind = ~slack
        key = ("exact " + slot, B, c.shape[1])
        if np.any(bind):
            warm = self._t_warm.get(key)
            t0 = warm[bind] if warm is not None else np.full(int(bind.sum()), np.nan)
            with np.errstate(divide="ignore"):
                logm = np.where(supp[bind], np.log(np.where(supp[bind], m[bind], 1.0)), -np.inf)
            shift = np.where(supp[bind], c[bind] - cmin[bind], 0.0)
            qb, _, tb, ok = tilt_newton(shift, logm, r[bind], t0, 0.0)
            if not np.all(ok):
                rows = np.flatnonzero(bind)[~ok]
                wc = worst_case(c[rows], nu[rows], rho, self.spec.family)
                qb[~ok] = wc.p
                tb[~ok] = wc.multiplier
            q[bind] = qb
            lam[bind] = tb
        t_all = np.where(lam > 0, lam, np.nan)
        self._t_warm[key] = t_all
        return q, kl_rows(q, m), lam

    def smooth_min(self, c: Array, nu: Array, rho: float, tau_abs: float, slot: str) -> tuple[Array, Array, Array]:
        """argmin_{q ∈ U(ν, ρ)} c·q + τ KL(q ‖ m) for every row (the family's set; m its base), its KL and t − τ.

        q_τ = the Gibbs tilt of m at t = max(τ, λ(c)); since KL(p_t ‖ m) decreases in t, λ(c) ≤ τ iff the tilt
        at τ is in the ball, and only the other rows need the multiplier: Newton's method in log t from the
        previous call's t (``slot`` names the batch), cold rows from ``worst_case``'s multiplier."""
        B = c.shape[0]
        if tau_abs <= 0.0:
            return self.exact_min(c, nu, rho, slot)
        m, r = self.radius(nu, rho)
        with np.errstate(divide="ignore"):
            logm = np.where(m > 0, np.log(np.where(m > 0, m, 1.0)), -np.inf)
        if SOFT_SWITCH:
            # t = a C¹ blend of max(τ, λ(c)): τ for λ ≤ τ/2, λ for λ ≥ 3τ/2, τ + (λ − τ/2)²/(2τ) between (≥ λ,
            # so the tilt stays in the ball): smooth through the switch λ(c) = τ; rows whose tilt at τ/2 is in
            # the ball have λ(c) ≤ τ/2 and need no multiplier
            shift = np.where(m > 0, c - np.min(np.where(m > 0, c, np.inf), axis=1, keepdims=True), 0.0)

            def tilt(tt: Array) -> Array:
                a = logm - shift / tt[:, None]
                a -= np.max(a, axis=1, keepdims=True)
                e = np.exp(a)
                out: Array = e / e.sum(axis=1, keepdims=True)
                return out

            lam = np.zeros(B)
            near = kl_rows(tilt(np.full(B, 0.5 * tau_abs)), m) > r
            if np.any(near):
                lam[near] = self.exact_min(c[near], nu[near], rho, "soft " + slot)[2]
            with np.errstate(invalid="ignore"):
                blend = tau_abs + (lam - 0.5 * tau_abs) ** 2 / (2.0 * tau_abs)
            t = np.where(lam <= 0.5 * tau_abs, tau_abs, np.where(lam >= 1.5 * tau_abs, lam, blend))
            q = tilt(t)
            return q, kl_rows(q, m), np.maximum(lam - tau_abs, 0.0)
        a = logm - (c - np.min(np.where(m > 0, c, np.inf), axis=1, keepdims=True)) / tau_abs
        a -= np.max(a, axis=1, keepdims=True)
        e = np.exp(a)
        q = e / e.sum(axis=1, keepdims=True)
        d = kl_rows(q, m)
        excess = np.zeros(B)
        bind = d > r
        if np.any(bind):
            key = (slot, B, c.shape[1])
            warm = self._t_warm.get(key)
            t0 = warm[bind] if warm is not None else np.full(int(bind.sum()), np.nan)
            shift = np.where(m[bind] > 0, c[bind] - np.min(np.where(m[bind] > 0, c[bind], np.inf), axis=1,
                                                              keepdims=True), 0.0)
            qb, db, tb, ok = tilt_newton(shift, logm[bind], r[bind], t0, tau_abs)
            if not np.all(ok):  # cold rows (no warm start) and the rare failure: worst_case's multiplier
                rows = np.flatnonzero(bind)[~ok]
                wc = worst_case(c[rows], nu[rows], rho, self.spec.family)
                lam = np.asarray(wc.multiplier, dtype=np.float64)
                qb2, db2, tb2, ok2 = tilt_newton(shift[~ok], logm[rows], r[rows], lam, tau_abs)
                qb[~ok] = np.where(ok2[:, None], qb2, wc.p)
                db[~ok] = np.where(ok2, db2, kl_rows(np.asarray(wc.p), m[rows]))
                tb[~ok] = np.where(ok2, tb2, lam)
            q[bind] = qb
            d[bind] = db
            excess[bind] = np.maximum(tb - tau_abs, 0.0)
            t_all = np.full(B, np.nan)
            t_all[bind] = tb
            self._t_warm[key] = t_all
        return q, d, excess

    def nature_many(self, cs: list[Array], nus: list[Array], tau_abs: float,
                    slot: str = "main") -> list[tuple[Array, Array, Array]]:
        """:meth:`nature` for every agent's rows in one batch per row length (one ``worst_case`` call)."""
        out: list[tuple[Array, Array, Array] | None] = [None] * len(cs)
        by_n: dict[int, list[int]] = {}
        for i, c in enumerate(cs):
            by_n.setdefault(c.shape[1], []).append(i)
        for members in by_n.values():
            q, d, ex = self.nature(np.concatenate([cs[i] for i in members]),
                                   np.concatenate([nus[i] for i in members]), tau_abs, slot)
            off = 0
            for i in members:
                b = cs[i].shape[0]
                out[i] = (q[off:off + b], d[off:off + b], ex[off:off + b])
                off += b
        return [o for o in out if o is not None]


def tilt_newton(shift: Array, logm: Array, r: Array, t0: Array, tau: float,
                 iters: int = 6) -> tuple[Array, Array, Array, NDArray[np.bool_]]:
    """The tilt p_t ∝ m e^{−c/t} with KL(p_t ‖ m) = r, t > τ, by Newton's method in log t from t0 (warm: the
    previous call's t; NaN rows are left to the caller), dKL/d log t = −Var_p(c)/t². ``shift``: costs minus their
    minimum on the base's support (B, n). Returns p, KL, t and which rows met |KL − r| ≤ 1e-13 r (the others need
    a cold solve)."""
    t = np.where(np.isfinite(t0) & (t0 > tau), t0, np.nan)
    ok = np.zeros(t.shape, dtype=bool)
    p = np.zeros_like(shift)
    d = np.zeros_like(r)
    active = np.isfinite(t)
    for _ in range(iters):
        if not np.any(active):
            break
        ta = t[active][:, None]
        a = logm[active] - shift[active] / ta
        amax = np.max(a, axis=1, keepdims=True)
        e = np.exp(a - amax)
        z = e.sum(axis=1, keepdims=True)
        pa = e / z
        mean = np.sum(pa * shift[active], axis=1)
        da = -mean / ta[:, 0] - (amax[:, 0] + np.log(z[:, 0]))
        var = np.sum(pa * (shift[active] - mean[:, None]) ** 2, axis=1)
        f = da - r[active]
        idx = np.flatnonzero(active)
        p[idx], d[idx] = pa, np.maximum(da, 0.0)
        conv = np.abs(f) <= 1e-13 * r[active]
        ok[idx[conv]] = True
        with np.errstate(over="ignore", divide="ignore"):
            step = np.where(var > 0, f * ta[:, 0] ** 2 / np.where(var > 0, var, 1.0), np.inf)
        un = np.log(ta[:, 0]) + np.clip(step, -2.0, 2.0)
        if tau > 0.0:
            un = np.where(un <= math.log(tau), 0.5 * (np.log(ta[:, 0]) + math.log(tau)), un)
        upd = idx[~conv]
        t[upd] = np.exp(un[~conv])
        active = np.zeros_like(active)
        active[upd] = np.isfinite(t[upd])
    return p, d, t, ok


def kl_rows(q: Array, m: Array) -> Array:
    """KL(q ‖ m) row by row (0 log 0 = 0), ≥ 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(q > 0, q * (np.log(np.where(q > 0, q, 1.0)) - np.log(np.where(m > 0, m, 1.0))), 0.0)
    return np.maximum(np.sum(t, axis=1), 0.0)


def lam_of(theta: Array, sc: float) -> Array:
    """The pooled multiplier of the normal-map variable θ: λ = sc (e^θ − 1) for θ > 0, λ = 0 for θ ≤ 0 (θ clipped
    at log 1e6: Newton iterates may overshoot)."""
    return sc * np.expm1(np.clip(theta, 0.0, math.log(1e6)))


def pooled_multipliers(m: TracingModel, theta: Array, spent: list[Array]) -> list[Array]:
    """The pooled multiplier's equations (N × S), Robinson's normal map of the complementarity
    λ ≥ 0 ⊥ b(λ) = log(ρ_env / spent(λ)) ≥ 0 (spent = xᵀ d(λ) q is nonincreasing in λ: the dual is concave):
    b(λ(θ)) + min(θ, 0) = 0, so θ > 0 is a binding budget (b = 0) and θ = −b(0) ≤ 0 a slack one (λ = 0). It is
    continuous, and nearly linear in θ for large λ (spent ≈ C λ⁻², λ ≈ sc e^θ)."""
    return [np.log(m.rho_env / np.maximum(spent[i], 1e-300)) + np.minimum(theta[i], 0.0) for i in range(m.N)]
