"""The cross-validation's three checks (module docstring of :mod:`deep.crossval`): the adversaries against the exact
worst case, the critic against the exact robust Q, and a learner trained end to end against the exact
exploitability."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from are_ref import Game, UncertaintySpec, worst_case
from deep.algorithms import LEARNERS as LEARNER_CLASSES
from deep.are_ac import AREAC
from deep.common import soft_update
from deep.crossval.exact import exact_robust_q, mu_value, nominal_others, others_view
from deep.crossval.harness import (
    TableCritic,
    exact_interaction_entropy,
    finite_learner,
    fresh,
    full_batch,
    install_policy,
    robust_learner,
    sabotage_sign,
    structure_overrides,
)
from deep.crossval.settings import (
    ADVERSARY_TOL,
    CRITIC_TOL,
    E2E_EPISODE_LENGTH,
    E2E_EPISODES,
    E2E_OVERRIDES,
    E2E_RHO,
    LEARNERS,
    RHO,
    ROBUST_LEARNERS,
    reward_range,
    spec_for,
)
from deep.envs.tabular import TabularEnv
from deep.learner import MultiAgentLearner
from deep.records import TensorBatch
from tabular import robust_exploitability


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
    structure: str = "sequential",
    q_nominal: np.ndarray | None = None,
) -> CheckResult:
    """Check 1 (module docstring): the learner's adversaries, trained on the fixed table ``q`` (N, S, A_1, …, A_N)
    with the fixed ``policy``, reach the exact worst case within :data:`ADVERSARY_TOL` · ΔR (ΔR of the game).
    ``extra``: further config overrides of the learner.

    ``structure`` (:func:`~deep.crossval.settings.learner_structure`): under ``sequential`` (ARE-AC with both
    sources) the interaction adversary answers the nominal critic, here the fixed table ``q_nominal`` (default
    ``q``), and is checked against the exact first stage of :mod:`are_ref.operators.sequential`,
    min_q π_i^T Q_nom q; the environment adversary answers the robust table ``q`` under that interaction (the
    second stage), as under ``rectangular``.

    ``sabotage="wrong_sign"`` trains every adversary in the wrong direction (the check must then fail)."""
    if learner not in ROBUST_LEARNERS:
        raise ValueError(f"check_adversaries: {learner!r} has no ARE adversaries; expected one of {ROBUST_LEARNERS}")
    if sabotage not in (None, "wrong_sign"):
        raise ValueError(f"unknown sabotage {sabotage!r}")
    torch.manual_seed(seed)
    agent = robust_learner(learner, game, family, rho, seed,
                            {"adversary_critic": False, "adversary_lr": lr, "grad_clip": None,
                             **structure_overrides(learner, structure), **(extra or {})})
    install_policy(agent, policy)
    table = TableCritic(q, game.action_counts)
    agent.critic = agent.critic_target = agent.adv_critic = agent.adv_critic_target = table  # type: ignore[assignment]
    q_int = q
    if agent.nominal_critic is not None:
        q_int = q if q_nominal is None else q_nominal
        nominal = TableCritic(q_int, game.action_counts)
        agent.nominal_critic = agent.nominal_critic_target = nominal  # type: ignore[assignment]
    exact_interaction_entropy(agent)
    if sabotage == "wrong_sign":
        sabotage_sign(agent)
    batch = full_batch(agent, game)
    spec = spec_for(learner, family, rho, structure)
    tol = ADVERSARY_TOL * reward_range(game)
    curve: list[float] = []
    every = max(steps // 10, 1)
    detail: dict[str, float] = {}
    for k in range(steps):
        agent._nature_losses(fresh(batch))
        if (k + 1) % every == 0 or k == steps - 1:
            detail = _adversary_errors(agent, game, q_int, policy, spec, batch)
            curve.append(max(detail.values()))
    return CheckResult("adversaries", max(detail.values()), tol, detail, tuple(curve))


@torch.no_grad()
def _adversary_errors(agent: AREAC, game: Game, q: np.ndarray, policy: Sequence[np.ndarray],
                      spec: UncertaintySpec, batch: TensorBatch) -> dict[str, float]:
    """Errors of the interaction adversary against the table it answers (``q``: the robust one, or the nominal
    one under the hierarchy) and of the environment adversary against the robust value V̲ of the learner."""
    out: dict[str, float] = {}
    x, obs = agent.finite_states()
    play = agent.nominal_play(agent.actor, obs)
    assert play.logp is not None
    if spec.rho_int is not None:
        log_q, _ = agent.interaction_perturbation(x, play, obs)
        answered = agent.interaction_critic(agent.critic)
        learned = agent.discrete_value(answered, x, play.logp, log_q)[0].double().numpy()
        err = 0.0
        for i in range(game.n_agents):
            qi = others_view(game, q[i], i)  # (S, A_i, A_-i)
            cost = np.einsum("sa,sab->sb", policy[i], qi)
            exact = worst_case(cost, nominal_others(game, policy, i), spec.rho_int, spec.family).value
            err = max(err, float(np.abs(learned[i] - exact).max()))
        out["interaction"] = err
    if spec.rho_env is not None:
        v = agent.state_values(agent.critic, agent.actor)  # (N, S): V̲ under the learned interaction adversary
        raw = agent.environment_raw(batch.state, batch.flat, agent._conditioning(fresh(batch)))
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




@dataclass(frozen=True)
class CriticRun:
    """A learner whose critic was trained with the policy fixed (check 2), with its error along training."""

    agent: AREAC
    reference: np.ndarray
    """The exact robust Q (N, S, A_1, …, A_N) of :func:`exact_robust_q` under the learner's spec."""
    curve: tuple[float, ...]
    """max |Q_learned − Q_exact| after each twentieth of the rounds."""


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
    structure: str = "sequential",
) -> CheckResult:
    """Check 2 (module docstring): with ``policy`` fixed, the learner's critic trained by its robust target and its
    adversaries (full sweeps, Polyak targets) matches :func:`exact_robust_q` within :data:`CRITIC_TOL` · ΔR, under
    the learner's ``structure`` (sequential: the nominal critic trained beside it, the interaction adversary
    answering it; the reference is :func:`tabular.robust_evaluate`'s sequential evaluation, which is exact).

    ``sabotage="no_adversary"`` drops both adversaries from the target (a nominal critic; the check must fail)."""
    run = train_critic(game, policy, learner=learner, family=family, rho=rho, steps=steps, inner=inner, seed=seed,
                       sabotage=sabotage, structure=structure)
    err = run.curve[-1]
    return CheckResult("critic", err, CRITIC_TOL * reward_range(game), {"critic": err}, run.curve)


def train_critic(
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
    structure: str = "sequential",
) -> CriticRun:
    """The training of check 2 (:func:`check_critic`): ``steps`` rounds of :func:`_critic_round` on full sweeps."""
    if learner not in ROBUST_LEARNERS:
        raise ValueError(f"check_critic: {learner!r} has no ARE critic; expected one of {ROBUST_LEARNERS}")
    if sabotage not in (None, "no_adversary"):
        raise ValueError(f"unknown sabotage {sabotage!r}")
    torch.manual_seed(seed)
    agent = robust_learner(learner, game, family, rho, seed,
                            {"adversary_critic": False, "critic_lr": 3e-3, "adversary_lr": 1e-2,
                             "grad_clip": None, "critic_hidden": (64, 64), **structure_overrides(learner, structure)})
    install_policy(agent, policy)
    ref = exact_robust_q(game, policy, spec_for(learner, family, rho, structure))
    batch = full_batch(agent, game)
    every = max(steps // 20, 1)
    curve: list[float] = []
    exact_interaction_entropy(agent)
    for k in range(steps):
        _critic_round(agent, batch, sabotage, inner)
        if (k + 1) % every == 0 or k == steps - 1:
            curve.append(_critic_error(agent, batch, ref))
    return CriticRun(agent, ref, tuple(curve))


def _critic_round(agent: AREAC, batch: TensorBatch, sabotage: str | None, inner: int) -> None:
    """One round of the deep critic update with the policy fixed: nature's step (Eq. 18–19), the robust target
    (both adversaries, Eq. 20–21) from the target critic, ``inner`` TD steps on it, then the target critic copied
    (fitted Q-iteration: τ = 1 every round, so the contraction of the target gives the rate γ per round).
    ``no_adversary`` drops nature from the target (both sources read as off)."""
    if agent.nature is not None:
        agent._nature_losses(fresh(batch))
    fresh(batch)
    saved = agent.rho_int, agent.rho_env
    if sabotage == "no_adversary":
        agent.rho_int = agent.rho_env = None
    try:
        y = agent.robust_targets(batch, [agent.critic_target], agent.actor_target)[0]
        y_nom = agent.nominal_target(batch) if agent.nominal_critic is not None else None
    finally:
        agent.rho_int, agent.rho_env = saved
    for _ in range(inner):
        agent.critic_step("critic", agent.critic, y, batch)
        if agent.nominal_critic is not None and y_nom is not None:
            agent.critic_step("nominal_critic", agent.nominal_critic, y_nom, batch)
    soft_update(agent.critic_target, agent.critic, 1.0)
    if agent.nominal_critic is not None and agent.nominal_critic_target is not None:
        soft_update(agent.nominal_critic_target, agent.nominal_critic, 1.0)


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
    structure: str = "sequential",
) -> TrainCurve:
    """Check 3: train ``learner`` from scratch by Alg. 1's loop (:func:`deep.train.run_episode`) with
    :data:`E2E_OVERRIDES` (then ``extra``) and certify its ``tabular_policy`` with
    :func:`tabular.robust_exploitability` under :func:`spec_for` (``evals`` points along training; the last is the
    final policy). ``sabotage="wrong_sign"`` (robust learners): nature ascends its objective (the bound must
    then fail). ``structure``: the learner's (:func:`~deep.crossval.settings.learner_structure`) and the
    certificate's; under ``sequential`` with both sources on the exploitability is a lower bound (the best
    response is :mod:`tabular`'s search, ``certified`` False)."""
    from deep.train import run_episode

    if learner not in LEARNERS:
        raise ValueError(f"unknown learner {learner!r}: expected one of {', '.join(LEARNERS)}")
    if sabotage not in (None, "wrong_sign"):
        raise ValueError(f"unknown sabotage {sabotage!r}")
    if sabotage is not None and learner not in ROBUST_LEARNERS:
        raise ValueError(f"sabotage needs a learner with ARE adversaries, not {learner!r}")
    torch.manual_seed(seed)
    fields = {f.name for f in dataclasses.fields(LEARNER_CLASSES[learner].config_class)}
    over = {k: v for k, v in E2E_OVERRIDES.items() if k in fields} | structure_overrides(learner, structure)
    over |= extra or {}
    agent, _ = finite_learner(learner, game, family, rho, seed, over)
    if sabotage == "wrong_sign":
        sabotage_sign(agent)
    env = TabularEnv(game, episode_length=episode_length)
    spec = spec_for(learner, family, rho, structure)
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
            vals.append(mu_value(game, pol, spec))
    return TrainCurve(tuple(eps_l), tuple(expl), tuple(vals), tuple(pol), expl[-1], tuple(last), averaged)


# ----------------------------------------------------------------------------------------------------------------
# the hierarchy: ARE-AC (sequential) against GUM (rectangular) where the two fixed points differ


@dataclass(frozen=True)
class HierarchyRecord:
    """Agent 0's μ₀-weighted robust value of a fixed policy: exact under both structures (:mod:`tabular`) and as
    ARE-AC (``sequential``) and GUM (``rectangular``) learned it (their critics trained as in check 2, valued
    under their own adversaries: μ₀ · E_{π ⊗ q_ω} Q_ψ)."""

    game: str
    family: str
    v_sequential: float
    v_rectangular: float
    are_ac: float
    gum: float

    @property
    def gap(self) -> float:
        """V_sequential − V_rectangular (tabular): how much less conservative the hierarchy is."""
        return self.v_sequential - self.v_rectangular


def hierarchy_values(
    game: Game,
    policy: Sequence[np.ndarray],
    *,
    family: str = "kl",
    rho: float = E2E_RHO,
    steps: int = 80,
    inner: int = 15,
    seed: int = 0,
) -> HierarchyRecord:
    """:class:`HierarchyRecord` of ``policy`` on ``game`` (both sources at radius ``rho``)."""
    mu0 = np.asarray(game.initial, dtype=np.float64)
    exact = {st: mu_value(game, policy, spec_for("are_ac", family, rho, st)) for st in ("sequential", "rectangular")}
    learned: dict[str, float] = {}
    for name, st in (("are_ac", "sequential"), ("gum", "rectangular")):
        run = train_critic(game, policy, learner=name, family=family, rho=rho, steps=steps, inner=inner, seed=seed,
                           structure=st)
        v = run.agent.state_values(run.agent.critic, run.agent.actor)[0].double().numpy()
        learned[name] = float(v @ mu0)
    return HierarchyRecord(game.name, family, exact["sequential"], exact["rectangular"], learned["are_ac"],
                           learned["gum"])
