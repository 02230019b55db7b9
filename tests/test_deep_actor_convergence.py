"""The actor's pull toward its policy average (``LearnerConfig.actor_magnet``) on a one-state zero-sum game:
simultaneous gradient play of the learners' own actor step against an exact critic, where plain play cycles
around the mixed equilibrium (out to the simplex's edges) and the pull must bring the last iterate to it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from are_ref import games
from deep.algorithms import make_learner
from deep.config import LearnerConfig
from deep.crossval.harness import full_batch
from deep.envs.base import EnvSpec
from deep.envs.tabular import TabularEnv
from deep.learner import MultiAgentLearner
from deep.records import TensorBatch

EQUILIBRIUM = np.array([1, 10, 5]) / 16
"""Biased RPS's unique Nash equilibrium, for both players (:func:`are_ref.games.biased_rps`)."""
ROUNDS = 1000
BATCH = 256


def _learner(seed: int = 0, **over: object) -> tuple[MultiAgentLearner, TensorBatch]:
    """MADDPG on biased RPS at γ = 0 (so Q_i = R_i, whatever the policy), its critic fitted to the payoff."""
    game = games.make("biased_rps", gamma=0.0)
    env = TabularEnv(game)
    config = {"gamma": 0.0, "actor_hidden": (16,), "critic_hidden": (64, 64), "critic_lr": 1e-2, "actor_lr": 0.01,
              "discrete_actor_gradient": "expected", "policy_average": 0.05, **over}
    torch.manual_seed(seed)
    learner = make_learner("maddpg", env.spec, config, seed=seed)
    sweep = full_batch(learner, game)
    for _ in range(1500):
        learner.critic_step("critic", learner.critic, sweep.rewards, sweep)
    with torch.no_grad():
        q = learner.q_values(learner.critic, sweep.state, sweep.flat)
    assert float((q - sweep.rewards).abs().max()) < 0.02 * float(np.ptp(game.rewards))
    state = sweep.state[:1].expand(BATCH, -1)
    batch = TensorBatch(obs=sweep.obs[:, :1].expand(-1, BATCH, -1), state=state, actions=sweep.actions[:, :1],
                        flat=sweep.flat[:1], behaviour=torch.ones(2, BATCH), delta=sweep.delta[:1],
                        rewards=sweep.rewards[:, :1], next_obs=sweep.obs[:, :1], next_state=state[:1],
                        not_done=torch.ones(1), row=sweep.row[:1])
    return learner, batch


def _play(learner: MultiAgentLearner, batch: TensorBatch) -> tuple[np.ndarray, float]:
    """ROUNDS rounds of simultaneous play: each actor steps against the other's actions drawn from its current
    policy; then the policy average. Returns the largest distance of either last iterate from the equilibrium over
    the last 100 rounds, and how far the actor's parameters moved."""
    gen = torch.Generator().manual_seed(1)
    start = torch.cat([p.detach().flatten().clone() for p in learner.actor.parameters()])
    dist = []
    for _ in range(ROUNDS):
        _, obs = learner.finite_states()
        with torch.no_grad():
            probs = learner.policy_logp(learner.actor, obs).exp()[:, 0]  # (2, 3)
        draws = [torch.multinomial(probs[i], BATCH, replacement=True, generator=gen) for i in range(2)]
        flat = torch.cat([torch.nn.functional.one_hot(d, 3).float() for d in draws], dim=1)  # (B, F)
        learner.discrete_actor_step(batch, flat.unsqueeze(0).expand(2, -1, -1))
        learner._average_policy(learner.config.policy_average or 1.0)
        dist.append(float(np.abs(probs.double().numpy() - EQUILIBRIUM).max()))
    moved = float((torch.cat([p.detach().flatten() for p in learner.actor.parameters()]) - start).norm())
    return np.array(dist), moved


def test_magnet_settles_the_last_iterate_where_plain_play_cycles() -> None:
    plain, moved_plain = _play(*_learner())
    learner, batch = _learner(actor_magnet=0.2)
    pulled, moved = _play(learner, batch)
    assert moved > 1.0 and moved_plain > 1.0  # both actors learn: the parameters move far from their start
    late_plain, late = plain[-100:].max(), pulled[-100:].max()
    assert late_plain > 0.15  # plain gradient play still cycles, far from the equilibrium
    assert late < 0.05 and late < late_plain / 3  # the pulled last iterate has settled at it
    assert learner._policy_average is not None  # and so has the magnet it was pulled toward
    assert np.abs(learner._policy_average[:, 0] - EQUILIBRIUM).max() < 0.05


def test_magnet_is_validated() -> None:
    with pytest.raises(ValueError, match="actor_magnet"):
        LearnerConfig(actor_magnet=-0.1)
    with pytest.raises(ValueError, match="actor_magnet"):
        LearnerConfig(actor_magnet=0.1)  # no policy average to pull toward
    continuous = EnvSpec("point", 1, (2,), 2, (1,), False, -1.0, 1.0, 4, 2)
    with pytest.raises(ValueError, match="actor_magnet"):
        make_learner("maddpg", continuous, {"actor_magnet": 0.1, "policy_average": 0.01})  # no tabular average
