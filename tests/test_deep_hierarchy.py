"""ARE-AC learns against the paper's hierarchy (Eq. 9–10, the ``sequential`` structure) and GUM the max-of-both
(``rectangular``) — issue 12. On :func:`deep.crossval.settings.gamble`, where the two fixed points differ by half
the reward scale, each learner's value lands on its own structure's exact value (:mod:`tabular`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from are_ref import UncertaintySpec
from deep.algorithms import config_for, make_learner
from deep.are_ac import AREAC, AREACConfig
from deep.crossval.checks import check_adversaries, hierarchy_values
from deep.crossval.settings import HIERARCHY_GAME, gamble, make_game, reward_range
from deep.envs.registry import make_env
from deep.train import run_episode

torch.set_num_threads(1)


def test_are_ac_learns_the_sequential_value_and_gum_the_rectangular_one() -> None:
    game = gamble()
    policy = [np.full((game.n_states, c), 1.0 / c) for c in game.action_counts]
    rec = hierarchy_values(game, policy, rho=0.5, steps=60, inner=15)
    span = reward_range(game)
    assert rec.gap > 0.25 * span  # the two fixed points differ: the hierarchy is less conservative
    assert abs(rec.are_ac - rec.v_sequential) < abs(rec.are_ac - rec.v_rectangular)
    assert abs(rec.gum - rec.v_rectangular) < abs(rec.gum - rec.v_sequential)
    assert abs(rec.are_ac - rec.v_sequential) < 0.02 * span
    assert abs(rec.gum - rec.v_rectangular) < 0.02 * span


def test_the_sequential_interaction_adversary_answers_the_nominal_table() -> None:
    """Check 1 under ``sequential``: with a nominal table that ranks the others' actions the other way round, the
    learned interaction adversary reaches the exact first stage against it (and the rectangular one against the
    robust table)."""
    game = make_game("coordination")
    rng = np.random.default_rng(3)
    q = rng.uniform(-1, 1, size=np.shape(game.rewards))
    policy = [np.full((1, c), 1.0 / c) for c in game.action_counts]
    for structure in ("sequential", "rectangular"):
        res = check_adversaries(game, q, policy, family="kl", rho=0.3, steps=300, structure=structure, q_nominal=-q)
        assert res.passed, (structure, res.detail)


def test_structure_comes_from_the_core_spec() -> None:
    env = make_env("tabular:two_state", noise=None, seed=0)
    are = make_learner("are_ac", env.spec, {"rho_int": 0.2, "rho_env": 0.3}, seed=0)
    assert isinstance(are, AREAC)
    assert are.uncertainty == UncertaintySpec(family="kl", rho_int=0.2, rho_env=0.3, structure="sequential")
    assert are.hierarchical and are.nominal_critic is not None
    assert are.interaction_critic(are.adv_critic) is are.nominal_critic
    assert are.interaction_critic(are.critic_target) is are.nominal_critic_target
    gum = make_learner("gum", env.spec, seed=0)
    assert isinstance(gum, AREAC) and gum.uncertainty.structure == "rectangular" and gum.nominal_critic is None
    rect = make_learner("are_ac", env.spec, {"structure": "rectangular"}, seed=0)
    assert isinstance(rect, AREAC) and rect.nominal_critic is None
    assert rect.interaction_critic(rect.adv_critic) is rect.adv_critic
    for one_source in ("eom", "iom"):  # with one source the structures coincide: no nominal critic
        learner = make_learner(one_source, env.spec, seed=0)
        assert isinstance(learner, AREAC) and not learner.hierarchical and learner.nominal_critic is None
    with pytest.raises(ValueError, match="rectangular"):
        config_for("gum", {"structure": "sequential"})
    with pytest.raises(ValueError, match="pooled"):
        AREACConfig(structure="pooled")
    assert "nominal_critic" in are.networks() and "nominal_critic" in are.optimisers


def test_the_simulators_record_the_nominal_next_state_before_the_push() -> None:
    """The nominal critic learns from the state ``step`` reached, before the environment adversary's push; with
    injected noise (NoisyEnv) the nominal state is the one after the noise (the environment the agents train in)."""
    env = make_env("simple_spread", noise=None, seed=0, episode_length=10)
    learner = make_learner("are_ac", env.spec, {**AREACConfig._tiny_overrides(), "learning_starts": 1000}, seed=0)
    learner.set_physical_scale(getattr(env, "noise_scale", None))
    for ep in range(3):
        learner.begin_episode(ep)
        run_episode(env, learner, seed=ep, explore=True)
    data = learner.buffer.all()
    pushed = data.push_agent >= 0
    assert pushed.all()  # every step of a training episode is pushed by the active nature
    assert np.all(np.abs(data.nominal_next - data.next_state).max(axis=1) > 0)
    assert sorted(set(data.push_agent.astype(int).tolist())) == [0, 1, 2]
    # the next state of one step is the state of the next one: the push is inside the stored transition
    assert np.allclose(data.state[1:10], data.next_state[:9])
    noisy = make_env("simple_spread", noise="mid", seed=0, episode_length=5)
    noisy.reset(seed=0)
    result = noisy.step([np.full(5, 0.5, dtype=np.float32)] * 3)
    assert np.allclose(result.info["nominal_next_state"], noisy.state())
    assert result.info["env_delta"] is not None


def test_the_hierarchy_game_is_in_the_suite() -> None:
    assert make_game(HIERARCHY_GAME).name == HIERARCHY_GAME
    assert make_game(HIERARCHY_GAME, gamma=0.9).gamma == 0.9


def test_a_core_spec_configures_the_robust_learners() -> None:
    from deep.algorithms import spec_overrides

    env = make_env("tabular:two_state", noise=None, seed=0)
    spec = UncertaintySpec(family="entropy", rho_int=0.2, rho_env=0.4, structure="rectangular")
    learner = make_learner("are_ac", env.spec, spec_overrides("are_ac", spec), seed=0)
    assert isinstance(learner, AREAC) and learner.uncertainty == spec
    eom = make_learner("eom", env.spec, spec_overrides("eom", UncertaintySpec(rho_env=0.3)), seed=0)
    assert isinstance(eom, AREAC) and eom.uncertainty.rho_int is None and eom.uncertainty.rho_env == 0.3
    with pytest.raises(ValueError, match="gum"):
        spec_overrides("gum", UncertaintySpec(rho_int=0.1, rho_env=0.1, structure="sequential"))
    with pytest.raises(ValueError, match="nature"):
        spec_overrides("maddpg", spec)
    with pytest.raises(ValueError, match="perturb_own"):
        spec_overrides("are_ac", UncertaintySpec(rho_int=0.1, perturb_own=True))
    with pytest.raises(ValueError, match="pooled"):
        make_learner("are_ac", env.spec, spec_overrides("are_ac", UncertaintySpec(rho_int=0.1, rho_env=0.1,
                                                                                  structure="pooled")))
    rm = make_learner("rmaddpg", env.spec, spec_overrides("rmaddpg", UncertaintySpec(rho_env=0.2)), seed=0)
    assert rm.rho_env == 0.2 and rm.rho_int is None
