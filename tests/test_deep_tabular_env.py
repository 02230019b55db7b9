"""``deep.envs.tabular``: a finite game as a MultiAgentEnv, the kernel override the environment adversary uses,
and the tabular noise (action replacement and kernel mixing with weight 1 − e^{−ρ})."""

from __future__ import annotations

import math

import numpy as np
import pytest

from are_ref import games
from deep.envs.base import MultiAgentEnv
from deep.envs.conformance import assert_conforms
from deep.envs.tabular import NoisyTabularEnv, TabularEnv, noise_weight


def _trajectory(env: MultiAgentEnv, seed: int, steps: int) -> list[tuple[int, float]]:
    env.reset(seed=seed)
    rng = np.random.default_rng(0)
    out = []
    for _ in range(steps):
        acts = [int(rng.integers(n)) for n in env.spec.action_dims]
        r = env.step(acts)
        out.append((int(r.info["state_index"]), float(r.rewards.sum())))
    return out


def test_spec_observations_and_rewards() -> None:
    game = games.make("two_state")
    env = TabularEnv(game, episode_length=4)
    spec = env.spec
    assert spec.name == "tabular:two_state" and spec.discrete and spec.noise_dim == 0
    assert spec.obs_dims == (2, 2) and spec.state_dim == 2 and spec.action_dims == (2, 2)
    obs = env.reset(seed=1)
    s = env.current_state
    assert all(o.dtype == np.float32 and o[s] == 1.0 and o.sum() == 1.0 for o in obs)
    np.testing.assert_array_equal(env.state(), obs[0])
    r = env.step([1, 0])
    np.testing.assert_array_equal(r.rewards, game.rewards[:, s, 1, 0])
    np.testing.assert_array_equal(r.info["transition_row"], game.transitions[s, 1, 0])
    assert r.info["executed_actions"] == (1, 0) and not r.terminated
    for _ in range(3):
        r = env.step([0, 0])
    assert r.truncated
    with pytest.raises(ValueError, match="episode is over"):
        env.step([0, 0])


def test_conforms_to_the_interface() -> None:
    assert_conforms(lambda: TabularEnv(games.make("pursuit"), episode_length=5), steps=12)
    assert_conforms(lambda: NoisyTabularEnv(TabularEnv(games.make("two_state"), episode_length=5), 0.5, 1.5), steps=12)


def test_seeded_and_deterministic() -> None:
    a, b = TabularEnv(games.make("pursuit")), TabularEnv(games.make("pursuit"))
    assert _trajectory(a, 3, 30) == _trajectory(b, 3, 30)
    na = NoisyTabularEnv(TabularEnv(games.make("pursuit")), rho_int=1.5, rho_env=1.5, seed=1)
    nb = NoisyTabularEnv(TabularEnv(games.make("pursuit")), rho_int=1.5, rho_env=1.5, seed=99)
    assert _trajectory(na, 5, 30) == _trajectory(nb, 5, 30)  # reset(seed) re-seeds the noise too


def test_next_state_distribution_override_is_validated_and_used() -> None:
    env = TabularEnv(games.make("two_state"))
    env.reset(seed=0)
    for _ in range(20):
        r = env.step([0, 0], next_state_distribution=np.array([0.0, 1.0]))
        assert r.info["state_index"] == 1
    for bad, match in ((np.array([0.5, 0.6]), "sum to 1"), (np.array([1.5, -0.5]), ">= 0"), (np.ones(3) / 3, "shape")):
        with pytest.raises(ValueError, match=match):
            env.step([0, 0], next_state_distribution=bad)


def test_bad_input_is_named() -> None:
    env = TabularEnv(games.make("two_state"))
    with pytest.raises(ValueError, match="reset"):
        env.step([0, 0])
    with pytest.raises(ValueError, match="reset"):
        _ = env.current_state
    env.reset(seed=0)
    with pytest.raises(ValueError, match="out of range"):
        env.step([0, 2])
    with pytest.raises(ValueError, match="one action per agent"):
        env.step([0])
    with pytest.raises(ValueError, match="integer"):
        env.step([0.5, 0])
    with pytest.raises(ValueError, match="no physical state"):
        env.perturb_physical_state(np.zeros(0))
    with pytest.raises(ValueError, match="episode_length"):
        TabularEnv(games.make("two_state"), episode_length=0)


def test_tabular_noise_mapping_and_effects() -> None:
    assert noise_weight(None) == 0.0
    for rho in (0.1, 0.5, 1.5):
        assert noise_weight(rho) == pytest.approx(1 - math.exp(-rho))
    game = games.make("coordination")  # one state: the kernel row is (1,)
    env = NoisyTabularEnv(TabularEnv(game, episode_length=1000), rho_int=1.5, seed=0)
    env.reset(seed=2)
    changed = sum(env.step([0, 0]).info["executed_actions"] != (0, 0) for _ in range(1000))
    w = noise_weight(1.5)
    expected = 1 - (1 - w) ** 2  # either agent's action replaced by the other action
    assert abs(changed / 1000 - expected) < 0.05
    two = NoisyTabularEnv(TabularEnv(games.make("two_state")), rho_env=0.5)
    two.reset(seed=0)
    row = two.transition_row([0, 0])
    nominal = two.env.transition_row([0, 0])
    np.testing.assert_allclose(row, (1 - noise_weight(0.5)) * nominal + noise_weight(0.5) / 2)
