"""The cross-validation's harness: fixed tables in place of the networks, and the learners built on a finite game
with the full sweep of (s, a) as their mini-batch (:mod:`deep.crossval`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from are_ref import Game, UncertaintySpec
from deep.algorithms import make_learner, spec_overrides
from deep.are_ac import AREAC
from deep.crossval.settings import ROBUST_LEARNERS, learner_structure, spec_for
from deep.envs.tabular import TabularEnv
from deep.learner import MultiAgentLearner
from deep.records import TensorBatch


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
        # the sets from the core's spec (the one the tabular side is solved under), not a re-parsed triple
        if learner == "rmaddpg":
            spec = UncertaintySpec(family=family, rho_int=None, rho_env=rho)
        else:
            spec = spec_for(learner, family, rho, str((extra or {}).get("structure", "sequential")))
        out |= spec_overrides(learner, spec) | {"adversary_hidden": (32,), "dynamics_hidden": (16,),
                                                "behaviour_hidden": (16,), "entropy_samples": 4096}
    return out | (extra or {})


def structure_overrides(learner: str, structure: str) -> dict[str, Any]:
    """The config field that makes ``learner`` train ``structure`` (:func:`learner_structure`; nothing for the
    learners without one)."""
    if learner not in ROBUST_LEARNERS:
        learner_structure(learner, structure)  # validates the name
        return {}
    return {"structure": learner_structure(learner, structure)}


def finite_learner(name: str, game: Game, family: str, rho: float, seed: int,
             extra: dict[str, Any] | None = None) -> tuple[MultiAgentLearner, TabularEnv]:
    env = TabularEnv(game)
    over = _overrides(name, family, rho, {"gamma": float(game.gamma), **(extra or {})})
    return make_learner(name, env.spec, over, seed=seed), env


def robust_learner(name: str, game: Game, family: str, rho: float, seed: int,
                    extra: dict[str, Any] | None = None) -> AREAC:
    agent, _ = finite_learner(name, game, family, rho, seed, extra)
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


def full_batch(learner: MultiAgentLearner, game: Game) -> TensorBatch:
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


def fresh(batch: TensorBatch) -> TensorBatch:
    batch.extras.clear()  # δ for P_ξ's conditioning is cached per update round
    return batch


def install_policy(learner: MultiAgentLearner, policy: Sequence[np.ndarray]) -> None:
    learner.actor = TablePolicy(policy)  # type: ignore[assignment]
    learner.actor_target = TablePolicy(policy)  # type: ignore[assignment]


def exact_interaction_entropy(learner: MultiAgentLearner) -> None:
    """The entropy family: the exact H(ν_i) = Σ_{j≠i} H(π_j) in place of the Monte Carlo estimate of Eq. 27, so
    that checks 1–2 measure the adversaries and the critic, not the sampling noise of that estimate (with
    K = 4096 samples it alone moves the worst-case value by ~3 % of ΔR on a 3-action game)."""

    def exact(logp: torch.Tensor) -> torch.Tensor:
        p = logp.exp()
        h = -torch.where(p > 0, p * logp, torch.zeros_like(p)).sum(dim=-1)  # (N, M)
        return h.sum(dim=0, keepdim=True) - h

    learner.interaction_entropy_of = exact  # type: ignore[method-assign]


def sabotage_sign(learner: MultiAgentLearner) -> None:
    """A deliberately broken nature: every adversary step ascends its objective instead of descending it."""
    step = learner._step

    def wrong(name: str, loss: torch.Tensor, nets: Any) -> None:
        step(name, -loss if name in ("interaction", "environment", "nature") else loss, nets)

    learner._step = wrong  # type: ignore[method-assign]


