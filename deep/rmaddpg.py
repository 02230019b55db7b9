r"""R-MADDPG (Zhang et al. 2020b): MADDPG against a nature player that perturbs the rewards and the transitions
within bounded sets (robustness to model uncertainty; no interaction uncertainty).

For agent i a nature network reads the transition (s, a) and outputs a reward perturbation and a transition
perturbation, each inside its set by construction:

- reward: δ_r = ``reward_radius`` · tanh(·) ∈ (−r̄, r̄) — the interval set around the nominal reward;
- transition: on finite games the Gibbs tilt P̄(· | s, a) of the stored kernel row in its KL (or entropy) ball of
  radius ρ_env (:func:`deep.adversary.kl_ball_tilt`); on continuous states a shift δ_s of the next state with
  ‖δ_s/σ_φ(s, a)‖ < √(2ρ_env), the Gaussian KL ball of the dynamics model φ (Eq. 24), and at rollout time a
  physical-state push with ‖δ/σ_ref‖ < √(2ρ_env) (σ_ref: the environment's ``noise_scale``), the ball map of a
  Gaussian sample whose mean the physical head outputs, trained by Eq. 19's score function on the pushes it made
  (:meth:`deep.nature.NaturePerturbations.physical_push_loss`).

The robust critic target and nature's objective (which it minimises) are

.. math::  y_i = r_i + \delta_r + \gamma (1 - d)\, \bar V'_i(\tilde s'), \qquad
           \bar V'_i = \mathbb E_{a' \sim \pi'} Q'_i(\cdot, a') \text{ under } \bar P \text{ or at } s' + \delta_s,

and the actors are MADDPG's. Nature descends its own critic (``adversary_critic``, trained on the same robust
target) or the agents'. Interaction noise is not modelled (Appendix B.3); ``rho_int`` is unused here.

Reference: K. Zhang, T. Sun, Y. Tao, S. Genc, S. Mallya, T. Başar (2020). Robust multi-agent reinforcement learning
with model uncertainty. NeurIPS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from are_ref.spec import UncertaintySpec
from deep.config import RobustConfig
from deep.learner import MultiAgentLearner
from deep.records import TensorBatch

__all__ = ["RMADDPG", "RMADDPGConfig"]


@dataclass
class RMADDPGConfig(RobustConfig):
    """R-MADDPG: the robust fields (``rho_env``, nature's networks, φ) plus the reward set."""

    reward_radius: float = 0.1
    """Half-width r̄ of the reward uncertainty interval [R − r̄, R + r̄] (absolute reward units; the paper gives
    no value)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.reward_radius, bool) or not (math.isfinite(self.reward_radius) and self.reward_radius >= 0):
            raise ValueError(f"reward_radius must be finite and >= 0, got {self.reward_radius!r}")


class RMADDPG(MultiAgentLearner):
    """R-MADDPG (module docstring)."""

    algorithm = "rmaddpg"
    config_class = RMADDPGConfig

    def _build_extra(self) -> None:
        cfg = self.config
        assert isinstance(cfg, RMADDPGConfig)
        self.uncertainty = UncertaintySpec(family=cfg.family, rho_int=None, rho_env=cfg.rho_env,
                                           structure="rectangular")  # one source: the structures coincide
        self.rho_env, self.rho_int, self.family = self.uncertainty.rho_env, None, self.uncertainty.family
        self.build_robust_parts(int_dim=0, env_dim=self.nature_env_dim(extra=1), joint=False, condition_dim=0,
                                dynamics=not self.finite, behaviour=False)

    def reward_shift(self, raw: torch.Tensor) -> torch.Tensor:
        """δ_r (N, B) = r̄ tanh(raw[..., −1])."""
        assert isinstance(self.config, RMADDPGConfig)
        return self.config.reward_radius * torch.tanh(raw[..., -1])

    def nature_value(self, batch: TensorBatch, raw: torch.Tensor, critic: nn.Module, *, grad: bool) -> torch.Tensor:
        """δ_r + γ (1 − d) V̄'(s̃') (N, B) for nature's perturbation ``raw``; differentiable in ``raw`` if ``grad``."""
        n, gamma = self.n, self.config.gamma
        critic.requires_grad_(False)
        try:
            if self.finite:
                with torch.no_grad():
                    x, obs = self.finite_states()
                    play = self.nominal_play(self.actor_target, obs)
                    assert play.logp is not None and play.log_nominal is not None
                    v = self.discrete_value(critic, x, play.logp, play.log_nominal)[0]
                p_bar = self.next_state_tilt(raw, batch.row)
                nxt = (p_bar * v.unsqueeze(1)).sum(dim=-1)
            else:
                s_tilde = batch.next_state.unsqueeze(0) + self.state_shift(raw, batch.state, batch.flat)
                with torch.no_grad():
                    play = self.nominal_play(self.actor_target, batch.next_obs)
                if self.discrete:
                    assert play.logp is not None and play.log_nominal is not None
                    nxt = self.discrete_value(critic, s_tilde, play.logp, play.log_nominal, grad_x=grad)[0]
                else:
                    nxt = self.q_values(critic, s_tilde, play.flat.unsqueeze(0).expand(n, *play.flat.shape))
        finally:
            critic.requires_grad_(True)
        return self.reward_shift(raw) + gamma * batch.not_done * nxt

    @torch.no_grad()
    def _nominal_value(self, x: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """V_i(x) (N, B) under nature's critic and the target actors' nominal play (no interaction set here)."""
        play = self.nominal_play(self.actor_target, obs)
        if self.discrete:
            assert play.logp is not None and play.log_nominal is not None
            return self.discrete_value(self.adv_critic, x, play.logp, play.log_nominal)[0]
        return self.q_values(self.adv_critic, x, play.flat.unsqueeze(0).expand(self.n, *play.flat.shape))

    def _update_round(self, batch: TensorBatch) -> dict[str, float]:
        metrics: dict[str, float] = {}
        with torch.no_grad():
            raw = self.environment_raw(batch.state, batch.flat, batch.delta[:, :0])
            y = batch.rewards + self.nature_value(batch, raw, self.critic_target, grad=False)
            metrics |= {"charts/reward_shift": float(self.reward_shift(raw).abs().mean())}
        metrics |= self.critic_step("critic", self.critic, y, batch)
        if self.adv_critic is not self.critic:
            with torch.no_grad():
                y_adv = batch.rewards + self.nature_value(batch, raw, self.adv_critic_target, grad=False)
            metrics |= self.critic_step("adv_critic", self.adv_critic, y_adv, batch)
        joint = batch.flat.unsqueeze(0).expand(self.n, *batch.flat.shape)
        if self.discrete:
            metrics |= self.discrete_actor_step(batch, joint)
        else:
            metrics |= self.continuous_actor_step(batch, joint)
        # nature: minimise the robust target under its own critic
        raw = self.environment_raw(batch.state, batch.flat, batch.delta[:, :0])
        per = self.nature_value(batch, raw, self.adv_critic, grad=True).mean(dim=1)
        if not self.finite and self.spec.noise_dim > 0:  # the physical head, trained where it acts (Eq. 19)
            push, stats = self.physical_push_loss(raw, batch, self._nominal_value)
            per = per + push
            metrics |= stats
        assert self.nature is not None
        self._step("environment", per.sum(), list(self.nature.members().values()))
        metrics |= {f"losses/nature_{i}": float(v) for i, v in enumerate(per.detach().cpu())}
        metrics |= self.model_step(batch)
        return metrics
