r"""M3DDPG (Li et al. 2019): MADDPG with a minimax critic — the other agents' actions are adversarially perturbed
by one gradient step, in the critic target and in the actor loss.

For agent i, the worst case of its critic over the others' actions within a small ball is approximated by one
normalised gradient step (multi-agent adversarial learning, MAAL):

.. math::

    \hat a_j = a_j - \epsilon\, \frac{\nabla_{a_j} Q_i(s, a)}{\|\nabla_{a_j} Q_i(s, a)\|} \quad (j \ne i),
    \qquad \hat a_i = a_i,

(each other agent's perturbation has norm ε_ij). The sizes are the public trainer's (github.com/dadadidodi/m3ddpg,
``maddpg/trainer/maddpg.py``): in the actor loss ε_ij = ``adv_eps`` = 1e-3 when j is on the other team and
``adv_eps_s`` = 1e-5 when j is a teammate (``adv_rate`` in ``p_train``); in the critic target ε = ``adv_eps`` for
every other agent (``q_train`` computes ``adv_rate`` but scales by ``adv_eps``). Teams as in that code: agents
0 … ``num_adversaries`` − 1 against the rest (MPE's order, adversaries first); ``num_adversaries`` = 0 puts every
agent on one team (cooperative tasks). The critic target uses
Q'_i(s', â') with â' the perturbation of the target policies' actions at s' (under Q'_i); the actor uses
Q_i(s, μ_i(o_i), â_{−i}) with â_{−i} the perturbation of the replayed actions under Q_i. As in the reference code the
perturbed actions are not clipped to the action box. For discrete actions the perturbation acts on the one-hot
encodings the critic reads (the reference code perturbs the relaxed action vectors), with sampled target actions
(K = ``action_samples`` joint actions per next state). Environmental noise is not modelled (Appendix B.3).

Reference: S. Li, Y. Wu, X. Cui, H. Dong, F. Fang, S. Russell (2019). Robust multi-agent reinforcement learning via
minimax deep deterministic policy gradient. AAAI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from deep.config import LearnerConfig
from deep.learner import MultiAgentLearner
from deep.records import TensorBatch

__all__ = ["M3DDPG", "M3DDPGConfig"]


@dataclass
class M3DDPGConfig(LearnerConfig):
    """M3DDPG: the shared fields plus the perturbation size."""

    epsilon: float = 1e-3
    """Norm ε of an opponent's one-step perturbation (the public trainer's ``adv_eps``, default 1e-3), in the actor
    loss; in the critic target every other agent's (as ``q_train`` there)."""
    epsilon_teammate: float = 1e-5
    """Norm of a teammate's perturbation in the actor loss (the public trainer's ``adv_eps_s``, default 1e-5)."""
    num_adversaries: int = 0
    """Agents 0 … num_adversaries − 1 form one team, the rest the other (the public trainer's ``num_adversaries``;
    MPE lists adversaries first). 0: one team (cooperative)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("epsilon", "epsilon_teammate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if isinstance(self.num_adversaries, bool) or not isinstance(self.num_adversaries, int) \
                or self.num_adversaries < 0:
            raise ValueError(f"num_adversaries must be an integer >= 0, got {self.num_adversaries!r}")

    @classmethod
    def _tiny_overrides(cls) -> dict[str, Any]:
        return super()._tiny_overrides()


class M3DDPG(MultiAgentLearner):
    """M3DDPG (module docstring)."""

    algorithm = "m3ddpg"
    config_class = M3DDPGConfig

    def _build_tables(self) -> None:
        super()._build_tables()
        member = torch.zeros(self.F, self.n)
        for i in range(self.n):
            member[self._offsets[i] : self._offsets[i + 1], i] = 1.0
        self._member = member

    def _move_tables(self) -> None:
        super()._move_tables()
        self._member = self._member.to(self.device)

    def epsilon_rates(self, *, target: bool) -> torch.Tensor:
        """ε_ij (N, N) of the module docstring: the actor's team-dependent sizes, or (``target``) ``epsilon`` for
        every other agent; 0 on the diagonal."""
        cfg = self.config
        assert isinstance(cfg, M3DDPGConfig)
        if cfg.num_adversaries > self.n:
            raise ValueError(f"num_adversaries ({cfg.num_adversaries}) exceeds the number of agents ({self.n})")
        team = torch.arange(self.n) < cfg.num_adversaries
        same = team.unsqueeze(1) == team.unsqueeze(0)
        rates = torch.full((self.n, self.n), cfg.epsilon)
        if not target:
            rates = torch.where(same, torch.full_like(rates, cfg.epsilon_teammate), rates)
        return (rates * (1.0 - torch.eye(self.n))).to(self.device)

    def adversarial_joint(self, net: nn.Module, x: torch.Tensor, joint: torch.Tensor, *,
                          target: bool = False) -> torch.Tensor:
        """â for every agent: joint (N, M, F) perturbed in the others' slots by −ε_ij ∇Q_i/‖∇Q_i‖ (per other agent
        j; ε_ij from :meth:`epsilon_rates`)."""
        assert isinstance(self.config, M3DDPGConfig)
        j = joint.detach().requires_grad_(True)
        net.requires_grad_(False)
        try:
            with torch.enable_grad():
                q = self.q_values(net, x, j)
                (g,) = torch.autograd.grad(q.sum(), j)
        finally:
            net.requires_grad_(True)
        per_agent = torch.sqrt((g * g) @ self._member + 1e-12)  # (N, M, N): ‖∇_{a_j} Q_i‖
        norm = per_agent @ self._member.t()  # back to (N, M, F)
        rate = (self.epsilon_rates(target=target) @ self._member.t()).unsqueeze(1).to(g.dtype)  # (N, 1, F)
        return (joint.detach() - rate * g / norm).detach()

    def _sampled_joints(self, logp: torch.Tensor) -> torch.Tensor:
        """K joint one-hot actions per observation from the product policy (N, M, A) log π → (M, K, F)."""
        n, m, a = logp.shape
        k = self.config.action_samples
        idx = torch.multinomial(logp.exp().reshape(n * m, a), k, replacement=True, generator=self.torch_gen)
        onehot = torch.nn.functional.one_hot(idx.reshape(n, m, k), self.act_max).to(logp.dtype)
        return self.to_flat(onehot.permute(1, 2, 0, 3))  # (M, K, F)

    def target(self, batch: TensorBatch) -> torch.Tensor:
        """y_i = r_i + γ (1 − d) Q'_i(s', â'): â' the perturbed target actions (module docstring)."""
        n, gamma = self.n, self.config.gamma
        if self.discrete:
            if self.finite:
                x, obs = self.finite_states()
                x = x[0]
            else:
                x, obs = batch.next_state, batch.next_obs
            with torch.no_grad():
                joints = self._sampled_joints(self.policy_logp(self.actor_target, obs))  # (M, K, F)
            m, k = joints.shape[:2]
            xs = x.unsqueeze(1).expand(m, k, self.S).reshape(m * k, self.S)
            js = joints.reshape(1, m * k, self.F).expand(n, m * k, self.F)
            adv = self.adversarial_joint(self.critic_target, xs, js, target=True)
            with torch.no_grad():
                v = self.q_values(self.critic_target, xs, adv).reshape(n, m, k).mean(dim=-1)
                nxt = torch.einsum("bs,ns->nb", batch.row, v) if self.finite else v
        else:
            with torch.no_grad():
                play = self.nominal_play(self.actor_target, batch.next_obs)
            js = play.flat.unsqueeze(0).expand(n, *play.flat.shape)
            adv = self.adversarial_joint(self.critic_target, batch.next_state, js, target=True)
            with torch.no_grad():
                nxt = self.q_values(self.critic_target, batch.next_state, adv)
        return (batch.rewards + gamma * batch.not_done * nxt).detach()

    def _update_round(self, batch: TensorBatch) -> dict[str, float]:
        metrics = self.critic_step("critic", self.critic, self.target(batch), batch)
        replayed = batch.flat.unsqueeze(0).expand(self.n, *batch.flat.shape)
        joint = self.adversarial_joint(self.critic, batch.state, replayed)
        if self.discrete:
            metrics |= self.discrete_actor_step(batch, joint)
        else:
            metrics |= self.continuous_actor_step(batch, joint)
        return metrics
