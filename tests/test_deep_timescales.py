"""The two-timescale options of the deep learners (issue 16): ``AREACConfig.nature_steps`` (nature's gradient steps
per update round) and ``LearnerConfig.critic_lr_decay`` (the critics' and nature's Robbins–Monro schedule)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from deep.are_ac import AREACConfig
from deep.config import LearnerConfig
from deep.crossval import make_game, spec_for
from deep.crossval.checks import _adversary_errors
from deep.crossval.harness import TableCritic, finite_learner, full_batch, install_policy, robust_learner
from deep.train import run_episode

torch.set_num_threads(1)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, None])
def test_nature_steps_must_be_a_positive_integer(bad: object) -> None:
    with pytest.raises(ValueError, match="nature_steps"):
        AREACConfig(nature_steps=bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [0.0, -5.0, math.inf, math.nan])
def test_critic_lr_decay_must_be_positive(bad: float) -> None:
    with pytest.raises(ValueError, match="critic_lr_decay"):
        LearnerConfig(critic_lr_decay=bad)


def test_critic_lr_decay_schedules_the_critics_and_nature_not_the_actor() -> None:
    """After k update rounds every critic's and adversary's learning rate is its base / √(1 + k/K); the actor's
    (no ``actor_lr_decay`` here) and the behaviour model's stay at their base."""
    game = make_game("random:4:2:3", gamma=0.5)
    k_decay = 7.0
    agent, env = finite_learner("are_ac", game, "kl", 0.5, 0,
                                {"critic_lr_decay": k_decay, "learning_starts": 8, "update_every": 1,
                                 "batch_size": 8, "critic_lr": 2e-3, "adversary_lr": 5e-3, "actor_lr": 1e-3})
    for ep in range(3):
        agent.begin_episode(ep)
        run_episode(env, agent, seed=ep, explore=True)
    k = agent.updates - 1  # the last round's rate was set before its step, at k = updates − 1
    assert k >= 10
    scale = 1.0 / math.sqrt(1.0 + k / k_decay)
    decayed = agent._decayed_lrs()
    assert {"critic", "nominal_critic", "interaction", "environment"} <= set(decayed)
    for name, base in decayed.items():
        assert base == (2e-3 if "critic" in name else 5e-3)
        assert agent.optimisers[name].param_groups[0]["lr"] == pytest.approx(base * scale, rel=1e-12)
    assert agent.optimisers["actor"].param_groups[0]["lr"] == 1e-3
    for name in set(agent.optimisers) - set(decayed) - {"actor"}:
        assert agent.optimisers[name].param_groups[0]["lr"] == agent.config.dynamics_lr  # type: ignore[attr-defined]


def _nature_only(nature_steps: int, rounds: int) -> tuple[float, int]:
    """ARE-AC (rectangular, kl, ρ = 0.5 for both sources) on a 2-state 3-action game with its critics replaced by
    a fixed table and its actor by a fixed policy, so that an update round moves nature only; ``rounds`` update
    rounds from a buffer of played transitions. Returns the interaction adversary's error against the exact worst
    case of that table (check 1's measure) and its optimiser's step count."""
    game = make_game("random:4:2:3", gamma=0.5)
    rng = np.random.default_rng(4)
    q = rng.uniform(-3.0, 3.0, size=np.shape(game.rewards))
    pol = [0.8 * rng.dirichlet(np.ones(c), size=game.n_states) + 0.2 / c for c in game.action_counts]
    torch.manual_seed(0)
    agent = robust_learner("are_ac", game, "kl", 0.5, 0,
                           {"structure": "rectangular", "adversary_critic": False, "grad_clip": None,
                            "adversary_lr": 3e-3, "batch_size": 32, "learning_starts": 10**9,
                            "nature_steps": nature_steps})
    _, env = finite_learner("are_ac", game, "kl", 0.5, 0)
    for ep in range(6):  # fill the buffer (no update: learning_starts is never reached)
        run_episode(env, agent, seed=ep, explore=True)
    install_policy(agent, pol)
    table = TableCritic(q, game.action_counts)
    agent.critic = agent.critic_target = agent.adv_critic = agent.adv_critic_target = table  # type: ignore[assignment]
    agent.critic_step = lambda *a, **k: {}  # type: ignore[method-assign]  # the critics and the actor stay fixed
    agent.discrete_actor_step = lambda *a, **k: {}  # type: ignore[method-assign]
    agent.target_pairs = lambda: []  # type: ignore[method-assign]  # the tables are their own targets
    for _ in range(rounds):
        agent.update()
    spec = spec_for("are_ac", "kl", 0.5, "rectangular")
    err = _adversary_errors(agent, game, q, pol, spec, full_batch(agent, game))["interaction"]
    opt = agent.optimisers["interaction"]
    steps = int(next(iter(opt.state.values()))["step"])
    return err, steps


def test_nature_steps_track_the_worst_case_faster() -> None:
    """Property: with the critics and the actor held fixed, K nature steps per update round make K optimiser steps
    per round (on fresh mini-batches), and after the same number of rounds the interaction adversary is closer to
    the exact worst case than with one step per round: nature learns, on the faster timescale."""
    rounds = 60
    err1, steps1 = _nature_only(1, rounds)
    err4, steps4 = _nature_only(4, rounds)
    assert (steps1, steps4) == (rounds, 4 * rounds)
    assert err4 < 0.6 * err1, (err1, err4)
