r"""M3DDPG (Li et al. 2019): MADDPG with a minimax critic — the other agents' actions are adversarially perturbed
by one gradient step, in the critic target and in the actor loss.

For agent i, the worst case of its critic over the others' actions within a small ball is approximated by one
normalised gradient step (multi-agent adversarial learning, MAAL):

.. math::

    \hat a_j = a_j - \epsilon\, \frac{\nabla_{a_j} Q_i(s, a)}{\|\nabla_{a_j} Q_i(s, a)\|} \quad (j \ne i),
    \qquad \hat a_i = a_i,

(each other agent's perturbation has norm ε, as in the reference code's ``adv_eps``). The critic target uses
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

    epsilon: float = 0.01
    """Norm ε of each other agent's one-step perturbation (M3DDPG's ``adv_eps``; the paper reports 1e-5 … 1e-2 on
    MPE, here the largest)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.epsilon, bool) or not (math.isfinite(self.epsilon) and self.epsilon >= 0):
            raise ValueError(f"epsilon must be finite and >= 0, got {self.epsilon!r}")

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

    def adversarial_joint(self, net: nn.Module, x: torch.Tensor, joint: torch.Tensor) -> torch.Tensor:
        """â for every agent: joint (N, M, F) perturbed in the others' slots by −ε ∇Q_i/‖∇Q_i‖ (per other agent)."""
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
        others = (~self._own_mask).unsqueeze(1).to(g.dtype)
        return (joint.detach() - self.config.epsilon * g / norm * others).detach()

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
            adv = self.adversarial_joint(self.critic_target, xs, js)
            with torch.no_grad():
                v = self.q_values(self.critic_target, xs, adv).reshape(n, m, k).mean(dim=-1)
                nxt = torch.einsum("bs,ns->nb", batch.row, v) if self.finite else v
        else:
            with torch.no_grad():
                play = self.nominal_play(self.actor_target, batch.next_obs)
            js = play.flat.unsqueeze(0).expand(n, *play.flat.shape)
            adv = self.adversarial_joint(self.critic_target, batch.next_state, js)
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
