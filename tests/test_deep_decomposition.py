"""The uncertainty decomposition of §4.4: with the policies fixed, environmental noise raises the environmental
entropy of Eq. 23 and leaves the interaction entropy of Eq. 27 alone; interaction noise does the reverse.

The test game makes the separation exact in the limit: every kernel row is (0.85, 0.15) or (0.15, 0.85), so
H(s' | s, a) is the same for every (s, a) and no change of the executed actions can move Eq. 7's environmental term
(in general E_{a∼π} H(s' | s, a) depends on π, and interaction noise may move it)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from are_ref import Game
from deep.algorithms import LEARNERS, make_learner
from deep.decomposition import run_decomposition
from deep.envs.tabular import TabularEnv
from deep.train import run_episode

torch.set_num_threads(1)


def _game() -> Game:
    rewards = np.zeros((2, 2, 2, 2))
    rewards[:, :, 0, 0] = 1.0
    p = np.zeros((2, 2, 2, 2))
    for s in range(2):
        for a in range(2):
            for b in range(2):
                p[s, a, b] = (0.85, 0.15) if (s + a + b) % 2 == 0 else (0.15, 0.85)
    return Game(rewards=rewards, transitions=p, gamma=0.9, initial=np.array([0.5, 0.5]), name="flat_entropy")


def test_each_entropy_responds_to_its_own_source(tmp_path: Path) -> None:
    game = _game()
    path = tmp_path / "flat.json"
    game.save(path)
    env = TabularEnv(game, episode_length=25)
    learner = make_learner("maddpg", env.spec, LEARNERS["maddpg"].config_class._tiny_overrides(), seed=0)
    for episode in range(2):
        learner.begin_episode(episode)
        run_episode(env, learner, seed=episode, explore=True)
    with torch.no_grad():  # sharpen the policies so that replacement noise clearly raises their entropy
        for w in learner.actor.parameters():
            w.mul_(20.0)
    report = run_decomposition(f"tabular:{path}", out=tmp_path / "out", learner=learner, seed=1, rollout_episodes=8,
                               fit_steps=300, grid_levels=("none", "high"), episode_length=25)
    nominal, env_high, int_high = report.row("none", "none"), report.row("high", "none"), report.row("none", "high")
    d_env_by_env = env_high.environment_entropy - nominal.environment_entropy
    d_env_by_int = int_high.environment_entropy - nominal.environment_entropy
    d_int_by_int = int_high.interaction_entropy - nominal.interaction_entropy
    d_int_by_env = env_high.interaction_entropy - nominal.interaction_entropy
    assert d_env_by_env > 0.3 and d_int_by_int > 0.5
    assert abs(d_env_by_int) < 0.3 * d_env_by_env
    assert abs(d_int_by_env) < 0.1 * d_int_by_int
    for name in ("json", "csv", "radar", "heatmap"):
        assert report.files[name].exists()
    payload = json.loads(report.files["json"].read_text())
    assert len(payload["rows"]) == 4 and "interaction (high)" in report.summary()
    assert report.grid("interaction", ["none", "high"]).shape == (2, 2)
