r"""Probabilistic models fitted by maximum likelihood: the dynamics model φ of Eq. 24 and a behaviour model.

**Dynamics model φ** (Table 3 "Transition Model": state and joint action in, two hidden layers, mean and log-variance
heads of size state_dim). It predicts N(μ(s, a), diag σ²(s, a)) for the next state and is trained by the Gaussian
negative log-likelihood of Eq. 24, summed over the state coordinates,

.. math::

    \mathcal L_{\text{dyn}} = \frac1N \sum_k \sum_d \Big[\frac{(s'^k_d - \mu_d(s^k, a^k))^2}{2\sigma_d^2(s^k, a^k)}
           + \log \sigma_d(s^k, a^k)\Big].

Its σ gives the environmental entropy of Eq. 23 and the shape of the environment adversary's Gaussian KL ball
(‖δ/σ‖ ≤ √(2ρ_env)). The mean is parameterised as μ = s + f(s, a) (a residual; the loss is Eq. 24 as written), and the
log-variance is kept in [logvar_min, logvar_max] by soft (softplus) bounds as in PETS (Chua et al. 2018), which keeps
Eq. 24 bounded below when a coordinate is deterministic.

**Behaviour model** (one per agent): P̂(a_i | o_i) fitted to the *executed* actions, categorical for discrete actions
and a diagonal Gaussian for continuous ones, by the same negative log-likelihood. The factorised joint of Eq. 26 is
built from these, so the interaction entropy of Eq. 27 measures how unpredictable the agents' play actually is —
exploration and injected interaction noise included — which is what Fig. 6–7 look at. For continuous actions its σ
also scales the interaction adversary's Gaussian KL ball (the KL ball of the others' behaviour Gaussians).

References: Eq. 23–27 of the paper; K. Chua, R. Calandra, R. McAllister, S. Levine (2018), Deep reinforcement
learning in a handful of trials using probabilistic dynamics models (NeurIPS) for the bounded log-variance.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from deep.entropy_estimates import LOG_2PI_E
from deep.nets import LoopMLP, StackedMLP, make_multi_mlp

__all__ = ["BehaviourModel", "GaussianDynamics", "bounded_logvar"]


def bounded_logvar(raw: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """Soft bounds: high − softplus(high − raw), then low + softplus(· − low) (PETS)."""
    v = high - F.softplus(high - raw)
    return low + F.softplus(v - low)


class GaussianDynamics(nn.Module):
    """φ: (s, a) ↦ N(s + f(s, a), diag exp(logvar(s, a))) (module docstring).

    Parameters
    ----------
    state_dim, action_dim : sizes of s and of the flat joint action encoding.
    hidden : hidden widths (Table 3 leaves "hidden_dim" open; the configs default to (200, 200)).
    logvar_min, logvar_max : soft bounds of the predicted log-variance.
    """

    def __init__(
        self, state_dim: int, action_dim: int, hidden: Sequence[int], logvar_min: float = -10.0, logvar_max: float = 2.0
    ) -> None:
        super().__init__()
        if logvar_min >= logvar_max:
            raise ValueError(f"need logvar_min < logvar_max, got {logvar_min}, {logvar_max}")
        self.state_dim = state_dim
        self.net = make_multi_mlp([state_dim + action_dim], [2 * state_dim], hidden, batched=True)
        self.logvar_min, self.logvar_max = float(logvar_min), float(logvar_max)

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """s (B, state_dim), a (B, action_dim) → mean, logvar, each (B, state_dim)."""
        out = self.net(torch.cat([s, a], dim=-1).unsqueeze(0))[0]
        mean = s + out[:, : self.state_dim]
        logvar = bounded_logvar(out[:, self.state_dim :], self.logvar_min, self.logvar_max)
        return mean, logvar

    def nll(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Eq. 24, averaged over the batch (a scalar)."""
        mean, logvar = self(s, a)
        per = 0.5 * (s_next - mean) ** 2 * torch.exp(-logvar) + 0.5 * logvar
        return per.sum(dim=-1).mean()

    def std(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """σ(s, a) (B, state_dim)."""
        return torch.exp(0.5 * self(s, a)[1])

    def entropy(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Eq. 23 per transition (B,)."""
        return 0.5 * (LOG_2PI_E + self(s, a)[1]).sum(dim=-1)


class BehaviourModel(nn.Module):
    """P̂(a_i | o_i) for every agent, fitted to executed actions (module docstring); batched like the actors.

    Parameters
    ----------
    obs_dims, action_dims : per-agent sizes (number of actions when discrete).
    discrete : categorical (logits) or diagonal Gaussian (mean, logvar) heads.
    hidden, batched : network widths and batching mode.
    """

    valid: torch.Tensor
    mean_idx: torch.Tensor
    var_idx: torch.Tensor

    def __init__(
        self,
        obs_dims: Sequence[int],
        action_dims: Sequence[int],
        discrete: bool,
        hidden: Sequence[int],
        *,
        batched: bool = True,
        logvar_min: float = -10.0,
        logvar_max: float = 2.0,
    ) -> None:
        super().__init__()
        self.discrete = discrete
        self.action_dims = tuple(int(d) for d in action_dims)
        self.act_max = max(self.action_dims)
        outs = self.action_dims if discrete else tuple(2 * d for d in self.action_dims)
        self.net: StackedMLP | LoopMLP = make_multi_mlp(obs_dims, outs, hidden, batched=batched)
        self.logvar_min, self.logvar_max = float(logvar_min), float(logvar_max)
        n = len(self.action_dims)
        valid = torch.zeros(n, self.act_max, dtype=torch.bool)
        # member i writes [mean_i (d_i), logvar_i (d_i)] in its first 2 d_i outputs: gather indices per agent
        mean_idx = torch.zeros(n, self.act_max, dtype=torch.long)
        var_idx = torch.zeros(n, self.act_max, dtype=torch.long)
        for i, d in enumerate(self.action_dims):
            valid[i, :d] = True
            mean_idx[i, :d] = torch.arange(d)
            var_idx[i, :d] = torch.arange(d, 2 * d)
        self.register_buffer("valid", valid)
        self.register_buffer("mean_idx", mean_idx)
        self.register_buffer("var_idx", var_idx)

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (n, B, obs_max) → masked logits (n, B, A_max) (−inf on absent actions). Discrete only."""
        if not self.discrete:
            raise ValueError("logits: this behaviour model is Gaussian (continuous actions)")
        out = self.net(obs)[..., : self.act_max]
        return out.masked_fill(~self.valid.unsqueeze(1), float("-inf"))

    def gaussian(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (n, B, obs_max) → mean, logvar (n, B, act_max) (zero-padded). Continuous only."""
        if self.discrete:
            raise ValueError("gaussian: this behaviour model is categorical (discrete actions)")
        out = self.net(obs)
        n, b = out.shape[:2]
        valid = self.valid.unsqueeze(1)
        mean = out.gather(2, self.mean_idx.unsqueeze(1).expand(n, b, self.act_max)) * valid
        raw = out.gather(2, self.var_idx.unsqueeze(1).expand(n, b, self.act_max))
        logvar = bounded_logvar(raw, self.logvar_min, self.logvar_max) * valid
        return mean, logvar

    def nll(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Mean negative log-likelihood of executed actions (n, B, act_max) (one-hot when discrete), summed over
        agents (each member's gradient is its own agent's NLL)."""
        if self.discrete:
            logp = torch.log_softmax(self.logits(obs), dim=-1)
            return -(torch.where(actions > 0, logp, torch.zeros_like(logp)) * actions).sum(dim=-1).mean(dim=1).sum()
        mean, logvar = self.gaussian(obs)
        per = 0.5 * ((actions - mean) ** 2 * torch.exp(-logvar) + logvar)
        per = per * self.valid.unsqueeze(1)
        return per.sum(dim=-1).mean(dim=1).sum()
