r"""Nature's perturbations, inside their uncertainty sets by construction (never by a penalty).

Two kinds of sets occur in the deep learners (``docs/deep.md``, ``shared/design/formulation.md``):

**Categorical KL / entropy balls** (discrete actions, Eq. 8; finite next-state sets, Eq. 9). A perturbed
distribution q of a nominal ν over n categories is the *Gibbs tilt* of a base measure m in the direction of the
adversary's scores z,

.. math::

    q_\beta \propto m\, e^{\beta z}, \qquad \beta \ge 0 \text{ the largest with } \mathrm{KL}(q_\beta \| m) \le r,


with (m, r) = (ν, ρ) for the ``kl`` family and (uniform, ρ + log n − H(ν)) for the ``entropy`` family, because
H(ν) − H(q) ≤ ρ ⇔ KL(q ‖ u) ≤ ρ + log n − H(ν) (the identity :mod:`are_ref.worst_case` uses). KL(q_β ‖ m) is
continuous and nondecreasing in β (d KL/dβ = β Var_{q_β}(z) ≥ 0), so :func:`kl_ball_tilt` finds β by a monotone search
(float64, no gradient; a monotone grid search refined seven times) and returns the lower end of the final
bracket: **KL(q ‖ m) ≤ r holds for every score vector** (up to the rounding of the returned float32 q, ~1e-7).
Every point of the ball's boundary is some tilt (q = m e^{log(q/m)}),
so nothing on the boundary — where a linear worst case lives — is out of reach. Gradients reach the adversary
through z at the solved β (β itself is treated as a constant), and the set is exact at every step.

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

import torch
from torch import nn

from deep.nets import LoopMLP, StackedMLP, make_multi_mlp

__all__ = [
    "NatureNets",
    "categorical_kl",
    "entropy_ball",
    "gaussian_ball_shift",
    "gaussian_shift_kl",
    "kl_ball_tilt",
]

_T_MAX = 60.0  # search range for t = β · range(z): e^{-60} ≈ 1e-26, a vertex to float64 precision
_GRID = 16  # points per refinement round of the monotone search
_ROUNDS = 7  # resolution of t: _T_MAX / 16^7 ≈ 2e-7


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


def _log_tilt(log_m: torch.Tensor, z: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    return torch.log_softmax(log_m + beta.unsqueeze(-1) * z, dim=-1)


def kl_ball_tilt(log_base: torch.Tensor, scores: torch.Tensor, radius: torch.Tensor | float) -> torch.Tensor:
    """log q for q ∝ m e^{βz} with the largest β such that KL(q ‖ m) ≤ r (module docstring).

    Parameters
    ----------
    log_base : (..., n) log m; ``-inf`` marks categories outside the support (padding, zero nominal mass); every
        row needs at least one finite entry.
    scores : (..., n) the adversary's scores z (differentiable).
    radius : r ≥ 0, a float or a tensor broadcastable to the batch shape (...,).

    Returns
    -------
    log q (..., n) in the dtype of ``scores``; ``-inf`` outside the support.
    """
    if log_base.shape != scores.shape:
        raise ValueError(f"log_base {tuple(log_base.shape)} and scores {tuple(scores.shape)} must have the same shape")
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

        # monotone search: KL(t) is nondecreasing, so keep the largest grid point with KL <= r, refine around it
        lo = torch.zeros_like(r)
        width = torch.full_like(r, _T_MAX)
        frac = torch.linspace(0.0, 1.0, _GRID + 1, dtype=torch.float64, device=lm.device)[1:]
        frac = frac.view(-1, *([1] * r.dim()))
        for _ in range(_ROUNDS):
            ts = lo.unsqueeze(0) + frac * width.unsqueeze(0)  # (G, ...)
            ok = kl_at(ts) <= r.unsqueeze(0)
            count = ok.sum(dim=0).to(torch.float64)  # ok is a prefix of the grid (monotone)
            lo = lo + count / _GRID * width
            width = width / _GRID
        t = torch.where(const | (r <= 0), torch.zeros_like(lo), lo)
        beta = (t / span).to(scores.dtype)
    lm_s = log_base.to(scores.dtype)
    z = torch.where(supp, scores, torch.zeros_like(scores))
    return _log_tilt(lm_s, z, beta)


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
