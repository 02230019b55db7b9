"""The MaMuJoCo wrapper against gymnasium-robotics' own ``mamujoco_v1.parallel_env``, byte for byte.

The wrapper steps the single-agent Gymnasium environment itself and gathers the agents' observations with one
precomputed index (:class:`deep.envs.mamujoco.ObsGather`) instead of MaMuJoCo's ``build_obs`` walk
(``docs/environments.md``, the overhead section). These tests drive a raw MaMuJoCo environment beside the wrapper
with the same seeds and random actions, over several episodes (resets, Walker2d's terminations), and require
every observation, reward, termination and state to be the same bytes; and the gather to equal ``build_obs`` on
arbitrary MuJoCo data, not only on states that a rollout reaches.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from deep.envs import make_env
from deep.envs.conformance import random_actions
from deep.envs.mamujoco import MAMUJOCO_TASKS, ObsGather

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::UserWarning")


@pytest.fixture(scope="module", autouse=True)
def _tmp_cwd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Run from a temporary directory, where MuJoCo's MUJOCO_LOG.TXT lands."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path_factory.mktemp("mamujoco"))
        yield


def _raw(name: str, episode_length: int) -> Any:
    from gymnasium_robotics import mamujoco_v1

    scenario, conf = MAMUJOCO_TASKS[name]
    return mamujoco_v1.parallel_env(scenario, conf, max_episode_steps=episode_length)


def _same(a: Any, b: Any) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("name", sorted(MAMUJOCO_TASKS))
def test_trajectories_are_bit_identical_to_raw_mamujoco(name: str) -> None:
    """200 seeded random-action steps in episodes of 20 (reset with a new seed at the end of each, or when the
    task terminates): observations, rewards, terminations and state equal raw MaMuJoCo's, as float32/float64
    bytes; so do the observations and state after a perturbation of qvel (read from the same MuJoCo data)."""
    length = 20
    env: Any = make_env(name, seed=0, episode_length=length)
    raw = _raw(name, length)
    agents = list(raw.possible_agents)
    rng = np.random.default_rng(11)
    terminations = 0
    try:
        seed = 100
        obs, raw_obs = env.reset(seed=seed), raw.reset(seed=seed)[0]
        for t in range(200):
            assert all(_same(o, np.array(raw_obs[a], dtype=np.float32)) for o, a in zip(obs, agents, strict=True))
            assert _same(env.state(), np.array(raw.state(), dtype=np.float32))
            actions = random_actions(env.spec, rng)
            result = env.step(actions)
            raw_obs, raw_rew, raw_term, _, _ = raw.step(dict(zip(agents, actions, strict=True)))
            assert _same(result.rewards, np.array([float(raw_rew[a]) for a in agents]))
            assert result.terminated == any(bool(raw_term[a]) for a in agents)
            obs = result.obs
            if t % 7 == 3:  # the noise hook moves both simulators' qvel the same way
                delta = rng.normal(0.0, 0.3, env.spec.noise_dim)
                env.perturb_physical_state(delta)
                raw_mj = raw.single_agent_env.unwrapped
                raw_mj.data.qvel[:] += delta
                import mujoco

                mujoco.mj_forward(raw_mj.model, raw_mj.data)
                raw_obs = raw._get_obs()
                obs = env.observe()
            if result.terminated or result.truncated:
                terminations += result.terminated
                seed += 1
                obs, raw_obs = env.reset(seed=seed), raw.reset(seed=seed)[0]
    finally:
        env.close()
        raw.close()
    if name == "walker2d_2x3":
        assert terminations > 0, "the walker never fell: the termination path went untested"


@pytest.mark.parametrize("name", sorted(MAMUJOCO_TASKS))
def test_gather_equals_build_obs_on_arbitrary_data(name: str) -> None:
    """On MuJoCo data set to arbitrary values (not a reachable state: large, negative, every entry distinct), the
    gather gives what MaMuJoCo's ``_get_obs_agent`` (``obsk.build_obs``) gives, agent by agent."""
    raw = _raw(name, 50)
    raw.reset(seed=0)
    gather = ObsGather.of(raw)
    data = raw.single_agent_env.unwrapped.data
    rng = np.random.default_rng(3)
    for _ in range(5):
        data.qpos[:] = rng.normal(0.0, 50.0, data.qpos.shape)
        data.qvel[:] = rng.normal(0.0, 50.0, data.qvel.shape)
        got = gather(data)
        assert len(got) == len(raw.possible_agents)
        for i, o in enumerate(got):
            assert _same(o, np.array(raw._get_obs_agent(i), dtype=np.float32))
    raw.close()


def test_gather_refuses_what_is_not_a_selection() -> None:
    """An observation entry computed from the data (here an ``extra_obs`` that scales a velocity) or read from a
    category other than qpos/qvel is not a gather: ObsGather.of refuses it instead of returning wrong indices."""
    raw = _raw("swimmer_2x1", 50)
    node = raw.k_dicts[0][0][0]
    node.extra_obs = {"qvel": lambda data: np.array([2.0 * data.qvel[0]])}
    with pytest.raises(ValueError, match="not a selection"):
        ObsGather.of(raw)
    node.extra_obs = {"qvel": lambda data: np.array([data.qvel[0], data.qvel[3]])}
    ObsGather.of(raw)  # the original selection is accepted
    raw.local_categories = [["qpos", "qvel", "cfrc_ext"], ["qpos"]]
    with pytest.raises(ValueError, match="cfrc_ext"):
        ObsGather.of(raw)
    raw.close()
