"""The environment adversary is trained where it acts (issue 12): the physical head that pushes the simulator at
rollout (Alg. 1 line 11) is trained by Eq. 19's score function on the pushes it made, its parameters move, and after
a short training its push lowers the agents' value clearly more than a random push of the same size, on an MPE
task and a MaMuJoCo task (:mod:`deep.push_probe`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deep.algorithms import make_learner
from deep.envs.registry import make_env
from deep.learner import MultiAgentLearner
from deep.push_probe import probe_overrides, probe_push, train_for_probe

torch.set_num_threads(1)


def _setup(algo: str, name: str) -> tuple[MultiAgentLearner, object]:
    env = make_env(name, noise=None, seed=0, episode_length=25)
    learner = make_learner(algo, env.spec, probe_overrides(algo), seed=0)
    learner.set_physical_scale(getattr(env, "noise_scale", None))
    return learner, env


def _physical_head(learner: MultiAgentLearner) -> list[torch.Tensor]:
    """The last layer's weights and biases of the columns S : S + noise_dim (the physical head)."""
    assert learner.nature is not None and learner.nature.env is not None
    net = learner.nature.env
    cols = slice(learner.S, learner.S + learner.spec.noise_dim)
    w, b = net.weights[-1], net.biases[-1]  # type: ignore[union-attr]
    return [w[..., cols].detach().clone(), b[..., cols].detach().clone()]


@pytest.mark.parametrize("algo", ["are_ac", "rmaddpg"])
def test_the_physical_head_learns(algo: str) -> None:
    learner, env = _setup(algo, "simple_spread")
    before = _physical_head(learner)
    state_before = learner.nature.env.weights[-1][..., : learner.S].detach().clone()  # type: ignore[union-attr]
    train_for_probe(learner, env, 6)
    assert learner.updates > 10
    after = _physical_head(learner)
    moved = max(float((a - b).abs().max()) for a, b in zip(after, before, strict=True))
    assert moved > 1e-4, f"the physical head did not move ({moved})"
    # the stored pushes are the Gaussian samples whose ball map was applied
    data = learner.buffer.all()
    pushed = data.push_agent >= 0
    assert pushed.any() and np.all(np.abs(data.push[pushed] - data.push_mean[pushed]).sum(axis=1) > 0)
    assert float((learner.nature.env.weights[-1][..., : learner.S] - state_before).abs().max()) > 0  # type: ignore[union-attr]


@pytest.mark.parametrize(("name", "episodes"), [("simple_spread", 40), ("halfcheetah_2x3", 30)])
def test_the_learned_push_beats_a_random_push_of_equal_size(name: str, episodes: int) -> None:
    learner, env = _setup("are_ac", name)
    untrained = probe_push(learner, env, episodes=2, seed=1)
    train_for_probe(learner, env, episodes)
    probe = probe_push(learner, env, episodes=4, seed=1)
    margin = probe.learned_mean - probe.random_mean
    assert probe.learned_mean > 0
    assert margin > 5 * probe.standard_error, (probe.learned_mean, probe.random_mean, probe.standard_error)
    # training made the difference: before it the head's push was no better than a random one by that margin
    assert untrained.learned_mean - untrained.random_mean < margin / 2
