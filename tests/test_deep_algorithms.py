"""Smoke tests of every algorithm on every environment family (tabular, MPE continuous and discrete, Multiwalker,
MuJoCo) with a tiny budget: finite losses, shapes, perturbations inside their sets, a checkpoint round trip and
determinism under a seed."""

from __future__ import annotations

import dataclasses
import io
import math
from typing import Any

import numpy as np
import pytest
import torch

from deep.adversary import kl_ball_tilt
from deep.algorithms import ALGORITHMS, LEARNERS, config_for, make_learner
from deep.are_ac import AREAC
from deep.common import from_plain, to_plain
from deep.config import RobustConfig
from deep.envs.registry import make_env
from deep.learner import MultiAgentLearner
from deep.rmaddpg import RMADDPG
from deep.train import run_episode

torch.set_num_threads(1)

FAMILIES: dict[str, dict[str, Any]] = {
    "tabular": {"name": "tabular:two_state"},
    "mpe": {"name": "simple_spread"},
    "mpe_discrete": {"name": "simple_spread", "discrete": True},
    "multiwalker": {"name": "multiwalker"},
    "mujoco": {"name": "halfcheetah_2x3"},
}
TINY = {"batch_size": 16, "learning_starts": 16, "update_every": 6, "buffer_size": 500, "action_samples": 2}
RHO = 0.5


def _env(family: str, noise: str | None = "mid") -> Any:
    kw = FAMILIES[family]
    return make_env(kw["name"], noise=noise, seed=0, discrete=kw.get("discrete"), episode_length=12)


def _learner(algo: str, env: Any, seed: int = 0) -> MultiAgentLearner:
    cls = LEARNERS[algo]
    overrides = {**cls.config_class._tiny_overrides(), **TINY}
    if issubclass(cls.config_class, RobustConfig):
        overrides |= {"rho_int": RHO, "rho_env": RHO}
    learner = make_learner(algo, env.spec, overrides, seed=seed)
    learner.set_physical_scale(getattr(env, "noise_scale", None))
    return learner


def _train(learner: MultiAgentLearner, env: Any, episodes: int = 3) -> list[dict[str, float]]:
    rounds: list[dict[str, float]] = []
    for ep in range(episodes):
        learner.begin_episode(ep)
        rounds += run_episode(env, learner, seed=100 + ep, explore=True)[2]
    return rounds


def _check_sets(learner: MultiAgentLearner, env: Any) -> None:
    """Every perturbation nature can produce at a replayed batch is inside its set (measured against ρ)."""
    batch = learner.tensor_batch(learner.buffer.sample(16, np.random.default_rng(1)))
    tol = 1e-5
    if isinstance(learner, AREAC):
        d = learner.set_divergences(batch)
        for source in ("interaction", "environment"):
            if f"sets/{source}_kl" in d:
                assert d[f"sets/{source}_kl"] <= d[f"sets/{source}_radius"] + tol, d
        assert any(k.endswith("_kl") for k in d)
    if isinstance(learner, RMADDPG):
        with torch.no_grad():
            raw = learner.environment_raw(batch.state, batch.flat, batch.delta[:, :0])
            assert float(learner.reward_shift(raw).abs().max()) < learner.config.reward_radius + 1e-7
            if learner.finite:
                p = learner.next_state_tilt(raw, batch.row).double()
                r = batch.row.double().unsqueeze(0)
                kl = torch.where(p > 0, p * (p.clamp_min(1e-300).log() - r.clamp_min(1e-300).log()), 0 * p)
                assert float(kl.sum(-1).max()) <= RHO + tol
            else:
                shift = learner.state_shift(raw, batch.state, batch.flat)
                assert learner.dynamics is not None
                sig = learner.dynamics.std(batch.state, batch.flat)
                assert float((0.5 * (shift / sig) ** 2).sum(-1).max()) <= RHO + tol
    # the rollout-time perturbations of the active nature
    if learner.nature is not None or isinstance(learner, AREAC):
        obs = env.reset(seed=5)
        state = env.state()
        d = learner.act(obs, state, explore=True, transition_row=getattr(env, "transition_row", None))
        if d.physical_delta is not None:
            scale = np.asarray(env.noise_scale)
            assert 0.5 * float(np.sum((d.physical_delta / scale) ** 2)) <= RHO + tol
        if d.next_state_distribution is not None:
            row = env.transition_row(d.actions)
            p = d.next_state_distribution
            kl = float(np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1) / np.where(row > 0, row, 1)), 0)))
            assert abs(p.sum() - 1) < 1e-9 and kl <= RHO + tol


@pytest.mark.parametrize("family", list(FAMILIES))
@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_smoke(algo: str, family: str) -> None:
    env = _env(family)
    try:
        learner = _learner(algo, env)
        rounds = _train(learner, env)
        assert rounds, "no update ran"
        metrics = rounds[-1]
        assert all(math.isfinite(v) for v in metrics.values()), metrics
        for i in range(env.spec.n_agents):
            assert f"losses/critic_{i}" in metrics and f"losses/actor_{i}" in metrics
        if isinstance(learner, AREAC):
            assert "entropy/environment" in metrics and "entropy/interaction" in metrics
        # shapes of a decision, valid for the environment
        obs = env.reset(seed=9)
        d = learner.act(obs, env.state(), explore=False)
        assert d.encoded.shape == (learner.n, learner.act_max) and len(d.actions) == learner.n
        env.step(d.actions)
        _check_sets(learner, env)
        # checkpoint round trip: a fresh learner loaded from the state continues identically
        buf = io.BytesIO()
        torch.save(to_plain(learner.state_dict()), buf)
        buf.seek(0)
        twin = _learner(algo, env, seed=0)
        twin.load_state_dict(from_plain(torch.load(buf, weights_only=True)))
        a = learner.update()
        b = twin.update()
        assert a == b
        with pytest.raises(ValueError, match="checkpoint"):
            make_learner("maddpg" if algo != "maddpg" else "m3ddpg", env.spec, seed=0).load_state_dict(
                learner.state_dict()
            )
    finally:
        env.close()


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_same_seed_same_metrics_tabular(algo: str) -> None:
    runs = []
    for _ in range(2):
        env = _env("tabular")
        runs.append(_train(_learner(algo, env, seed=7), env, episodes=3))
    assert runs[0] == runs[1]
    env = _env("tabular")
    assert _train(_learner(algo, env, seed=8), env, episodes=3) != runs[0]


@pytest.mark.parametrize("family", ["mpe", "mujoco"])
def test_same_seed_same_metrics_continuous(family: str) -> None:
    runs = []
    for _ in range(2):
        env = _env(family)
        runs.append(_train(_learner("are_ac", env, seed=3), env, episodes=2))
        env.close()
    assert runs[0] == runs[1]


def test_batched_and_loop_learners_agree() -> None:
    """The per-agent-loop networks compute what the batched ones do (same initial weights, same first update)."""
    env = _env("mpe", noise=None)
    out = []
    for batched in (True, False):
        cls = LEARNERS["maddpg"]
        cfg = dataclasses.replace(cls.config_class.tiny(), **TINY, batched=batched)
        learner = make_learner("maddpg", env.spec, cfg, seed=2)
        out.append(_train(learner, env, episodes=2)[0])
    for k in out[0]:
        assert out[0][k] == pytest.approx(out[1][k], rel=1e-4, abs=1e-6), k
    env.close()


def test_registry_and_variants() -> None:
    assert ALGORITHMS == {"are_ac", "maddpg", "m3ddpg", "rmaddpg", "gum", "eom", "iom"}
    assert config_for("gum").joint_adversary and not config_for("eom").interaction
    assert not config_for("iom").environment
    parsed = config_for("are_ac", {"critic_hidden": "64,32", "rho_int": "1.5", "adversary_critic": "false"})
    assert parsed.critic_hidden == (64, 32) and parsed.rho_int == 1.5 and not parsed.adversary_critic
    with pytest.raises(ValueError, match="unknown algorithm"):
        config_for("ddpg")
    with pytest.raises(ValueError, match="unknown config field"):
        config_for("maddpg", {"rho_int": 0.1})
    with pytest.raises(ValueError, match="integer"):
        config_for("maddpg", {"batch_size": "big"})
    with pytest.raises(ValueError, match="requires"):
        env = _env("tabular")
        make_learner("gum", env.spec, config_for("are_ac"))
    with pytest.raises(ValueError, match="ill-posed"):
        make_learner("are_ac", _env("mujoco", noise=None).spec, {"family": "entropy"})
    with pytest.raises(ValueError, match="gamma"):
        config_for("maddpg", {"gamma": 1.0})


@pytest.mark.parametrize("structure", ["rectangular", "sequential"])
def test_exact_adversary_on_a_finite_game_is_the_inner_solver(structure: str) -> None:
    """With adversary_solver='exact' nature's interaction perturbation is are_ref.worst_case's minimiser: no learned
    perturbation in the same set does better for the critic it answers — the robust critic (rectangular) or the
    nominal critic Q_nom (sequential, Eq. 9–10)."""
    env = _env("tabular", noise=None)
    learner = make_learner("are_ac", env.spec, {**LEARNERS["are_ac"].config_class._tiny_overrides(), **TINY,
                                                "adversary_solver": "exact", "structure": structure}, seed=0)
    assert (learner.nominal_critic is not None) == (structure == "sequential")
    _train(learner, env, episodes=2)
    x, obs = learner.finite_states()
    play = learner.nominal_play(learner.actor, obs)
    log_q, _ = learner.interaction_perturbation(x, play, obs)
    answered = learner.interaction_critic(learner.critic)
    assert (answered is learner.critic) == (structure == "rectangular")
    with torch.no_grad():
        qbar = torch.einsum("nma,nmao->nmo", play.actions, learner.q_table(answered, x))
        exact = (log_q.exp() * qbar).sum(-1)
        nominal = (play.log_nominal.exp() * qbar).sum(-1)
        gen = torch.Generator().manual_seed(0)
        for _ in range(20):
            scores = torch.randn(log_q.shape, generator=gen)
            tilt = kl_ball_tilt(play.log_nominal, scores, RHO).exp()
            assert torch.all((tilt * qbar).sum(-1) >= exact - 1e-5)
    assert torch.all(exact <= nominal + 1e-6)


def test_policy_average_is_the_moving_average_of_the_iterates() -> None:
    """Property: with policy_average τ̄ the averaged tabular policy is π̄_k = (1 − τ̄) π̄_{k−1} + τ̄ π_k over the
    policies after each update round (π̄_1 = π_1), recomputed here from the actor alone; it survives a checkpoint
    round trip, and asking for it without averaging is an error."""
    env = _env("tabular", noise=None)
    rate = 0.3
    overrides = {**LEARNERS["are_ac"].config_class._tiny_overrides(), **TINY, "policy_average": rate,
                 "rho_int": RHO, "rho_env": RHO}
    learner = make_learner("are_ac", env.spec, overrides, seed=0)
    with pytest.raises(ValueError, match="no average"):
        learner.tabular_policy(env, averaged=True)
    mine: list[np.ndarray] | None = None
    rounds = 0
    for ep in range(4):
        learner.begin_episode(ep)
        obs = env.reset(seed=ep)
        done = False
        while not done:
            state = env.state()
            decision = learner.act(obs, state, explore=True, transition_row=env.transition_row)
            result = env.step(decision.actions, next_state_distribution=decision.next_state_distribution)
            learner.store(obs, state, decision, result, env.state())
            if learner.maybe_update() is not None:
                rounds += 1
                pol = learner.tabular_policy(env)
                mine = pol if mine is None else [(1 - rate) * m + rate * p for m, p in zip(mine, pol, strict=True)]
            obs, done = result.obs, result.terminated or result.truncated
    assert rounds >= 2 and mine is not None
    avg = learner.tabular_policy(env, averaged=True)
    for a, m in zip(avg, mine, strict=True):
        np.testing.assert_allclose(a, m, atol=1e-12)
    assert not all(np.allclose(a, p) for a, p in zip(avg, learner.tabular_policy(env), strict=True))
    twin = make_learner("are_ac", env.spec, overrides, seed=1)
    buf = io.BytesIO()
    torch.save(to_plain(learner.state_dict()), buf)
    buf.seek(0)
    twin.load_state_dict(from_plain(torch.load(buf, weights_only=True)))
    for a, b in zip(twin.tabular_policy(env, averaged=True), avg, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="policy_average"):
        config_for("maddpg", {"policy_average": 0.0})
    with pytest.raises(ValueError, match="actor_lr_decay"):
        config_for("maddpg", {"actor_lr_decay": -1.0})
    with pytest.raises(ValueError, match="score_penalty"):
        config_for("are_ac", {"score_penalty": -1.0})


def test_actor_lr_decay_is_the_robbins_monro_schedule() -> None:
    """Property: with actor_lr_decay K the actor's step in update round k (0-based) is actor_lr / (1 + k / K); the
    other optimisers keep their rates."""
    env = _env("tabular", noise=None)
    overrides = {**LEARNERS["maddpg"].config_class._tiny_overrides(), **TINY, "actor_lr": 1e-3,
                 "actor_lr_decay": 4.0}
    learner = make_learner("maddpg", env.spec, overrides, seed=0)
    seen: list[float] = []
    round_ = learner._update_round

    def spy(batch: Any) -> dict[str, float]:
        seen.append(learner.optimisers["actor"].param_groups[0]["lr"])
        assert learner.optimisers["critic"].param_groups[0]["lr"] == learner.config.critic_lr
        return round_(batch)

    learner._update_round = spy  # type: ignore[method-assign]
    _train(learner, env, episodes=4)
    assert len(seen) >= 3
    np.testing.assert_allclose(seen, [1e-3 / (1 + k / 4.0) for k in range(len(seen))], rtol=1e-12)
