r"""Nature's perturbations, inside their uncertainty sets by construction (never by a penalty).

Two kinds of sets occur in the deep learners (``docs/deep.md``, ``docs/formulation.md``):

**Categorical KL / entropy balls** (discrete actions, Eq. 8; finite next-state sets, Eq. 9). A perturbed
distribution q of a nominal ν over n categories is the *Gibbs tilt* of a base measure m in the direction of the
adversary's scores z,

.. math::

    q_\beta \propto m\, e^{\beta z}, \qquad \beta \ge 0 \text{ the largest with } \mathrm{KL}(q_\beta \| m) \le r,


with (m, r) = (ν, ρ) for the ``kl`` family and (uniform, ρ + log n − H(ν)) for the ``entropy`` family, because H(ν) −
H(q) ≤ ρ ⇔ KL(q ‖ u) ≤ ρ + log n − H(ν). That reduction is :meth:`are_ref.sets.SetFamily.kl_ball` on numpy arrays; its
torch twin, on log-probabilities and with H(ν) possibly a Monte Carlo estimate (Eq. 27), is :class:`TorchFamily` (one
per family, :func:`torch_family`), the only place in :mod:`deep` that knows a family. KL(q_β ‖ m) is continuous and
nondecreasing in β (d KL/dβ = β Var_{q_β}(z) ≥ 0), so :func:`kl_ball_tilt` finds β by a monotone search (float64, no
gradient; a grid on log β refined eight times, up to the β at which the tilt is the vertex of the top scores to float64
precision — far out when the top scores are nearly tied) and returns the lower end of the final bracket: **KL(q ‖ m) ≤ r
holds for every score vector** (up to the rounding of the returned float32 q, ~1e-7). Every point of the ball's boundary
is some tilt (q = m e^{log(q/m)}), so nothing on the boundary — where a linear worst case lives — is out of reach. The
set is exact at every step.

**Gradient.** On the boundary β = β(z) is a function of the scores (KL(q_{β(z)}(z) ‖ m) = r; the tilt is invariant to
the scale of z), so the gradient of an objective c·q that treats β as a constant (the *fixed-β* gradient
β q ⊙ (c − q·c)) is biased: its stationary directions are z ∝ −q ⊙ (c − q·c), not the worst case z ∝ −c (measured
in ``docs/crossval.md``: 15 % of ΔR off on a three-action game). :func:`kl_ball_tilt` differentiates through β by
the implicit function theorem,

.. math::  \frac{d\beta}{dz} = -\frac{\partial_z \mathrm{KL}(q_\beta(z) \| m)}{\partial_\beta \mathrm{KL}}, \qquad
           \partial_\beta \mathrm{KL} = \beta \operatorname{Var}_{q_\beta}(z),

written as one Newton step on KL(q_β) = r from the solved β₀ whose value is exactly zero (the forward value is the
solved tilt). That gradient is the exact gradient of the constrained map z ↦ q(z) — but on **two** categories the
boundary has two points and q(z) depends only on the sign of z₁ − z₀, so it is zero almost everywhere and an
adversary could never turn. The returned gradient is therefore the mix

.. math::  (1 - \lambda)\, \nabla_z^{\text{implicit}} + \lambda\, \nabla_z^{\text{fixed-}\beta}, \qquad
           \lambda = \text{FIXED\_BETA\_SHARE} = 0.05,

which descends toward the exact worst case on n ≥ 3 categories (the fixed-β share moves the direction by at most
5 % of a step) and is the fixed-β gradient, with the right sign, on two. ``fixed_beta_share=1`` is the fixed-β
gradient alone, ``0`` the pure implicit one. The fixed-β share is taken at the *tempered* tilt β_g = min(β, 3/span z)
(t = β·span ≤ 3, a top-to-bottom ratio of at most e³): a tilt near a vertex (t up to 40, e.g. when the vertex of
the cheapest category is inside the ball, and the whole path with it) has a fixed-β gradient of order e^{−t}, which
freezes an adversary in whatever vertex it reached even after the costs have changed sign (measured on matching
pennies, ``docs/crossval.md``); the tempered one still points the scores toward the cheaper categories. (It is
weighted by q_g/q so that what reaches z is Σ_k ∂f/∂q_k ∂q_g,k/∂z for consumers of q = e^{log q}; categories whose
q is too small to carry ∂f/∂q_k are left out of it.)

**Gaussian KL balls** (continuous actions and states). For a Gaussian with a fixed diagonal covariance a mean shift
δ has KL(N(μ + δ, Σ) ‖ N(μ, Σ)) = ½ ‖δ/σ‖², so KL ≤ ρ ⇔ ‖δ/σ‖ ≤ √(2ρ). :func:`gaussian_ball_shift` maps the
adversary's raw output u to

.. math::  \delta = \sigma \odot \sqrt{2\rho}\; \tanh(\|u\|)\, \frac{u}{\|u\|},

a radial squash of the whole space onto the open ball: ‖δ/σ‖ = √(2ρ) tanh(‖u‖) < √(2ρ) for every u, and every
point of the open ball is reached. (The entropy family is ill-posed here: a mean shift leaves a Gaussian's entropy
unchanged, so that set would be unbounded; see ``formulation.md``.)

:class:`NatureNets` holds the adversary networks of one learner: the interaction adversary δ_ω (Eq. 18) and the
environment adversary P_ξ conditioned on δ (Alg. 1 line 8, Eq. 19) — or, for the GUM ablation, one network that
outputs both perturbations jointly with no conditioning.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from are_ref.sets import SetFamily, get_family
from deep.nets import LoopMLP, StackedMLP, make_multi_mlp

__all__ = [
    "NatureNets",
    "TorchFamily",
    "register_torch_family",
    "torch_family",
    "torch_families",
    "unregister_torch_family",
    "categorical_kl",
    "entropy_ball",
    "gaussian_ball_shift",
    "gaussian_shift_kl",
    "FIXED_BETA_SHARE",
    "kl_ball_tilt",
]

_T_MAX = 40.0  # the search ends at t · gap = 40 (t = β · range(z)): e^{-40} ≈ 4e-18, a vertex to float64 precision
_T_LO = 1e-9  # the search starts at t = 1e-9 (KL ≈ t² Var/2 ≤ 1e-18 there); below it, t = 0
_GRID = 16  # points per refinement round of the monotone search (on log t)
_ROUNDS = 8  # resolution of log t: log(6e22) / 16^8 ≈ 1.2e-8
_T_GRAD = 3.0  # the fixed-β share is taken at t ≤ 3 (module docstring: a saturated tilt has no gradient)

FIXED_BETA_SHARE = 0.05
"""λ of the tilt's gradient (module docstring): the share of the fixed-β gradient mixed into the implicit one, so
that two-category adversaries (where the implicit gradient vanishes) can still move."""


def gaussian_ball_shift(
    raw: torch.Tensor, sigma: torch.Tensor | float, rho: float, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """δ = σ ⊙ √(2ρ) tanh(‖u‖) u/‖u‖ over the unmasked coordinates (see the module docstring).

    Parameters
    ----------
    raw : (..., d) the adversary's unconstrained output u.
    sigma : (..., d) (broadcastable) positive standard deviations of the nominal Gaussian.
    rho : the KL radius ρ ≥ 0.
    mask : (d,) or broadcastable bool/0-1 tensor of the coordinates that exist (padding excluded); None = all.

    Returns
    -------
    δ of the shape of ``raw``, zero on masked-out coordinates, with ‖δ/σ‖ < √(2ρ) on every row.
    """
    if not math.isfinite(rho) or rho < 0:
        raise ValueError(f"rho must be finite and >= 0, got {rho!r}")
    u = raw if mask is None else raw * mask.to(raw.dtype)
    norm = torch.sqrt((u * u).sum(dim=-1, keepdim=True) + 1e-12)
    direction = u * (torch.tanh(norm) / norm)
    return sigma * math.sqrt(2.0 * rho) * direction


def gaussian_shift_kl(delta: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """KL(N(μ + δ, diag σ²) ‖ N(μ, diag σ²)) = ½ Σ (δ/σ)² over the last axis (the measure of that set)."""
    return 0.5 * ((delta / sigma) ** 2).sum(dim=-1)


def categorical_kl(log_q: torch.Tensor, log_m: torch.Tensor) -> torch.Tensor:
    """KL(q ‖ m) over the last axis from log-probabilities (entries with q = 0 contribute 0)."""
    q = log_q.exp()
    terms = torch.where(q > 0, q * (log_q - torch.where(q > 0, log_m, torch.zeros_like(log_m))), torch.zeros_like(q))
    return terms.sum(dim=-1)


def entropy_ball(entropy: torch.Tensor, rho: float, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The entropy set {q : H(ν) − H(q) ≤ ρ} of Eq. 8–9 as a KL ball (log-base, radius) around the uniform u.

    ``entropy`` is H(ν) (..., ) — exact, or the Monte Carlo estimate of Eq. 27; ``valid`` (..., n) marks the
    categories that exist. Returns log u (−inf off ``valid``) and r = max(0, ρ + log n − H(ν)).
    """
    count = valid.sum(dim=-1).to(entropy.dtype)
    log_u = torch.where(valid, -torch.log(count).unsqueeze(-1), torch.full_like(valid, -math.inf, dtype=entropy.dtype))
    radius = torch.clamp(rho + torch.log(count) - entropy, min=0.0)
    return log_u, radius


#: H(ν) on demand: called only by a family whose ball needs the nominal's entropy (an estimate costs samples).
EntropyOf = Callable[[], torch.Tensor]

#: A family's KL ball on log-probabilities: (log ν (..., n), ρ, valid (..., n), H(ν) on demand) → (log m, r).
TorchBall = Callable[[torch.Tensor, float, torch.Tensor, EntropyOf | None], tuple[torch.Tensor, torch.Tensor]]


def _exact_entropy(log_nominal: torch.Tensor) -> torch.Tensor:
    p = log_nominal.exp()
    return -torch.where(p > 0, p * log_nominal, torch.zeros_like(p)).sum(dim=-1)


def _kl_ball_of_kl(log_nominal: torch.Tensor, rho: float, valid: torch.Tensor,
                   entropy: EntropyOf | None) -> tuple[torch.Tensor, torch.Tensor]:
    """kl: the ball itself, m = ν and r = ρ."""
    radius = torch.full(log_nominal.shape[:-1], rho, dtype=log_nominal.dtype, device=log_nominal.device)
    return log_nominal, radius


def _kl_ball_of_entropy(log_nominal: torch.Tensor, rho: float, valid: torch.Tensor,
                        entropy: EntropyOf | None) -> tuple[torch.Tensor, torch.Tensor]:
    """entropy: m = the uniform over ``valid``, r = max(0, ρ + log n − H(ν)) (:func:`entropy_ball`)."""
    h = entropy() if entropy is not None else _exact_entropy(log_nominal)
    return entropy_ball(h, rho, valid)


@dataclass(frozen=True)
class TorchFamily:
    """The torch twin of one :class:`are_ref.sets.SetFamily`: the same set as a KL ball (log m, r), on tensors.

    Attributes:
        name: the family's registry name (:func:`are_ref.sets.get_family`).
        ball: the reduction (``TorchBall``); :meth:`kl_ball` calls it.
    """

    name: str
    ball: TorchBall

    @property
    def core(self) -> SetFamily:
        """The numpy family this twins (its exact solvers and its flags)."""
        return get_family(self.name)

    @property
    def anchored(self) -> bool:
        """Whether the ball's base is the nominal itself (:attr:`are_ref.sets.SetFamily.base_is_nominal`): then
        KL(q ‖ ν) ≤ ρ is the set (logged as ``sets/*_kl``), and the family has a Gaussian form (a mean shift of
        the nominal Gaussian, :func:`gaussian_ball_shift`) — an unanchored one is ill-posed for Gaussians."""
        return bool(self.core.base_is_nominal)

    def kl_ball(self, log_nominal: torch.Tensor, rho: float, valid: torch.Tensor, *,
                entropy: EntropyOf | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The set U(ν, ρ) as the KL ball {q : KL(q ‖ m) ≤ r}: returns log m (..., n) and r (...,).

        ``log_nominal`` (..., n) is log ν (−inf off the support); ``valid`` (..., n) marks the categories that
        exist (padding excluded); ``entropy``, when given, returns H(ν) (...,) for the families that need it —
        the Monte Carlo estimate of Eq. 27, say — and is not called otherwise (default: the exact H(ν)).
        """
        return self.ball(log_nominal, rho, valid, entropy)


_TWINS: dict[str, TorchFamily] = {
    "kl": TorchFamily("kl", _kl_ball_of_kl),
    "entropy": TorchFamily("entropy", _kl_ball_of_entropy),
}
_BUILT_IN_TWINS = frozenset(_TWINS)


def torch_family(name: str) -> TorchFamily:
    """The torch twin of the family ``name``; ValueError for a family unknown to :mod:`are_ref.sets` (listing the
    valid names) or one without a twin here."""
    get_family(name)
    twin = _TWINS.get(name)
    if twin is None:
        raise ValueError(f"the uncertainty family {name!r} has no torch twin in deep.adversary "
                         f"(register_torch_family); twins: {', '.join(_TWINS)}")
    return twin


def torch_families() -> tuple[str, ...]:
    """The families the deep learners can use: those of :mod:`are_ref.sets` that have a torch twin."""
    return tuple(name for name in _TWINS if _registered(name))


def _registered(name: str) -> bool:
    try:
        get_family(name)
    except ValueError:
        return False
    return True


def register_torch_family(twin: TorchFamily) -> None:
    """Add the torch twin of a family registered in :mod:`are_ref.sets` (:func:`are_ref.sets.register_family`);
    ValueError if the core does not know it or a twin of that name exists."""
    get_family(twin.name)
    if twin.name in _TWINS:
        raise ValueError(f"a torch twin of the family {twin.name!r} is already registered")
    _TWINS[twin.name] = twin


def unregister_torch_family(name: str) -> None:
    """Remove a twin added by :func:`register_torch_family` (not a built-in one)."""
    if name in _BUILT_IN_TWINS:
        raise ValueError(f"the built-in twin {name!r} cannot be unregistered")
    if name not in _TWINS:
        raise ValueError(f"no torch twin named {name!r} is registered")
    del _TWINS[name]


def _log_tilt(log_m: torch.Tensor, z: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    return torch.log_softmax(log_m + beta.unsqueeze(-1) * z, dim=-1)


def kl_ball_tilt(log_base: torch.Tensor, scores: torch.Tensor, radius: torch.Tensor | float, *,
                 fixed_beta_share: float = FIXED_BETA_SHARE) -> torch.Tensor:
    """log q for q ∝ m e^{βz} with the largest β such that KL(q ‖ m) ≤ r (module docstring).

    Parameters
    ----------
    log_base : (..., n) log m; ``-inf`` marks categories outside the support (padding, zero nominal mass); every
        row needs at least one finite entry.
    scores : (..., n) the adversary's scores z (differentiable).
    radius : r ≥ 0, a float or a tensor broadcastable to the batch shape (...,).
    fixed_beta_share : λ ∈ [0, 1] of the gradient (1 − λ) implicit + λ fixed-β (module docstring); the forward
        value does not depend on it.

    Returns
    -------
    log q (..., n) in the dtype of ``scores``; ``-inf`` outside the support.
    """
    if log_base.shape != scores.shape:
        raise ValueError(f"log_base {tuple(log_base.shape)} and scores {tuple(scores.shape)} must have the same shape")
    lam = float(fixed_beta_share)
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f"fixed_beta_share must be in [0, 1], got {fixed_beta_share!r}")
    supp = torch.isfinite(log_base)
    with torch.no_grad():
        lm = torch.log_softmax(log_base.detach().double(), dim=-1)  # normalised base
        zd = torch.where(supp, scores.detach().double(), torch.zeros_like(lm))
        r = torch.as_tensor(radius, dtype=torch.float64, device=lm.device).expand(lm.shape[:-1])
        big = torch.finfo(torch.float64).max
        zmax = torch.where(supp, zd, torch.full_like(zd, -big)).amax(dim=-1)
        zmin = torch.where(supp, zd, torch.full_like(zd, big)).amin(dim=-1)
        span = (zmax - zmin).clamp_min(1e-300)
        const = (zmax - zmin) <= 1e-12
        zs = (zd - zmax.unsqueeze(-1)) / span.unsqueeze(-1)  # in [-1, 0] on the support

        def kl_at(t: torch.Tensor) -> torch.Tensor:
            # KL(q_t ‖ m) = t E_q[z̃] − log E_m e^{t z̃}, with z̃ the rescaled scores; t (G, ...) against rows (...)
            a = lm + t.unsqueeze(-1) * zs
            log_z = torch.logsumexp(a, dim=-1)
            q = torch.exp(a - log_z.unsqueeze(-1))
            return (t * (q * zs).sum(dim=-1) - log_z).clamp_min(0.0)

        # the path ends at the vertex of the top scores once t·gap ≫ 1, gap the distance from the top to the next
        # lower score (relative to the span): search t ∈ [T_LO, 40 / gap] on a log grid (nearly tied top scores
        # need t far above 40), keeping the largest grid point with KL ≤ r (KL is nondecreasing in t)
        below = supp & (zs < -1e-12)
        second = torch.where(below, zs, torch.full_like(zs, -2.0)).amax(dim=-1)
        gap = torch.where(second > -1.5, -second, torch.ones_like(second)).clamp_min(1e-12)
        t_hi = _T_MAX / gap
        log_lo = torch.full_like(r, math.log(_T_LO))
        width = torch.log(t_hi) - log_lo
        frac = torch.linspace(0.0, 1.0, _GRID + 1, dtype=torch.float64, device=lm.device)[1:]
        frac = frac.view(-1, *([1] * r.dim()))
        start_ok = kl_at(torch.full_like(r, _T_LO)) <= r
        for _ in range(_ROUNDS):
            us = log_lo.unsqueeze(0) + frac * width.unsqueeze(0)  # (G, ...)
            ok = kl_at(torch.exp(us)) <= r.unsqueeze(0)
            count = ok.sum(dim=0).to(torch.float64)  # ok is a prefix of the grid (monotone)
            log_lo = log_lo + count / _GRID * width
            width = width / _GRID
        top = kl_at(t_hi) <= r  # the whole path is inside the ball: β is not set by the constraint, t = t_hi
        lo = torch.where(start_ok, torch.exp(torch.minimum(log_lo, torch.log(t_hi))), torch.zeros_like(r))
        t = torch.where(const | (r <= 0), torch.zeros_like(lo), lo)
        beta0 = t / span
        q0 = torch.exp(_log_tilt(lm, zd, beta0))
        mean0 = (q0 * zd).sum(dim=-1, keepdim=True)
        slope = beta0 * (q0 * (zd - mean0) ** 2).sum(dim=-1)  # ∂_β KL = β Var_q(z)
        active = (beta0 > 0) & ~top & (slope > 1e-12) & (t <= _T_MAX)  # beyond: near-ties, left to the share
    lm_s = log_base.to(scores.dtype)
    z = torch.where(supp, scores, torch.zeros_like(scores))
    value = _log_tilt(lm_s, z, beta0.to(scores.dtype))
    if not torch.is_grad_enabled() or not scores.requires_grad:
        return value
    # zero-valued terms that carry the gradient: (1 − λ) implicit + λ fixed-β (at the tempered β_g)
    beta_g = torch.minimum(beta0, _T_GRAD / span).to(scores.dtype)
    # Consumers read q = e^{log q}, so the upstream gradient at log q_k is q_k ∂f/∂q_k: weighting the tempered term
    # by q_g/q passes on Σ_k ∂f/∂q_k ∂q_g,k/∂z. Categories where q_k is too small to carry ∂f/∂q_k (below e^{−60}
    # q_g,k, or near the dtype's underflow) are left out of the tempered tilt (renormalised over the rest), so that
    # its mean-subtraction stays balanced.
    with torch.no_grad():
        full = _log_tilt(lm_s, z, beta_g)
        floor = math.log(torch.finfo(scores.dtype).tiny) + 20.0
        known = supp & (value - full >= -60.0) & (value >= floor)
        ratio = torch.where(known, torch.exp(torch.clamp(full - value, max=60.0)), torch.zeros_like(value))
    lm_k = torch.where(known, lm_s, torch.full_like(lm_s, -math.inf))
    fixed = torch.where(known, _log_tilt(lm_k, torch.where(known, z, torch.zeros_like(z)), beta_g),
                        torch.zeros_like(value))
    out = value.detach() + lam * ratio * (fixed - fixed.detach())
    if lam < 1.0:
        # implicit: β(z) = β₀ − (KL(q_β₀(z)) − KL.detach()) / ∂_β KL is β₀ in value, dβ/dz = −∂_z KL / ∂_β KL
        zd64 = z.double()
        a = lm + beta0.unsqueeze(-1) * zd64
        log_norm = torch.logsumexp(a, dim=-1)
        kl = beta0 * (torch.exp(a - log_norm.unsqueeze(-1)) * zd64).sum(dim=-1) - log_norm
        safe = torch.where(active, slope, torch.ones_like(slope))
        step = torch.where(active, (kl - kl.detach()) / safe, torch.zeros_like(kl))
        implicit = _log_tilt(lm_s, z, (beta0 - step).to(scores.dtype))
        carry = torch.where(supp, implicit - implicit.detach(), torch.zeros_like(implicit))  # −inf − (−inf) off supp
        out = out + (1.0 - lam) * carry
    return out


class NatureNets(nn.Module):
    """The adversary networks of N natures (one per agent), batched like the agents' own networks.

    Hierarchical (ARE-AC): the interaction adversary δ_ω reads the state x and outputs ``int_dim`` numbers (scores
    over the others' joint action, or a raw shift of their actions); the environment adversary P_ξ reads
    (s, a, δ) — the transition's state and joint action *and the interaction perturbation* (Alg. 1 line 8) — and
    outputs ``env_dim`` numbers (scores over next states, or a raw state shift, plus optional extra heads).

    Joint (the GUM ablation): one network reads (x, a) and outputs both blocks at once; the environment block does
    not see δ. Evaluated at the interaction's state with the nominal joint action there, and at the transition's
    (s, a) for the environment block.

    Either source can be absent (``int_dim == 0`` or ``env_dim == 0``).
    """

    def __init__(
        self,
        n: int,
        state_dim: int,
        action_dim: int,
        int_dim: int,
        env_dim: int,
        hidden: tuple[int, ...],
        *,
        joint: bool,
        batched: bool,
        condition_dim: int = 0,
    ) -> None:
        super().__init__()
        if int_dim == 0 and env_dim == 0:
            raise ValueError("NatureNets needs at least one source (int_dim or env_dim > 0)")
        if joint and condition_dim:
            raise ValueError("the joint (GUM) adversary is not conditioned on δ (condition_dim must be 0)")
        self.joint = joint
        self.int_dim, self.env_dim = int_dim, env_dim
        self.condition_dim = condition_dim
        self.state_dim, self.action_dim = state_dim, action_dim
        self.inter: StackedMLP | LoopMLP | None = None
        self.env: StackedMLP | LoopMLP | None = None
        self.both: StackedMLP | LoopMLP | None = None
        if joint:
            d_in = state_dim + action_dim
            self.both = make_multi_mlp([d_in] * n, [int_dim + env_dim] * n, hidden, batched=batched)
        else:
            if int_dim > 0:
                self.inter = make_multi_mlp([state_dim] * n, [int_dim] * n, hidden, batched=batched)
            if env_dim > 0:
                d_in = state_dim + action_dim + condition_dim
                self.env = make_multi_mlp([d_in] * n, [env_dim] * n, hidden, batched=batched)

    def interaction(self, x: torch.Tensor, a_nominal: torch.Tensor) -> torch.Tensor:
        """x (n, M, state_dim), a_nominal (n, M, action_dim) → raw interaction output (n, M, int_dim)."""
        if self.int_dim == 0:
            raise ValueError("this nature has no interaction adversary")
        if self.both is not None:
            return self.both(torch.cat([x, a_nominal], dim=-1))[..., : self.int_dim]
        assert self.inter is not None
        return self.inter(x)

    def environment(self, s: torch.Tensor, a: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """s (n, M, state_dim), a (n, M, action_dim), δ (n, M, condition_dim) → raw output (n, M, env_dim).

        δ is read only by a conditioned environment adversary (``condition_dim > 0``, Alg. 1 line 8)."""
        if self.env_dim == 0:
            raise ValueError("this nature has no environment adversary")
        if self.both is not None:
            return self.both(torch.cat([s, a], dim=-1))[..., self.int_dim :]
        assert self.env is not None
        if self.condition_dim == 0:
            return self.env(torch.cat([s, a], dim=-1))
        if delta.shape[-1] != self.condition_dim:
            raise ValueError(f"δ has {delta.shape[-1]} entries, the environment adversary reads {self.condition_dim}")
        return self.env(torch.cat([s, a, delta], dim=-1))

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """Parameters per optimiser: one group for GUM, one per adversary otherwise."""
        if self.both is not None:
            return {"nature": list(self.both.parameters())}
        groups: dict[str, list[nn.Parameter]] = {}
        if self.inter is not None:
            groups["interaction"] = list(self.inter.parameters())
        if self.env is not None:
            groups["environment"] = list(self.env.parameters())
        return groups

    def members(self) -> dict[str, StackedMLP | LoopMLP]:
        """The constituent multi-networks by name (for per-member gradient clipping and divergence checks)."""
        out: dict[str, StackedMLP | LoopMLP] = {}
        for name, net in (("nature", self.both), ("interaction", self.inter), ("environment", self.env)):
            if net is not None:
                out[name] = net
        return out
