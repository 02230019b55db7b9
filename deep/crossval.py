r"""Cross-validation of the deep learners against the exact tabular ARE on small finite games (issue 6).

On a finite game the adversaries of Alg. 1 (Eq. 18–19) perturb each sampled transition within its own set, so the
fixed point they target is the ``rectangular`` one of ``shared/design/formulation.md``, and the tabular solvers of
:mod:`tabular` are its oracle. Three checks, each a pure function returning a record, each able to fail:

1. **Adversaries** (:func:`check_adversaries`). A fixed critic table Q_i(s, a) (a :class:`TableCritic` in place of the
   critic network) and a fixed joint policy π (a :class:`TablePolicy` in place of the actor). The learner's own
   adversary networks are trained by its own nature step (``_nature_losses``: Eq. 18 then Eq. 19) on the full sweep
   of (s, a) pairs. Then, for every agent and state,

   .. math::

       \Big|\, \mathbb E_{\pi_i \otimes q_\omega} Q_i(s) - \min_{q \in U(\nu_i(s), \rho_{int})} \pi_i(s)^\top Q_i(s)\, q
       \Big| \le 0.01\,\Delta R,

   and for every (s, a), with V̲_i the learner's interaction-perturbed value of the table,
   |P̄_ξ · V̲_i − min_{p ∈ U(P(s,a), ρ_env)} p · V̲_i| ≤ 0.01 ΔR. The exact sides are :func:`are_ref.worst_case`,
   computed from the numpy arrays (not from the learner's tables). ΔR = max R − min R over all agents.
2. **Critic** (:func:`check_critic`). The policy fixed, the learner's critic network trained by its own target
   (``robust_targets``: both adversaries in the target, Eq. 20–21) and its own adversaries, full-sweep batches,
   until the fixed point; compared with the exact robust Q of :func:`tabular.robust_evaluate`,
   Q̲_i(s, a) = R_i(s, a) + γ min_{p ∈ U(P(s,a), ρ_env)} p · V_i^π, within 0.02 ΔR.
3. **End to end** (:func:`train_end_to_end`). A learner trained from scratch by the loop of Alg. 1
   (:func:`deep.train.run_episode` on a :class:`~deep.envs.tabular.TabularEnv`); its ``tabular_policy`` is certified
   by :func:`tabular.robust_exploitability` under the spec of the learner (ARE-AC/GUM: both sources, EOM:
   interaction off, IOM: environment off; baselines: ARE-AC's spec). The bound 0.05 ΔR is asserted for ARE-AC on
   the games with a unique ARE (:data:`E2E_GAMES`, at γ = :data:`E2E_GAMMA`, ρ = :data:`E2E_RHO`, kl), on the
   *last* policy (no averaging), with the two-timescale config :data:`E2E_OVERRIDES` — nature's scores kept at
   O(1) by ``score_penalty`` — and :data:`E2E_EPISODES` episodes; the baselines are reported beside it.

Why these tolerances: the sets are exact by construction (:mod:`deep.adversary`), so the adversary error is pure
optimisation error of a small network on a handful of inputs (1 %); the critic adds function approximation of a
fixed point whose values scale as ΔR/(1 − γ), hence 2 %; a learned equilibrium adds the actor's dynamics, 5 %.

One workaround, local to this module: checks 1–2 use the exact H(ν_i) for the entropy family instead of the
Eq. 27 Monte Carlo estimate (``docs/crossval.md``, finding 2). The adversaries' gradient is
:func:`deep.adversary.kl_ball_tilt`'s own (implicit through β, with a small fixed-β share).

:func:`run_crossval` runs the suite and returns one :class:`CrossvalRecord` per (game, family, learner);
:mod:`deep.crossval_cli` is the command line (``are-ref crossval``). ``docs/crossval.md`` has the measured numbers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from are_ref import Game, UncertaintySpec, games, worst_case
from deep.algorithms import LEARNERS as LEARNER_CLASSES
from deep.algorithms import make_learner
from deep.are_ac import AREAC
from deep.common import soft_update
from deep.envs.tabular import TabularEnv
from deep.learner import MultiAgentLearner, TensorBatch
from tabular import robust_evaluate, robust_exploitability

__all__ = [
    "ADVERSARY_TOL",
    "CRITIC_TOL",
    "CheckResult",
    "CrossvalRecord",
    "DEFAULT_GAMES",
    "E2E_EPISODES",
    "E2E_GAMES",
    "E2E_GAMMA",
    "E2E_OVERRIDES",
    "E2E_RHO",
    "QUICK_E2E_EPISODES",
    "EXPLOITABILITY_TOL",
    "LEARNERS",
    "ROBUST_LEARNERS",
    "TableCritic",
    "TablePolicy",
    "TrainCurve",
    "check_adversaries",
    "check_critic",
    "exact_robust_q",
    "make_game",
    "reward_range",
    "run_crossval",
    "spec_for",
    "train_end_to_end",
    "write_policy_npz",
]

ADVERSARY_TOL = 0.01
"""Check 1: |learned − exact worst-case value| ≤ 1 % of the reward range."""
CRITIC_TOL = 0.02
"""Check 2: |learned − exact robust Q| ≤ 2 % of the reward range."""
EXPLOITABILITY_TOL = 0.05
"""Check 3: ARE-AC's robust exploitability ≤ 5 % of the reward range (games with a unique ARE)."""

ROBUST_LEARNERS = ("are_ac", "gum", "eom", "iom")
"""Learners whose adversaries and critic are checked against the tabular oracle (checks 1–2)."""
BASELINES = ("maddpg", "m3ddpg", "rmaddpg")
LEARNERS = ROBUST_LEARNERS + BASELINES

DEFAULT_GAMES = ("matching_pennies", "coordination", "rps", "biased_rps", "two_state", "pursuit", "random")
RHO = 0.1
"""The small radius of both sources in the suite (the unique-ARE regime of the one-state games)."""

#: Checks 1–2 budgets (adversary steps, critic rounds) of the full suite where (300, 120) is too small: pursuit has
#: 400 (s, a) pairs against 4–9 on the one-state games; at (300, 120) its critic misses (0.21 ΔR), at (600, 400) the
#: adversaries reach 0.003–0.006 ΔR and the critic 0.004–0.006 ΔR (docs/crossval.md).
SUITE_BUDGETS: dict[str, tuple[int, int]] = {"pursuit": (600, 400)}
_GAME_PARAMS: dict[str, dict[str, Any]] = {"pursuit": {"width": 2, "height": 2}, "random": {"n_states": 4}}

E2E_GAMES = ("matching_pennies", "biased_rps")
"""Check 3's games with a unique ARE (at :data:`E2E_GAMMA`, :data:`E2E_RHO`, kl): every converged run of
:func:`tabular.solve_are` (minimax, best-response dynamics, homotopy from priors 0, 2, 3) returns the same policy —
uniform, and (1/16, 10/16, 5/16) for both players (``docs/crossval.md``)."""
E2E_GAMMA = 0.5
"""Check 3's discount: the bound is a fraction of ΔR while values scale as ΔR/(1 − γ), so γ = 0.5 asks for the
policy's values to 2.5 % of their scale (γ = 0.9 would ask for 0.25 %)."""
E2E_RHO = 0.5
"""Check 3's radius of both sources (Appendix B.2's "mid" level)."""
E2E_EPISODES = 250
"""Check 3's budget: episodes of :data:`E2E_EPISODE_LENGTH` steps (≈ 30 s of one core per run)."""
E2E_EPISODE_LENGTH = 20
QUICK_E2E_EPISODES = 100
"""``--quick`` (``make demo``): check 3 on 100 episodes (≈ 12 s of one core per learner)."""
E2E_OVERRIDES: dict[str, Any] = {
    "discrete_actor_gradient": "expected", "actor_lr": 4e-4, "actor_lr_decay": 250.0, "critic_lr": 3e-3,
    "adversary_lr": 3e-3, "tau": 0.05, "update_every": 5, "learning_starts": 64, "epsilon_decay": 300.0,
    "score_penalty": 0.1, "policy_average": 0.01,
}
"""Check 3's config, for every learner (fields a learner does not have are skipped: ``adversary_lr`` for MADDPG and
M3DDPG, ``score_penalty`` for all but ARE-AC and its ablations). The two-timescale choice: the actor at
4e-4 / (1 + k/250) after k update rounds (``actor_lr_decay``, :class:`deep.learner.LearnerConfig`: with a constant
step the last iterate chatters around the kinked robust equilibrium, up to 0.16 ΔR on matching pennies and growing
over 500 episodes), the critic and nature at 3e-3, one update round every 5 steps; nature's scores kept at O(1) by
``score_penalty`` (:class:`deep.are_ac.AREACConfig`) so that a two-action adversary turns as soon as the actor
crosses the equilibrium (``docs/crossval.md``: without it ARE-AC cycles on matching pennies); the certified policy
is the moving average of the iterates, ``policy_average`` 0.01 per update round (≈ 25 episodes); the last iterate
is reported beside it."""


# ----------------------------------------------------------------------------------------------------------------
# games, specs


def make_game(name: str, gamma: float | None = None) -> Game:
    """A suite game by name: a built-in (pursuit at width = height = 2), or ``random:SEED[:S[:A]]``; ``gamma``
    overrides the game's default discount."""
    disc: dict[str, Any] = {} if gamma is None else {"gamma": float(gamma)}
    if name.startswith("random:"):
        parts = [int(p) for p in name.split(":")[1:]]
        seed = parts[0]
        n_states = parts[1] if len(parts) > 1 else 4
        n_actions = parts[2] if len(parts) > 2 else 2
        if not (1 <= n_states <= 6 and 1 <= n_actions <= 3):
            raise ValueError(f"{name}: the suite keeps random games small (S <= 6, <= 3 actions)")
        return games.make("random", n_states=n_states, n_actions=n_actions, seed=seed, **disc)
    return games.make(name, **_GAME_PARAMS.get(name, {}), **disc)


def reward_range(game: Game) -> float:
    """ΔR = max R − min R over every agent, state and joint action (1 for a constant reward, so ratios exist)."""
    r = np.asarray(game.rewards, dtype=np.float64)
    span = float(r.max() - r.min())
    return span if span > 0 else 1.0


def spec_for(learner: str, family: str, rho: float = RHO) -> UncertaintySpec:
    """The tabular spec a learner corresponds to (rectangular; EOM = interaction off, IOM = environment off; the
    baselines are judged under ARE-AC's spec)."""
    rho_int: float | None = None if learner == "eom" else rho
    rho_env: float | None = None if learner == "iom" else rho
    return UncertaintySpec(family=family, rho_int=rho_int, rho_env=rho_env, structure="rectangular")  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------------------------------
# fixed tables in place of the networks


class TableCritic(nn.Module):
    """Q_i(s, a) read from a table, called like a critic multi-network: input (N, M, S + F) = [one-hot s, one-hot
    a_1, …, one-hot a_N] → (N, M, 1). ``q`` has shape (N, S, A_1, …, A_N)."""

    def __init__(self, q: np.ndarray, action_counts: Sequence[int]) -> None:
        super().__init__()
        self.counts = tuple(int(c) for c in action_counts)
        if q.ndim != 2 + len(self.counts) or tuple(q.shape[2:]) != self.counts:
            raise ValueError(f"q: need shape (N, S, *{self.counts}), got {q.shape}")
        self.register_buffer("q", torch.as_tensor(np.asarray(q, dtype=np.float32)))
        self.S = int(q.shape[1])

    def forward(self, inp: torch.Tensor) -> torch.Tensor:
        n = inp.shape[0]
        s = inp[..., : self.S].argmax(dim=-1)
        idx: list[torch.Tensor] = [torch.arange(n, device=inp.device).view(n, *([1] * (inp.dim() - 2))).expand_as(s),
                                   s]
        off = self.S
        for c in self.counts:
            idx.append(inp[..., off : off + c].argmax(dim=-1))
            off += c
        table: torch.Tensor = self.q  # type: ignore[assignment]
        return table[tuple(idx)].unsqueeze(-1)


class TablePolicy(nn.Module):
    """A fixed joint policy called like a discrete actor: obs (N, M, obs_max) one-hot states → logits (N, M, A_max)
    (log π, zero-padded). ``policy``: N arrays (S, A_i)."""

    def __init__(self, policy: Sequence[np.ndarray]) -> None:
        super().__init__()
        n, s = len(policy), int(policy[0].shape[0])
        a_max = max(int(p.shape[1]) for p in policy)
        logits = np.zeros((n, s, a_max))
        for i, p in enumerate(policy):
            with np.errstate(divide="ignore"):
                logits[i, :, : p.shape[1]] = np.log(np.asarray(p, dtype=np.float64))
        self.register_buffer("logits", torch.as_tensor(logits, dtype=torch.float32))
        self.S = s

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        n = obs.shape[0]
        s = obs[..., : self.S].argmax(dim=-1)
        ar = torch.arange(n, device=obs.device).view(n, *([1] * (obs.dim() - 2))).expand_as(s)
        table: torch.Tensor = self.logits  # type: ignore[assignment]
        return table[ar, s]


# ----------------------------------------------------------------------------------------------------------------
# learners on a finite game


def _overrides(learner: str, family: str, rho: float, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {
        "actor_hidden": (32,), "critic_hidden": (64, 64), "gamma": 0.9, "batch_size": 64, "buffer_size": 5_000,
        "learning_starts": 64, "update_every": 10, "epsilon_decay": 500.0,
    }
    if learner in ROBUST_LEARNERS or learner == "rmaddpg":
        out |= {"rho_int": rho, "rho_env": rho, "family": family, "adversary_hidden": (32,),
                "dynamics_hidden": (16,), "behaviour_hidden": (16,), "entropy_samples": 4096}
    return out | (extra or {})


def _learner(name: str, game: Game, family: str, rho: float, seed: int,
             extra: dict[str, Any] | None = None) -> tuple[MultiAgentLearner, TabularEnv]:
    env = TabularEnv(game)
    over = _overrides(name, family, rho, {"gamma": float(game.gamma), **(extra or {})})
    return make_learner(name, env.spec, over, seed=seed), env


def _robust_learner(name: str, game: Game, family: str, rho: float, seed: int,
                    extra: dict[str, Any] | None = None) -> AREAC:
    agent, _ = _learner(name, game, family, rho, seed, extra)
    if not isinstance(agent, AREAC):
        raise ValueError(f"{name!r} is not ARE-AC or one of its ablations")
    return agent


def _joint_table(game: Game) -> tuple[np.ndarray, np.ndarray]:
    """Every (s, a): one-hot states (M, S) and flat one-hot joint actions (M, F), in C order of (s, a_1, …)."""
    counts = game.action_counts
    grids = np.indices((game.n_states, *counts)).reshape(1 + len(counts), -1).T  # (M, 1 + N)
    state = np.eye(game.n_states)[grids[:, 0]]
    flat = np.concatenate([np.eye(c)[grids[:, 1 + j]] for j, c in enumerate(counts)], axis=1)
    return state.astype(np.float32), flat.astype(np.float32)


def _full_batch(learner: MultiAgentLearner, game: Game) -> TensorBatch:
    """The full sweep over (s, a) as a mini-batch (expected updates: every pair once, its exact kernel row)."""
    state, flat = _joint_table(game)
    m, n = state.shape[0], game.n_agents
    t = learner._tensor
    actions = np.zeros((n, m, learner.act_max), dtype=np.float32)
    off = 0
    for i, c in enumerate(game.action_counts):
        actions[i, :, :c] = flat[:, off : off + c]
        off += c
    obs = np.zeros((n, m, learner.obs_max), dtype=np.float32)
    obs[:, :, : game.n_states] = state
    rewards = np.asarray(game.rewards, dtype=np.float32).reshape(n, m)
    rows = np.asarray(game.transitions, dtype=np.float32).reshape(m, game.n_states)
    return TensorBatch(obs=t(obs), state=t(state), actions=t(actions), flat=t(flat),
                       behaviour=torch.ones(n, m), delta=torch.zeros(m, learner.delta_dim), rewards=t(rewards),
                       next_obs=t(obs), next_state=t(state), not_done=torch.ones(m), row=t(rows))


def _fresh(batch: TensorBatch) -> TensorBatch:
    batch.extras.clear()  # δ for P_ξ's conditioning is cached per update round
    return batch


def _install_policy(learner: MultiAgentLearner, policy: Sequence[np.ndarray]) -> None:
    learner.actor = TablePolicy(policy)  # type: ignore[assignment]
    learner.actor_target = TablePolicy(policy)  # type: ignore[assignment]


def _exact_interaction_entropy(learner: MultiAgentLearner) -> None:
    """The entropy family: the exact H(ν_i) = Σ_{j≠i} H(π_j) in place of the Monte Carlo estimate of Eq. 27, so
    that checks 1–2 measure the adversaries and the critic, not the sampling noise of that estimate (with
    K = 4096 samples it alone moves the worst-case value by ~3 % of ΔR on a 3-action game)."""

    def exact(logp: torch.Tensor) -> torch.Tensor:
        p = logp.exp()
        h = -torch.where(p > 0, p * logp, torch.zeros_like(p)).sum(dim=-1)  # (N, M)
        return h.sum(dim=0, keepdim=True) - h

    learner.interaction_entropy_of = exact  # type: ignore[method-assign]


def _sabotage_sign(learner: MultiAgentLearner) -> None:
    """A deliberately broken nature: every adversary step ascends its objective instead of descending it."""
    step = learner._step

    def wrong(name: str, loss: torch.Tensor, nets: Any) -> None:
        step(name, -loss if name in ("interaction", "environment", "nature") else loss, nets)

    learner._step = wrong  # type: ignore[method-assign]


# ----------------------------------------------------------------------------------------------------------------
# exact references (numpy, from the game's arrays)


def _others_view(game: Game, arr: np.ndarray, i: int) -> np.ndarray:
    """(S, A_1, …, A_N[, …]) → (S, A_i, A_{−i}[, …]) with A_{−i} in C order of the others (as the learners)."""
    n = game.n_agents
    moved = np.moveaxis(arr, 1 + i, 1)
    s, a_i = moved.shape[:2]
    rest = moved.shape[1 + n :]
    return moved.reshape(s, a_i, -1, *rest)


def _nominal_others(game: Game, policy: Sequence[np.ndarray], i: int) -> np.ndarray:
    """ν_i(s, b) = Π_{j≠i} π_j(b_j | s), (S, A_{−i}) in C order."""
    nu = np.ones((game.n_states, 1))
    for j in range(game.n_agents):
        if j != i:
            nu = (nu[:, :, None] * policy[j][:, None, :]).reshape(game.n_states, -1)
    return nu


def exact_robust_q(game: Game, policy: Sequence[np.ndarray], spec: UncertaintySpec) -> np.ndarray:
    """Q̲_i(s, a) = R_i(s, a) + γ min_{p ∈ U_env(P(s,a))} p · V_i^π with V_i^π = :func:`tabular.robust_evaluate`
    (the environment minimum is the nominal expectation when that source is off): (N, S, A_1, …, A_N)."""
    out = np.empty(np.shape(game.rewards))
    P = np.asarray(game.transitions, dtype=np.float64)
    for i in range(game.n_agents):
        v = robust_evaluate(game, policy, i, spec).values
        if spec.rho_env is None:
            nxt = P @ v
        else:
            flat = P.reshape(-1, game.n_states)
            wc = worst_case(np.broadcast_to(v, flat.shape), flat, spec.rho_env, spec.family)
            nxt = wc.value.reshape(P.shape[:-1])
        out[i] = np.asarray(game.rewards[i], dtype=np.float64) + game.gamma * nxt
    return out


# ----------------------------------------------------------------------------------------------------------------
# check 1: the adversaries


@dataclass(frozen=True)
class CheckResult:
    """One check: the largest absolute error, its tolerance (absolute), and the detail per source."""

    name: str
    error: float
    tolerance: float
    detail: dict[str, float] = field(default_factory=dict)
    curve: tuple[float, ...] = ()
    """The error after each logged stage of training (the learning curve; exact value = 0)."""

    @property
    def passed(self) -> bool:
        return bool(self.error <= self.tolerance)


def check_adversaries(
    game: Game,
    q: np.ndarray,
    policy: Sequence[np.ndarray],
    *,
    learner: str = "are_ac",
    family: str = "kl",
    rho: float = RHO,
    steps: int = 300,
    lr: float = 1e-2,
    seed: int = 0,
    sabotage: str | None = None,
    extra: dict[str, Any] | None = None,
) -> CheckResult:
    """Check 1 (module docstring): the learner's adversaries, trained on the fixed table ``q`` (N, S, A_1, …, A_N)
    with the fixed ``policy``, reach the exact worst case within :data:`ADVERSARY_TOL` · ΔR (ΔR of the game).
    ``extra``: further config overrides of the learner.

    ``sabotage="wrong_sign"`` trains every adversary in the wrong direction (the check must then fail)."""
    if learner not in ROBUST_LEARNERS:
        raise ValueError(f"check_adversaries: {learner!r} has no ARE adversaries; expected one of {ROBUST_LEARNERS}")
    if sabotage not in (None, "wrong_sign"):
        raise ValueError(f"unknown sabotage {sabotage!r}")
    torch.manual_seed(seed)
    agent = _robust_learner(learner, game, family, rho, seed,
                            {"adversary_critic": False, "adversary_lr": lr, "grad_clip": None, **(extra or {})})
    _install_policy(agent, policy)
    table = TableCritic(q, game.action_counts)
    agent.critic = agent.critic_target = agent.adv_critic = agent.adv_critic_target = table  # type: ignore[assignment]
    _exact_interaction_entropy(agent)
    if sabotage == "wrong_sign":
        _sabotage_sign(agent)
    batch = _full_batch(agent, game)
    spec = spec_for(learner, family, rho)
    tol = ADVERSARY_TOL * reward_range(game)
    curve: list[float] = []
    every = max(steps // 10, 1)
    detail: dict[str, float] = {}
    for k in range(steps):
        agent._nature_losses(_fresh(batch))
        if (k + 1) % every == 0 or k == steps - 1:
            detail = _adversary_errors(agent, game, q, policy, spec, batch)
            curve.append(max(detail.values()))
    return CheckResult("adversaries", max(detail.values()), tol, detail, tuple(curve))


@torch.no_grad()
def _adversary_errors(agent: AREAC, game: Game, q: np.ndarray, policy: Sequence[np.ndarray],
                      spec: UncertaintySpec, batch: TensorBatch) -> dict[str, float]:
    out: dict[str, float] = {}
    x, obs = agent.finite_states()
    play = agent.nominal_play(agent.actor, obs)
    assert play.logp is not None
    if spec.rho_int is not None:
        log_q, _ = agent.interaction_perturbation(x, play, obs)
        learned = agent.discrete_value(agent.critic, x, play.logp, log_q)[0].double().numpy()
        err = 0.0
        for i in range(game.n_agents):
            qi = _others_view(game, q[i], i)  # (S, A_i, A_-i)
            cost = np.einsum("sa,sab->sb", policy[i], qi)
            exact = worst_case(cost, _nominal_others(game, policy, i), spec.rho_int, spec.family).value
            err = max(err, float(np.abs(learned[i] - exact).max()))
        out["interaction"] = err
    if spec.rho_env is not None:
        v = agent.state_values(agent.critic, agent.actor)  # (N, S): V̲ under the learned interaction adversary
        raw = agent.environment_raw(batch.state, batch.flat, agent._conditioning(_fresh(batch)))
        p_bar = agent.next_state_tilt(raw, batch.row)
        learned_env = (p_bar.double() * v.double().unsqueeze(1)).sum(dim=-1).numpy()  # (N, M)
        rows = np.asarray(game.transitions, dtype=np.float64).reshape(-1, game.n_states)
        err = 0.0
        for i in range(game.n_agents):
            vi = v[i].double().numpy()
            exact = worst_case(np.broadcast_to(vi, rows.shape), rows, spec.rho_env, spec.family).value
            err = max(err, float(np.abs(learned_env[i] - exact).max()))
        out["environment"] = err
    return out


# ----------------------------------------------------------------------------------------------------------------
# check 2: the critic


def check_critic(
    game: Game,
    policy: Sequence[np.ndarray],
    *,
    learner: str = "are_ac",
    family: str = "kl",
    rho: float = RHO,
    steps: int = 80,
    inner: int = 15,
    seed: int = 0,
    sabotage: str | None = None,
) -> CheckResult:
    """Check 2 (module docstring): with ``policy`` fixed, the learner's critic trained by its robust target and its
    adversaries (full sweeps, Polyak targets) matches :func:`exact_robust_q` within :data:`CRITIC_TOL` · ΔR.

    ``sabotage="no_adversary"`` drops both adversaries from the target (a nominal critic; the check must fail)."""
    if learner not in ROBUST_LEARNERS:
        raise ValueError(f"check_critic: {learner!r} has no ARE critic; expected one of {ROBUST_LEARNERS}")
    if sabotage not in (None, "no_adversary"):
        raise ValueError(f"unknown sabotage {sabotage!r}")
    torch.manual_seed(seed)
    agent = _robust_learner(learner, game, family, rho, seed,
                            {"adversary_critic": False, "critic_lr": 3e-3, "adversary_lr": 1e-2,
                         "grad_clip": None, "critic_hidden": (64, 64)})
    _install_policy(agent, policy)
    spec = spec_for(learner, family, rho)
    ref = exact_robust_q(game, policy, spec)
    tol = CRITIC_TOL * reward_range(game)
    batch = _full_batch(agent, game)
    every = max(steps // 20, 1)
    curve: list[float] = []
    err = math.inf
    _exact_interaction_entropy(agent)
    for k in range(steps):
        _critic_round(agent, batch, sabotage, inner)
        if (k + 1) % every == 0 or k == steps - 1:
            err = _critic_error(agent, batch, ref)
            curve.append(err)
    return CheckResult("critic", err, tol, {"critic": err}, tuple(curve))


def _critic_round(agent: AREAC, batch: TensorBatch, sabotage: str | None, inner: int) -> None:
    """One round of the deep critic update with the policy fixed: nature's step (Eq. 18–19), the robust target
    (both adversaries, Eq. 20–21) from the target critic, ``inner`` TD steps on it, then the target critic copied
    (fitted Q-iteration: τ = 1 every round, so the contraction of the target gives the rate γ per round).
    ``no_adversary`` drops nature from the target (both sources read as off)."""
    if agent.nature is not None:
        agent._nature_losses(_fresh(batch))
    _fresh(batch)
    saved = agent.rho_int, agent.rho_env
    if sabotage == "no_adversary":
        agent.rho_int = agent.rho_env = None
    try:
        y = agent.robust_targets(batch, [agent.critic_target], agent.actor_target)[0]
    finally:
        agent.rho_int, agent.rho_env = saved
    for _ in range(inner):
        agent.critic_step("critic", agent.critic, y, batch)
    soft_update(agent.critic_target, agent.critic, 1.0)


@torch.no_grad()
def _critic_error(agent: MultiAgentLearner, batch: TensorBatch, ref: np.ndarray) -> float:
    learned = agent.q_values(agent.critic, batch.state, batch.flat).double().numpy()  # (N, M)
    return float(np.abs(learned - ref.reshape(ref.shape[0], -1)).max())


# ----------------------------------------------------------------------------------------------------------------
# check 3: end to end


@dataclass(frozen=True)
class TrainCurve:
    """A learner trained from scratch: robust exploitability and agent 0's μ₀-weighted robust value of the
    certified policy along training, the final certified policy and its certificate.

    The certified policy is the learner's ``tabular_policy(env, averaged=True)`` when its config has
    ``policy_average`` (the moving average of the iterates), else the current actor's. ``last_exploitability`` is
    always the current actor's (the last iterate), so both are on record."""

    episodes: tuple[int, ...]
    exploitability: tuple[float, ...]
    value: tuple[float, ...]
    policy: tuple[np.ndarray, ...]
    final_exploitability: float
    last_exploitability: tuple[float, ...] = ()
    averaged: bool = False


def _mu_value(game: Game, policy: Sequence[np.ndarray], spec: UncertaintySpec) -> float:
    return float(robust_evaluate(game, policy, 0, spec).values @ np.asarray(game.initial))


def train_end_to_end(
    game: Game,
    *,
    learner: str = "are_ac",
    family: str = "kl",
    rho: float = E2E_RHO,
    episodes: int = E2E_EPISODES,
    episode_length: int = E2E_EPISODE_LENGTH,
    evals: int = 6,
    seed: int = 0,
    extra: dict[str, Any] | None = None,
    sabotage: str | None = None,
) -> TrainCurve:
    """Check 3: train ``learner`` from scratch by Alg. 1's loop (:func:`deep.train.run_episode`) with
    :data:`E2E_OVERRIDES` (then ``extra``) and certify its ``tabular_policy`` with
    :func:`tabular.robust_exploitability` under :func:`spec_for` (``evals`` points along training; the last is the
    final policy). ``sabotage="wrong_sign"`` (robust learners): nature ascends its objective (the bound must
    then fail)."""
    from deep.train import run_episode

    if learner not in LEARNERS:
        raise ValueError(f"unknown learner {learner!r}: expected one of {', '.join(LEARNERS)}")
    if sabotage not in (None, "wrong_sign"):
        raise ValueError(f"unknown sabotage {sabotage!r}")
    if sabotage is not None and learner not in ROBUST_LEARNERS:
        raise ValueError(f"sabotage needs a learner with ARE adversaries, not {learner!r}")
    torch.manual_seed(seed)
    fields = {f.name for f in dataclasses.fields(LEARNER_CLASSES[learner].config_class)}
    over = {k: v for k, v in E2E_OVERRIDES.items() if k in fields} | (extra or {})
    agent, _ = _learner(learner, game, family, rho, seed, over)
    if sabotage == "wrong_sign":
        _sabotage_sign(agent)
    env = TabularEnv(game, episode_length=episode_length)
    spec = spec_for(learner, family, rho)
    averaged = agent.config.policy_average is not None
    every = max(episodes // evals, 1)
    eps_l: list[int] = []
    expl: list[float] = []
    last: list[float] = []
    vals: list[float] = []
    pol: list[np.ndarray] = []
    for ep in range(episodes):
        agent.begin_episode(ep)
        run_episode(env, agent, seed=seed * 100_003 + ep, explore=True)
        if (ep + 1) % every == 0 or ep == episodes - 1:
            current = agent.tabular_policy(env)
            pol = agent.tabular_policy(env, averaged=True) if averaged and agent.updates else current
            eps_l.append(ep + 1)
            expl.append(float(robust_exploitability(game, pol, spec).total))
            last.append(float(robust_exploitability(game, current, spec).total) if pol is not current else expl[-1])
            vals.append(_mu_value(game, pol, spec))
    return TrainCurve(tuple(eps_l), tuple(expl), tuple(vals), tuple(pol), expl[-1], tuple(last), averaged)


# ----------------------------------------------------------------------------------------------------------------
# the suite


@dataclass(frozen=True)
class CrossvalRecord:
    """One (game, family, learner) of the suite.

    Attributes
    ----------
    game, family, learner : what was run.
    value_error : the largest absolute error of checks 1–2 (adversaries, critic) against the tabular oracle;
        NaN for the baselines (no ARE adversaries to check).
    exploitability : robust exploitability (:func:`tabular.robust_exploitability`, total over agents) of the
        learned ``tabular_policy`` under the learner's spec (:func:`spec_for`).
    reward_range : ΔR of the game (the tolerances are fractions of it).
    policy_file : the ``.npz`` of the learned policy (``agent_0``, … arrays of shape (S, A_i)), "" if not saved.
    """

    game: str
    family: str
    learner: str
    value_error: float
    exploitability: float
    reward_range: float
    policy_file: str


@dataclass(frozen=True)
class SuiteEntry:
    """A record with what the report needs beyond it (checks, curves, the tabular reference)."""

    record: CrossvalRecord
    checks: tuple[CheckResult, ...]
    curve: TrainCurve
    reference_value: float
    """Agent 0's μ₀-weighted robust value at the tabular ARE (:func:`tabular.solve_are`): the curve's line."""


def write_policy_npz(policy: Sequence[np.ndarray], path: str | Path) -> Path:
    """Save a joint policy atomically as ``agent_0``, ``agent_1``, … arrays of shape (S, A_i)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=p.name, suffix=".tmp.npz")
    os.close(fd)
    try:
        arrays: dict[str, Any] = {f"agent_{i}": np.asarray(a, dtype=np.float64) for i, a in enumerate(policy)}
        np.savez(tmp, **arrays)
        os.replace(tmp, p)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return p


def atomic_write_bytes(data: bytes, path: str | Path) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then ``os.replace``)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=p.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, p)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return p


def atomic_write_text(text: str, path: str | Path) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(text.encode("utf-8"), path)


def _random_table(game: Game, rng: np.random.Generator) -> tuple[np.ndarray, list[np.ndarray]]:
    """A fixed critic table of the reward scale and a full-support random policy (for checks 1–2)."""
    span = reward_range(game)
    q = rng.uniform(-span, span, size=np.shape(game.rewards)) / (1 - game.gamma) * 0.5
    pol = [0.8 * rng.dirichlet(np.ones(c), size=game.n_states) + 0.2 / c for c in game.action_counts]
    return q, pol


def _reference_value(game: Game, spec: UncertaintySpec) -> float:
    from tabular import solve_are

    res = solve_are(game, spec)
    return _mu_value(game, list(res.policy), spec)


def run_crossval(
    games: Sequence[str] = DEFAULT_GAMES,
    families: Sequence[str] = ("kl", "entropy"),
    learners: Sequence[str] = LEARNERS,
    quick: bool = False,
    out_dir: str | Path = "runs/crossval",
    seed: int = 0,
    *,
    progress: bool = False,
    entries: list[SuiteEntry] | None = None,
) -> list[CrossvalRecord]:
    """Run the suite: for every (game, family, learner), checks 1–2 (robust learners, ρ = :data:`RHO`, the game's
    own γ) and check 3 (γ = :data:`E2E_GAMMA`, ρ = :data:`E2E_RHO`, :data:`E2E_EPISODES` episodes), the learned
    policy saved under ``out_dir``. ``quick`` shrinks the budgets (``make demo``). ``entries``, if given, receives
    the full :class:`SuiteEntry` of each record (for the report)."""
    from tqdm import tqdm

    for lr in learners:
        if lr not in LEARNERS:
            raise ValueError(f"unknown learner {lr!r}: expected one of {', '.join(LEARNERS)}")
    out = Path(out_dir)
    episodes = QUICK_E2E_EPISODES if quick else E2E_EPISODES
    jobs = [(g, f, lr) for g in games for f in families for lr in learners]
    records: list[CrossvalRecord] = []
    rng = np.random.default_rng(seed)
    bar = tqdm(jobs, disable=not progress, desc="crossval", unit="run", dynamic_ncols=True)
    refs: dict[tuple[str, str, str], float] = {}
    for gname, family, lname in bar:
        bar.set_postfix(game=gname, family=family, learner=lname)
        game = make_game(gname)
        checks: list[CheckResult] = []
        adv_steps, critic_steps = (100, 40) if quick else SUITE_BUDGETS.get(gname.split(":")[0], (300, 120))
        if lname in ROBUST_LEARNERS:
            q, pol = _random_table(game, rng)
            checks.append(check_adversaries(game, q, pol, learner=lname, family=family, steps=adv_steps, seed=seed))
            checks.append(check_critic(game, pol, learner=lname, family=family, steps=critic_steps, seed=seed))
        e2e_game = make_game(gname, gamma=E2E_GAMMA)
        e2e_spec = spec_for(lname, family, E2E_RHO)
        curve = train_end_to_end(e2e_game, learner=lname, family=family, rho=E2E_RHO, seed=seed, episodes=episodes)
        key = (gname, family, e2e_spec.label())
        if key not in refs:
            refs[key] = _reference_value(e2e_game, e2e_spec)
        safe = gname.replace(":", "-")
        path = write_policy_npz(curve.policy, out / "policies" / f"{safe}__{family}__{lname}.npz")
        rec = CrossvalRecord(
            game=gname, family=family, learner=lname,
            value_error=max((c.error for c in checks), default=math.nan),
            exploitability=curve.final_exploitability, reward_range=reward_range(game), policy_file=str(path),
        )
        records.append(rec)
        if entries is not None:
            entries.append(SuiteEntry(rec, tuple(checks), curve, refs[key]))
    bar.close()
    return records


def records_json(records: Sequence[CrossvalRecord]) -> str:
    """The records as a JSON list (NaN → null), one object per record with exactly the record's keys."""

    def clean(v: Any) -> Any:
        return None if isinstance(v, float) and not math.isfinite(v) else v

    return json.dumps([{k: clean(v) for k, v in asdict(r).items()} for r in records], indent=2)

