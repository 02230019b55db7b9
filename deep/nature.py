"""Nature's perturbations of a learner (Eq. 8–9, Alg. 1 lines 7–11): the interaction perturbation of the others'
actions, the environment perturbation of the next state, and their rollout-time use.

Discrete actions: nature tilts ν_i (kl) or the uniform (entropy) by its scores inside the set
(:func:`deep.adversary.kl_ball_tilt`). Continuous actions and states: nature shifts within the Gaussian KL ball
(:func:`deep.adversary.gaussian_ball_shift`); at rollout the environment adversary pushes the simulator by the ball
map of a Gaussian sample whose mean its physical head outputs, and :meth:`NaturePerturbations.physical_push_loss`
trains that head by Eq. 19's score function on the pushes it made. :class:`NaturePerturbations` is a base of
:class:`deep.learner.MultiAgentLearner`, which builds the networks (``nature``, ``behaviour``, ``dynamics``) and sets
the radii and the family these methods read; without a nature they return the nominal play.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from deep.adversary import NatureNets, gaussian_ball_shift, kl_ball_tilt, torch_family
from deep.config import LearnerConfig, RobustConfig
from deep.dynamics import BehaviourModel, GaussianDynamics, bounded_logvar
from deep.entropy_estimates import joint_entropy_mc, sample_log_probs
from deep.envs.base import EnvSpec
from deep.layout import JointLayout
from deep.records import NominalPlay, RolloutPerturbation, TensorBatch

__all__ = ["NaturePerturbations"]


class NaturePerturbations(JointLayout):
    """Nature's perturbations (module docstring): the second base of :class:`deep.learner.MultiAgentLearner`."""

    # set by the learner's constructor
    spec: EnvSpec
    config: LearnerConfig
    finite: bool
    half_range: float
    torch_gen: torch.Generator
    nature: NatureNets | None
    dynamics: GaussianDynamics | None
    behaviour: BehaviourModel | None
    rho_int: float | None
    rho_env: float | None
    family: str
    physical_scale: torch.Tensor
    _sigma_cache: dict[int, torch.Tensor] | None


    @property
    def interaction_on(self) -> bool:
        return self.nature is not None and self.nature.int_dim > 0 and self.rho_int is not None

    @property
    def environment_on(self) -> bool:
        return self.nature is not None and self.nature.env_dim > 0 and self.rho_env is not None

    def interaction_sigma(self, obs: torch.Tensor) -> torch.Tensor:
        """Continuous: σ of the others' Gaussian policies for agent i's ball, (N, M, D_oth), action units.

        The computation of :meth:`_interaction_sigma_reference` (the definition) in fewer operations: only the
        behaviour model's log-variance heads, and one gather from the agents' (N, act_max) layout straight to each
        agent's others' dimensions, σ = 1 on padding; equal entry for entry (tested). Cached per observation tensor
        within an update round."""
        cfg = self.config
        assert isinstance(cfg, RobustConfig)
        if self._sigma_cache is not None and id(obs) in self._sigma_cache:
            return self._sigma_cache[id(obs)]
        if cfg.interaction_sigma is not None or self.behaviour is None:
            out = self._interaction_sigma_reference(obs)
        else:
            n, m = obs.shape[:2]
            beh = self.behaviour
            with torch.no_grad():
                raw = beh.net(obs).gather(2, beh.var_idx.unsqueeze(1).expand(n, m, beh.act_max))
                std = torch.exp(0.5 * bounded_logvar(raw, beh.logvar_min, beh.logvar_max)).clamp(
                    cfg.sigma_min * self.half_range, cfg.sigma_max * self.half_range)
                per_copy = torch.cat([std.transpose(0, 1).reshape(m, n * self.act_max),
                                      torch.ones(m, 1, device=std.device, dtype=std.dtype)], dim=1)
                out = per_copy[:, self._sigma_source()].transpose(0, 1)
        if self._sigma_cache is not None:
            self._sigma_cache[id(obs)] = out
        return out

    def _sigma_source(self) -> torch.Tensor:
        """(N, D_oth) indices into the agents' (N · act_max) layout plus one slot of ones: agent i's others'
        dimensions, padding on the ones (what :meth:`to_flat` then :meth:`others_gather` pick)."""
        src = getattr(self, "_sigma_src", None)
        if src is None or src.device != self._oth_pos.device:
            pad = torch.full((1,), self.n * self.act_max, dtype=torch.long, device=self._oth_pos.device)
            src = torch.cat([self._flat_idx.to(pad.device), pad])[self._oth_pos]
            src = torch.where(self._oth_valid_c, src, pad)
            self._sigma_src = src
        return src

    def _interaction_sigma_reference(self, obs: torch.Tensor) -> torch.Tensor:
        """The definition of :meth:`interaction_sigma` (uncached): a fixed σ (``RobustConfig.interaction_sigma``)
        or the behaviour model's standard deviations clamped to [sigma_min, sigma_max] (half-range units), in
        agent i's others' dimensions (σ = 1 on padding)."""
        cfg = self.config
        assert isinstance(cfg, RobustConfig)
        m = obs.shape[1]
        if cfg.interaction_sigma is not None or self.behaviour is None:
            s = cfg.interaction_sigma if cfg.interaction_sigma is not None else cfg.sigma_max
            sig = torch.full((m, self.F), s * self.half_range, device=obs.device)
        else:
            with torch.no_grad():
                _, logvar = self.behaviour.gaussian(obs)
            std = torch.exp(0.5 * logvar).clamp(cfg.sigma_min * self.half_range, cfg.sigma_max * self.half_range)
            sig = self.to_flat(std.transpose(0, 1))
        return self.others_gather(sig) + (~self._oth_valid_c).unsqueeze(1).to(sig.dtype)  # padding: σ = 1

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
            logp = play.logp
            log_base, radius = torch_family(self.family).kl_ball(
                log_nu, self.rho_int, self._oth_valid.unsqueeze(1).expand(n, m, -1),
                entropy=lambda: self.interaction_entropy_of(logp),  # (n, M), Eq. 27 over the others
            )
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

    def interaction_perturbation_rows(
        self, x: torch.Tensor, play: NominalPlay, obs: torch.Tensor, idx: torch.Tensor
    ) -> torch.Tensor:
        """Continuous: :meth:`interaction_perturbation`'s shifted joint for agent i at its own rows only.

        ``play`` and ``obs`` (N, M, obs_max) are those of M transitions; idx (N, c) long picks for agent i the c
        transitions idx[i] of them, and x (N, c, S) holds their states. Returns the joint (N, c, F) that
        :meth:`interaction_perturbation` at the full (N, M) returns at [i, idx[i, j]] (the computation is row by
        row, so the rows not asked for are simply not computed; tested against the full call). σ comes from
        :meth:`interaction_sigma` at the full ``obs`` (cached within an update round)."""
        if self.discrete:
            raise ValueError("interaction_perturbation_rows: continuous actions only")
        n, c = idx.shape
        a_nom = play.flat[idx]  # (N, c, F)
        if not self.interaction_on:
            return a_nom
        assert self.nature is not None and self.rho_int is not None
        raw = self.nature.interaction(x, a_nom)
        sigma = self.interaction_sigma(obs).gather(1, idx.unsqueeze(-1).expand(n, c, self.D_oth))
        delta = gaussian_ball_shift(raw, sigma, self.rho_int, self._oth_valid_c.unsqueeze(1))
        return self.shift_others(a_nom, delta)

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
        log_rows = torch.where(rows > 0, rows.log(), torch.full_like(rows, -math.inf))
        log_base, radius = torch_family(self.family).kl_ball(
            log_rows, self.rho_env, torch.ones_like(rows, dtype=torch.bool),
            entropy=lambda: -(torch.where(rows > 0, rows * rows.log(), torch.zeros_like(rows))).sum(dim=-1),
        )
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
        """Continuous states: the physical shift (N, M, noise_dim) of the physical head's mean raw[..., S:S+nd],
        ‖δ/σ_ref‖ < √(2 ρ_env) (the push without sampling: its mode)."""
        return self.push_of(self.push_mean_of(raw))

    def push_mean_of(self, raw: torch.Tensor) -> torch.Tensor:
        """The physical head's output (..., noise_dim): the mean of the Gaussian push sample u."""
        return raw[..., self.S : self.S + self.spec.noise_dim]

    def push_of(self, u: torch.Tensor) -> torch.Tensor:
        """The push δ of a sample u (..., noise_dim): the ball map ‖δ/σ_ref‖ < √(2 ρ_env) of
        :func:`deep.adversary.gaussian_ball_shift`, so every push is in the set whatever u is."""
        assert self.rho_env is not None
        return gaussian_ball_shift(u, self.physical_scale, self.rho_env)

    def push_std(self) -> float:
        """σ_u of the Gaussian push sample (``RobustConfig.push_std``, units of the physical head's output)."""
        cfg = self.config
        return cfg.push_std if isinstance(cfg, RobustConfig) else 0.5

    def physical_push_loss(
        self,
        raw: torch.Tensor,
        batch: TensorBatch,
        value: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        *,
        value_rows: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        r"""Eq. 19's score-function (REINFORCE) loss of the physical head, per agent (N,).

        The push applied in the simulator is δ = ball(u), u ∼ N(μ_ξ(s, a, δ_ω), σ_u² I) (:meth:`push_of`), so the
        head is trained where it acts: with stored samples u (transitions that agent i's nature pushed, Alg. 1
        line 11), the pushed next state s̃' the simulator reached and its nominal next state s' before the push,

        .. math::  L_i = \frac{1}{|B_i|}\sum_{t \in B_i} \min(\rho_t, \bar c)\, \log N(u_t; \mu_\xi, \sigma_u^2)
                   \,\big(\underline V_i(\tilde s'_t) - \underline V_i(s'_t)\big),

        whose gradient is the score-function estimate of ∇_ξ E_u V̲_i(s̃'(u)) (nature descends it); the value of
        the unpushed next state is the baseline (it does not depend on u), ρ_t = N(u; μ_now)/N(u; μ_then) the
        importance ratio of a replayed sample, truncated at ``ratio_clip``. ``value(states (N, B, S), obs
        (N, B, obs_max))`` is agent i's value V̲_i (N, B), evaluated without gradient. raw (N, B, env_dim).

        ``value_rows(states (B, S), obs (N, B, obs_max), idx (N, c))``, when given, replaces ``value``: agent i's
        value V̲_i at the transitions idx[i] only (N, c). Only the transitions in B_i enter L_i, so it is asked for
        exactly those (each agent's pushed transitions first, padded to the largest count): the same loss with
        1/N of the value evaluations (the fused update round, :class:`deep.are_ac.AREACConfig`'s ``update_impl``).
        """
        n = self.n
        zero = raw.sum(dim=(1, 2)) * 0.0
        if (self.finite or self.spec.noise_dim == 0 or batch.push is None or batch.push_agent is None
                or batch.push_mean is None):
            return zero, {}
        mine_b = batch.push_agent.unsqueeze(0) == torch.arange(n, device=raw.device).unsqueeze(1)  # (N, B)
        mine = mine_b.to(raw.dtype)
        count = mine.sum(dim=1)
        if float(count.sum()) == 0:
            return zero, {}
        var = self.push_std() ** 2
        mean = self.push_mean_of(raw)
        u = batch.push.unsqueeze(0)
        logp = -((u - mean) ** 2).sum(dim=-1) / (2.0 * var)
        nominal_state = batch.next_state if batch.nominal_next is None else batch.nominal_next
        nominal_obs = batch.next_obs if batch.nominal_next_obs is None else batch.nominal_next_obs
        with torch.no_grad():
            logp_then = -((u - batch.push_mean.unsqueeze(0)) ** 2).sum(dim=-1) / (2.0 * var)
            ratio = torch.exp(logp.detach() - logp_then).clamp(max=self.config.ratio_clip)
            if value_rows is None:
                pushed = value(batch.next_state.unsqueeze(0).expand(n, *batch.next_state.shape), batch.next_obs)
                base = value(nominal_state.unsqueeze(0).expand(n, *nominal_state.shape), nominal_obs)
                adv = (pushed - base) * batch.not_done
            else:
                # agent i's pushed transitions first (stable: in batch order), cut at the largest count
                c = int(count.max())
                idx = torch.argsort((~mine_b).to(torch.int8), dim=1, stable=True)[:, :c]  # (N, c)
                rows = ((value_rows(batch.next_state, batch.next_obs, idx)
                         - value_rows(nominal_state, nominal_obs, idx)) * batch.not_done[idx])
                rows = torch.where(mine_b.gather(1, idx), rows, torch.zeros_like(rows))
                adv = torch.zeros_like(mine).scatter(1, idx, rows)  # zero off B_i, as mine makes it below
        per = (mine * ratio * logp * adv).sum(dim=1) / count.clamp_min(1.0)
        stats = {"charts/push_advantage": float((mine * adv).sum() / count.sum().clamp_min(1.0))}
        return per, stats

    def nature_env_dim(self, extra: int = 0) -> int:
        """Size of the environment adversary's output: next-state scores (finite) or the state head plus the
        physical head (continuous states), plus ``extra`` heads."""
        return self.S + extra if self.finite else self.S + self.spec.noise_dim + extra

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
        """Nature k's environment perturbation of this step (Alg. 1 lines 8, 11): the perturbed kernel row on
        finite games, else a physical push (when the environment has one): δ = ball(u) with
        u ∼ N(μ_ξ, σ_u² I) drawn from ``rng`` (:meth:`physical_push_loss` trains μ_ξ on it)."""
        raw = self.environment_raw(state_t, flat, self.condition(delta_t))
        if self.finite:
            if transition_row is None:
                raise ValueError("act: the environment adversary of a finite game needs transition_row")
            row = torch.as_tensor(np.asarray(transition_row(env_actions), dtype=np.float64), device=self.device)
            p = self.next_state_tilt(raw, row.float().unsqueeze(0))[k, 0].double().cpu().numpy()
            return RolloutPerturbation(row=p / p.sum())
        if self.spec.noise_dim > 0:
            mean = self.push_mean_of(raw)[k, 0].double().cpu().numpy()
            u = mean + self.push_std() * rng.standard_normal(mean.shape)
            delta = self.push_of(torch.as_tensor(u, dtype=torch.float32, device=self.device))
            return RolloutPerturbation(physical_delta=delta.cpu().numpy().astype(np.float64), push=u, push_mean=mean)
        return RolloutPerturbation()

    def condition(self, delta: torch.Tensor) -> torch.Tensor:
        """δ as the environment adversary reads it: itself when conditioned (Alg. 1 line 8), else nothing."""
        if self.nature is None or self.nature.condition_dim == 0:
            return delta[..., :0]
        return delta

