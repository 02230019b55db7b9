r"""MADDPG (Lowe et al. 2017): centralised critics, decentralised actors, no robustness mechanism.

For every agent i, a critic Q_i(s, a_1, …, a_N) on the global state and the joint action and an actor π_i(· | o_i)
(continuous: deterministic μ_i with Gaussian exploration; discrete: a softmax policy). One update round on a
mini-batch (s, a, r, s') from the replay buffer:

.. math::

    y_i &= r_i + \gamma\,(1 - d)\; \mathbb{E}_{a' \sim \pi'(\cdot \mid o')}\, Q'_i(s', a') \\
    \mathcal L(\psi_i) &= \big(Q_{\psi_i}(s, a) - y_i\big)^2 \qquad \text{(Eq. 20–21)} \\
    \nabla_{\theta_i} J &= \nabla_{a_i} Q_i(s, a_1, \dots, \mu_i(o_i), \dots, a_N)\, \nabla_{\theta_i} \mu_i(o_i)
    \quad \text{(continuous; the others' actions from the buffer)}

with target networks π', Q' (Polyak τ). Discrete actors use the ratio form of Eq. 17/22 (see
``LearnerConfig.discrete_actor_gradient``) against the replayed actions of the others — the original MADDPG used a
Gumbel-softmax relaxation instead; the likelihood-ratio form keeps one discrete actor update for every learner here.
On finite games the expectation over s' is taken exactly with the stored kernel row.

Reference: R. Lowe, Y. Wu, A. Tamar, J. Harb, P. Abbeel, I. Mordatch (2017). Multi-agent actor-critic for mixed
cooperative-competitive environments. NeurIPS.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from deep.config import LearnerConfig
from deep.learner import MultiAgentLearner
from deep.records import TensorBatch

__all__ = ["MADDPG", "MADDPGConfig"]


@dataclass
class MADDPGConfig(LearnerConfig):
    """MADDPG has only the shared fields (:class:`deep.config.LearnerConfig`, Tables 2–3)."""


class MADDPG(MultiAgentLearner):
    """MADDPG on any :class:`~deep.envs.base.EnvSpec` (module docstring)."""

    algorithm = "maddpg"
    config_class = MADDPGConfig

    @torch.no_grad()
    def target(self, batch: TensorBatch) -> torch.Tensor:
        """y_i (N, B): r_i + γ (1 − d) E_{a' ∼ π'} Q'_i(s', a')."""
        if self.finite:
            x, obs = self.finite_states()
            play = self.nominal_play(self.actor_target, obs)
            assert play.logp is not None and play.log_nominal is not None
            v = self.discrete_value(self.critic_target, x, play.logp, play.log_nominal)[0]  # (N, S)
            nxt = torch.einsum("bs,ns->nb", batch.row, v)
        elif self.discrete:
            play = self.nominal_play(self.actor_target, batch.next_obs)
            assert play.logp is not None and play.log_nominal is not None
            xs = batch.next_state.unsqueeze(0).expand(self.n, *batch.next_state.shape)
            nxt = self.discrete_value(self.critic_target, xs, play.logp, play.log_nominal)[0]
        else:
            play = self.nominal_play(self.actor_target, batch.next_obs)
            nxt = self.q_values(self.critic_target, batch.next_state, play.flat)
        return batch.rewards + self.config.gamma * batch.not_done * nxt

    def _update_round(self, batch: TensorBatch) -> dict[str, float]:
        metrics = self.critic_step("critic", self.critic, self.target(batch), batch)
        joint = batch.flat.unsqueeze(0).expand(self.n, *batch.flat.shape)  # the others' replayed actions
        if self.discrete:
            metrics |= self.discrete_actor_step(batch, joint)
        else:
            metrics |= self.continuous_actor_step(batch, joint)
        return metrics
