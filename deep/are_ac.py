r"""ARE-AC (Alg. 1): actor-critic for the Aleatoric Robust Equilibrium, and its ablations GUM, EOM and IOM.

Per agent i (batched over agents): an actor π_θi, a centralised robust critic Q_ψi (Eq. 20–21), an interaction
adversary δ_ωi (Eq. 18), an environment adversary P_ξi conditioned on δ (Alg. 1 line 8, Eq. 19), nature's critic
(Table 3's Adv_Critic), and — shared — the probabilistic dynamics model φ (Eq. 24) and a behaviour model whose
entropies are Eq. 23 and Eq. 27.

What nature perturbs (``docs/formulation.md``), always inside the set by construction
(:mod:`deep.adversary`):

- interaction (Eq. 8, 13): the others' joint play at a state x.
  Discrete: a distribution q_i over A_{−i} with KL(q_i ‖ ν_i) ≤ ρ_int (or H(ν_i) − H(q_i) ≤ ρ_int, with H(ν_i) the
  Monte Carlo estimate of Eq. 27 over K sampled joint actions — Alg. 1 lines 5–6), the Gibbs tilt of nature's
  scores. Continuous: a shift δ of the others' actions with ‖δ/σ‖ < √(2ρ_int), σ the others' behaviour Gaussians
  (whose entropy Eq. 27 estimates).
- environment (Eq. 9): the transition of (s, a).
  Finite games: P̄(· | s, a) with KL(P̄ ‖ P) ≤ ρ_env (or the entropy set), the tilt of the stored row P.
  Continuous states: a next-state shift with ‖δ_s/σ_φ(s, a)‖ < √(2ρ_env) — the Gaussian KL ball of φ, whose
  entropy is Eq. 23 — and at rollout time a physical shift with ‖δ/σ_ref‖ < √(2ρ_env), σ_ref the environment's
  ``noise_scale``.

How the two adversaries combine is ``structure`` (``are_ref.spec.UncertaintySpec``; ``docs/formulation.md``):
``sequential`` (the default, the paper's hierarchy of Eq. 9–10) — the interaction adversary answers agent i's
nominal value Q_nom(s, a) = R + γ E_{s'∼P} V̲(s'), learned by a nominal critic on the unperturbed next states
(:meth:`AREAC.nominal_target`), and the environment adversary then answers the robust critic per executed joint
action; ``rectangular`` — both answer the robust critic (the product set). The critic target is, for each sampled
transition (on finite games the fixed point of the structure's operator, which the exact tabular solver computes):

.. math::

    y_i = r_i + \gamma (1 - d)\; \underline V'_i(\tilde s'), \qquad
    \underline V'_i(x) = \mathbb{E}_{a'_i \sim \pi'_i(\cdot \mid x),\; b \sim q_i(\cdot \mid x)} Q'_i(x, a'_i, b),

with s̃' the next state under P̄_ξi (finite games: the expectation Σ_{s'} P̄(s' | s, a) V̲'_i(s')). Nature descends the
same quantity (δ_ω: of the nominal critic under ``sequential``): δ_ω by Eq. 18 (exact expectation, or the
score-function form ∇log q · Q with sampled joint actions), P_ξ by Eq. 19 (its exact expectation over a finite
next-state set, or its reparameterised form through the Gaussian ball; the physical push of the simulator by Eq. 19's
score function on the pushes it made, :meth:`deep.nature.NaturePerturbations.physical_push_loss`). The actor
ascends Q_i against q_i (Eq. 17/22; continuous: the deterministic policy gradient).

Ablations (Fig. 5) are configurations: GUM — the max-of-both: one adversary outputs both perturbations jointly
against the robust critic over the ``rectangular`` set, no conditioning (so ARE-AC and GUM differ by the hierarchy);
EOM — the interaction source off (environment only); IOM — the environment source off (interaction only).

``adversary_solver = "exact"`` (finite games) replaces the learned adversaries by the exact inner solver
:func:`are_ref.worst_case` applied to the critic — a reference point for the learned ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from are_ref.spec import UncertaintySpec
from are_ref.worst_case import worst_case
from deep.adversary import gaussian_ball_shift, gaussian_shift_kl, torch_family
from deep.config import RobustConfig
from deep.envs.base import EnvSpec
from deep.learner import MultiAgentLearner
from deep.records import NominalPlay, RolloutPerturbation, TensorBatch

__all__ = ["AREAC", "AREACConfig", "EOM", "GUM", "IOM", "UPDATE_IMPLS", "VARIANTS"]

UPDATE_IMPLS = ("fused", "reference")
"""The update rounds :class:`AREACConfig`'s ``update_impl`` selects."""


@dataclass
class _Shared:
    """What the fused update round (:meth:`AREAC._round_fused`) computes once and several of its losses read.

    All without gradient except ``env_raw`` and ``env_shift``, whose graphs the environment adversary's step
    reuses (its parameters, and its inputs, are those of the round's start until that step)."""

    play_next: NominalPlay | None = None
    """The target actors' play at the next observations (N, B, ·); None on finite games."""
    play_nominal: NominalPlay | None = None
    """The same at the nominal (unpushed) next observations (the object ``play_next`` where they coincide)."""
    play_states: NominalPlay | None = None
    """Finite games: the target actors' play at every state."""
    env_raw: torch.Tensor | None = None
    """Nature's environment output at the transitions (N, B, env_dim), with its graph."""
    dyn_sigma: torch.Tensor | None = None
    """Continuous states: φ's σ(s, a) (B, S)."""
    env_shift: torch.Tensor | None = None
    """Continuous states: the next-state shift δ_s (N, B, S) of ``env_raw``, with its graph."""


@dataclass
class AREACConfig(RobustConfig):
    """ARE-AC: the robust fields plus the switches that make the ablations."""

    structure: str = "sequential"
    """How the two sources combine (``are_ref.spec.UncertaintySpec.structure``, ``docs/formulation.md``):
    "sequential" (the paper's hierarchy, Eq. 9–10: the interaction adversary picks q* against agent i's *nominal*
    value Q_nom(s, a) = R + γ E_{s'∼P} V̲(s'), learned by a nominal critic on the unperturbed next states; the
    environment adversary then responds per executed joint action against the robust critic) or "rectangular"
    (both at their worst independently, against the robust critic: the paper's U_G). With one source off the two
    coincide (no nominal critic is built)."""
    interaction: bool = True
    """Interaction source on (EOM switches it off)."""
    environment: bool = True
    """Environment source on (IOM switches it off)."""
    joint_adversary: bool = False
    """GUM: one adversary outputs both perturbations jointly, one summed loss against the robust critic: the
    max-of-both over the ``rectangular`` set (needs ``structure="rectangular"``, no conditioning)."""
    condition_on_delta: bool = True
    """Feed δ_ω to the environment adversary (Alg. 1 line 8: P_ξ(· | s, δ))."""
    adversary_solver: str = "learned"
    """"learned" (Alg. 1's adversary networks) or "exact" (finite games: :func:`are_ref.worst_case` on the
    critic, no adversary networks)."""
    score_penalty: float = 0.0
    """μ ≥ 0: nature's discrete losses get + μ · mean_k (z_k − z̄)² of its tilt scores z (over the categories that
    exist). The tilt is invariant to the scale of z, so this changes no perturbation and no fixed point; it keeps
    the scores at O(1), where a two-category adversary can turn within a few steps (without it the fixed-β share
    of the tilt's gradient grows ‖z‖ for as long as one side is the worst case, and the time to turn grows with
    it). 0 = Eq. 18–19 as written."""
    nature_steps: int = 1
    """Nature's gradient steps per update round (≥ 1): the first on the round's mini-batch, each further one on a
    fresh mini-batch from the buffer, against the same critics and actors. More than 1 puts nature on the faster
    timescale of the two-timescale reading of Alg. 1 (the inner minimisation tracked more closely than the actor
    moves: Lin, Jin & Jordan 2020, "On gradient descent ascent for nonconvex-concave minimax problems"; Heusel et
    al. 2017's two time-scale rule), with a smaller per-step noise than a larger ``adversary_lr`` would have.
    1 = Alg. 1 as written (one step per round)."""
    update_impl: str = "fused"
    """How the update round is computed; both compute the same quantities in the same order (equal to float32
    rounding, tested in ``tests/test_deep_update_fused.py``). "fused" (the default): what the round's losses share is
    computed once (:meth:`AREAC._round_fused`): the target actors' play at the next states, φ's σ(s, a), nature's
    environment output (its parameters do not change before its own step), and — with continuous actions — the
    target critic at the perturbed and at the nominal next state in one pass, and the values of Eq. 19's score
    function only at the transitions each nature pushed (the others do not enter its loss). "reference": the round
    as first written, kept to test the fused one against and to benchmark beside it (``benchmarks/bench_deep.py``
    reports both)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.adversary_solver not in ("learned", "exact"):
            raise ValueError(f"adversary_solver must be 'learned' or 'exact', got {self.adversary_solver!r}")
        if not (self.interaction or self.environment):
            raise ValueError("ARE-AC needs at least one uncertainty source (interaction or environment)")
        if self.joint_adversary and self.condition_on_delta:
            raise ValueError("the joint adversary (GUM) is not conditioned on δ: set condition_on_delta=False")
        if self.structure not in ("sequential", "rectangular"):
            raise ValueError(f"structure must be 'sequential' or 'rectangular' (the deep learners do not train "
                             f"'pooled'), got {self.structure!r}")
        if self.joint_adversary and self.structure != "rectangular":
            raise ValueError("the joint (GUM) adversary maximises both sources at once: structure='rectangular'")
        _positive_or_zero("score_penalty", self.score_penalty)
        if isinstance(self.nature_steps, bool) or not isinstance(self.nature_steps, int) or self.nature_steps < 1:
            raise ValueError(f"nature_steps must be an integer >= 1, got {self.nature_steps!r}")
        if self.update_impl not in UPDATE_IMPLS:
            raise ValueError(f"update_impl must be one of {UPDATE_IMPLS}, got {self.update_impl!r}")


VARIANTS: dict[str, dict[str, Any]] = {
    "are_ac": {},
    "gum": {"joint_adversary": True, "condition_on_delta": False, "structure": "rectangular"},
    "eom": {"interaction": False},
    "iom": {"environment": False},
}
"""The config fields that define each variant (the registry applies them before the user's overrides)."""


class AREAC(MultiAgentLearner):
    """ARE-AC (module docstring). The ablations are the subclasses :class:`GUM`, :class:`EOM`, :class:`IOM`."""

    algorithm = "are_ac"
    config_class = AREACConfig
    variant: ClassVar[dict[str, Any]] = VARIANTS["are_ac"]

    def __init__(self, spec: EnvSpec, config: AREACConfig | None = None, *, seed: int = 0,
                 device: str | torch.device = "cpu") -> None:
        config = AREACConfig(**self.variant) if config is None else config
        wrong = {k: getattr(config, k) for k, v in self.variant.items() if getattr(config, k) != v}
        if wrong:
            raise ValueError(f"{self.algorithm} requires {self.variant}; the config has {wrong}")
        super().__init__(spec, config, seed=seed, device=device)

    # ------------------------------------------------------------------------------------------------------------
    def _build_extra(self) -> None:
        cfg = self.config
        assert isinstance(cfg, AREACConfig)
        self.uncertainty = UncertaintySpec(family=cfg.family, rho_int=cfg.rho_int if cfg.interaction else None,
                                           rho_env=cfg.rho_env if cfg.environment else None,
                                           structure=cfg.structure)  # type: ignore[arg-type]
        self.family = self.uncertainty.family
        self.rho_int, self.rho_env = self.uncertainty.rho_int, self.uncertainty.rho_env
        self.exact = cfg.adversary_solver == "exact"
        # the hierarchy is only a hierarchy with both sources on (otherwise the structures coincide)
        self.hierarchical = (self.uncertainty.structure == "sequential" and self.uncertainty.interaction_on
                             and self.uncertainty.environment_on)
        if self.exact and not self.finite:
            raise ValueError("adversary_solver='exact' needs a finite game (tabular:*)")
        if not self.discrete and not torch_family(cfg.family).anchored:
            raise ValueError(f"the {cfg.family} family is ill-posed for Gaussian (continuous) sets; use family='kl'")
        int_dim = self.delta_dim if cfg.interaction and not self.exact else 0
        env_dim = self.nature_env_dim() if cfg.environment and not self.exact else 0
        conditioned = cfg.condition_on_delta and cfg.interaction and cfg.environment and not cfg.joint_adversary
        self.build_robust_parts(int_dim=int_dim, env_dim=env_dim, joint=cfg.joint_adversary,
                                condition_dim=self.delta_dim if conditioned and not self.exact else 0,
                                dynamics=True, behaviour=True, nominal_critic=self.hierarchical)

    def interaction_critic(self, critic: nn.Module) -> nn.Module:
        """The critic the interaction adversary answers when ``critic`` is the robust one: the nominal critic
        (sequential, Eq. 9–10) or ``critic`` itself (rectangular); targets map to targets."""
        if not self.hierarchical or self.nominal_critic is None:
            return critic
        if critic in (self.critic_target, self.adv_critic_target):
            assert self.nominal_critic_target is not None
            return self.nominal_critic_target
        return self.nominal_critic

    @property
    def interaction_on(self) -> bool:
        return self.rho_int is not None and (self.exact or (self.nature is not None and self.nature.int_dim > 0))

    @property
    def environment_on(self) -> bool:
        return self.rho_env is not None and (self.exact or (self.nature is not None and self.nature.env_dim > 0))

    def rollout_natures_on(self, explore: bool) -> bool:
        cfg = self.config
        assert isinstance(cfg, AREACConfig)
        return explore and cfg.adversarial_rollouts and (self.interaction_on or self.environment_on)

    # ------------------------------------------------------------------------------------------------------------
    # the exact inner solver (finite games)

    def _exact_interaction(self, x: torch.Tensor, play: NominalPlay, critic: nn.Module) -> torch.Tensor:
        """log q_i = argmin_{q ∈ U(ν_i, ρ_int)} Σ_b q(b) Σ_a π_i(a) Q_i(x, a, b), by :func:`are_ref.worst_case`."""
        assert play.log_nominal is not None and self.rho_int is not None
        with torch.no_grad():
            qbar = torch.einsum("nma,nmao->nmo", play.actions, self.q_table(critic, x)).double().cpu().numpy()
        nu = play.log_nominal.detach().exp().double().cpu().numpy()
        out = np.full(nu.shape, -np.inf)
        for i in range(self.n):
            o = self.other_counts[i]
            rows = nu[i, :, :o] / nu[i, :, :o].sum(axis=1, keepdims=True)
            p = worst_case(qbar[i, :, :o], rows, self.rho_int, self.family).p
            with np.errstate(divide="ignore"):
                out[i, :, :o] = np.log(p)
        return torch.as_tensor(out, dtype=play.actions.dtype, device=self.device)

    def _exact_environment(self, v: torch.Tensor, row: torch.Tensor) -> torch.Tensor:
        """P̄_i = argmin_{P̄ ∈ U(P, ρ_env)} P̄ · V_i for values v (N, S) and rows (M, S): (N, M, S)."""
        assert self.rho_env is not None
        rows = row.double().cpu().numpy()
        rows = rows / rows.sum(axis=1, keepdims=True)
        vals = v.double().cpu().numpy()
        out = np.stack([worst_case(np.broadcast_to(vals[i], rows.shape), rows, self.rho_env, self.family).p
                        for i in range(self.n)])
        return torch.as_tensor(out, dtype=v.dtype, device=self.device)

    def interaction_perturbation(
        self, x: torch.Tensor, play: NominalPlay, obs: torch.Tensor, critic: nn.Module | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """As :meth:`MultiAgentLearner.interaction_perturbation`; with the exact solver, against ``critic``
        (default: the online critic)."""
        if self.exact and self.interaction_on:
            assert play.log_nominal is not None
            log_q = self._exact_interaction(x, play, self.interaction_critic(self.critic if critic is None else critic))
            valid = self._oth_valid.unsqueeze(1)
            return log_q, torch.where(valid, log_q.exp() - play.log_nominal.exp(), torch.zeros_like(log_q))
        return super().interaction_perturbation(x, play, obs)

    def _rollout_environment(
        self,
        k: int,
        state_t: torch.Tensor,
        flat: torch.Tensor,
        delta_t: torch.Tensor,
        env_actions: list[Any],
        transition_row: Callable[[list[Any]], np.ndarray] | None,
        rng: np.random.Generator,
    ) -> RolloutPerturbation:
        if not self.exact:
            return super()._rollout_environment(k, state_t, flat, delta_t, env_actions, transition_row, rng)
        if transition_row is None:
            raise ValueError("act: the environment adversary of a finite game needs transition_row")
        v = self.state_values(self.critic, self.actor)
        row = torch.as_tensor(np.asarray(transition_row(env_actions), dtype=np.float64), device=self.device)
        p = self._exact_environment(v, row.unsqueeze(0))[k, 0].double().cpu().numpy()
        return RolloutPerturbation(row=p / p.sum())

    # ------------------------------------------------------------------------------------------------------------
    # the robust target

    def state_values(self, critic: nn.Module, actor: nn.Module, play: NominalPlay | None = None) -> torch.Tensor:
        """Finite games: V̲_i(x) at every state x (N, S) under nature's interaction perturbation (no gradient);
        ``play``: ``actor``'s play at every state when already computed."""
        with torch.no_grad():
            x, obs = self.finite_states()
            play = self.nominal_play(actor, obs) if play is None else play
            assert play.logp is not None
            log_q, _ = self.interaction_perturbation(x, play, obs, critic)
            return self.discrete_value(critic, x, play.logp, log_q)[0]

    def _perturbation_at_s(self, batch: TensorBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Nature's interaction perturbation at the transitions' states s under the online actors, computed once
        per update round before the actor step (it is both P_ξ's conditioning input and what the actor faces)."""
        if "pert_s" not in batch.extras:
            with torch.no_grad():
                xs = batch.state.unsqueeze(0).expand(self.n, *batch.state.shape)
                pert, delta = self.interaction_perturbation(xs, self.nominal_play(self.actor, batch.obs), batch.obs)
            batch.extras["pert_s"], batch.extras["delta_s"] = pert, delta
        return batch.extras["pert_s"], batch.extras["delta_s"]

    def _conditioning(self, batch: TensorBatch) -> torch.Tensor:
        """δ at the transition's state s (online actors, nature's interaction adversary): P_ξ's extra input."""
        if "condition" in batch.extras:  # computed once per update round
            return batch.extras["condition"]
        if self.nature is None or self.nature.condition_dim == 0:
            delta = batch.delta[:, :0].unsqueeze(0).expand(self.n, -1, -1)
        else:
            delta = self._perturbation_at_s(batch)[1]
        batch.extras["condition"] = delta
        return delta

    @torch.no_grad()
    def robust_target(self, batch: TensorBatch, critic: nn.Module, actor: nn.Module) -> torch.Tensor:
        """y_i (N, B) of the module docstring, with ``critic``/``actor`` the target networks."""
        return self.robust_targets(batch, [critic], actor)[0]

    @torch.no_grad()
    def robust_targets(
        self, batch: TensorBatch, critics: Sequence[nn.Module], actor: nn.Module
    ) -> list[torch.Tensor]:
        """:meth:`robust_target` for several critics (the agents' and nature's) at once: the learned perturbations
        do not depend on the critic, so they are computed once and every critic is evaluated on them."""
        n = self.n
        raw = None
        if self.environment_on and not self.exact:
            raw = self.environment_raw(batch.state, batch.flat, self._conditioning(batch))
        values: list[torch.Tensor] = []
        if self.finite:
            for critic in critics:
                v = self.state_values(critic, actor)  # (N, S)
                if not self.environment_on:
                    p_bar = batch.row.unsqueeze(0).expand(n, *batch.row.shape)
                elif self.exact:
                    p_bar = self._exact_environment(v, batch.row)
                else:
                    assert raw is not None
                    p_bar = self.next_state_tilt(raw, batch.row)
                values.append((p_bar * v.unsqueeze(1)).sum(dim=-1))
        else:
            s_next = batch.next_state.unsqueeze(0).expand(n, *batch.next_state.shape)
            if raw is not None:
                s_next = s_next + self.state_shift(raw, batch.state, batch.flat)
            play = self.nominal_play(actor, batch.next_obs)
            pert, _ = self.interaction_perturbation(s_next, play, batch.next_obs)
            for critic in critics:
                if self.discrete:
                    assert play.logp is not None
                    values.append(self.discrete_value(critic, s_next, play.logp, pert)[0])
                else:
                    values.append(self.q_values(critic, s_next, pert))
        return [batch.rewards + self.config.gamma * batch.not_done * v for v in values]

    @torch.no_grad()
    def nominal_target(self, batch: TensorBatch) -> torch.Tensor:
        """y_nom,i = r_i + γ (1 − d) V̲'_i(s') (N, B): the nominal critic's target, Q_nom(s, a) = R + γ E_{s'∼P} V̲(s')
        of the ``sequential`` structure, with V̲' the robust value (target critic and actors, nature's interaction
        perturbation) at the *unperturbed* next state: the stored row's expectation on finite games, the state the
        simulator reached before the environment adversary's push elsewhere."""
        if self.finite:
            v = self.state_values(self.critic_target, self.actor_target)
            nxt = (batch.row.unsqueeze(0) * v.unsqueeze(1)).sum(dim=-1)
        else:
            s = batch.next_state if batch.nominal_next is None else batch.nominal_next
            obs = batch.next_obs if batch.nominal_next_obs is None else batch.nominal_next_obs
            nxt = self.value_at(self.critic_target, s.unsqueeze(0).expand(self.n, *s.shape), obs)
        return batch.rewards + self.config.gamma * batch.not_done * nxt

    @torch.no_grad()
    def value_at(self, critic: nn.Module, x: torch.Tensor, obs: torch.Tensor,
                 play: NominalPlay | None = None) -> torch.Tensor:
        """V̲_i(x) (N, B) at continuous states x (N, B, S) with observations obs (N, B, obs_max): the target actors'
        play under nature's interaction perturbation, valued by ``critic``; ``play``: the target actors' play at
        ``obs`` when already computed."""
        play = self.nominal_play(self.actor_target, obs) if play is None else play
        pert, _ = self.interaction_perturbation(x, play, obs)
        if self.discrete:
            assert play.logp is not None
            return self.discrete_value(critic, x, play.logp, pert)[0]
        return self.q_values(critic, x, pert)

    @torch.no_grad()
    def value_at_rows(self, critic: nn.Module, states: torch.Tensor, obs: torch.Tensor, idx: torch.Tensor,
                      play: NominalPlay) -> torch.Tensor:
        """Continuous actions: :meth:`value_at` for agent i at its rows idx[i] only: V̲_i(states[idx[i, j]]) (N, c)
        for states (M, S), obs (N, M, obs_max), idx (N, c) long, ``play`` the target actors' play at ``obs``
        (:meth:`deep.nature.NaturePerturbations.interaction_perturbation_rows`)."""
        x = states[idx]  # (N, c, S)
        return self.q_values(critic, x, self.interaction_perturbation_rows(x, play, obs, idx))

    def _values_deterministic(self) -> bool:
        """Whether evaluating V̲ draws no random numbers (no sampled expectation, no Eq. 27 estimate), so that two
        evaluations of the same V̲ on the same inputs are one."""
        if self.discrete and self.expectation_mode() == "sample":
            return False
        return self.exact or not self.interaction_on or self.family == "kl"

    def _shared_inputs(self, batch: TensorBatch) -> _Shared:
        """The fused round's :class:`_Shared` inputs, computed at the round's start (where the reference round
        first computes nature's environment output, so the same random numbers are drawn in the same order)."""
        sh = _Shared()
        if self.environment_on and not self.exact:
            sh.env_raw = self.environment_raw(batch.state, batch.flat, self._conditioning(batch))
        with torch.no_grad():
            if self.finite:
                sh.play_states = self.nominal_play(self.actor_target, self.finite_states()[1])
            else:
                sh.play_next = self.nominal_play(self.actor_target, batch.next_obs)
                sh.play_nominal = (sh.play_next if batch.nominal_next_obs is None
                                   else self.nominal_play(self.actor_target, batch.nominal_next_obs))
                if sh.env_raw is not None:
                    assert self.dynamics is not None
                    sh.dyn_sigma = self.dynamics.std(batch.state, batch.flat)
        if sh.env_raw is not None and sh.dyn_sigma is not None:
            assert self.rho_env is not None
            sh.env_shift = gaussian_ball_shift(sh.env_raw[..., : self.S], sh.dyn_sigma.unsqueeze(0), self.rho_env)
        return sh

    @torch.no_grad()
    def _fused_targets(self, batch: TensorBatch, sh: _Shared) -> tuple[list[torch.Tensor], torch.Tensor | None]:
        """:meth:`robust_targets` for the agents' (and nature's) target critics and :meth:`nominal_target`, from the
        shared inputs, drawing what they draw in the same order. Continuous actions: the target critic's values at
        the perturbed and at the nominal next states in one pass."""
        n = self.n
        critics = ([self.critic_target, self.adv_critic_target] if self.adv_critic is not self.critic
                   else [self.critic_target])
        nominal = self.nominal_critic is not None
        gamma = self.config.gamma

        def target(v: torch.Tensor) -> torch.Tensor:
            return batch.rewards + gamma * batch.not_done * v

        raw = None if sh.env_raw is None else sh.env_raw.detach()
        if self.finite:
            assert sh.play_states is not None
            tilt = None if raw is None else self.next_state_tilt(raw, batch.row)
            values, v_first = [], None
            for critic in critics:
                v = self.state_values(critic, self.actor_target, sh.play_states)  # (N, S)
                v_first = v if v_first is None else v_first
                if not self.environment_on:
                    p_bar = batch.row.unsqueeze(0).expand(n, *batch.row.shape)
                elif self.exact:
                    p_bar = self._exact_environment(v, batch.row)
                else:
                    assert tilt is not None
                    p_bar = tilt
                values.append((p_bar * v.unsqueeze(1)).sum(dim=-1))
            y_nom = None
            if nominal:
                assert v_first is not None
                v = (v_first if self._values_deterministic()
                     else self.state_values(self.critic_target, self.actor_target, sh.play_states))
                y_nom = target((batch.row.unsqueeze(0) * v.unsqueeze(1)).sum(dim=-1))
            return [target(v) for v in values], y_nom
        play, play_nom = sh.play_next, sh.play_nominal
        assert play is not None and play_nom is not None
        s_next = batch.next_state.unsqueeze(0).expand(n, *batch.next_state.shape)
        if sh.env_shift is not None:
            s_next = s_next + sh.env_shift.detach()
        pert, _ = self.interaction_perturbation(s_next, play, batch.next_obs)
        s_nom = batch.next_state if batch.nominal_next is None else batch.nominal_next
        obs_nom = batch.next_obs if batch.nominal_next_obs is None else batch.nominal_next_obs
        xs_nom = s_nom.unsqueeze(0).expand(n, *s_nom.shape)
        if self.discrete:
            assert play.logp is not None and play_nom.logp is not None
            values = [self.discrete_value(c, s_next, play.logp, pert)[0] for c in critics]
            y_nom = None
            if nominal:
                pert_nom, _ = self.interaction_perturbation(xs_nom, play_nom, obs_nom)
                y_nom = target(self.discrete_value(self.critic_target, xs_nom, play_nom.logp, pert_nom)[0])
            return [target(v) for v in values], y_nom
        if not nominal:
            return [target(self.q_values(c, s_next, pert)) for c in critics], None
        pert_nom, _ = self.interaction_perturbation(xs_nom, play_nom, obs_nom)
        b = batch.state.shape[0]
        both = self.q_values(self.critic_target, torch.cat([s_next, xs_nom], dim=1), torch.cat([pert, pert_nom], dim=1))
        values = [both[:, :b], *(self.q_values(c, s_next, pert) for c in critics[1:])]
        return [target(v) for v in values], target(both[:, b:])

    # ------------------------------------------------------------------------------------------------------------
    # the update round (Alg. 1 lines 16–21)

    def _others_against_nature(self, batch: TensorBatch) -> torch.Tensor:
        """The others' actions the actor faces at s: a sample b ∼ q_i (discrete) or the shifted μ_{−i}
        (continuous), as a joint encoding (N, B, F) whose own slot the actor step replaces."""
        n, b = self.n, batch.state.shape[0]
        with torch.no_grad():
            pert = self._perturbation_at_s(batch)[0]
            if not self.discrete:
                return pert
            idx = torch.multinomial(pert.exp().reshape(n * b, -1), 1, generator=self.torch_gen).reshape(n, b)
            ar = torch.arange(n, device=self.device).view(n, 1).expand(n, b)
            return self._joint_enc[ar, torch.zeros_like(idx), idx]

    def _nature_losses(self, batch: TensorBatch, shared: _Shared | None = None) -> dict[str, float]:
        """Eq. 18 (interaction) then Eq. 19 (environment): nature minimises agent i's robust value. ``shared``: the
        fused round's inputs computed once (None: everything computed here, the reference round)."""
        assert self.nature is not None
        nature = self.nature
        crit = self.adv_critic
        int_crit = self.interaction_critic(crit)  # sequential: the nominal critic (Eq. 9–10)
        n = self.n
        xs = batch.state.unsqueeze(0).expand(n, *batch.state.shape)
        out: dict[str, float] = {}
        cfg = self.config
        assert isinstance(cfg, AREACConfig)
        with torch.no_grad():
            play = self.nominal_play(self.actor, batch.obs)

        def interaction_loss() -> torch.Tensor:
            if self.discrete:
                assert play.logp is not None and play.log_nominal is not None
                log_q, delta = self.interaction_perturbation(xs, play, batch.obs)
                surrogate = self.discrete_value(int_crit, xs, play.logp, log_q)[1]
                if cfg.score_penalty > 0:
                    scores = nature.interaction(xs, play.flat.unsqueeze(0).expand(n, *play.flat.shape))
                    surrogate = surrogate + cfg.score_penalty * _centred_square(scores, self._oth_valid.unsqueeze(1))
                per = surrogate.mean(dim=1)
                divergence = _categorical_kl(log_q.detach(), play.log_nominal)
            else:
                joint, delta = self.interaction_perturbation(xs, play, batch.obs)
                int_crit.requires_grad_(False)
                try:
                    per = self.q_values(int_crit, batch.state, joint).mean(dim=1)
                finally:
                    int_crit.requires_grad_(True)
                divergence = gaussian_shift_kl(delta.detach(), self.interaction_sigma(batch.obs))
            if torch_family(self.family).anchored:  # KL(q ‖ ν) ≤ ρ is the set
                assert self.rho_int is not None
                out["sets/interaction_kl"] = float(divergence.max())
                out["sets/interaction_radius"] = self.rho_int
            out.update({f"losses/interaction_{i}": float(v) for i, v in enumerate(per.detach().cpu())})
            return per

        def environment_loss() -> torch.Tensor:
            if shared is not None and shared.env_raw is not None:
                raw = shared.env_raw
            else:
                raw = self.environment_raw(batch.state, batch.flat, self._conditioning(batch))
            crit.requires_grad_(False)
            try:
                if self.finite:
                    v = self.state_values(crit, self.actor_target, None if shared is None else shared.play_states)
                    p_bar = self.next_state_tilt(raw, batch.row)
                    per_row = (p_bar * v.unsqueeze(1)).sum(dim=-1)
                    if cfg.score_penalty > 0:
                        on_row = (batch.row > 0).unsqueeze(0).expand(n, *batch.row.shape)
                        per_row = per_row + cfg.score_penalty * _centred_square(raw[..., : self.S], on_row)
                    per = per_row.mean(dim=1)
                    divergence = _categorical_kl(p_bar.detach().clamp_min(1e-45).log(),
                                                 batch.row.clamp_min(1e-45).log())
                elif shared is not None and shared.env_shift is not None and shared.play_next is not None:
                    shift = shared.env_shift
                    assert shared.dyn_sigma is not None
                    with torch.no_grad():
                        divergence = gaussian_shift_kl(shift.detach(), shared.dyn_sigma)
                    per = self._environment_value_loss(batch, crit, shift, shared.play_next, raw, out, shared)
                else:
                    shift = self.state_shift(raw, batch.state, batch.flat)
                    assert self.dynamics is not None
                    with torch.no_grad():
                        divergence = gaussian_shift_kl(shift.detach(), self.dynamics.std(batch.state, batch.flat))
                    s_next = batch.next_state.unsqueeze(0) + shift
                    with torch.no_grad():
                        nxt_play = self.nominal_play(self.actor_target, batch.next_obs)
                    if self.discrete:
                        assert nxt_play.logp is not None
                        log_q, _ = self.interaction_perturbation(s_next, nxt_play, batch.next_obs)
                        nxt = self.discrete_value(crit, s_next, nxt_play.logp, log_q.detach(), grad_x=True)[0]
                    else:
                        joint, _ = self.interaction_perturbation(s_next, nxt_play, batch.next_obs)
                        nxt = self.q_values(crit, s_next, joint)
                    per = (batch.not_done * nxt).mean(dim=1)
                    if self.spec.noise_dim > 0:  # the physical head, trained where it acts (Eq. 19)
                        push, stats = self.physical_push_loss(raw, batch, lambda x, o: self.value_at(crit, x, o))
                        per = per + push
                        out.update(stats)
            finally:
                crit.requires_grad_(True)
            if torch_family(self.family).anchored:  # KL(q ‖ ν) ≤ ρ is the set
                assert self.rho_env is not None
                out["sets/environment_kl"] = float(divergence.max())
                out["sets/environment_radius"] = self.rho_env
            out.update({f"losses/environment_{i}": float(v) for i, v in enumerate(per.detach().cpu())})
            return per

        members = self.nature.members()
        if self.nature.both is not None:  # GUM: one adversary, one joint objective
            total = interaction_loss().sum() if self.nature.int_dim else torch.zeros(())
            if self.nature.env_dim:
                total = total + environment_loss().sum()
            self._step("nature", total, [members["nature"]])
            return out
        if self.nature.inter is not None:
            self._step("interaction", interaction_loss().sum(), [members["interaction"]])
        if self.nature.env is not None:
            self._step("environment", environment_loss().sum(), [members["environment"]])
        return out

    def _environment_value_loss(self, batch: TensorBatch, crit: nn.Module, shift: torch.Tensor, play: NominalPlay,
                                raw: torch.Tensor, out: dict[str, float], shared: _Shared) -> torch.Tensor:
        """The fused round's Eq. 19 for continuous states (N,): the critic's robust value at the shifted next state
        (``crit`` frozen by the caller), plus the physical head's score-function loss with its values only at each
        nature's pushed transitions (continuous actions); ``play``: the target actors' play at the next states."""
        s_next = batch.next_state.unsqueeze(0) + shift
        if self.discrete:
            assert play.logp is not None
            log_q, _ = self.interaction_perturbation(s_next, play, batch.next_obs)
            nxt = self.discrete_value(crit, s_next, play.logp, log_q.detach(), grad_x=True)[0]
        else:
            joint, _ = self.interaction_perturbation(s_next, play, batch.next_obs)
            nxt = self.q_values(crit, s_next, joint)
        per = (batch.not_done * nxt).mean(dim=1)
        if self.spec.noise_dim > 0:  # the physical head, trained where it acts (Eq. 19)
            plays = {id(batch.next_obs): shared.play_next}
            if batch.nominal_next_obs is not None:
                plays[id(batch.nominal_next_obs)] = shared.play_nominal
            rows = None
            if not self.discrete:
                def rows(s: torch.Tensor, o: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
                    p = plays.get(id(o))
                    return self.value_at_rows(crit, s, o, idx, self.nominal_play(self.actor_target, o) if p is None
                                              else p)
            push, stats = self.physical_push_loss(raw, batch, lambda x, o: self.value_at(crit, x, o, plays.get(id(o))),
                                                  value_rows=rows)
            per = per + push
            out.update(stats)
        return per

    def set_divergences(self, batch: TensorBatch) -> dict[str, float]:
        """How far nature's current perturbations at the batch are from their centres, with the radii: the
        in-set guarantee made visible (``sets/*``)."""
        out: dict[str, float] = {}
        n = self.n
        with torch.no_grad():
            xs = batch.state.unsqueeze(0).expand(n, *batch.state.shape)
            play = self.nominal_play(self.actor, batch.obs)
            if self.interaction_on:
                pert, delta = self.interaction_perturbation(xs, play, batch.obs)
                if self.discrete:
                    assert play.log_nominal is not None
                    out["sets/interaction_kl"] = float(_categorical_kl(pert, play.log_nominal).max())
                else:
                    sig = self.interaction_sigma(batch.obs)
                    out["sets/interaction_kl"] = float(gaussian_shift_kl(delta, sig).max())
                assert self.rho_int is not None
                out["sets/interaction_radius"] = self.rho_int
            if self.environment_on and not self.exact:
                raw = self.environment_raw(batch.state, batch.flat, self._conditioning(batch))
                if self.finite:
                    p = self.next_state_tilt(raw, batch.row)
                    out["sets/environment_kl"] = float(_categorical_kl(p.clamp_min(1e-45).log(),
                                                                       batch.row.clamp_min(1e-45).log()).max())
                else:
                    assert self.dynamics is not None
                    shift = self.state_shift(raw, batch.state, batch.flat)
                    sig = self.dynamics.std(batch.state, batch.flat).unsqueeze(0)
                    out["sets/environment_kl"] = float(gaussian_shift_kl(shift, sig).max())
                assert self.rho_env is not None
                out["sets/environment_radius"] = self.rho_env
        return out

    def _update_round(self, batch: TensorBatch) -> dict[str, float]:
        self._sigma_cache = {}  # the behaviour model changes only in model_step, at the end of the round
        try:
            return self._round(batch)
        finally:
            self._sigma_cache = None

    def _round(self, batch: TensorBatch) -> dict[str, float]:
        cfg = self.config
        assert isinstance(cfg, AREACConfig)
        return self._round_fused(batch) if cfg.update_impl == "fused" else self._round_reference(batch)

    def _round_fused(self, batch: TensorBatch) -> dict[str, float]:
        """Alg. 1 lines 16–21 as :meth:`_round_reference` computes them, with what several losses share computed
        once (:class:`_Shared`; ``AREACConfig.update_impl``)."""
        sh = self._shared_inputs(batch)
        ys, y_nom = self._fused_targets(batch, sh)
        return self._round_steps(batch, ys, y_nom, sh)

    def _round_reference(self, batch: TensorBatch) -> dict[str, float]:
        """Alg. 1 lines 16–21 (the round as first written): the targets, then :meth:`_round_steps`."""
        separate = self.adv_critic is not self.critic
        targets = [self.critic_target, self.adv_critic_target] if separate else [self.critic_target]
        ys = self.robust_targets(batch, targets, self.actor_target)
        y_nom = self.nominal_target(batch) if self.nominal_critic is not None else None
        return self._round_steps(batch, ys, y_nom, None)

    def _round_steps(self, batch: TensorBatch, ys: Sequence[torch.Tensor], y_nom: torch.Tensor | None,
                     sh: _Shared | None) -> dict[str, float]:
        """The steps of a round once its targets are known, shared by both implementations: the critics' TD steps,
        the actor's step, nature's steps (from ``sh`` when the fused round computed its inputs), the models' steps."""
        metrics = self.critic_step("critic", self.critic, ys[0], batch)
        if self.adv_critic is not self.critic:
            metrics |= self.critic_step("adv_critic", self.adv_critic, ys[1], batch)
        if self.nominal_critic is not None:
            assert y_nom is not None
            metrics |= self.critic_step("nominal_critic", self.nominal_critic, y_nom, batch)
        joint = self._others_against_nature(batch)
        if self.discrete:
            metrics |= self.discrete_actor_step(batch, joint)
        else:
            metrics |= self.continuous_actor_step(batch, joint)
        if self.nature is not None:
            metrics |= self._nature_losses(batch, sh)  # also logs sets/* (nature's divergence from the centres)
            cfg = self.config
            assert isinstance(cfg, AREACConfig)
            for _ in range(cfg.nature_steps - 1):  # the faster timescale: fresh mini-batches, nothing shared
                metrics |= self._nature_losses(self.tensor_batch(self.buffer.sample(cfg.batch_size, self.np_rng)))
        metrics |= self.model_step(batch)
        return metrics


def _centred_square(z: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """mean_k (z_k − z̄)² over the ``valid`` entries of the last axis (z̄ their mean): the scale of tilt scores."""
    w = valid.to(z.dtype)
    count = w.sum(dim=-1).clamp_min(1.0)
    mean = (z * w).sum(dim=-1, keepdim=True) / count.unsqueeze(-1)
    return (((z - mean) ** 2) * w).sum(dim=-1) / count


def _positive_or_zero(name: str, value: float) -> None:
    if isinstance(value, bool) or not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")


def _categorical_kl(log_q: torch.Tensor, log_m: torch.Tensor) -> torch.Tensor:
    """KL(q ‖ m) over the last axis, 0·log 0 = 0 (diagnostics)."""
    q = log_q.exp()
    return torch.where(q > 0, q * (log_q - torch.where(q > 0, log_m, torch.zeros_like(log_m))),
                       torch.zeros_like(q)).sum(dim=-1)


class GUM(AREAC):
    """The General Uncertainty Model ablation: one adversary outputs both perturbations jointly (no hierarchy)."""

    algorithm = "gum"
    variant = VARIANTS["gum"]


class EOM(AREAC):
    """The Environmental-Only Model ablation: the interaction source off."""

    algorithm = "eom"
    variant = VARIANTS["eom"]


class IOM(AREAC):
    """The Interaction-Only Model ablation: the environment source off."""

    algorithm = "iom"
    variant = VARIANTS["iom"]
