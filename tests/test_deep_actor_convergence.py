"""The actor's last-iterate options on a one-state zero-sum game (``LearnerConfig.actor_magnet``,
``LearnerConfig.actor_optimism``): simultaneous gradient play of the learners' own actor step against an exact
critic, where plain play circles the mixed equilibrium and the options must bring the last iterate to it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from are_ref import games
from deep.algorithms import make_learner
from deep.config import LearnerConfig
from deep.crossval.harness import full_batch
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
        dist.append(float((probs.double().numpy() - EQUILIBRIUM).__abs__().max()))
    moved = float((torch.cat([p.detach().flatten() for p in learner.actor.parameters()]) - start).norm())
    return np.array(dist), moved


@pytest.mark.parametrize("option", [{"actor_magnet": 0.2}])
def test_option_settles_the_last_iterate_where_plain_play_circles(option: dict) -> None:
    plain, moved_plain = _play(*_learner())
    with_option, moved = _play(*_learner(**option))
    assert moved > 1.0 and moved_plain > 1.0  # both actors learn: the parameters move far from their start
    late_plain, late = plain[-100:].max(), with_option[-100:].max()
    assert late_plain > 0.15  # plain gradient play is still circling, far from the equilibrium
    assert late < 0.05 and late < late_plain / 3


def test_options_are_validated() -> None:
    with pytest.raises(ValueError, match="actor_magnet"):
        LearnerConfig(actor_magnet=-0.1)
    with pytest.raises(ValueError, match="actor_magnet"):
        LearnerConfig(actor_magnet=0.1)  # no policy average to pull toward
    with pytest.raises(ValueError, match="actor_optimism"):
        LearnerConfig(actor_optimism=1.5)
    with pytest.raises(ValueError, match="actor_optimism"):
        LearnerConfig(actor_optimism=True)  # type: ignore[arg-type]
    assert LearnerConfig(actor_magnet=0.1, policy_average=0.01).actor_magnet == 0.1
