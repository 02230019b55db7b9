r"""The machinery every multi-agent learner shares: networks for N agents, acting, the replay buffer, critic and actor
steps, nature's perturbations, checkpoints.

Each algorithm file (:mod:`deep.maddpg`, :mod:`deep.m3ddpg`, :mod:`deep.rmaddpg`, :mod:`deep.are_ac`) subclasses
:class:`MultiAgentLearner`, adds its config fields and networks, and writes its own update round
(:meth:`MultiAgentLearner._update_round`): the critic target, the actor loss and — for the robust learners — nature's
losses. What they share lives here, written once.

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
``perturb_physical_state``). The behaviour probability of each executed discrete action — (π_i + δ_i)(a_i) of
Eq. 17, with ε-exploration — is stored for the ratio of Eq. 17/22.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self

import numpy as np
import torch
from torch import nn

from deep.adversary import NatureNets, entropy_ball, gaussian_ball_shift, kl_ball_tilt
from deep.buffer import Batch, ReplayBuffer
from deep.common import (
    check_finite_losses,
    check_finite_parameters,
    exploration_scale,
    resolve_device,
    soft_update,
)
from deep.dynamics import BehaviourModel, GaussianDynamics
from deep.entropy_estimates import joint_entropy_mc, sample_log_probs
from deep.envs.base import EnvSpec, StepResult
from deep.nets import LoopMLP, StackedMLP, clip_grad_norm_per_member, make_multi_mlp

__all__ = ["Decision", "LearnerConfig", "MultiAgentLearner", "RobustConfig", "TensorBatch", "MAX_OTHER_JOINT"]

MAX_OTHER_JOINT = 4096
"""Largest others' joint action set |A_{−i}| a discrete learner enumerates (the interaction set lives on it)."""


def _adam(params: Any, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel (one pass over each tensor: ~4× faster than the per-op form on CPU for the
    paper's 1024-512-300 critics; deterministic)."""
    return torch.optim.Adam(params, lr=lr, fused=True)


def _integer(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if isinstance(value, bool) or not ok:
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'} and finite, got {value!r}")


@dataclass
class LearnerConfig:
    """Hyperparameters every learner shares. Defaults are the paper's Tables 2–3 unless a field says otherwise."""

    actor_hidden: tuple[int, ...] = (500, 128)
    """Actor hidden widths (Table 3: FC1 500, FC2 128, ReLU; output Tanh for continuous actions, logits for
    discrete — a softmax policy needs unbounded logits, so the discrete output layer has no Tanh)."""
    critic_hidden: tuple[int, ...] = (1024, 512, 300)
    """Critic hidden widths (Table 3: 1024, 512, 300, ReLU; linear output)."""
    gamma: float = 0.95
    """Discount γ (Table 2)."""
    tau: float = 0.001
    """Soft target-update coefficient τ (Table 2)."""
    actor_lr: float = 1e-3
    """Actor learning rate (Table 2)."""
    critic_lr: float = 1e-4
    """Critic learning rate (Table 2)."""
    batch_size: int = 64
    """Mini-batch size (Table 2)."""
    buffer_size: int = 100_000
    """Replay buffer capacity (Table 2: memory length 1e5)."""
    epsilon_decay: float = 10_000.0
    """Table 2's "epsilon decay", read as the e-folding time (in environment steps) of the exploration scale
    ε(t) = end + (start − end) e^{−t/decay}."""
    epsilon_start: float = 1.0
    """Discrete exploration: initial probability of replacing an action by a uniform one (not in the paper)."""
    epsilon_end: float = 0.05
    """Discrete exploration: final replacement probability (not in the paper)."""
    noise_start: float = 0.3
    """Continuous exploration: initial Gaussian std in units of half the action range (not in the paper)."""
    noise_end: float = 0.05
    """Continuous exploration: final Gaussian std in units of half the action range (not in the paper)."""
    learning_starts: int = 1024
    """Environment steps collected before the first update (MADDPG practice; the paper does not say)."""
    update_every: int = 50
    """Environment steps between update rounds. Alg. 1 updates once per episode (lines 15–22, episode length 50)."""
    updates_per_round: int = 1
    """Gradient steps per update round (Alg. 1: one mini-batch per agent per episode)."""
    grad_clip: float | None = 0.5
    """Per-agent gradient-norm clip of every network (MADDPG's reference code uses 0.5; None = off)."""
    batched: bool = True
    """Evaluate the N agents' networks with stacked weights (one batched matmul) instead of a per-agent loop."""
    discrete_actor_gradient: str = "ratio"
    """Discrete actor gradient: "ratio" is Eq. 17/22 as written — the replayed own action a_i with the ratio
    π_θ(a_i | s) / (π + δ)(a_i | s) (the stored behaviour probability, truncated at ``ratio_clip``) times
    ∇ log π_θ(a_i | s) times the advantage Q(s, a) − Σ_a' π(a') Q(s, a', a_{−i}); "expected" sums over all own
    actions (∇ Σ_a π_θ(a) Q(s, a, a_{−i}), no sampling)."""
    ratio_clip: float = 10.0
    """Truncation of the Eq. 17 ratio (replayed actions come from older policies; ACER-style truncation)."""
    discrete_expectation: str = "auto"
    """How discrete values E_{π_i ⊗ q_i} Q_i are computed: "exact" (enumerate own × others' joint actions),
    "sample" (``action_samples`` joint actions, score-function gradients with a leave-one-out baseline) or
    "auto" (exact when A_i·|A_{−i}| <= ``exact_joint_limit``)."""
    exact_joint_limit: int = 64
    """Largest joint action count enumerated by ``discrete_expectation = "auto"``."""
    action_samples: int = 4
    """K joint actions per state in the sampled discrete expectations."""
    actor_lr_decay: float | None = None
    """K > 0: the actor's learning rate after k update rounds is actor_lr / (1 + k / K) (a Robbins–Monro schedule,
    so that the last iterate settles at a kinked equilibrium instead of chattering around it); None = constant (the
    paper's Table 2)."""
    policy_average: float | None = None
    """Finite games: after every update round keep π̄ ← (1 − τ̄) π̄ + τ̄ π, an exponential moving average of the
    tabular policy with rate τ̄ = this value (the first round sets π̄ = π); ``tabular_policy(env, averaged=True)``
    returns it. None = off (not in the paper). Why: a robust value is a minimum of linear functions, so near an
    equilibrium the actor ascends a kinked objective, and a constant-step (sub)gradient method's last iterate
    chatters around the kink with an amplitude proportional to the step while the average of its iterates settles
    (Polyak–Ruppert averaging; the average strategy is also what fictitious play and CFR certify). Measured in
    ``docs/crossval.md``."""

    def __post_init__(self) -> None:
        for name in ("gamma", "tau"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (math.isfinite(v) and 0 <= v <= 1):
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        if self.gamma >= 1:
            raise ValueError(f"gamma must be < 1 (discounted critics), got {self.gamma!r}")
        for name in ("actor_lr", "critic_lr", "epsilon_decay", "ratio_clip"):
            _positive(name, getattr(self, name))
        for name in ("epsilon_start", "epsilon_end", "noise_start", "noise_end"):
            _positive(name, getattr(self, name), allow_zero=True)
        for name in ("batch_size", "buffer_size", "update_every", "updates_per_round", "exact_joint_limit",
                     "action_samples"):
            _integer(name, getattr(self, name), 1)
        _integer("learning_starts", self.learning_starts, 0)
        if self.actor_lr_decay is not None:
            _positive("actor_lr_decay", self.actor_lr_decay)
        if self.policy_average is not None and (isinstance(self.policy_average, bool)
                                                or not 0 < self.policy_average <= 1):
            raise ValueError(f"policy_average must be None or in (0, 1], got {self.policy_average!r}")
        if self.grad_clip is not None:
            _positive("grad_clip", self.grad_clip)
        for name in ("actor_hidden", "critic_hidden"):
            widths = tuple(getattr(self, name))
            if not widths or any(isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in widths):
                raise ValueError(f"{name} must be a non-empty tuple of positive integers, got {widths!r}")
            setattr(self, name, widths)
        if self.discrete_actor_gradient not in ("ratio", "expected"):
            raise ValueError(
                f"discrete_actor_gradient must be 'ratio' or 'expected', got {self.discrete_actor_gradient!r}"
            )
        if self.discrete_expectation not in ("auto", "exact", "sample"):
            raise ValueError(
                f"discrete_expectation must be 'auto', 'exact' or 'sample', got {self.discrete_expectation!r}"
            )

    @classmethod
    def tiny(cls) -> Self:
        """A preset for tests and CI: small networks, small buffer, fast exploration decay, frequent updates."""
        return cls(**cls._tiny_overrides())

    @classmethod
    def _tiny_overrides(cls) -> dict[str, Any]:
        return {
            "actor_hidden": (32,),
            "critic_hidden": (64, 32),
            "batch_size": 32,
            "buffer_size": 5_000,
            "learning_starts": 64,
            "update_every": 10,
            "epsilon_decay": 500.0,
        }


@dataclass
class RobustConfig(LearnerConfig):
    """Fields of the learners with a nature player (ARE-AC and its ablations, R-MADDPG)."""

    rho_int: float = 0.5
    """Interaction radius ρ_int (Eq. 8; Appendix B.2: 0.1 / 0.5 / 1.5 for low / mid / high). ``train`` sets it from
    the noise level unless the run's overrides name it."""
    rho_env: float = 0.5
    """Environment radius ρ_env (Eq. 9), set like ``rho_int``."""
    family: str = "kl"
    """Categorical set family: "kl" (anchored KL ball, ``formulation.md``) or "entropy" (Eq. 8–9 as written, sized
    from the entropy of the nominal — Eq. 27 for the interaction set, the exact row entropy for finite next-state
    sets). Continuous sets are always Gaussian KL balls (the entropy family is ill-posed for Gaussians)."""
    adversary_hidden: tuple[int, ...] = (500, 128)
    """Adversary network widths (Table 3: Adv_Actor 500, 128)."""
    adversary_lr: float = 1e-3
    """Adversary learning rate (the paper gives none; the actor's)."""
    adversary_critic: bool = True
    """Give nature its own critic (Table 3's Adv_Critic, same widths as the critic), trained on the same robust
    target; nature's losses descend it. False: nature descends the agents' critics."""
    dynamics_hidden: tuple[int, ...] = (200, 200)
    """Dynamics model φ widths (Table 3 leaves hidden_dim open)."""
    dynamics_lr: float = 1e-3
    """Learning rate of φ and of the behaviour model (not in the paper)."""
    behaviour_hidden: tuple[int, ...] = (64, 64)
    """Behaviour model widths (P̂(a_i | o_i) of Eq. 26; not in the paper, see :mod:`deep.dynamics`)."""
    interaction_sigma: float | None = None
    """Continuous interaction ball: a fixed σ (units of half the action range) for the others' Gaussian policies;
    None = the behaviour model's σ(o_j), i.e. the σ whose entropy Eq. 27 estimates."""
    sigma_min: float = 0.02
    """Lower clamp of a behaviour σ (units of half the action range)."""
    sigma_max: float = 0.5
    """Upper clamp of a behaviour σ (units of half the action range)."""
    entropy_samples: int = 16
    """K of Eq. 27 (Alg. 1 line 5): sampled joint actions per state for the interaction entropy."""
    adversarial_rollouts: bool = True
    """Apply the active nature's perturbations while collecting data (Alg. 1 lines 7–11)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("rho_int", "rho_env"):
            _positive(name, getattr(self, name), allow_zero=True)
        if self.family not in ("kl", "entropy"):
            raise ValueError(f"family must be 'kl' or 'entropy', got {self.family!r}")
        for name in ("adversary_lr", "dynamics_lr", "sigma_min", "sigma_max"):
            _positive(name, getattr(self, name))
        if self.sigma_min > self.sigma_max:
            raise ValueError(f"sigma_min ({self.sigma_min}) must not exceed sigma_max ({self.sigma_max})")
        if self.interaction_sigma is not None:
            _positive("interaction_sigma", self.interaction_sigma)
        _integer("entropy_samples", self.entropy_samples, 1)
        for name in ("adversary_hidden", "dynamics_hidden", "behaviour_hidden"):
            widths = tuple(getattr(self, name))
            if not widths or any(isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in widths):
                raise ValueError(f"{name} must be a non-empty tuple of positive integers, got {widths!r}")
            setattr(self, name, widths)

    @classmethod
    def _tiny_overrides(cls) -> dict[str, Any]:
        return {
            **super()._tiny_overrides(),
            "adversary_hidden": (32,),
            "dynamics_hidden": (32,),
            "behaviour_hidden": (16,),
            "entropy_samples": 4,
        }


@dataclass(frozen=True)
class Decision:
    """What :meth:`MultiAgentLearner.act` decided for one step.

    Attributes
    ----------
    actions : per-agent actions for ``env.step`` (ints, or float32 arrays of shape (d_i,)).
    encoded : (N, act_max) float32 — one-hot or continuous actions, zero-padded.
    behaviour_dist : (N, act_max) float64 — discrete: the distribution each executed action was drawn from
        (π_i + δ_i mixed with ε-uniform); continuous: ones (unused).
    delta : (delta_dim,) float32 — the active nature's interaction perturbation (Alg. 1 line 12), else zeros.
    next_state_distribution : finite games: the environment adversary's P̄(· | s, a) (float64), else None.
    physical_delta : the environment adversary's physical-state shift (noise_dim,), else None.
    """

    actions: list[Any]
    encoded: np.ndarray
    behaviour_dist: np.ndarray
    delta: np.ndarray
    next_state_distribution: np.ndarray | None = None
    physical_delta: np.ndarray | None = None


@dataclass
class TensorBatch:
    """A mini-batch on the learner's device, agent-major where per-agent (see the module docstring)."""

    obs: torch.Tensor  # (N, B, obs_max)
    state: torch.Tensor  # (B, S)
    actions: torch.Tensor  # (N, B, act_max)
    flat: torch.Tensor  # (B, F)
    behaviour: torch.Tensor  # (N, B)
    delta: torch.Tensor  # (B, delta_dim)
    rewards: torch.Tensor  # (N, B)
    next_obs: torch.Tensor  # (N, B, obs_max)
    next_state: torch.Tensor  # (B, S)
    not_done: torch.Tensor  # (B,)
    row: torch.Tensor  # (B, S) on finite games, else (B, 0)
    extras: dict[str, torch.Tensor] = field(default_factory=dict)


@dataclass
class NominalPlay:
    """The agents' nominal play at a batch of observations (from an actor network)."""

    logp: torch.Tensor | None  # discrete: (N, M, A_max) log π_i
    actions: torch.Tensor  # (N, M, act_max): probabilities (discrete) or actions (continuous)
    flat: torch.Tensor  # (M, F): the flat joint "action" (probabilities, or actions)
    log_nominal: torch.Tensor | None  # discrete: (N, M, O_max) log ν_i(b)


class MultiAgentLearner:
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
        )
        self.steps = 0
        self.updates = 0
        self.episode = 0
        self._policy_average: np.ndarray | None = None  # (N, S, act_max) float64, config.policy_average

    # ------------------------------------------------------------------------------------------------------------
    # index tables

    def _build_tables(self) -> None:
        n, F = self.n, self.F
        offsets = np.cumsum([0, *self.act_dims])
        self._offsets = offsets
        flat_idx = [i * self.act_max + k for i in range(n) for k in range(self.act_dims[i])]
        self._flat_idx = torch.tensor(flat_idx, dtype=torch.long)
        act_valid = torch.zeros(n, self.act_max, dtype=torch.bool)
        own_pos = torch.full((n, self.act_max), F, dtype=torch.long)
        own_mask = torch.zeros(n, F, dtype=torch.bool)
        for i, d in enumerate(self.act_dims):
            act_valid[i, :d] = True
            own_pos[i, :d] = torch.arange(offsets[i], offsets[i] + d)
            own_mask[i, offsets[i] : offsets[i] + d] = True
        self._act_valid, self._own_pos, self._own_mask = act_valid, own_pos, own_mask
        self.others = [[j for j in range(n) if j != i] for i in range(n)]
        if self.discrete:
            counts = [math.prod(self.act_dims[j] for j in self.others[i]) for i in range(n)]
            self.other_counts = counts
            self.O_max = max(counts)
            if self.O_max > MAX_OTHER_JOINT:
                raise ValueError(
                    f"the others' joint action set has {self.O_max} elements (> {MAX_OTHER_JOINT}); discrete "
                    "learners enumerate it for the interaction set"
                )
            oth_act = torch.zeros(n, self.O_max, max(n - 1, 1), dtype=torch.long)
            oth_valid = torch.zeros(n, self.O_max, dtype=torch.bool)
            enc = torch.zeros(n, self.act_max, self.O_max, F)
            for i in range(n):
                ranges = [range(self.act_dims[j]) for j in self.others[i]]
                for b, combo in enumerate(itertools.product(*ranges)):
                    oth_valid[i, b] = True
                    if combo:
                        oth_act[i, b, : n - 1] = torch.tensor(combo)
                    for a in range(self.act_dims[i]):
                        enc[i, a, b, offsets[i] + a] = 1.0
                        for j, aj in zip(self.others[i], combo, strict=True):
                            enc[i, a, b, offsets[j] + aj] = 1.0
            self._oth_act, self._oth_valid, self._joint_enc = oth_act, oth_valid, enc
            others_idx = torch.tensor([o if o else [0] for o in self.others], dtype=torch.long)  # (n, n-1)
            self._others_idx = others_idx
            self.delta_dim = self.O_max
        else:
            dims = [sum(self.act_dims[j] for j in self.others[i]) for i in range(n)]
            self.D_oth = max(max(dims), 1)
            oth_pos = torch.full((n, self.D_oth), F, dtype=torch.long)
            oth_valid_c = torch.zeros(n, self.D_oth, dtype=torch.bool)
            for i in range(n):
                pos = [p for j in self.others[i] for p in range(offsets[j], offsets[j] + self.act_dims[j])]
                oth_pos[i, : len(pos)] = torch.tensor(pos, dtype=torch.long)
                oth_valid_c[i, : len(pos)] = True
            self._oth_pos, self._oth_valid_c = oth_pos, oth_valid_c
            self.delta_dim = self.D_oth
            # numpy maps from a flat joint position to (agent, dimension), for acting
            self._flat_agent = np.repeat(np.arange(n), self.act_dims)
            self._flat_dim = np.concatenate([np.arange(d) for d in self.act_dims])
            self._flat_of_others = [oth_pos[i, oth_valid_c[i]].numpy() for i in range(n)]

    def _move_tables(self) -> None:
        for name in ("_flat_idx", "_act_valid", "_own_pos", "_own_mask", "_oth_act", "_oth_valid", "_joint_enc",
                     "_others_idx", "_oth_pos", "_oth_valid_c"):
            if hasattr(self, name):
                setattr(self, name, getattr(self, name).to(self.device))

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
            if self.dynamics is not None:
                opts["dynamics"] = _adam(self.dynamics.parameters(), lr=c.dynamics_lr)
            if self.behaviour is not None:
                opts["behaviour"] = _adam(self.behaviour.parameters(), lr=c.dynamics_lr)
        return opts

    def build_robust_parts(self, *, int_dim: int, env_dim: int, joint: bool, condition_dim: int,
                           dynamics: bool, behaviour: bool) -> None:
        """For robust learners (call from :meth:`_build_extra`): nature's networks, nature's critic (Table 3's
        Adv_Critic) with its target, the dynamics model φ and the behaviour model."""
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
        return pairs

    # ------------------------------------------------------------------------------------------------------------
    # small tensor helpers

    def _tensor(self, x: Any) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x, dtype=np.float32), device=self.device)

    def to_flat(self, per_agent: torch.Tensor) -> torch.Tensor:
        """(..., N, act_max) → (..., F): the flat joint action (padding dropped)."""
        lead = per_agent.shape[:-2]
        return per_agent.reshape(*lead, self.n * self.act_max).index_select(-1, self._flat_idx)

    def replace_own(self, joint: torch.Tensor, own: torch.Tensor) -> torch.Tensor:
        """Put agent i's ``own`` action (N, ..., act_max) into its slot of ``joint`` (N, ..., F)."""
        n = self.n
        mid = joint.shape[1:-1]
        j2 = joint.reshape(n, -1, self.F)
        o2 = own.reshape(n, -1, self.act_max)
        full = torch.zeros(n, j2.shape[1], self.F + 1, device=joint.device, dtype=joint.dtype)
        full = full.scatter(2, self._own_pos.unsqueeze(1).expand(n, j2.shape[1], self.act_max), o2)
        mask = self._own_mask.unsqueeze(1).to(joint.dtype)
        return (j2 * (1 - mask) + full[..., : self.F]).reshape(n, *mid, self.F)

    def shift_others(self, joint: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """Continuous: add agent i's nature shift δ_i (N, M, D_oth) to the others' dims of ``joint`` (N, M, F),
        then clip to the action bounds (clipping toward a nominal inside the box never lengthens a shift)."""
        n, m = joint.shape[:2]
        full = torch.zeros(n, m, self.F + 1, device=joint.device, dtype=joint.dtype)
        full = full.scatter_add(2, self._oth_pos.unsqueeze(1).expand(n, m, self.D_oth), delta)
        return torch.clamp(joint + full[..., : self.F], self.low, self.high)

    def others_gather(self, flat: torch.Tensor) -> torch.Tensor:
        """Continuous: (M, F) per-dimension values → (N, M, D_oth), agent i's others' dims (zero-padded)."""
        m = flat.shape[0]
        padded = torch.cat([flat, torch.zeros(m, 1, device=flat.device, dtype=flat.dtype)], dim=1)
        return padded[:, self._oth_pos].permute(1, 0, 2) * self._oth_valid_c.unsqueeze(1)

    def q_values(self, net: nn.Module, x: torch.Tensor, joint: torch.Tensor) -> torch.Tensor:
        """Q_i(x, a) for every agent: x (N, M, S) or (M, S), joint (N, M, F) or (M, F) → (N, M)."""
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n, *x.shape)
        if joint.dim() == 2:
            joint = joint.unsqueeze(0).expand(self.n, *joint.shape)
        return net(torch.cat([x, joint], dim=-1))[..., 0]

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
        Returns (value, surrogate), each (N, M): in "exact" mode both
        are Σ π_i(a) q_i(b) Q_i(x, a, b); in "sample" mode the value is the mean over K sampled joint actions and
        the surrogate's gradient is the score-function estimate Σ_k ∇log p(a^k) (Q^k − baseline_k)/K (Eq. 17–18)
        with the leave-one-out baseline.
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
    # nature's perturbations (robust learners)

    @property
    def interaction_on(self) -> bool:
        return self.nature is not None and self.nature.int_dim > 0 and self.rho_int is not None

    @property
    def environment_on(self) -> bool:
        return self.nature is not None and self.nature.env_dim > 0 and self.rho_env is not None

    def interaction_sigma(self, obs: torch.Tensor) -> torch.Tensor:
        """Continuous: σ of the others' Gaussian policies for agent i's ball, (N, M, D_oth), action units."""
        cfg = self.config
        assert isinstance(cfg, RobustConfig)
        if self._sigma_cache is not None and id(obs) in self._sigma_cache:
            return self._sigma_cache[id(obs)]
        m = obs.shape[1]
        if cfg.interaction_sigma is not None or self.behaviour is None:
            s = cfg.interaction_sigma if cfg.interaction_sigma is not None else cfg.sigma_max
            sig = torch.full((m, self.F), s * self.half_range, device=obs.device)
        else:
            with torch.no_grad():
                _, logvar = self.behaviour.gaussian(obs)
            std = torch.exp(0.5 * logvar).clamp(cfg.sigma_min * self.half_range, cfg.sigma_max * self.half_range)
            sig = self.to_flat(std.transpose(0, 1))
        out = self.others_gather(sig) + (~self._oth_valid_c).unsqueeze(1).to(sig.dtype)  # padding: σ = 1
        if self._sigma_cache is not None:
            self._sigma_cache[id(obs)] = out
        return out

    def interaction_perturbation(
        self, x: torch.Tensor, play: NominalPlay, obs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Nature's interaction perturbation for every agent at states x (N, M, S).

        Discrete: returns (log q_i (N, M, O_max), δ = q_i − ν_i); q_i is the Gibbs tilt of ν_i (kl) or of the
        uniform (entropy; radius from the Eq. 27 estimate of H(ν_i)) by nature's scores, inside the set.
        Continuous: returns (joint (N, M, F) with the others' actions shifted, δ (N, M, D_oth)) with
        ‖δ/σ‖ < √(2 ρ_int), σ from :meth:`interaction_sigma`.
        Without an interaction adversary the nominal play comes back with δ = 0.
        """
        n, m = x.shape[:2]
        a_nom = play.flat.unsqueeze(0).expand(n, m, self.F)
        if self.discrete:
            assert play.log_nominal is not None and play.logp is not None
            log_nu = play.log_nominal
            if not self.interaction_on:
                return log_nu, torch.zeros_like(log_nu).masked_fill(~self._oth_valid.unsqueeze(1), 0.0)
            assert self.nature is not None and self.rho_int is not None
            scores = self.nature.interaction(x, a_nom)
            if self.family == "entropy":
                h = self.interaction_entropy_of(play.logp)  # (n, M), Eq. 27 over the others
                log_base, radius = entropy_ball(h, self.rho_int, self._oth_valid.unsqueeze(1).expand(n, m, -1))
            else:
                log_base, radius = log_nu, torch.full((n, m), self.rho_int, device=x.device)
            log_q = kl_ball_tilt(log_base, scores, radius)
            delta = torch.where(self._oth_valid.unsqueeze(1), log_q.exp() - log_nu.exp(), torch.zeros_like(log_q))
            return log_q, delta
        joint = a_nom
        if not self.interaction_on:
            return joint, torch.zeros(n, m, self.D_oth, device=x.device)
        assert self.nature is not None and self.rho_int is not None
        raw = self.nature.interaction(x, a_nom)
        delta = gaussian_ball_shift(raw, self.interaction_sigma(obs), self.rho_int, self._oth_valid_c.unsqueeze(1))
        return self.shift_others(joint, delta), delta

    def interaction_entropy_of(self, logp: torch.Tensor) -> torch.Tensor:
        """Eq. 27 for agent i's others under the factorised policy log π (N, M, A_max): (N, M)."""
        k = self.config.entropy_samples if isinstance(self.config, RobustConfig) else 16
        lp = sample_log_probs(logits=logp.detach(), k=k, generator=self.torch_gen)
        subsets = 1.0 - torch.eye(self.n, device=logp.device)
        return joint_entropy_mc(lp, subsets)

    def environment_raw(self, s: torch.Tensor, flat: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """Nature's raw environment output (N, M, env_dim) for transitions (s (M, S), a (M, F)) given δ."""
        assert self.nature is not None
        n, m = self.n, s.shape[0]
        return self.nature.environment(s.unsqueeze(0).expand(n, m, self.S), flat.unsqueeze(0).expand(n, m, self.F),
                                       delta)

    def next_state_tilt(self, raw: torch.Tensor, row: torch.Tensor) -> torch.Tensor:
        """Finite games: P̄_i(· | s, a) (N, M, S) in U(P(· | s, a), ρ_env) from scores raw[..., :S] and rows (M, S)."""
        assert self.rho_env is not None
        n, m = raw.shape[:2]
        rows = row.unsqueeze(0).expand(n, m, self.S).double()
        if self.family == "entropy":
            h = -(torch.where(rows > 0, rows * rows.log(), torch.zeros_like(rows))).sum(dim=-1)
            log_base, radius = entropy_ball(h, self.rho_env, torch.ones_like(rows, dtype=torch.bool))
        else:
            log_base = torch.where(rows > 0, rows.log(), torch.full_like(rows, -math.inf))
            radius = torch.full((n, m), self.rho_env, dtype=torch.float64, device=row.device)
        return kl_ball_tilt(log_base, raw[..., : self.S].double(), radius).exp().to(raw.dtype)

    def state_shift(self, raw: torch.Tensor, s: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
        """Continuous states: δ_s (N, M, S) with ‖δ_s/σ_φ(s, a)‖ < √(2 ρ_env) (φ's predicted σ)."""
        assert self.rho_env is not None and self.dynamics is not None
        with torch.no_grad():
            sigma = self.dynamics.std(s, flat)
        return gaussian_ball_shift(raw[..., : self.S], sigma.unsqueeze(0), self.rho_env)

    def set_physical_scale(self, scale: Any) -> None:
        """σ_ref of each physical-state coordinate (noise_dim,): the environment's ``noise_scale``, the reference
        the injected noise of :mod:`deep.envs.noise` uses. The rollout-time physical shift of the environment
        adversary stays in the ball ‖δ/σ_ref‖ < √(2ρ_env). Default: ones."""
        nd = self.spec.noise_dim
        arr = np.ones(nd) if scale is None else np.array(np.broadcast_to(np.asarray(scale, dtype=np.float64), (nd,)))
        if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
            raise ValueError(f"physical scale must be finite and > 0, got {scale!r}")
        self.physical_scale = torch.as_tensor(arr, dtype=torch.float32, device=self.device)

    def physical_shift(self, raw: torch.Tensor) -> torch.Tensor:
        """Continuous states: the rollout-time physical shift (N, M, noise_dim), ‖δ/σ_ref‖ < √(2 ρ_env)."""
        assert self.rho_env is not None
        nd = self.spec.noise_dim
        return gaussian_ball_shift(raw[..., self.S : self.S + nd], self.physical_scale, self.rho_env)

    def nature_env_dim(self, extra: int = 0) -> int:
        """Size of the environment adversary's output: next-state scores (finite) or the state head plus the
        physical head (continuous states), plus ``extra`` heads."""
        return self.S + extra if self.finite else self.S + self.spec.noise_dim + extra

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
        next_dist: np.ndarray | None = None
        phys: np.ndarray | None = None
        if natures and self.environment_on:
            flat = self.to_flat(torch.as_tensor(encoded, device=self.device).unsqueeze(0))
            next_dist, phys = self._rollout_environment(k, state_t, flat, delta_t, env_actions, transition_row)
        return Decision(env_actions, encoded, behaviour, delta_vec, next_dist, phys)

    def _rollout_environment(
        self,
        k: int,
        state_t: torch.Tensor,
        flat: torch.Tensor,
        delta_t: torch.Tensor,
        env_actions: list[Any],
        transition_row: Callable[[list[Any]], np.ndarray] | None,
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Nature k's environment perturbation of this step (Alg. 1 lines 8, 11): the perturbed kernel row on
        finite games, else a physical-state shift (when the environment has one)."""
        raw = self.environment_raw(state_t, flat, self.condition(delta_t))
        if self.finite:
            if transition_row is None:
                raise ValueError("act: the environment adversary of a finite game needs transition_row")
            row = torch.as_tensor(np.asarray(transition_row(env_actions), dtype=np.float64), device=self.device)
            p = self.next_state_tilt(raw, row.float().unsqueeze(0))[k, 0].double().cpu().numpy()
            return p / p.sum(), None
        if self.spec.noise_dim > 0:
            return None, self.physical_shift(raw)[k, 0].cpu().numpy().astype(np.float64)
        return None, None

    def condition(self, delta: torch.Tensor) -> torch.Tensor:
        """δ as the environment adversary reads it: itself when conditioned (Alg. 1 line 8), else nothing."""
        if self.nature is None or self.nature.condition_dim == 0:
            return delta[..., :0]
        return delta

    # ------------------------------------------------------------------------------------------------------------
    # storing and updating

    def store(self, obs: Sequence[np.ndarray], state: np.ndarray, decision: Decision, result: StepResult,
              next_state: np.ndarray) -> None:
        """Append the transition to the buffer (Alg. 1 line 12) and count the step."""
        self.buffer.add(**self.encode_transition(obs, state, decision, result, next_state))
        self.steps += 1

    def encode_transition(self, obs: Sequence[np.ndarray], state: np.ndarray, decision: Decision,
                          result: StepResult, next_state: np.ndarray) -> dict[str, np.ndarray]:
        """The buffer fields of one transition (:mod:`deep.buffer`). Executed actions reported by the environment
        in ``info["executed_actions"]`` (injected interaction noise) replace the intended ones."""
        encoded = decision.encoded
        behaviour = np.ones(self.n)
        executed = result.info.get("executed_actions") if isinstance(result.info, dict) else None
        if self.discrete:
            acts = [int(a) for a in (executed if executed is not None else decision.actions)]
            encoded = np.zeros((self.n, self.act_max), dtype=np.float32)
            encoded[np.arange(self.n), acts] = 1.0
            behaviour = np.array([max(decision.behaviour_dist[i, a], 1e-8) for i, a in enumerate(acts)])
        elif executed is not None:
            encoded = np.zeros((self.n, self.act_max), dtype=np.float32)
            for i, a in enumerate(executed):
                encoded[i, : self.act_dims[i]] = np.asarray(a, dtype=np.float32).reshape(-1)
        obs_arr = np.zeros((self.n, self.obs_max), dtype=np.float32)
        next_arr = np.zeros((self.n, self.obs_max), dtype=np.float32)
        for i in range(self.n):
            obs_arr[i, : self.obs_dims[i]] = np.asarray(obs[i], dtype=np.float32).reshape(-1)
            next_arr[i, : self.obs_dims[i]] = np.asarray(result.obs[i], dtype=np.float32).reshape(-1)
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
        }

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
        )

    def update(self) -> dict[str, float]:
        """One update round (Alg. 1 lines 15–22) on a fresh mini-batch; raises DivergenceError on NaN/inf."""
        batch = self.tensor_batch(self.buffer.sample(self.config.batch_size, self.np_rng))
        if self.config.actor_lr_decay is not None:
            lr = self.config.actor_lr / (1.0 + self.updates / self.config.actor_lr_decay)
            for group in self.optimisers["actor"].param_groups:
                group["lr"] = lr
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
            a = batch.actions.argmax(dim=-1, keepdim=True)  # (n, B, 1) the replayed own action
            logp_a = logp.gather(2, a)[..., 0]
            ratio = (logp_a.detach().exp() / batch.behaviour).clamp(max=self.config.ratio_clip)
            baseline = (probs.detach() * q_all).sum(dim=-1)
            adv = q_all.gather(2, a)[..., 0] - baseline
            per = -(ratio * logp_a * adv).mean(dim=1)
        self._step("actor", per.sum(), [self.actor])
        return {f"losses/actor_{i}": float(v) for i, v in enumerate(per.detach().cpu())}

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
        """Restore :meth:`state_dict`; ValueError if it belongs to another algorithm, environment or config."""
        if state.get("algorithm") != self.algorithm:
            raise ValueError(f"checkpoint is for algorithm {state.get('algorithm')!r}, not {self.algorithm!r}")
        if state.get("spec") != dataclasses.asdict(self.spec):
            raise ValueError("checkpoint was written for another environment spec")
        mine = dataclasses.asdict(self.config)
        theirs = state.get("config", {})
        diff = sorted(k for k in set(mine) | set(theirs) if _norm(mine.get(k)) != _norm(theirs.get(k)))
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
