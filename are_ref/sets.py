r"""The uncertainty-set families: one object per family, and the registry that names them.

Nature's sets of Eq. 8 and 9 (``docs/formulation.md``) are divergence balls around a nominal distribution ν:

- ``"entropy"`` (the paper's sets): U(ν, ρ) = {p ∈ Δ : H(ν) − H(p) ≤ ρ};
- ``"kl"`` (the anchored KL ball):   U(ν, ρ) = {p ∈ Δ : KL(p ‖ ν) ≤ ρ}.

Each is a KL ball {p : KL(p ‖ m) ≤ r} around a *base* m with a radius r (:meth:`SetFamily.kl_ball`):

- kl: m = ν, r = ρ;
- entropy: m = the uniform u, r = ρ + KL(ν ‖ u) = ρ + log n − H(ν), because H(ν) − H(p) ≤ ρ ⇔ KL(p ‖ u) ≤ r.

so the exact inner solvers (:mod:`are_ref.kl_ball`, :func:`are_ref.worst_case.worst_case`,
:func:`are_ref.stage.solve_stage`) solve the ball and ask the family only for (m, r). What else differs between
families lives here too, once: the divergence (the definition, :meth:`SetFamily.divergence`), the set as a cvxpy
constraint (the references), the environment's balls over a whole kernel (:meth:`SetFamily.env_ball`), the pooled
structure's closed form Φ_ab(λ) = R_ab + min_p (γ p·V + λ d_ab(p)) (:meth:`SetFamily.pooled_rows`) and the
optimum of the ``perturb_own`` stage (:attr:`SetFamily.perturb_own_optimum`).

Adding a family that reduces to a KL ball: subclass :class:`SetFamily`, implement ``divergence``, ``kl_ball`` and
``cvxpy_constraints``, declare ``perturb_own_optimum``, and :func:`register_family` an instance (the pooled
structure additionally needs ``pooled_rows``). Nothing else in ``are_ref``, ``tabular`` or ``proofs_check`` names a
family.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from are_ref.entropy import kl_divergence, shannon_entropy
from are_ref.kl_ball import reach_capped, solve_kl_ball

__all__ = [
    "FAMILIES",
    "EntropyFamily",
    "KLFamily",
    "KernelConstants",
    "PooledPhi",
    "PooledRows",
    "SetFamily",
    "get_family",
    "kl_ball",
    "kl_to_uniform",
    "register_family",
    "registered_families",
    "unregister_family",
    "validate_radii",
    "validate_radius",
]

Array = NDArray[np.float64]
Index = NDArray[np.intp]

#: The built-in families, in the order the command lines list them.
FAMILIES: tuple[str, ...] = ("entropy", "kl")


# ----------------------------------------------------------------------------------------------------
# Radius validation


def validate_radius(rho: object, name: str = "rho") -> float:
    """ρ as a float; ValueError naming ``name`` unless ρ is a real number, finite and ≥ 0 (NaN, inf, bool out)."""
    if isinstance(rho, bool) or not isinstance(rho, (int, float)):
        raise ValueError(f"{name} must be a float ≥ 0, got {rho!r}")
    v = float(rho)
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be finite and ≥ 0, got {rho!r}")
    return v


def validate_radii(rho: ArrayLike, name: str = "radius") -> Array:
    """An array of radii (any shape) as float64; ValueError naming ``name`` unless every entry is finite and ≥ 0."""
    r = np.asarray(rho, dtype=np.float64)
    if not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError(f"{name} must be finite and ≥ 0, got {rho!r}")
    return r


# ----------------------------------------------------------------------------------------------------
# The pooled structure's closed form


@dataclass(frozen=True)
class PooledPhi:
    """Φ(λ) of the pooled structure and its minimisers.

    Attributes: phi (..., k, n) = Φ_ab(λ); p (..., k, n, S) the minimising rows (an empty last axis unless
    asked for); d (..., k, n) = d_ab(p), the family's divergence of those rows.
    """

    phi: Array
    p: Array
    d: Array


class PooledRows(Protocol):
    """The per-sweep data of Φ_ab(λ) = R_ab + min_p (γ p·V + λ d_ab(p)) for one agent
    (:meth:`SetFamily.pooled_rows`)."""

    def phi(self, states: Index, lam: Array, need_p: bool = False) -> PooledPhi:
        """Φ for rows ``states`` (B,) at multipliers ``lam`` (B, K) ≥ 0: arrays (B, K, k, n[, S])."""
        ...


class KernelConstants(Protocol):
    """What a closed form may reuse of a kernel P (S, k, n, S) across sweeps (:class:`are_ref.problem.AgentProblem`)."""

    @property
    def supports(self) -> NDArray[np.bool_]:
        """(S, k, n, S): P > 0."""
        ...

    @property
    def entropies(self) -> Array:
        """(S, k, n): H(P_ab)."""
        ...


# ----------------------------------------------------------------------------------------------------
# The family interface


class SetFamily(ABC):
    """One uncertainty-set family U(ν, ρ): its definition and its reduction to a KL ball.

    Attributes
    ----------
    name : str
        The registry name (``UncertaintySpec.family``).
    perturb_own_optimum : "pure" | "uniform"
        Where the ``perturb_own`` stage max_x min_{w ∈ U(x ⊗ ν, ρ)} ⟨Q, w⟩ is attained (``docs/formulation.md``):
        ``"pure"`` when x ↦ min_w ⟨Q, w⟩ is convex (a best pure action is optimal), ``"uniform"`` when it is
        nondecreasing in H(x) (the uniform x is optimal).
    base_is_nominal : bool
        Whether :meth:`kl_ball`'s base is the nominal itself (then E_m c = ν·c comes free with the ball's
        moments).
    """

    name: ClassVar[str]
    perturb_own_optimum: ClassVar[Literal["pure", "uniform"]]
    base_is_nominal: ClassVar[bool] = False

    @abstractmethod
    def divergence(self, p: ArrayLike, nominal: ArrayLike) -> Array:
        """The divergence that defines the set, D(p, ν) ≤ ρ: shapes (..., n) broadcast, returns (...,)."""

    @abstractmethod
    def kl_ball(self, nominal: ArrayLike, rho: ArrayLike) -> tuple[Array, Array]:
        """The KL ball equal to U(ν, ρ): base m (..., n) and radius r (...,) ≥ 0.

        ``nominal`` (..., n) rows on the simplex; ``rho`` ≥ 0 broadcastable to the leading shape (...,).
        """

    @abstractmethod
    def cvxpy_constraints(self, p: Any, nominal: Array, rho: float) -> tuple[Any, list[Any]]:
        """The set from its definition for one row: the divergence constraint (its dual value is the multiplier)
        and any further constraints on the cvxpy variable ``p`` (n,) (besides p ≥ 0, Σ p = 1)."""

    def env_ball(self, rows: Array, rho: float) -> tuple[Array, Array]:
        """The balls of every transition row (B, S) at one radius: base (B, S), or (S,) when shared, and r (B,).

        The default is :meth:`kl_ball`; a family whose base does not depend on the row shares it.
        """
        return self.kl_ball(rows, rho)

    def pooled_divergence(self, p: ArrayLike, nominal: ArrayLike) -> Array:
        """d_ab(p) of the pooled budget: the divergence, clipped at 0 (a row cannot pay into the budget)."""
        return np.maximum(self.divergence(p, nominal), 0.0)

    def pooled_rows(
        self, R: Array, P: Array, gamma: float, V: Array, *, constants: KernelConstants | None = None
    ) -> PooledRows:
        """Φ_ab(λ) = R_ab + min_p (γ p·V + λ d_ab(p)) in closed form for rewards (S, k, n), kernel (S, k, n, S).

        ``constants``: the kernel's supports and entropies, computed once per solve (an
        :class:`~are_ref.problem.AgentProblem` is one); computed here when None.
        """
        raise ValueError(f"the {self.name!r} family has no closed form of the pooled structure's Φ")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class KLFamily(SetFamily):
    """U(ν, ρ) = {p : KL(p ‖ ν) ≤ ρ}: the ball itself (m = ν, r = ρ; p must vanish off the support of ν)."""

    name = "kl"
    # min_{w ∈ U(x⊗ν)} ⟨Q, w⟩ = max_μ −μ log Σ_ab x_a ν_b e^{−Q_ab/μ} − μρ is convex in x
    perturb_own_optimum = "pure"
    base_is_nominal = True

    def divergence(self, p: ArrayLike, nominal: ArrayLike) -> Array:
        return kl_divergence(p, nominal)

    def kl_ball(self, nominal: ArrayLike, rho: ArrayLike) -> tuple[Array, Array]:
        nu = np.asarray(nominal, dtype=np.float64)
        r = np.broadcast_to(np.asarray(rho, dtype=np.float64), nu.shape[:-1])
        return nu, reach_capped(r)  # a radius past the reach is Δ(supp ν) itself (kl_ball.RADIUS_REACH)

    def env_ball(self, rows: Array, rho: float) -> tuple[Array, Array]:
        return rows, reach_capped(np.full(rows.shape[0], float(rho)))

    def cvxpy_constraints(self, p: Any, nominal: Array, rho: float) -> tuple[Any, list[Any]]:
        import cvxpy as cp

        s = nominal > 0
        extra = [] if np.all(s) else [p[np.flatnonzero(~s)] == 0]
        return cp.sum(cp.rel_entr(p[np.flatnonzero(s)], nominal[s])) <= rho, extra

    def pooled_rows(
        self, R: Array, P: Array, gamma: float, V: Array, *, constants: KernelConstants | None = None
    ) -> PooledRows:
        return _KLPooledRows(R, P, gamma, V, P > 0 if constants is None else constants.supports)


class EntropyFamily(SetFamily):
    """U(ν, ρ) = {p : H(ν) − H(p) ≤ ρ} (Eq. 8, 9): the KL ball around the uniform u of radius ρ + KL(ν ‖ u)."""

    name = "entropy"
    # U(x ⊗ ν) = {w : H(w) ≥ H(x) + H(ν) − ρ} shrinks as H(x) grows: the uniform x is optimal
    perturb_own_optimum = "uniform"

    def divergence(self, p: ArrayLike, nominal: ArrayLike) -> Array:
        return np.asarray(shannon_entropy(nominal) - shannon_entropy(p), dtype=np.float64)

    def kl_ball(self, nominal: ArrayLike, rho: ArrayLike) -> tuple[Array, Array]:
        nu = np.asarray(nominal, dtype=np.float64)
        u = np.full_like(nu, 1.0 / nu.shape[-1])
        # H(ν) − H(p) ≤ ρ ⇔ KL(p ‖ u) ≤ ρ + log n − H(ν) = ρ + KL(ν ‖ u); the KL form is exactly 0 at ν = u
        r = np.asarray(rho, dtype=np.float64) + kl_divergence(nu, u)
        return u, reach_capped(np.maximum(r, 0.0))  # past log n the set is the whole simplex

    def env_ball(self, rows: Array, rho: float) -> tuple[Array, Array]:
        # one uniform base shared by every row; the radii by a blocked log pass (see kl_to_uniform)
        S = rows.shape[-1]
        return np.full(S, 1.0 / S), reach_capped(np.maximum(float(rho) + kl_to_uniform(rows), 0.0))

    def cvxpy_constraints(self, p: Any, nominal: Array, rho: float) -> tuple[Any, list[Any]]:
        import cvxpy as cp

        return cp.sum(cp.entr(p)) >= float(shannon_entropy(nominal)) - rho, []

    def pooled_rows(
        self, R: Array, P: Array, gamma: float, V: Array, *, constants: KernelConstants | None = None
    ) -> PooledRows:
        h = shannon_entropy(P) if constants is None else constants.entropies
        return _EntropyPooledRows(self, R, P, gamma, V, h)


def kl_to_uniform(rows: Array) -> Array:
    """KL(P_r ‖ u) = Σ_j P_rj log(n P_rj) for each row of ``rows`` (B, n); 0 up to one rounding at P_r = u.

    In blocks of ≈ 16 MB through one reused buffer: a (B, n) temporary of a large kernel costs more in first
    touches of fresh memory than the logarithms themselves. Zero entries give 0 · log(tiny) = 0.
    """
    B, n = rows.shape
    out = np.empty(B)
    step = max(1, (1 << 21) // n)
    buf = np.empty((min(step, B), n))
    tiny = np.finfo(np.float64).tiny
    for i in range(0, B, step):
        blk = rows[i : i + step]
        w = buf[: blk.shape[0]]
        np.multiply(blk, float(n), out=w)
        np.maximum(w, tiny, out=w)
        np.log(w, out=w)
        out[i : i + step] = np.einsum("ij,ij->i", blk, w)
    return out


# ----------------------------------------------------------------------------------------------------
# The pooled closed forms (``docs/formulation.md``, the pooled structure; :mod:`are_ref.operators.pooled`)


class _KLPooledRows:
    """kl: Φ_ab(λ) = R_ab + γ min V − λ log E_{P_ab} exp(−γ(V − min V)/λ), the Gibbs tilt of P_ab."""

    def __init__(self, R: Array, P: Array, gamma: float, V: Array, supp: NDArray[np.bool_]) -> None:
        self.R, self.P = R, P
        c = gamma * V
        self.supp = supp
        self.cmin = np.min(np.where(supp, c, np.inf), axis=-1)  # (S, k, n)
        self.shift = np.where(supp, c - self.cmin[..., None], 0.0)
        at_min = supp & (self.shift == 0.0)
        p0 = np.where(at_min, P, 0.0)
        mass = p0.sum(axis=-1)
        self.p0 = p0 / mass[..., None]
        self.d0 = -np.log(mass)

    def phi(self, states: Index, lam: Array, need_p: bool = False) -> PooledPhi:
        R = self.R[states][:, None]
        t = lam[:, :, None, None]
        P = self.P[states][:, None]
        shift = self.shift[states][:, None]
        cmin = self.cmin[states][:, None]
        pos = t > 0
        ts = np.where(pos, t, 1.0)[..., None]
        with np.errstate(under="ignore"):
            e = np.where(self.supp[states][:, None], P * np.exp(-shift / ts), 0.0)
        Z = e.sum(axis=-1)
        # log Z with log1p for large t (small exponents): log(1 + Σ P (e^{−shift/t} − 1))
        with np.errstate(under="ignore"):
            zm1 = np.sum(np.where(self.supp[states][:, None], P * np.expm1(-shift / ts), 0.0), axis=-1)
        with np.errstate(divide="ignore"):  # log1p(−1) in the branch np.where does not select
            logZ = np.where(np.abs(zm1) < 0.5, np.log1p(zm1), np.log(Z))
        pe = e / Z[..., None]
        d = np.maximum(-np.sum(pe * shift, axis=-1) / np.where(pos, t, 1.0) - logZ, 0.0)
        env = cmin - np.where(pos, t, 0.0) * logZ
        env = np.where(pos, env, cmin)
        d = np.where(pos, d, self.d0[states][:, None])
        p = np.where(pos[..., None], pe, self.p0[states][:, None]) if need_p else pe[..., :0]
        return PooledPhi(phi=R + env, p=p, d=d)


class _EntropyPooledRows:
    """entropy: Φ_ab(λ) − R_ab = D_ab(min(λ, μ*_ab)), D_ab(μ) = μ H(P_ab) − μ log Σ_s' exp(−γV(s')/μ), with μ*_ab
    the multiplier of the radius-0 entropy worst case (the dual function capped at its maximiser)."""

    def __init__(self, family: SetFamily, R: Array, P: Array, gamma: float, V: Array, h: Array) -> None:
        self.R = R
        c = gamma * V
        S = V.shape[0]
        rows = P.reshape(-1, S)
        self.h = h
        m, r = family.kl_ball(rows, 0.0)
        wc0 = solve_kl_ball(np.broadcast_to(c, rows.shape).copy(), m, r)
        shape = R.shape
        self.val0 = np.minimum(wc0.value, wc0.dual).reshape(shape)
        self.mu0 = wc0.multiplier.reshape(shape)
        self.pcap = wc0.p.reshape(P.shape)
        self.cmin_all = float(np.min(c))
        self.shift_all = c - self.cmin_all
        at = self.shift_all == 0.0
        self.p_at0 = at / at.sum()
        self.h_at0 = math.log(int(at.sum()))

    def phi(self, states: Index, lam: Array, need_p: bool = False) -> PooledPhi:
        R = self.R[states][:, None]
        t = lam[:, :, None, None]
        h = self.h[states][:, None]
        mu0 = self.mu0[states][:, None]
        below = t < mu0
        pos = t > 0
        ts = np.where(pos, t, 1.0)
        # the Gibbs distribution exp(−c/t) over all next states (shared across rows of a state for fixed t)
        ex = np.exp(-self.shift_all[None, None, :] / ts[..., 0, 0][..., None])  # (B, K, S)
        Zt = ex.sum(axis=-1)
        g = ex / Zt[..., None]
        Hg = shannon_entropy(g)
        D = t * h + self.cmin_all - t * np.log(Zt)[..., None, None]
        D = np.where(pos, D, self.cmin_all)
        Hg_b = np.where(pos[..., 0, 0], Hg, self.h_at0)  # λ = 0: uniform on the argmin of V
        d_gibbs = np.maximum(h - Hg_b[..., None, None], 0.0)
        env = np.where(below, D, self.val0[states][:, None])
        d = np.where(below, d_gibbs, 0.0)
        if need_p:
            gib = np.where(pos[..., 0, 0][..., None], g, self.p_at0[None, None, :])
            p = np.where(below[..., None], gib[:, :, None, None, :], self.pcap[states][:, None])
        else:
            p = np.zeros(d.shape + (0,))
        return PooledPhi(phi=R + env, p=p, d=d)


# ----------------------------------------------------------------------------------------------------
# The registry

_REGISTRY: dict[str, SetFamily] = {f.name: f for f in (EntropyFamily(), KLFamily())}


def get_family(name: str) -> SetFamily:
    """The registered family called ``name``; ValueError listing the valid names otherwise."""
    fam = _REGISTRY.get(name) if isinstance(name, str) else None
    if fam is None:
        raise ValueError(f"unknown uncertainty family {name!r}: expected one of {', '.join(_REGISTRY)}")
    return fam


def kl_ball(nominal: ArrayLike, rho: ArrayLike, family: str) -> tuple[Array, Array]:
    """The KL ball (base m (..., n), radius r (...,)) equal to the set U(ν, ρ) of the family named ``family``."""
    return get_family(family).kl_ball(nominal, rho)


def registered_families() -> tuple[str, ...]:
    """The names of every registered family (the built-in :data:`FAMILIES` first)."""
    return tuple(_REGISTRY)


def register_family(family: SetFamily) -> None:
    """Make ``family`` available under ``family.name``; ValueError if that name is taken."""
    if not isinstance(family, SetFamily):
        raise ValueError(f"family must be a SetFamily, got {type(family).__name__}")
    if family.name in _REGISTRY:
        raise ValueError(f"an uncertainty family named {family.name!r} is already registered")
    _REGISTRY[family.name] = family


def unregister_family(name: str) -> None:
    """Remove a family added by :func:`register_family`; the built-in :data:`FAMILIES` cannot be removed."""
    if name in FAMILIES:
        raise ValueError(f"the built-in family {name!r} cannot be unregistered")
    if name not in _REGISTRY:
        raise ValueError(f"no uncertainty family named {name!r} is registered")
    del _REGISTRY[name]
