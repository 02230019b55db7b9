r"""The machinery every multi-agent learner shares: networks for N agents, acting, the replay buffer, critic and actor
steps, checkpoints.

Each algorithm file (:mod:`deep.maddpg`, :mod:`deep.m3ddpg`, :mod:`deep.rmaddpg`, :mod:`deep.are_ac`) subclasses
:class:`MultiAgentLearner`, adds its config fields and networks, and writes its own update round
(:meth:`MultiAgentLearner._update_round`): the critic target, the actor loss and — for the robust learners — nature's
losses. What they share is written once, here and in the modules beside it: the hyperparameters in
:mod:`deep.config`, the records (:class:`~deep.records.Decision`, :class:`~deep.records.TensorBatch`) in
:mod:`deep.records`, the joint-action index tables in :mod:`deep.layout` and nature's perturbations in
:mod:`deep.nature` (the two bases of :class:`MultiAgentLearner`).

Layout. Agents are i = 0..N−1. Per-agent tensors are zero-padded and stacked on a leading agent axis: observations
(N, B, obs_max), actor outputs (N, B, act_max). The joint action enters the critics as a *flat* vector of size
F = Σ_i d_i (d_i = A_i one-hot entries for discrete actions, the action dimension otherwise), in agent order.
Every agent's critic Q_i sees the global state and the flat joint action (Table 3: centralised critics, Eq. 20–21).

Discrete actions (tabular games, discrete MPE). Policies are stochastic softmax actors π_i(· | o_i). For agent i the
others' joint action b ∈ A_{−i} (C order over the others, as in :class:`are_ref.AgentView`) has the nominal
distribution ν_i = ∏_{j≠i} π_j; nature's interaction perturbation is a distribution q_i over A_{−i}
(:func:`deep.adversary.kl_ball_tilt`). Values E_{a_i ∼ π_i, b ∼ q_i} Q_i(x, a_i, b) are computed by
:meth:`MultiAgentLearner.discrete_value` exactly (enumerating A_i × A_{−i} when that is at most
``exact_joint_limit``) or from K samples with a score-function surrogate for the gradients (Eq. 17–18).

Continuous actions (MPE [0, 1], MuJoCo [−1, 1]). Deterministic actors a_i = μ_i(o_i) (Tanh output scaled to the
bounds), Gaussian exploration; nature shifts the others' actions within the Gaussian KL ball
(:func:`deep.adversary.gaussian_ball_shift`).

Finite games (``tabular:*``). The state set is finite and one-hot, and the buffer stores the nominal kernel row
P(· | s, a) of each transition (Alg. 1 line 12 stores P_ξ): critic targets use the exact expectation over the next
state, Σ_{s'} P̄(s' | s, a) V(s'), with V evaluated once per update at every state.

Rollouts (Alg. 1 lines 3–13). In episode e nature k = e mod N is active: when a learner has natures and
``adversarial_rollouts`` is on, the others' executed actions come from nature k's interaction perturbation and the
transition from its environment perturbation (the kernel row, or the physical state through
``perturb_physical_state``: the ball map of a Gaussian sample, stored for Eq. 19's score function). The behaviour
probability of each intended discrete action — (π_i + δ_i)(a_i) of Eq. 17, with ε-exploration — is stored for the
ratio of Eq. 17/22 (injected noise may execute another action; the critics see the executed one).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from deep.adversary import NatureNets
from deep.buffer import Batch, ReplayBuffer
from deep.common import (
    check_finite_losses,
    check_finite_parameters,
    exploration_scale,
    resolve_device,
    soft_update,
)
from deep.config import LearnerConfig, RobustConfig
from deep.dynamics import BehaviourModel, GaussianDynamics
from deep.entropy_estimates import joint_entropy_mc, sample_log_probs
from deep.envs.base import NOMINAL_NEXT_OBS, NOMINAL_NEXT_STATE, EnvSpec, StepResult
from deep.nature import NaturePerturbations
from deep.nets import LoopMLP, StackedMLP, clip_grad_norm_per_member, make_multi_mlp
from deep.records import Decision, NominalPlay, RolloutPerturbation, TensorBatch

__all__ = ["MultiAgentLearner"]


def _adam(params: Any, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel (one pass over each tensor: ~4× faster than the per-op form on CPU for the
    paper's 1024-512-300 critics; deterministic)."""
    return torch.optim.Adam(params, lr=lr, fused=True)


class MultiAgentLearner(NaturePerturbations):
    """Base class of the learners (module docstring). Subclasses set ``algorithm`` and ``config_class`` and
    implement :meth:`_update_round`; robust ones also build a nature in :meth:`_build_extra`."""

    algorithm: ClassVar[str] = "base"
    config_class: ClassVar[type[LearnerConfig]] = LearnerConfig

    def __init__(self, spec: EnvSpec, config: LearnerConfig | None = None, *, seed: int = 0,
                 device: str | torch.device = "cpu") -> None:
        if not isinstance(spec, EnvSpec):
            raise ValueError(f"spec: need an EnvSpec, got {type(spec).__name__}")
        config = self.config_class() if config is None else config
        if not isinstance(config, self.config_class):
            raise ValueError(f"{self.algorithm}: config must be a {self.config_class.__name__}, got "
                             f"{type(config).__name__}")
        self.spec, self.config = spec, config
        self.seed = int(seed)
        self.device = resolve_device(device)
        self.n = spec.n_agents
        self.discrete = spec.discrete
        self.finite = spec.name.startswith("tabular:")
        if self.finite and not self.discrete:
            raise ValueError("a tabular environment must have discrete actions")
        self.obs_dims = tuple(int(d) for d in spec.obs_dims)
        self.act_dims = tuple(int(d) for d in spec.action_dims)
        self.obs_max, self.act_max = max(self.obs_dims), max(self.act_dims)
        self.S = int(spec.state_dim)
        self.F = sum(self.act_dims)
        self.low, self.high = float(spec.action_low), float(spec.action_high)
        if not self.discrete and not self.high > self.low:
            raise ValueError(f"continuous actions need action_high > action_low, got [{self.low}, {self.high}]")
        self.half_range = 0.5 * (self.high - self.low)
        self._build_tables()
        self.np_rng = np.random.default_rng([self.seed, 1])
        self.torch_gen = torch.Generator(device=self.device)
        self.torch_gen.manual_seed(self.seed * 7919 + 17)
        self.nature: NatureNets | None = None
        self.dynamics: GaussianDynamics | None = None
        self.behaviour: BehaviourModel | None = None
        self.rho_int: float | None = None
        self.rho_env: float | None = None
        self.family = "kl"
        self._sigma_cache: dict[int, torch.Tensor] | None = None  # interaction_sigma per observation tensor
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self._build_networks()
            self.adv_critic: StackedMLP | LoopMLP = self.critic
            self.adv_critic_target: StackedMLP | LoopMLP = self.critic_target
            self.nominal_critic: StackedMLP | LoopMLP | None = None
            self.nominal_critic_target: StackedMLP | LoopMLP | None = None
            self._build_extra()
        for module in self.networks().values():
            module.to(self.device)
        self._move_tables()
        self.optimisers = self._build_optimisers()
        self.set_physical_scale(None)
        self.buffer = ReplayBuffer(
            config.buffer_size,
            n_agents=self.n,
            obs_max=self.obs_max,
            act_max=self.act_max,
            state_dim=self.S,
            delta_dim=self.delta_dim,
            row_dim=self.S if self.finite else 0,
            push_dim=0 if self.finite else spec.noise_dim,
        )
        self.steps = 0
        self.updates = 0
        self.episode = 0
        self._policy_average: np.ndarray | None = None  # (N, S, act_max) float64, config.policy_average
        if config.actor_magnet > 0 and not (self.finite and self.discrete):
            raise ValueError("actor_magnet: only for finite games (tabular:* environments), where the policy "
                             "average it pulls toward exists")

    # ------------------------------------------------------------------------------------------------------------
    # networks

    def _build_networks(self) -> None:
        c = self.config
        self.actor = make_multi_mlp(self.obs_dims, self.act_dims, c.actor_hidden, batched=c.batched,
                                    output_activation="none" if self.discrete else "tanh")
        self.critic = make_multi_mlp([self.S + self.F] * self.n, [1] * self.n, c.critic_hidden, batched=c.batched)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_target = copy.deepcopy(self.critic)

    def _build_extra(self) -> None:
        """Subclass hook: build nature, extra critics and models (inside the seeded block)."""

    def _build_optimisers(self) -> dict[str, torch.optim.Optimizer]:
        c = self.config
        opts: dict[str, torch.optim.Optimizer] = {
            "actor": _adam(self.actor.parameters(), lr=c.actor_lr),
            "critic": _adam(self.critic.parameters(), lr=c.critic_lr),
        }
        if isinstance(c, RobustConfig):
            if self.nature is not None:
                for name, params in self.nature.parameter_groups().items():
                    opts[name] = _adam(params, lr=c.adversary_lr)
            if self.adv_critic is not self.critic:
                opts["adv_critic"] = _adam(self.adv_critic.parameters(), lr=c.critic_lr)
            if self.nominal_critic is not None:
                opts["nominal_critic"] = _adam(self.nominal_critic.parameters(), lr=c.critic_lr)
            if self.dynamics is not None:
                opts["dynamics"] = _adam(self.dynamics.parameters(), lr=c.dynamics_lr)
            if self.behaviour is not None:
                opts["behaviour"] = _adam(self.behaviour.parameters(), lr=c.dynamics_lr)
        return opts

    def _decayed_lrs(self) -> dict[str, float]:
        """The optimisers ``critic_lr_decay`` schedules, with their base rates: the critics and nature's adversaries
        (not the actor, which has ``actor_lr_decay``, nor the models φ and the behaviour model)."""
        c = self.config
        out: dict[str, float] = {name: c.critic_lr for name in ("critic", "adv_critic", "nominal_critic")
                                 if name in self.optimisers}
        if isinstance(c, RobustConfig) and self.nature is not None:
            out |= {name: c.adversary_lr for name in self.nature.parameter_groups() if name in self.optimisers}
        return out

    def build_robust_parts(self, *, int_dim: int, env_dim: int, joint: bool, condition_dim: int,
                           dynamics: bool, behaviour: bool, nominal_critic: bool = False) -> None:
        """For robust learners (call from :meth:`_build_extra`): nature's networks, nature's critic (Table 3's
        Adv_Critic) with its target, the nominal critic Q_nom of the ``sequential`` structure with its target
        (``nominal_critic``), the dynamics model φ and the behaviour model."""
        c = self.config
        if not isinstance(c, RobustConfig):
            raise ValueError("build_robust_parts needs a RobustConfig")
        if int_dim or env_dim:
            self.nature = NatureNets(self.n, self.S, self.F, int_dim, env_dim, c.adversary_hidden, joint=joint,
                                     batched=c.batched, condition_dim=condition_dim)
        if c.adversary_critic:
            self.adv_critic = make_multi_mlp([self.S + self.F] * self.n, [1] * self.n, c.critic_hidden,
                                             batched=c.batched)
            self.adv_critic_target = copy.deepcopy(self.adv_critic)
        if nominal_critic:
            self.nominal_critic = make_multi_mlp([self.S + self.F] * self.n, [1] * self.n, c.critic_hidden,
                                                 batched=c.batched)
            self.nominal_critic_target = copy.deepcopy(self.nominal_critic)
        if dynamics:
            self.dynamics = GaussianDynamics(self.S, self.F, c.dynamics_hidden)
        if behaviour:
            self.behaviour = BehaviourModel(self.obs_dims, self.act_dims, self.discrete, c.behaviour_hidden,
                                            batched=c.batched)

    def networks(self) -> dict[str, nn.Module]:
        """Every network by name (checkpointed and checked for divergence)."""
        nets: dict[str, nn.Module] = {
            "actor": self.actor,
            "actor_target": self.actor_target,
            "critic": self.critic,
            "critic_target": self.critic_target,
        }
        if self.nature is not None:
            nets["nature"] = self.nature
        if self.adv_critic is not self.critic:
            nets["adv_critic"] = self.adv_critic
            nets["adv_critic_target"] = self.adv_critic_target
        if self.nominal_critic is not None and self.nominal_critic_target is not None:
            nets["nominal_critic"] = self.nominal_critic
            nets["nominal_critic_target"] = self.nominal_critic_target
        if self.dynamics is not None:
            nets["dynamics"] = self.dynamics
        if self.behaviour is not None:
            nets["behaviour"] = self.behaviour
        return nets

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        """(target, online) pairs that :meth:`update` Polyak-averages."""
        pairs: list[tuple[nn.Module, nn.Module]] = [(self.actor_target, self.actor), (self.critic_target, self.critic)]
        if self.adv_critic is not self.critic:
            pairs.append((self.adv_critic_target, self.adv_critic))
        if self.nominal_critic is not None and self.nominal_critic_target is not None:
            pairs.append((self.nominal_critic_target, self.nominal_critic))
        return pairs

    # ------------------------------------------------------------------------------------------------------------
    # policies

    def policy_logp(self, net: nn.Module, obs: torch.Tensor) -> torch.Tensor:
        """Discrete: log π_i(· | o_i) (N, M, A_max), −inf on absent actions."""
        logits = net(obs).masked_fill(~self._act_valid.unsqueeze(1), float("-inf"))
        return torch.log_softmax(logits, dim=-1)

    def policy_action(self, net: nn.Module, obs: torch.Tensor) -> torch.Tensor:
        """Continuous: μ_i(o_i) (N, M, act_max) in [low, high], zero on padding."""
        y = net(obs)
        a = self.low + (y + 1.0) * self.half_range
        return a * self._act_valid.unsqueeze(1)

    def log_nominal(self, logp: torch.Tensor) -> torch.Tensor:
        """Discrete: log ν_i(b) = Σ_{j≠i} log π_j(b_j) (N, M, O_max) from log π (N, M, A_max); −inf on padding."""
        n, m = logp.shape[:2]
        if n == 1:
            out = torch.zeros(1, m, self.O_max, device=logp.device, dtype=logp.dtype)
        else:
            lp = logp[self._others_idx]  # (n, n-1, M, A)
            idx = self._oth_act.permute(0, 2, 1).unsqueeze(2).expand(n, n - 1, m, self.O_max)
            out = lp.gather(3, idx).sum(dim=1)
        return out.masked_fill(~self._oth_valid.unsqueeze(1), float("-inf"))

    def nominal_play(self, net: nn.Module, obs: torch.Tensor) -> NominalPlay:
        """The nominal play of actor ``net`` at observations (N, M, obs_max)."""
        if self.discrete:
            logp = self.policy_logp(net, obs)
            probs = logp.exp()
            return NominalPlay(logp, probs, self.to_flat(probs.transpose(0, 1)), self.log_nominal(logp))
        mu = self.policy_action(net, obs)
        return NominalPlay(None, mu, self.to_flat(mu.transpose(0, 1)), None)

    def expectation_mode(self) -> str:
        c = self.config
        if c.discrete_expectation != "auto":
            return c.discrete_expectation
        return "exact" if self.act_max * self.O_max <= c.exact_joint_limit else "sample"

    def q_table(self, net: nn.Module, x: torch.Tensor) -> torch.Tensor:
        """Discrete: Q_i(x, a_i, b) for every own action and others' joint action, (N, M, A_max, O_max)
        (padding entries are Q at a zero-padded encoding; weight them by 0)."""
        n, m, _ = x.shape
        k = self.act_max * self.O_max
        xs = x.unsqueeze(2).expand(n, m, k, self.S).reshape(n, m * k, self.S)
        js = self._joint_enc.reshape(n, 1, k, self.F).expand(n, m, k, self.F).reshape(n, m * k, self.F)
        return self.q_values(net, xs, js).reshape(n, m, self.act_max, self.O_max)

    def discrete_value(
        self, net: nn.Module, x: torch.Tensor, own_logp: torch.Tensor, other_logq: torch.Tensor, *,
        grad_x: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """E_{a_i ∼ π_i, b ∼ q_i} Q_i(x, a_i, b) for every agent, and a surrogate for its gradient.

        x (N, M, S); own_logp (N, M, A_max) log π_i; other_logq (N, M, O_max) log q_i. Q is not differentiated
        unless ``grad_x`` (then the gradient reaches x; the caller freezes the critic's parameters).

        Returns (value, surrogate), each (N, M): in "exact" mode both are Σ π_i(a) q_i(b) Q_i(x, a, b); in
        "sample" mode the value is the mean over K sampled joint actions and the surrogate's gradient is the
        score-function estimate Σ_k ∇log p(a^k) (Q^k − baseline_k)/K (Eq. 17–18) with the leave-one-out baseline.
        """
        n, m, _ = x.shape
        enc = self._joint_enc  # (n, A, O, F)
        if self.expectation_mode() == "exact":
            w = own_logp.exp().unsqueeze(-1) * other_logq.exp().unsqueeze(-2)  # (n, M, A, O)
            with torch.set_grad_enabled(grad_x and torch.is_grad_enabled()):
                q = self.q_table(net, x)
            value = (w * q).sum(dim=(-2, -1))
            return value, value
        K = self.config.action_samples
        own_p = own_logp.detach().exp().reshape(n * m, -1)
        oth_p = other_logq.detach().exp().reshape(n * m, -1)
        a = torch.multinomial(own_p, K, replacement=True, generator=self.torch_gen).reshape(n, m, K)
        b = torch.multinomial(oth_p, K, replacement=True, generator=self.torch_gen).reshape(n, m, K)
        with torch.set_grad_enabled(grad_x and torch.is_grad_enabled()):
            ar = torch.arange(n, device=x.device).view(n, 1, 1).expand(n, m, K)
            js = enc[ar, a, b]  # (n, M, K, F)
            xs = x.unsqueeze(2).expand(n, m, K, self.S)
            q = self.q_values(net, xs.reshape(n, m * K, self.S), js.reshape(n, m * K, self.F)).reshape(n, m, K)
        logp_k = own_logp.gather(2, a) + other_logq.gather(2, b)
        value = q.mean(dim=-1)
        baseline = (q.sum(dim=-1, keepdim=True) - q) / (K - 1) if K > 1 else torch.zeros_like(q)
        surrogate = value + ((logp_k - logp_k.detach()) * (q - baseline)).mean(dim=-1)
        return value, surrogate

    # ------------------------------------------------------------------------------------------------------------
    # acting

    def begin_episode(self, episode: int) -> None:
        """Called at the start of each training episode: selects the active nature k = episode mod N."""
        self.episode = int(episode)

    def exploration(self) -> float:
        c = self.config
        if self.discrete:
            return exploration_scale(self.steps, c.epsilon_start, c.epsilon_end, c.epsilon_decay)
        return exploration_scale(self.steps, c.noise_start, c.noise_end, c.epsilon_decay)

    def _obs_tensor(self, obs: Sequence[np.ndarray]) -> torch.Tensor:
        if len(obs) != self.n:
            raise ValueError(f"need one observation per agent ({self.n}), got {len(obs)}")
        arr = np.zeros((self.n, 1, self.obs_max), dtype=np.float32)
        for i, o in enumerate(obs):
            o = np.asarray(o, dtype=np.float32).reshape(-1)
            if o.shape[0] != self.obs_dims[i]:
                raise ValueError(f"observation {i} has size {o.shape[0]}, expected {self.obs_dims[i]}")
            arr[i, 0, : o.shape[0]] = o
        return torch.as_tensor(arr, device=self.device)

    def rollout_natures_on(self, explore: bool) -> bool:
        cfg = self.config
        return explore and self.nature is not None and isinstance(cfg, RobustConfig) and cfg.adversarial_rollouts

    @torch.inference_mode()
    def act(
        self,
        obs: Sequence[np.ndarray],
        state: np.ndarray,
        *,
        explore: bool = True,
        transition_row: Callable[[list[Any]], np.ndarray] | None = None,
        rng: np.random.Generator | None = None,
    ) -> Decision:
        """Choose the joint action for one step (Alg. 1 lines 4–10).

        ``explore``: training behaviour (exploration and the active nature's perturbations) or evaluation (the
        policies alone: a sample of π for discrete actions, μ for continuous ones). ``transition_row``: on finite
        games, a callable giving the nominal row P(· | s, a) for a joint action (the environment's
        ``transition_row``), needed by the environment adversary. ``rng``: the generator for sampling (default:
        the learner's own; evaluation passes its own so that training randomness is untouched).
        """
        rng = self.np_rng if rng is None else rng
        obs_t = self._obs_tensor(obs)
        state_t = self._tensor(state).reshape(1, self.S)
        natures = self.rollout_natures_on(explore)
        k = self.episode % self.n
        play = self.nominal_play(self.actor, obs_t)
        delta_vec = np.zeros(self.delta_dim, dtype=np.float32)
        delta_t = torch.zeros(self.n, 1, self.delta_dim, device=self.device)
        if self.discrete:
            probs = play.actions[:, 0].double().cpu().numpy()
            eps = self.exploration() if explore else 0.0
            marg = probs.copy()
            actions = np.zeros(self.n, dtype=np.int64)
            for i in range(self.n):
                actions[i] = rng.choice(self.act_dims[i], p=probs[i, : self.act_dims[i]] / probs[i].sum())
            if natures and self.interaction_on:
                log_q, delta_t = self.interaction_perturbation(state_t.unsqueeze(0).expand(self.n, 1, self.S),
                                                               play, obs_t)
                q = log_q[k, 0].exp().double().cpu().numpy()[: self.other_counts[k]]
                b = int(rng.choice(q.shape[0], p=q / q.sum()))
                combo = self._oth_act[k, b].cpu().numpy()
                for jpos, j in enumerate(self.others[k]):
                    actions[j] = combo[jpos]
                    marg[j] = 0.0
                    np.add.at(marg[j], self._oth_act[k, : q.shape[0], jpos].cpu().numpy(), q)
                delta_vec = delta_t[k, 0].cpu().numpy().astype(np.float32)
            behaviour = np.zeros((self.n, self.act_max))
            for i in range(self.n):
                d = self.act_dims[i]
                if eps > 0 and rng.random() < eps:
                    actions[i] = int(rng.integers(d))
                behaviour[i, :d] = (1.0 - eps) * marg[i, :d] + eps / d
            encoded = np.zeros((self.n, self.act_max), dtype=np.float32)
            encoded[np.arange(self.n), actions] = 1.0
            env_actions: list[Any] = [int(a) for a in actions]
        else:
            a = play.actions[:, 0].cpu().numpy().astype(np.float64)
            if explore:
                a = a + rng.normal(0.0, self.exploration() * self.half_range, size=a.shape)
            if natures and self.interaction_on:
                _, delta_t = self.interaction_perturbation(state_t.unsqueeze(0).expand(self.n, 1, self.S), play, obs_t)
                shift = delta_t[k, 0].cpu().numpy().astype(np.float64)
                d = len(self._flat_of_others[k])
                a[self._flat_agent[self._flat_of_others[k]], self._flat_dim[self._flat_of_others[k]]] += shift[:d]
                delta_vec = delta_t[k, 0].cpu().numpy().astype(np.float32)
            a = np.clip(a, self.low, self.high) * self._act_valid.cpu().numpy()
            encoded = a.astype(np.float32)
            behaviour = np.ones((self.n, self.act_max))
            env_actions = [encoded[i, : self.act_dims[i]].copy() for i in range(self.n)]
        if natures and self.environment_on:
            flat = self.to_flat(torch.as_tensor(encoded, device=self.device).unsqueeze(0))
            env = self._rollout_environment(k, state_t, flat, delta_t, env_actions, transition_row, rng)
            return Decision(env_actions, encoded, behaviour, delta_vec, env.row, env.physical_delta, env.push,
                            env.push_mean, k if env.push is not None else -1)
        return Decision(env_actions, encoded, behaviour, delta_vec)

    @torch.inference_mode()
    def act_batch(
        self,
        obs: np.ndarray,
        states: np.ndarray,
        *,
        natures: Sequence[int] | np.ndarray | None = None,
        explore: bool = True,
        transition_rows: Sequence[Callable[[list[Any]], np.ndarray] | None] | None = None,
        rng: np.random.Generator | None = None,
    ) -> list[Decision]:
        """:meth:`act` for K environment copies at once (vectorised rollouts, :mod:`deep.envs.vector`): every
        network — the actors, nature's interaction and environment heads — is evaluated once on the K
        observations, and the K decisions come back in copy order.

        obs (K, N, obs_max) float32, zero-padded per agent; states (K, S). ``natures`` (K,): the active nature of
        each copy (Alg. 1: episode e mod N; default: that of :meth:`begin_episode`'s episode for every copy).
        ``transition_rows``: per copy its environment's ``transition_row`` (finite games). ``rng``: as in
        :meth:`act`; the draws are those :meth:`act` makes, copy after copy for the discrete actions and in one
        (K, ·) array each for the continuous exploration and the physical pushes, so that K = 1 draws exactly what
        :meth:`act` draws and gives the same decision, bit for bit (tested).
        """
        rng = self.np_rng if rng is None else rng
        obs_arr = np.asarray(obs, dtype=np.float32)
        if obs_arr.ndim != 3 or obs_arr.shape[1:] != (self.n, self.obs_max) or obs_arr.shape[0] < 1:
            raise ValueError(f"act_batch: obs must be (K, {self.n}, {self.obs_max}) with K >= 1, got {obs_arr.shape}")
        kk = obs_arr.shape[0]
        states_arr = np.asarray(states, dtype=np.float32).reshape(kk, -1) if np.size(states) == kk * self.S else None
        if states_arr is None:
            raise ValueError(f"act_batch: states must be ({kk}, {self.S}), got {np.shape(states)}")
        ks = (np.full(kk, self.episode % self.n, dtype=np.int64) if natures is None
              else np.asarray(natures, dtype=np.int64).reshape(-1) % self.n)
        if ks.shape[0] != kk:
            raise ValueError(f"act_batch: need one active nature per copy ({kk}), got {ks.shape[0]}")
        rows: Sequence[Callable[[list[Any]], np.ndarray] | None] = (
            [None] * kk if transition_rows is None else transition_rows)
        if len(rows) != kk:
            raise ValueError(f"act_batch: need one transition_row per copy ({kk}), got {len(rows)}")
        obs_t = torch.as_tensor(np.ascontiguousarray(obs_arr.transpose(1, 0, 2)), device=self.device)  # (N, K, ·)
        state_t = self._tensor(states_arr)  # (K, S)
        natures_on = self.rollout_natures_on(explore)
        play = self.nominal_play(self.actor, obs_t)
        delta_vecs = np.zeros((kk, self.delta_dim), dtype=np.float32)
        delta_t = torch.zeros(self.n, kk, self.delta_dim, device=self.device)
        interaction = natures_on and self.interaction_on
        if interaction:
            out, delta_t = self.interaction_perturbation(state_t.unsqueeze(0).expand(self.n, kk, self.S), play, obs_t)
        copies = np.arange(kk)
        env_actions: list[list[Any]] = []
        if self.discrete:
            probs_all = play.actions.double().cpu().numpy()  # (N, K, A)
            eps = self.exploration() if explore else 0.0
            encoded = np.zeros((kk, self.n, self.act_max), dtype=np.float32)
            behaviour = np.zeros((kk, self.n, self.act_max))
            if interaction:
                q_all = out.exp().double().cpu().numpy()  # (N, K, O_max)
                oth_act = self._oth_act.cpu().numpy()
                delta_vecs = delta_t[ks, copies].cpu().numpy().astype(np.float32)
            for c in range(kk):
                probs = probs_all[:, c]
                marg = probs.copy()
                actions = np.zeros(self.n, dtype=np.int64)
                for i in range(self.n):
                    actions[i] = rng.choice(self.act_dims[i], p=probs[i, : self.act_dims[i]] / probs[i].sum())
                if interaction:
                    k = int(ks[c])
                    q = q_all[k, c][: self.other_counts[k]]
                    b = int(rng.choice(q.shape[0], p=q / q.sum()))
                    combo = oth_act[k, b]
                    for jpos, j in enumerate(self.others[k]):
                        actions[j] = combo[jpos]
                        marg[j] = 0.0
                        np.add.at(marg[j], oth_act[k, : q.shape[0], jpos], q)
                for i in range(self.n):
                    d = self.act_dims[i]
                    if eps > 0 and rng.random() < eps:
                        actions[i] = int(rng.integers(d))
                    behaviour[c, i, :d] = (1.0 - eps) * marg[i, :d] + eps / d
                encoded[c, np.arange(self.n), actions] = 1.0
                env_actions.append([int(a) for a in actions])
        else:
            a = play.actions.cpu().numpy().astype(np.float64).transpose(1, 0, 2)  # (K, N, act_max)
            if explore:
                a = a + rng.normal(0.0, self.exploration() * self.half_range, size=a.shape)
            if interaction:
                shifts = delta_t[ks, copies].cpu().numpy()
                for c in range(kk):
                    k = int(ks[c])
                    idx = self._flat_of_others[k]
                    a[c, self._flat_agent[idx], self._flat_dim[idx]] += shifts[c, : len(idx)].astype(np.float64)
                delta_vecs = shifts.astype(np.float32)
            a = np.clip(a, self.low, self.high) * self._act_valid.cpu().numpy()
            encoded = a.astype(np.float32)
            behaviour = np.ones((kk, self.n, self.act_max))
            env_actions = [[encoded[c, i, : self.act_dims[i]].copy() for i in range(self.n)] for c in range(kk)]
        if not (natures_on and self.environment_on):
            return [Decision(env_actions[c], encoded[c], behaviour[c], delta_vecs[c]) for c in range(kk)]
        flat = self.to_flat(torch.as_tensor(encoded, device=self.device))  # (K, F)
        envs = self._rollout_environments(ks, state_t, flat, delta_t, env_actions, rows, rng)
        return [Decision(env_actions[c], encoded[c], behaviour[c], delta_vecs[c], e.row, e.physical_delta, e.push,
                         e.push_mean, int(ks[c]) if e.push is not None else -1) for c, e in enumerate(envs)]

    def _rollout_environments(
        self,
        ks: np.ndarray,
        state_t: torch.Tensor,
        flat: torch.Tensor,
        delta_t: torch.Tensor,
        env_actions: list[list[Any]],
        transition_rows: Sequence[Callable[[list[Any]], np.ndarray] | None],
        rng: np.random.Generator,
    ) -> list[RolloutPerturbation]:
        """The active natures' environment perturbations of K copies (:meth:`_rollout_environment` per copy c,
        nature ``ks[c]``, state_t (K, S), flat (K, F), delta_t (N, K, delta_dim)).

        K = 1 and finite games call :meth:`_rollout_environment` itself (per copy: a finite game's kernel row, and
        ARE-AC's exact solver, are per transition). Elsewhere the same computation batched: nature's environment
        head once on the K transitions, then the Gaussian push samples u_c ∼ N(μ_ξ, σ_u² I) drawn as one (K,
        noise_dim) array — the stream K sequential calls would draw — and their ball maps (tested against the
        per-copy calls)."""
        kk = len(ks)
        if kk == 1 or self.finite:
            return [self._rollout_environment(int(ks[c]), state_t[c : c + 1], flat[c : c + 1], delta_t[:, c : c + 1],
                                              env_actions[c], transition_rows[c], rng) for c in range(kk)]
        if self.spec.noise_dim == 0:
            return [RolloutPerturbation() for _ in range(kk)]
        raw = self.environment_raw(state_t, flat, self.condition(delta_t))  # (N, K, env_dim)
        mean = self.push_mean_of(raw)[torch.as_tensor(ks, device=raw.device), torch.arange(kk, device=raw.device)]
        means = mean.double().cpu().numpy()  # (K, noise_dim)
        u = means + self.push_std() * rng.standard_normal(means.shape)
        delta = self.push_of(torch.as_tensor(u, dtype=torch.float32, device=self.device)).cpu().numpy()
        return [RolloutPerturbation(physical_delta=delta[c].astype(np.float64), push=u[c], push_mean=means[c])
                for c in range(kk)]

    # ------------------------------------------------------------------------------------------------------------
    # storing and updating

    def store(self, obs: Sequence[np.ndarray], state: np.ndarray, decision: Decision, result: StepResult,
              next_state: np.ndarray) -> None:
        """Append the transition to the buffer (Alg. 1 line 12) and count the step."""
        self.buffer.add(**self.encode_transition(obs, state, decision, result, next_state))
        self.steps += 1

    def store_batch(self, obs: np.ndarray, states: np.ndarray, decisions: Sequence[Decision],
                    results: Sequence[StepResult], next_states: np.ndarray) -> None:
        """:meth:`store` for K environment copies (vectorised rollouts), in copy order: obs (K, N, obs_max)
        zero-padded as :meth:`act_batch` takes them, states (K, S), one decision and step result per copy,
        next_states (K, S). Counts K steps."""
        kk = len(decisions)
        if not (len(obs) == len(states) == len(results) == len(next_states) == kk):
            raise ValueError(f"store_batch: obs, states, decisions, results and next_states need one entry per copy "
                             f"({kk}), got {len(obs)}, {len(states)}, {len(results)}, {len(next_states)}")
        for c in range(kk):
            per_agent = [np.asarray(obs[c][i])[: self.obs_dims[i]] for i in range(self.n)]
            self.store(per_agent, states[c], decisions[c], results[c], next_states[c])

    def updates_due(self, steps_before: int, size_before: int) -> int:
        """How many update rounds are due after :meth:`store_batch` took the learner from ``steps_before`` steps
        and ``size_before`` stored transitions to :attr:`steps`: one for every step count t in (steps_before,
        steps] that is a multiple of ``update_every`` and at which the buffer, filled one transition at a time,
        held enough for an update (:meth:`ready`). The schedule is thus counted in environment steps, every copy's
        steps included: with K copies a round comes every update_every / K loop iterations (K ≤ update_every), or
        about K / update_every rounds per iteration (K > update_every), and Table 2's updates per step are those of
        the single environment; for one step it is :meth:`maybe_update`'s rule."""
        every = self.config.update_every
        need = max(self.config.learning_starts, self.config.batch_size)
        due = 0
        for t in range((steps_before // every + 1) * every, self.steps + 1, every):
            if min(size_before + (t - steps_before), self.buffer.capacity) >= need:
                due += 1
        return due

    def run_updates(self, rounds: int) -> list[dict[str, float]]:
        """Run ``rounds`` update rounds (each ``updates_per_round`` updates, as :meth:`maybe_update`); the metrics
        of each round's last update."""
        out: list[dict[str, float]] = []
        for _ in range(rounds):
            metrics: dict[str, float] = {}
            for _ in range(self.config.updates_per_round):
                metrics = self.update()
            out.append(metrics)
        return out

    def encode_transition(self, obs: Sequence[np.ndarray], state: np.ndarray, decision: Decision,
                          result: StepResult, next_state: np.ndarray) -> dict[str, np.ndarray]:
        """The buffer fields of one transition (:mod:`deep.buffer`). Executed actions reported by the environment
        in ``info["executed_actions"]`` (injected interaction noise) replace the intended ones in ``actions`` (what
        the critics see); the intended own action and the probability the behaviour policy gave *it* are stored
        for the ratio of Eq. 17 (the behaviour policy drew the intended action; the noise replaced it afterwards).
        The nominal next state (``info["nominal_next_state"]``, before the environment adversary's push) and the
        push's Gaussian sample are stored for the nominal critic and Eq. 19's score function."""
        encoded = decision.encoded
        behaviour = np.ones(self.n)
        info = result.info if isinstance(result.info, dict) else {}
        executed = info.get("executed_actions")
        intended = np.zeros(self.n)
        if self.discrete:
            acts = [int(a) for a in (executed if executed is not None else decision.actions)]
            chosen = [int(a) for a in decision.actions]
            encoded = np.zeros((self.n, self.act_max), dtype=np.float32)
            encoded[np.arange(self.n), acts] = 1.0
            behaviour = np.array([max(decision.behaviour_dist[i, a], 1e-8) for i, a in enumerate(chosen)])
            intended = np.asarray(chosen, dtype=np.float64)
        elif executed is not None:
            encoded = np.zeros((self.n, self.act_max), dtype=np.float32)
            for i, a in enumerate(executed):
                encoded[i, : self.act_dims[i]] = np.asarray(a, dtype=np.float32).reshape(-1)
        obs_arr = self._pad_obs(obs)
        next_arr = self._pad_obs(result.obs)
        nominal_state = info.get(NOMINAL_NEXT_STATE)
        nominal_obs = info.get(NOMINAL_NEXT_OBS)
        if nominal_state is None or nominal_obs is None:
            nominal_state, nominal_arr = next_state, next_arr
        else:
            nominal_arr = self._pad_obs(nominal_obs)
        nd = 0 if self.finite else self.spec.noise_dim
        push = np.zeros(nd) if decision.push is None else np.asarray(decision.push, dtype=np.float64)
        push_mean = np.zeros(nd) if decision.push_mean is None else np.asarray(decision.push_mean, dtype=np.float64)
        if self.finite:
            row = result.info.get("transition_row")
            if row is None:
                raise ValueError("finite games need info['transition_row'] from the environment (TabularEnv)")
            row_arr = np.asarray(row, dtype=np.float32)
        else:
            row_arr = np.zeros(0, dtype=np.float32)
        return {
            "obs": obs_arr, "state": np.asarray(state, dtype=np.float32).reshape(-1), "actions": encoded,
            "behaviour": np.asarray(behaviour, dtype=np.float32), "delta": decision.delta,
            "rewards": np.asarray(result.rewards, dtype=np.float32), "next_obs": next_arr,
            "next_state": np.asarray(next_state, dtype=np.float32).reshape(-1),
            "terminated": np.asarray(float(result.terminated), dtype=np.float32), "row": row_arr,
            "intended": intended, "nominal_next": np.asarray(nominal_state, dtype=np.float32).reshape(-1),
            "nominal_next_obs": nominal_arr, "push": push, "push_mean": push_mean,
            "push_agent": np.asarray(float(decision.push_agent)),
        }

    def _pad_obs(self, obs: Sequence[np.ndarray]) -> np.ndarray:
        """Per-agent observations as a zero-padded (N, obs_max) float32 array."""
        arr = np.zeros((self.n, self.obs_max), dtype=np.float32)
        for i in range(self.n):
            arr[i, : self.obs_dims[i]] = np.asarray(obs[i], dtype=np.float32).reshape(-1)
        return arr

    def ready(self) -> bool:
        """Whether enough transitions are stored for updates."""
        return len(self.buffer) >= max(self.config.learning_starts, self.config.batch_size)

    def maybe_update(self) -> dict[str, float] | None:
        """Run an update round when due (every ``update_every`` steps once :meth:`ready`); its metrics or None."""
        if not self.ready() or self.steps % self.config.update_every != 0:
            return None
        metrics: dict[str, float] = {}
        for _ in range(self.config.updates_per_round):
            metrics = self.update()
        return metrics

    def tensor_batch(self, batch: Batch) -> TensorBatch:
        t = self._tensor
        actions = t(batch.actions).transpose(0, 1).contiguous()
        return TensorBatch(
            obs=t(batch.obs).transpose(0, 1).contiguous(),
            state=t(batch.state),
            actions=actions,
            flat=self.to_flat(t(batch.actions)),
            behaviour=t(batch.behaviour).t().contiguous(),
            delta=t(batch.delta),
            rewards=t(batch.rewards).t().contiguous(),
            next_obs=t(batch.next_obs).transpose(0, 1).contiguous(),
            next_state=t(batch.next_state),
            not_done=1.0 - t(batch.terminated),
            row=t(batch.row),
            intended=t(batch.intended).t().round().long().contiguous(),
            nominal_next=t(batch.nominal_next),
            nominal_next_obs=t(batch.nominal_next_obs).transpose(0, 1).contiguous(),
            push=t(batch.push),
            push_mean=t(batch.push_mean),
            push_agent=t(batch.push_agent).round().long(),
        )

    def update(self) -> dict[str, float]:
        """One update round (Alg. 1 lines 15–22) on a fresh mini-batch; raises DivergenceError on NaN/inf."""
        batch = self.tensor_batch(self.buffer.sample(self.config.batch_size, self.np_rng))
        if self.config.actor_lr_decay is not None:
            lr = self.config.actor_lr / (1.0 + self.updates / self.config.actor_lr_decay)
            for group in self.optimisers["actor"].param_groups:
                group["lr"] = lr
        if self.config.critic_lr_decay is not None:
            scale = 1.0 / math.sqrt(1.0 + self.updates / self.config.critic_lr_decay)
            for name, base in self._decayed_lrs().items():
                for group in self.optimisers[name].param_groups:
                    group["lr"] = base * scale
        metrics = self._update_round(batch)
        for target, online in self.target_pairs():
            soft_update(target, online, self.config.tau)
        self.updates += 1
        if self.config.policy_average is not None and self.finite and self.discrete:
            self._average_policy(self.config.policy_average)
        check_finite_losses(metrics, self.steps)
        # target networks are Polyak averages of finite online ones: checking the online networks suffices
        check_finite_parameters({k: v for k, v in self.networks().items() if not k.endswith("_target")}, self.steps)
        return metrics

    def _update_round(self, batch: TensorBatch) -> dict[str, float]:
        raise NotImplementedError(f"{type(self).__name__} must implement _update_round")

    # ------------------------------------------------------------------------------------------------------------
    # shared steps

    def _step(self, name: str, loss: torch.Tensor, nets: Sequence[StackedMLP | LoopMLP]) -> None:
        opt = self.optimisers[name]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.config.grad_clip is not None:
            for net in nets:
                clip_grad_norm_per_member(net, self.config.grad_clip)
        opt.step()

    def critic_step(
        self, name: str, net: StackedMLP | LoopMLP, y: torch.Tensor, batch: TensorBatch
    ) -> dict[str, float]:
        """TD step of Eq. 20–21 for every agent: minimise (Q_i(s, a) − y_i)², y (N, B) held fixed."""
        q = self.q_values(net, batch.state, batch.flat)
        per = ((q - y.detach()) ** 2).mean(dim=1)
        self._step(name, per.sum(), [net])
        return {f"losses/{name}_{i}": float(v) for i, v in enumerate(per.detach().cpu())}

    def continuous_actor_step(self, batch: TensorBatch, joint: torch.Tensor) -> dict[str, float]:
        """DDPG actor step: maximise Q_i(s, μ_i(o_i), a_{−i}) with the others' actions from ``joint`` (N, B, F)."""
        mu = self.policy_action(self.actor, batch.obs)
        j = self.replace_own(joint.detach(), mu)
        self.critic.requires_grad_(False)
        try:
            q = self.q_values(self.critic, batch.state, j)
        finally:
            self.critic.requires_grad_(True)
        per = -q.mean(dim=1)
        self._step("actor", per.sum(), [self.actor])
        return {f"losses/actor_{i}": float(v) for i, v in enumerate(per.detach().cpu())}

    def discrete_actor_step(self, batch: TensorBatch, joint: torch.Tensor) -> dict[str, float]:
        """Discrete actor step (Eq. 17/22, see ``discrete_actor_gradient``) against the others' actions in
        ``joint`` (N, B, F)."""
        n, b = joint.shape[:2]
        logp = self.policy_logp(self.actor, batch.obs)  # (n, B, A)
        eye = torch.eye(self.act_max, device=joint.device)
        with torch.no_grad():
            j_all = self.replace_own(joint.unsqueeze(2).expand(n, b, self.act_max, self.F),
                                     eye.view(1, 1, self.act_max, self.act_max).expand(n, b, -1, -1))
            q_all = self.q_values(self.critic, batch.state.unsqueeze(1).expand(b, self.act_max, self.S)
                                  .reshape(b * self.act_max, self.S), j_all.reshape(n, b * self.act_max, self.F))
            q_all = q_all.reshape(n, b, self.act_max)
        probs = logp.exp()
        valid = self._act_valid.unsqueeze(1)
        q_all = torch.where(valid, q_all, torch.zeros_like(q_all))
        if self.config.discrete_actor_gradient == "expected":
            per = -(probs * q_all).sum(dim=-1).mean(dim=1)
        else:
            # the replayed own action as the behaviour policy drew it (the intended one: injected noise may have
            # executed another, and the stored probability is the intended action's)
            a = (batch.actions.argmax(dim=-1) if batch.intended is None else batch.intended).unsqueeze(-1)
            logp_a = logp.gather(2, a)[..., 0]
            ratio = (logp_a.detach().exp() / batch.behaviour).clamp(max=self.config.ratio_clip)
            baseline = (probs.detach() * q_all).sum(dim=-1)
            adv = q_all.gather(2, a)[..., 0] - baseline
            per = -(ratio * logp_a * adv).mean(dim=1)
        if self.config.actor_magnet > 0 and self._policy_average is not None:
            per = per + self.config.actor_magnet * self._magnet_kl(logp, batch.state).mean(dim=1)
        self._step("actor", per.sum(), [self.actor])
        return {f"losses/actor_{i}": float(v) for i, v in enumerate(per.detach().cpu())}

    def _magnet_kl(self, logp: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """KL(π_θ(· | s) ‖ π̄(· | s)) (N, B) at the one-hot states ``state`` (B, S) of a finite game, from the actors'
        log-probabilities ``logp`` (N, B, act_max) and the policy average π̄ (``LearnerConfig.actor_magnet``;
        padded actions excluded, π̄ floored at 1e-8 so that its log is finite)."""
        assert self._policy_average is not None
        idx = state.argmax(dim=-1)
        magnet = torch.as_tensor(self._policy_average, dtype=logp.dtype, device=logp.device)[:, idx]
        valid = self._act_valid.unsqueeze(1).expand_as(logp)
        log_m = magnet.clamp_min(1e-8).log()
        zero = torch.zeros_like(logp)
        terms = torch.where(valid, logp.exp() * (torch.where(valid, logp, zero) - log_m), zero)
        return terms.sum(dim=-1)

    def model_step(self, batch: TensorBatch) -> dict[str, float]:
        """Fit φ by Eq. 24 and the behaviour model by its NLL; log the entropies of Eq. 23 and Eq. 27."""
        out: dict[str, float] = {}
        if self.dynamics is not None:
            loss = self.dynamics.nll(batch.state, batch.flat, batch.next_state)
            self._step("dynamics", loss, [self.dynamics.net])
            out["losses/dynamics"] = float(loss.detach())
            with torch.no_grad():
                out["entropy/environment"] = float(self.dynamics.entropy(batch.state, batch.flat).mean())
        if self.behaviour is not None:
            loss = self.behaviour.nll(batch.obs, batch.actions)
            self._step("behaviour", loss, [self.behaviour.net])
            out["losses/behaviour"] = float(loss.detach())
            out["entropy/interaction"] = float(self.behaviour_entropy(batch.obs).mean())
        return out

    @torch.no_grad()
    def behaviour_entropy(self, obs: torch.Tensor) -> torch.Tensor:
        """Eq. 27 for the whole joint action under the behaviour model at observations (N, M, obs_max): (M,)."""
        if self.behaviour is None:
            raise ValueError("this learner has no behaviour model")
        k = self.config.entropy_samples if isinstance(self.config, RobustConfig) else 16
        if self.discrete:
            lp = sample_log_probs(logits=self.behaviour.logits(obs), k=k, generator=self.torch_gen)
        else:
            mean, logvar = self.behaviour.gaussian(obs)
            lp = sample_log_probs(mean=mean, logvar=logvar, mask=self._act_valid, k=k, generator=self.torch_gen)
        return joint_entropy_mc(lp)

    def finite_states(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Finite games: every state x (N, S, S) (one-hot) and the matching observations (N, S, obs_max)."""
        eye = torch.eye(self.S, device=self.device)
        x = eye.unsqueeze(0).expand(self.n, self.S, self.S)
        obs = torch.zeros(self.n, self.S, self.obs_max, device=self.device)
        obs[:, :, : self.S] = eye
        return x, obs

    # ------------------------------------------------------------------------------------------------------------
    # finite games: the learned policy

    @torch.no_grad()
    def _average_policy(self, rate: float) -> None:
        """π̄ ← (1 − rate) π̄ + rate π at every state (``LearnerConfig.policy_average``)."""
        _, obs = self.finite_states()
        probs = self.policy_logp(self.actor, obs).exp().double().cpu().numpy()
        if self._policy_average is None:
            self._policy_average = probs
        else:
            self._policy_average = (1.0 - rate) * self._policy_average + rate * probs

    @torch.no_grad()
    def tabular_policy(self, env: Any, *, averaged: bool = False) -> list[np.ndarray]:
        """The learned joint policy on a finite game: one (S, A_i) float64 array per agent (rows sum to 1).

        ``averaged``: the moving average π̄ of ``LearnerConfig.policy_average`` instead of the current actor
        (ValueError when averaging is off or no update round has run yet)."""
        spec = getattr(env, "spec", None)
        if not self.finite or not self.discrete:
            raise ValueError("tabular_policy: only for finite games (tabular:* environments)")
        if spec is not None and (spec.state_dim != self.S or tuple(spec.action_dims) != self.act_dims):
            raise ValueError("tabular_policy: the environment does not match the learner's spec")
        if averaged:
            if self._policy_average is None:
                raise ValueError("tabular_policy(averaged=True): no average yet (set policy_average and update)")
            probs = self._policy_average
        else:
            _, obs = self.finite_states()
            probs = self.policy_logp(self.actor, obs).exp().double().cpu().numpy()
        out = []
        for i in range(self.n):
            p = probs[i, :, : self.act_dims[i]]
            out.append(p / p.sum(axis=1, keepdims=True))
        return out

    # ------------------------------------------------------------------------------------------------------------
    # checkpoints

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: networks, optimisers, buffer, generators, counters."""
        return {
            "algorithm": self.algorithm,
            "spec": dataclasses.asdict(self.spec),
            "config": dataclasses.asdict(self.config),
            "networks": {k: v.state_dict() for k, v in self.networks().items()},
            "optimisers": {k: v.state_dict() for k, v in self.optimisers.items()},
            "buffer": self.buffer.state_dict(),
            "np_rng": self.np_rng.bit_generator.state,
            "torch_gen": self.torch_gen.get_state(),
            "counters": {"steps": self.steps, "updates": self.updates, "episode": self.episode},
            "policy_average": None if self._policy_average is None else self._policy_average.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; ValueError if it belongs to another algorithm, environment or config.

        A config field the checkpoint does not have (added after it was written) matches when this learner has the
        field's default: defaults keep the behaviour that came before the field (``AREACConfig.update_impl``)."""
        if state.get("algorithm") != self.algorithm:
            raise ValueError(f"checkpoint is for algorithm {state.get('algorithm')!r}, not {self.algorithm!r}")
        if state.get("spec") != dataclasses.asdict(self.spec):
            raise ValueError("checkpoint was written for another environment spec")
        mine = dataclasses.asdict(self.config)
        theirs = state.get("config", {})
        defaults = {f.name: f.default for f in dataclasses.fields(self.config) if f.default is not dataclasses.MISSING}
        diff = sorted(k for k in set(mine) | set(theirs) if _norm(mine.get(k)) != _norm(theirs.get(k))
                      and not (k not in theirs and k in defaults and _norm(mine[k]) == _norm(defaults[k])))
        if diff:
            raise ValueError(f"checkpoint config differs from this learner's in {diff}")
        for k, net in self.networks().items():
            net.load_state_dict(state["networks"][k])
        for k, opt in self.optimisers.items():
            opt.load_state_dict(state["optimisers"][k])
        self.buffer.load_state_dict(state["buffer"])
        self.np_rng.bit_generator.state = state["np_rng"]
        self.torch_gen.set_state(torch.as_tensor(state["torch_gen"]).cpu())  # generator states live on the CPU
        c = state["counters"]
        self.steps, self.updates, self.episode = int(c["steps"]), int(c["updates"]), int(c["episode"])
        avg = state.get("policy_average")
        self._policy_average = None if avg is None else np.array(avg, dtype=np.float64)


def _norm(v: Any) -> Any:
    return list(v) if isinstance(v, tuple | list) else v

