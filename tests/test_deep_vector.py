"""Vectorised rollouts (issue 14): ``deep.envs.vector.VectorEnv``, the learner's ``act_batch``/``store_batch`` and
the update schedule counted in environment steps, ``TrainConfig.num_envs`` / ``are-ref train --num-envs``.

- K copies, each seeded by the episode rule, reproduce K single environments step for step (auto-reset included,
  with early termination on Multiwalker and the physical push followed by ``observe()``);
- K = 1 through the vectorised loop gives exactly the rows, evaluations and parameters of the loop before it (the
  golden: that loop, written out here over ``run_episode``), and ``act_batch`` at K = 1 is ``act`` bit for bit;
- with K > 1 every copy gets the decision ``act`` gives it alone (deterministic parts), and the batched physical
  pushes are the per-copy ones;
- the update rounds per environment step are the same for K = 1, 4, 64; K = 4 learns a tabular game; every
  environment of the registry trains with K = 3; resume with K > 1 is exact; a bad K exits 2.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from are_ref import games
from deep.algorithms import make_learner
from deep.cli import add_train_parser
from deep.common import load_checkpoint, seed_everything
from deep.envs.base import MultiAgentEnv
from deep.envs.registry import ENV_NAMES, make_env
from deep.envs.vector import VectorEnv, episode_seed, make_vector_env
from deep.learner import MultiAgentLearner
from deep.sweep.runfns import make_train_config, train_run
from deep.train import (
    TrainConfig,
    _averaged,
    _episode_seed,
    evaluate,
    load_learner,
    make_env_for,
    make_learner_for,
    run_episode,
    train,
)

torch.set_num_threads(1)

FAST = {"learning_starts": 64, "batch_size": 32, "update_every": 10}


def _random_action(env: MultiAgentEnv, rng: np.random.Generator) -> list[Any]:
    spec = env.spec
    if spec.discrete:
        return [int(rng.integers(d)) for d in spec.action_dims]
    return [rng.uniform(spec.action_low, spec.action_high, size=d).astype(np.float32) for d in spec.action_dims]


def _push(env: MultiAgentEnv, rng: np.random.Generator) -> np.ndarray | None:
    nd = env.spec.noise_dim
    return None if nd == 0 else 0.01 * rng.standard_normal(nd)


# ---------------------------------------------------------------------------------------------------------------
# the vector environment


@pytest.mark.parametrize("name, noise, length", [("simple_spread", "mid", 12), ("tabular:two_state", "mid", 12),
                                                 ("multiwalker", None, 150)])
def test_copies_reproduce_single_runs(name: str, noise: str | None, length: int) -> None:
    """Copy c of K = 3 runs episodes c, c + 3, … (seeded episode_seed(seed, e)) exactly as one environment does;
    on Multiwalker random torques make walkers fall, so copies end episodes at different steps."""
    seed, k, stop = 5, 3, 7
    vec = make_vector_env(lambda _c: make_env(name, noise=noise, seed=seed, episode_length=length), k, seed=seed)
    try:
        obs = vec.reset(0, stop)
        assert obs.shape == (k, vec.spec.n_agents, vec.obs_max) and obs.dtype == np.float32
        assert list(vec.episode) == [0, 1, 2]
        gens = {int(e): np.random.default_rng(100 + int(e)) for e in vec.episode}
        got: dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {int(e): [] for e in vec.episode}
        first: dict[int, np.ndarray] = {int(e): obs[c].copy() for c, e in enumerate(vec.episode)}
        while not vec.done:
            eps = vec.episode.copy()
            actions: list[list[Any] | None] = [None] * k
            pushes: list[np.ndarray | None] = [None] * k
            for c in np.flatnonzero(eps >= 0):
                actions[c] = _random_action(vec.envs[c], gens[int(eps[c])])
                pushes[c] = _push(vec.envs[c], gens[int(eps[c])])
            step = vec.step(actions, physical_deltas=pushes)
            for c in np.flatnonzero(eps >= 0):
                result = step.results[c]
                assert result is not None
                got[int(eps[c])].append((vec.pad(result.obs), step.rewards[c].copy(), step.next_states[c].copy()))
                if step.ended[c]:
                    assert step.ended_episode[c] == eps[c]
                    nxt = int(eps[c]) + k
                    if nxt < stop:  # auto-reset to the copy's next episode
                        assert vec.episode[c] == nxt
                        gens[nxt] = np.random.default_rng(100 + nxt)
                        got[nxt] = []
                        first[nxt] = step.obs[c].copy()
                    else:
                        assert vec.episode[c] == -1 and not step.obs[c].any()
        assert sorted(got) == list(range(stop))
        single = make_env(name, noise=noise, seed=seed, episode_length=length)
        try:
            lengths = set()
            for e in range(stop):
                rng = np.random.default_rng(100 + e)
                o = vec.pad(single.reset(seed=episode_seed(seed, e)))
                np.testing.assert_array_equal(o, first[e])
                for t, (obs_e, rew_e, state_e) in enumerate(got[e]):
                    result = single.step(_random_action(single, rng))
                    delta = _push(single, rng)
                    if delta is not None:
                        single.perturb_physical_state(delta)
                        result = dataclasses.replace(result, obs=list(single.observe()))  # type: ignore[attr-defined]
                    np.testing.assert_array_equal(vec.pad(result.obs), obs_e, err_msg=f"episode {e} step {t}")
                    np.testing.assert_array_equal(np.asarray(result.rewards), rew_e)
                    np.testing.assert_array_equal(np.asarray(single.state(), dtype=np.float32), state_e)
                    assert (result.terminated or result.truncated) == (t == len(got[e]) - 1)
                lengths.add(len(got[e]))
            if name == "multiwalker":
                assert len(lengths) > 1 and min(lengths) < length  # early terminations: copies out of step
            else:
                assert lengths == {length}  # truncated at episode_length, all copies in step
        finally:
            single.close()
    finally:
        vec.close()


def test_vector_env_refuses_bad_input() -> None:
    a = make_env("tabular:coordination")
    b = make_env("tabular:two_state")
    with pytest.raises(ValueError, match="another spec"):
        VectorEnv([a, b])
    with pytest.raises(ValueError, match="at least one"):
        VectorEnv([])
    vec = VectorEnv([a, make_env("tabular:coordination")], seed=1)
    with pytest.raises(RuntimeError, match="idle"):
        vec.step([[0, 0], [0, 0]])
    with pytest.raises(ValueError, match="greater than first"):
        vec.reset(3, 3)
    vec.reset(0, 1)  # one episode for two copies: copy 1 idles
    assert list(vec.episode) == [0, -1]
    with pytest.raises(ValueError, match="one joint action per copy"):
        vec.step([[0, 0]])
    with pytest.raises(ValueError, match="num_envs"):
        make_vector_env(lambda _c: make_env("tabular:coordination"), 0, seed=0)


# ---------------------------------------------------------------------------------------------------------------
# the learner: act_batch and the batched natures


def _decisions_equal(a: Any, b: Any) -> None:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "actions":
            for u, v in zip(x, y, strict=True):
                np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
        elif x is None or y is None:
            assert x is None and y is None, f.name
        else:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=f.name)


@pytest.mark.parametrize("env_name, algo, noise", [("tabular:coordination", "are_ac", "mid"),
                                                   ("simple_spread", "are_ac", "mid"),
                                                   ("simple_tag", "m3ddpg", "low")])
def test_act_batch_at_k1_is_act(env_name: str, algo: str, noise: str) -> None:
    """Two identical learners on one trajectory: act and act_batch (K = 1) decide bit for bit the same, natures on."""
    discrete = True if env_name == "simple_tag" else None
    cfg = TrainConfig(env=env_name, algo=algo, noise=noise, preset="tiny", discrete=discrete, config=FAST,
                      out="unused")
    env = make_env_for(cfg, noise=noise, seed=3)
    one, two = make_learner_for(cfg, env), make_learner_for(cfg, env)
    vec = VectorEnv([env], seed=3)
    try:
        row_fn = getattr(env, "transition_row", None)
        for ep in range(2):
            one.begin_episode(ep)
            two.begin_episode(ep)
            obs = env.reset(seed=ep)
            while True:
                state = env.state()
                d1 = one.act(obs, state, explore=True, transition_row=row_fn)
                (d2,) = two.act_batch(vec.pad(obs)[None], state[None], natures=[ep], explore=True,
                                      transition_rows=[row_fn])
                _decisions_equal(d1, d2)
                if d1.next_state_distribution is not None:
                    result = env.step(d1.actions, next_state_distribution=d1.next_state_distribution)  # type: ignore[call-arg]
                else:
                    result = env.step(d1.actions)
                if d1.physical_delta is not None:
                    env.perturb_physical_state(d1.physical_delta)
                    result = dataclasses.replace(result, obs=list(env.observe()))  # type: ignore[attr-defined]
                one.store(obs, state, d1, result, env.state())
                two.store_batch(vec.pad(obs)[None], state[None], [d2], [result], env.state()[None])
                for learner in (one, two):
                    learner.maybe_update()
                obs = result.obs
                if result.terminated or result.truncated:
                    break
        assert one.updates > 0 and one.updates == two.updates
        for (name, p), (_, q) in zip(one.actor.named_parameters(), two.actor.named_parameters(), strict=True):
            assert torch.equal(p, q), name
    finally:
        env.close()


def _learner(env_name: str, algo: str, noise: str = "mid") -> tuple[MultiAgentLearner, VectorEnv]:
    cfg = TrainConfig(env=env_name, algo=algo, noise=noise, preset="tiny", config=FAST, out="unused")
    vec = make_vector_env(lambda _c: make_env_for(cfg, noise=noise, seed=1), 4, seed=1)
    return make_learner_for(cfg, vec.envs[0]), vec


@pytest.mark.parametrize("env_name, algo", [("simple_adversary", "are_ac"), ("tabular:two_state", "rmaddpg"),
                                            ("halfcheetah_2x3", "m3ddpg")])
def test_act_batch_gives_each_copy_its_own_decision(env_name: str, algo: str) -> None:
    """Without exploration (evaluation: the policies alone) copy c's decision is act's on copy c's observation."""
    learner, vec = _learner(env_name, algo)
    try:
        obs = vec.reset(0, 4)
        states = vec.states
        batch = learner.act_batch(obs, states, explore=False, rng=np.random.default_rng(0))
        for c in range(4):
            per_agent = [obs[c, i, : d] for i, d in enumerate(vec.obs_dims)]
            alone = learner.act(per_agent, states[c], explore=False, rng=np.random.default_rng(0))
            if learner.discrete:  # the sampled actions use other draws; the distributions are the policy's
                with torch.no_grad():
                    probs = learner.nominal_play(learner.actor, learner._obs_tensor(per_agent)).actions[:, 0]
                np.testing.assert_allclose(batch[c].behaviour_dist, alone.behaviour_dist, atol=1e-6)
                np.testing.assert_allclose(batch[c].behaviour_dist, probs.double().numpy(), atol=1e-6)
            else:
                np.testing.assert_allclose(batch[c].encoded, alone.encoded, atol=1e-6)
    finally:
        vec.close()


def test_batched_pushes_are_the_per_copy_pushes() -> None:
    """ARE-AC on simple_spread: the K = 4 physical pushes of one act_batch (one pass of nature's environment head)
    are those of four per-copy _rollout_environment calls drawing from the same stream."""
    learner, vec = _learner("simple_spread", "are_ac")
    try:
        obs = vec.reset(0, 4)
        ks = np.array([0, 1, 2, 0])
        state_t = learner._tensor(vec.states)
        flat = torch.rand(4, learner.F, generator=torch.Generator().manual_seed(0))
        delta_t = torch.zeros(learner.n, 4, learner.delta_dim)
        actions: list[list[Any]] = [[] for _ in range(4)]
        with torch.no_grad():
            batch = learner._rollout_environments(ks, state_t, flat, delta_t, actions, [None] * 4,
                                                  np.random.default_rng(9))
            rng = np.random.default_rng(9)
            single = [learner._rollout_environment(int(ks[c]), state_t[c : c + 1], flat[c : c + 1],
                                                   delta_t[:, c : c + 1], actions[c], None, rng) for c in range(4)]
        assert obs.shape[0] == 4
        for b, s in zip(batch, single, strict=True):
            for name in ("push_mean", "push", "physical_delta"):
                x, y = getattr(b, name), getattr(s, name)
                assert x is not None and y is not None, name
                np.testing.assert_allclose(x, y, atol=1e-6, err_msg=name)
        assert len({tuple(np.round(np.asarray(b.push), 6)) for b in batch}) == 4  # four different samples
        decisions = learner.act_batch(obs, vec.states, natures=[0, 1, 2, 3], explore=True)
        assert [d.push_agent for d in decisions] == [0, 1, 2, 0]  # copy c's active nature is episode mod N
    finally:
        vec.close()


# ---------------------------------------------------------------------------------------------------------------
# training


def _old_loop(cfg: TrainConfig) -> tuple[list[dict[str, float]], dict[str, float], MultiAgentLearner]:
    """The golden: deep.train's loop before vectorised rollouts, episode by episode through run_episode."""
    seed_everything(cfg.seed)
    env = make_env_for(cfg, noise=cfg.noise if cfg.train_noise else None, seed=cfg.seed)
    eval_env = make_env_for(cfg, noise=cfg.noise, seed=cfg.seed + 1)
    try:
        learner = make_learner_for(cfg, env)
        rows: list[dict[str, float]] = []
        for ep in range(cfg.episodes):
            learner.begin_episode(ep)
            ret, length, rounds = run_episode(env, learner, seed=_episode_seed(cfg.seed, ep), explore=True)
            row: dict[str, float] = {"episode": ep + 1, "global_step": learner.steps,
                                     "charts/episodic_return": float(ret.mean()), "charts/episode_length": length}
            row |= {f"charts/episodic_return_{i}": float(v) for i, v in enumerate(ret)}
            row |= _averaged(rounds)
            if cfg.eval_every and (ep + 1) % cfg.eval_every == 0:
                row |= evaluate(learner, eval_env, cfg.eval_episodes, cfg.seed)
            rows.append(row)
        return rows, evaluate(learner, eval_env, cfg.eval_episodes, cfg.seed), learner
    finally:
        env.close()
        eval_env.close()


@pytest.mark.parametrize("env_name, algo, discrete", [("tabular:coordination", "are_ac", None),
                                                      ("simple_spread", "are_ac", None),
                                                      ("simple_push", "maddpg", True)])
def test_k1_reproduces_the_unvectorised_loop(tmp_path: Path, env_name: str, algo: str, discrete: bool | None) -> None:
    cfg = TrainConfig(env=env_name, algo=algo, noise="mid", seed=7, episodes=5, eval_every=2, eval_episodes=2,
                      checkpoint_every=3, preset="tiny", config=FAST, discrete=discrete, tensorboard=False,
                      progress=False, out=str(tmp_path / "run"), num_envs=1)
    result = train(cfg)
    rows, final, golden = _old_loop(cfg)
    assert result.metrics == rows
    assert result.final_eval == final
    learner, _ = load_learner(tmp_path / "run")
    assert learner.steps == golden.steps == 250 and learner.updates == golden.updates > 0
    for name, net in golden.networks().items():
        for (pname, p), q in zip(net.state_dict().items(), learner.networks()[name].state_dict().values(),
                                 strict=True):
            assert torch.equal(p, q), f"{name}.{pname}"


def test_updates_due_counts_environment_steps() -> None:
    """The rule: a round for every step count t (multiple of update_every) crossed, once the buffer is ready."""
    learner = make_learner("maddpg", make_env("tabular:coordination").spec,
                           {"update_every": 50, "learning_starts": 100, "batch_size": 32}, seed=0)
    for k in (1, 4, 50, 64, 130):
        total, per_iteration = 0, []
        for j in range(6400 // k):
            learner.steps = (j + 1) * k
            per_iteration.append(learner.updates_due(j * k, j * k))
            total += per_iteration[-1]
        # multiples of 50 in (0, T] from 100 on
        steps = (6400 // k) * k
        assert total == len([t for t in range(100, steps + 1, 50)]), k
        if k <= 50:
            assert max(per_iteration) == 1  # a round every 50/K iterations
        else:
            assert set(per_iteration[2:]) <= {k // 50, k // 50 + 1}  # K/50 rounds per iteration, on average
    learner.steps = 10
    assert learner.updates_due(9, 9) == 0  # not a multiple
    learner.steps = 100
    assert learner.updates_due(99, 99) == 1 and learner.updates_due(99, 50) == 0  # not ready: 51 < 100 stored


@pytest.mark.parametrize("k", [1, 4, 64])
def test_update_schedule_is_the_same_for_every_k(tmp_path: Path, k: int) -> None:
    """64 episodes of 50 steps (3 200 environment steps): with update_every = 50 and 128 warm-up steps every K
    gives the same update rounds, 62, i.e. Table 2's one round per 50 environment steps."""
    cfg = TrainConfig(env="tabular:coordination", algo="maddpg", noise="none", episodes=64, eval_every=0,
                      eval_episodes=1, checkpoint_every=64, preset="tiny", tensorboard=False, progress=False,
                      config={"update_every": 50, "learning_starts": 128, "batch_size": 32}, num_envs=k,
                      out=str(tmp_path / "run"))
    result = train(cfg)
    assert result.steps == 3200 and len(result.metrics) == 64
    counters = load_checkpoint(tmp_path / "run" / "checkpoint.pt")["learner"]["counters"]
    assert counters["steps"] == 3200
    assert counters["updates"] == len(range(150, 3201, 50)) == 62


def test_k4_learns_a_tabular_game(tmp_path: Path) -> None:
    """MADDPG with K = 4 on the coordination game: the return rises and the learned policy is an equilibrium."""
    cfg = TrainConfig(env="tabular:coordination", algo="maddpg", noise="none", seed=0, episodes=40, eval_every=0,
                      eval_episodes=4, checkpoint_every=40, preset="tiny", tensorboard=False, progress=False,
                      config={"actor_lr": 1e-2, "critic_lr": 1e-3}, num_envs=4, out=str(tmp_path / "run"))
    init = make_learner_for(cfg, make_env("tabular:coordination"))
    result = train(cfg)
    returns = [r["charts/episodic_return"] for r in result.metrics]
    assert np.mean(returns[-8:]) > np.mean(returns[:8]) + 0.3
    learner, _ = load_learner(tmp_path / "run")
    with torch.no_grad():
        moved = max(float((p - q).abs().max()) for p, q in zip(learner.actor.parameters(), init.actor.parameters(),
                                                                  strict=True))
    assert moved > 0.1
    policy = learner.tabular_policy(make_env("tabular:coordination"))
    game = games.make("coordination")
    r = game.rewards[:, 0]
    x, y = policy[0][0], policy[1][0]
    gap = ((r[0] @ y).max() - x @ r[0] @ y) + ((x @ r[1]).max() - x @ r[1] @ y)
    assert gap / (1.0 - game.gamma) < 0.05


@pytest.mark.parametrize("env_name", [*ENV_NAMES, "tabular:two_state"])
def test_every_environment_trains_with_k3(tmp_path: Path, env_name: str) -> None:
    cfg = TrainConfig(env=env_name, algo="are_ac", noise="mid", episodes=4, episode_length=6, eval_every=0,
                      eval_episodes=1, checkpoint_every=4, preset="tiny", tensorboard=False, progress=False,
                      config={"learning_starts": 8, "batch_size": 8, "update_every": 2}, num_envs=3,
                      out=str(tmp_path / "run"))
    result = train(cfg)
    assert result.status == "finished" and len(result.metrics) == 4
    assert result.steps == sum(int(r["charts/episode_length"]) for r in result.metrics)
    assert any("losses/critic_0" in r for r in result.metrics)
    assert np.isfinite(result.final_eval["eval/return"])


def test_resume_with_k_gt_1_is_exact(tmp_path: Path) -> None:
    """N episodes straight and N/2 + resume + N/2 give identical rows with K = 3 (checkpoints end a segment)."""
    base = dict(env="simple_spread", algo="are_ac", noise="mid", eval_every=3, eval_episodes=1, checkpoint_every=3,
                preset="tiny", config=FAST, tensorboard=False, progress=False, num_envs=3)
    straight = train(TrainConfig(**base, episodes=6, out=str(tmp_path / "a")))  # type: ignore[arg-type]
    train(TrainConfig(**base, episodes=3, out=str(tmp_path / "b")))  # type: ignore[arg-type]
    resumed = train(TrainConfig(**base, episodes=6, out=str(tmp_path / "b"), resume=True))  # type: ignore[arg-type]
    assert resumed.metrics == straight.metrics and resumed.final_eval == straight.final_eval
    with pytest.raises(ValueError, match="num_envs"):
        train(TrainConfig(**{**base, "num_envs": 2}, episodes=9, out=str(tmp_path / "b"), resume=True))  # type: ignore[arg-type]


def test_a_run_saved_before_num_envs_resumes(tmp_path: Path) -> None:
    """Run folders written before the field existed (no num_envs in the checkpoint) resume as K = 1."""
    import json

    from deep.common import save_checkpoint

    base = dict(env="tabular:coordination", algo="maddpg", noise="none", eval_every=0, eval_episodes=1,
                checkpoint_every=2, preset="tiny", tensorboard=False, progress=False)
    train(TrainConfig(**base, episodes=2, out=str(tmp_path / "r")))  # type: ignore[arg-type]
    ckpt = load_checkpoint(tmp_path / "r" / "checkpoint.pt")
    del ckpt["train_config"]["num_envs"]
    save_checkpoint(ckpt, tmp_path / "r" / "checkpoint.pt")
    info = json.loads((tmp_path / "r" / "config.json").read_text())
    del info["train"]["num_envs"]
    (tmp_path / "r" / "config.json").write_text(json.dumps(info))
    assert train(TrainConfig(**base, episodes=4, out=str(tmp_path / "r"), resume=True)).episodes == 4  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------------------------
# the command line and the sweep


def _run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="are-ref")
    add_train_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args))


@pytest.mark.parametrize("value", ["0", "-3", "two", "1.5"])
def test_bad_num_envs_exits_2(tmp_path: Path, value: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        _run_cli(["train", "--env", "tabular:coordination", "--num-envs", value, "--out", str(tmp_path / "x")])
    assert info.value.code == 2
    assert "--num-envs" in capsys.readouterr().err
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        TrainConfig(num_envs=0)


def test_num_envs_flag_and_sweep_parameter(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli"
    assert _run_cli(["train", "--env", "tabular:coordination", "--algo", "maddpg", "--noise", "none", "--episodes",
                     "4", "--num-envs", "2", "--preset", "tiny", "--eval-every", "0", "--eval-episodes", "1",
                     "--no-progress", "--no-tensorboard", "--out", str(out)]) == 0
    assert load_checkpoint(out / "checkpoint.pt")["train_config"]["num_envs"] == 2
    assert _run_cli(["train", "--env", "tabular:coordination", "--num-envs", "2", "--decomposition",
                     "--out", str(tmp_path / "d")]) == 2
    assert "--num-envs" in capsys.readouterr().err
    # a sweep's grid/fixed key num_envs reaches TrainConfig unchanged; a bad one is refused before running
    params = {"env": "tabular:coordination", "algo": "maddpg", "num_envs": 8}
    assert make_train_config(TrainConfig, params, tmp_path / "s").num_envs == 8
    with pytest.raises(ValueError, match="num_envs"):
        train_run.check({**params, "num_envs": 0})
