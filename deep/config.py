"""The learners' hyperparameters: :class:`LearnerConfig` (every learner) and :class:`RobustConfig` (the learners
with a nature player), validated on construction. Defaults are the paper's Tables 2–3 unless a field says otherwise;
each algorithm's config (``deep.maddpg``, ``deep.are_ac``, …) subclasses one of them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Self

from are_ref.sets import validate_radius
from deep.adversary import torch_families

__all__ = ["LearnerConfig", "RobustConfig"]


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
    critic_lr_decay: float | None = None
    """K > 0: after k update rounds every critic's learning rate (the critic, nature's critic, the nominal critic)
    and, for robust learners, nature's adversaries' is its base rate / √(1 + k / K); None = constant (the paper's
    Table 2). With ``actor_lr_decay`` this is the two-timescale stochastic-approximation schedule (Borkar 1997,
    "Stochastic approximation with two time scales"; Konda & Tsitsiklis 2003, "On actor-critic algorithms"):
    Σ steps = ∞ and the steps → 0 for both, and the actor's step / the critics' → 0, so the critics and nature
    track the moving policy while their mini-batch noise, which a constant step leaves as an error floor under
    the policy's own convergence, also vanishes."""
    policy_average: float | None = None
    """Finite games: after every update round keep π̄ ← (1 − τ̄) π̄ + τ̄ π, an exponential moving average of the
    tabular policy with rate τ̄ = this value (the first round sets π̄ = π); ``tabular_policy(env, averaged=True)``
    returns it. None = off (not in the paper). Why: a robust value is a minimum of linear functions, so near an
    equilibrium the actor ascends a kinked objective, and a constant-step (sub)gradient method's last iterate
    chatters around the kink with an amplitude proportional to the step while the average of its iterates settles
    (Polyak–Ruppert averaging; the average strategy is also what fictitious play and CFR certify). Measured in
    ``docs/crossval.md``."""
    actor_magnet: float = 0.0
    """τ_m > 0 (finite games, needs ``policy_average``): each actor's loss gains τ_m · KL(π_θ(· | s) ‖ π̄(· | s)) at
    the mini-batch's states, π̄ the moving average of ``policy_average`` — magnetic mirror descent (Sokota, D'Orazio,
    Kolter, Loizou, Lanctot, Mitliagkas, Brown & Kroer 2023, "A unified approach to reinforcement learning, quantal
    response equilibria, and two-player zero-sum games") with the magnet moved to the iterates' average, as in
    Perolat et al. 2021 ("From Poincaré recurrence to convergence in imperfect information games: finding
    equilibrium via regularization"). The pull toward the slowly moving average damps the rotation of gradient play
    around a mixed equilibrium of a zero-sum game, and since the term and its gradient vanish where π = π̄ it adds no
    bias at a fixed point (an annealed pull toward the uniform policy would end at a quantal-response equilibrium
    instead). 0 = off (not in the paper). Measured in ``docs/crossval.md``."""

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
        for name in ("actor_lr_decay", "critic_lr_decay"):
            if getattr(self, name) is not None:
                _positive(name, getattr(self, name))
        if self.policy_average is not None and (isinstance(self.policy_average, bool)
                                                or not 0 < self.policy_average <= 1):
            raise ValueError(f"policy_average must be None or in (0, 1], got {self.policy_average!r}")
        _positive("actor_magnet", self.actor_magnet, allow_zero=True)
        if self.actor_magnet > 0 and self.policy_average is None:
            raise ValueError(f"actor_magnet = {self.actor_magnet!r} pulls toward the policy average: it needs "
                             "policy_average (got None)")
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
    """Categorical set family: "kl" (anchored KL ball, ``docs/formulation.md``) or "entropy" (Eq. 8–9 as written, sized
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
    push_std: float = 0.5
    """σ_u of the environment adversary's Gaussian push sample u ∼ N(μ_ξ, σ_u² I) at rollout (the push is the ball
    map of u, Eq. 19's score-function gradient trains μ_ξ; units of the physical head's raw output, where the ball
    map saturates at ‖u‖ ≈ 2). Not in the paper."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("rho_int", "rho_env"):
            validate_radius(getattr(self, name), name)
        if self.family not in torch_families():
            raise ValueError(f"family must be one of {', '.join(map(repr, torch_families()))}, got {self.family!r}")
        for name in ("adversary_lr", "dynamics_lr", "sigma_min", "sigma_max", "push_std"):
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
