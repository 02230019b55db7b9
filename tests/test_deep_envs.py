"""Tests of deep.envs: every environment conforms, the noise of Appendix B.3 maps ρ as documented and is
seeded, the physical-state hook moves what it says, and bad input is refused with ValueError.

MuJoCo writes MUJOCO_LOG.TXT into the working directory when it compiles a model, so the whole module runs
from a temporary directory.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from are_ref.entropy import kl_divergence
from deep.envs import (
    ENV_NAMES,
    NOISE_LEVELS,
    EnvSpec,
    MultiAgentEnv,
    NoiseSetting,
    NoisyEnv,
    PerturbableEnv,
    StepResult,
    assert_conforms,
    check_env,
    make_env,
)
from deep.envs.conformance import random_actions
from deep.envs.noise import (
    ACTION_NOISE_REF,
    gaussian_noise_scale,
    gaussian_shift_kl,
    noise_level,
    perturb_continuous_actions,
    perturb_discrete_actions,
    replacement_kl,
    replacement_probability,
)

PROPERTY = settings(derandomize=True, deadline=None, max_examples=50)
REPO = Path(__file__).resolve().parents[1]
MPE = ["simple_spread", "simple_tag", "simple_push", "simple_adversary"]
MAMUJOCO = ["halfcheetah_2x3", "halfcheetah_6x1", "swimmer_2x1", "walker2d_2x3"]


# The simulator packages' own deprecation chatter (SWIG types, gymnasium-robotics' notice, pettingzoo modules).
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::UserWarning")


@pytest.fixture(scope="module", autouse=True)
def _tmp_cwd(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Run from a temporary directory, where MuJoCo's MUJOCO_LOG.TXT lands."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path_factory.mktemp("envs"))
        yield


def rollout(env: MultiAgentEnv, actions: list[list[Any]], seed: int) -> list[StepResult]:
    env.reset(seed)
    return [env.step(a) for a in actions]


def seeded_actions(spec: EnvSpec, n: int, seed: int = 7) -> list[list[Any]]:
    rng = np.random.default_rng(seed)
    return [random_actions(spec, rng) for _ in range(n)]


# ------------------------------------------------------------------------------------------------------------
# Conformance of every environment
# ------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("noise", [None, "high"])
@pytest.mark.parametrize("name", ENV_NAMES)
def test_every_environment_conforms(name: str, noise: str | None) -> None:
    """API, bounds, physical-state hook and determinism (bare and through NoisyEnv); 12 steps of 5-step episodes
    exercise truncation and reset."""
    report = assert_conforms(lambda: make_env(name, noise=noise, episode_length=5, seed=3), steps=12)
    assert report.passed and report.failures == () and report.env_name == name


@pytest.mark.parametrize("name", MPE)
def test_discrete_mpe_conforms(name: str) -> None:
    assert_conforms(lambda: make_env(name, discrete=True, noise="mid", episode_length=5), steps=8)


def test_long_episodes_terminate_with_a_fixed_agent_count() -> None:
    """Walker2d falls and Multiwalker's walkers fall under random torques; the episode then ends (terminated) for
    every agent at once, with observations, rewards and state of the full, fixed shape."""
    for name in ("multiwalker", "walker2d_2x3"):
        env = make_env(name, episode_length=400)
        env.reset(0)
        rng = np.random.default_rng(0)
        for _ in range(400):
            result = env.step(random_actions(env.spec, rng))
            if result.terminated:
                break
        assert result.terminated and not result.truncated, name
        assert [o.shape for o in result.obs] == [(d,) for d in env.spec.obs_dims]
        assert result.rewards.shape == (env.spec.n_agents,)
        assert env.state().shape == (env.spec.state_dim,)
        if name == "multiwalker":  # a fall: −100 to every walker (the shared terminate_reward), as in PettingZoo
            assert np.all(result.rewards < -90) and np.all(result.rewards == result.rewards[0])
        with pytest.raises(RuntimeError, match="reset"):
            env.step(random_actions(env.spec, rng))
        env.close()


# Golden specs: the paper's agent counts (B.1) and the packages' spaces, pinned so an upstream change shows.
SPECS = {
    # name: (n_agents, obs_dims, state_dim, action_dims, (low, high), noise_dim)
    "simple_spread": (3, (18, 18, 18), 54, (5, 5, 5), (0.0, 1.0), 12),
    "simple_tag": (4, (20, 18, 18, 18), 74, (5, 5, 5, 5), (0.0, 1.0), 16),
    "simple_push": (2, (8, 19), 27, (5, 5), (0.0, 1.0), 8),
    "simple_adversary": (3, (8, 10, 10), 28, (5, 5, 5), (0.0, 1.0), 12),
    "multiwalker": (3, (31, 31, 31), 75, (4, 4, 4), (-1.0, 1.0), 45),
    "halfcheetah_2x3": (2, (12, 12), 17, (3, 3), (-1.0, 1.0), 9),
    "halfcheetah_6x1": (6, (9, 9, 8, 9, 9, 8), 17, (1,) * 6, (-1.0, 1.0), 9),
    "swimmer_2x1": (2, (6, 6), 8, (1, 1), (-1.0, 1.0), 5),
    "walker2d_2x3": (2, (12, 12), 17, (3, 3), (-1.0, 1.0), 9),
}


@pytest.mark.parametrize("name", ENV_NAMES)
def test_spec_golden(name: str) -> None:
    env = make_env(name)
    s = env.spec
    assert (s.n_agents, s.obs_dims, s.state_dim, s.action_dims, (s.action_low, s.action_high), s.noise_dim) == SPECS[
        name
    ]
    assert s.name == name and s.episode_length == 50 and not s.discrete  # Table 2: episode length 50
    assert isinstance(env, PerturbableEnv)
    env.close()


def test_mpe_agent_roles_follow_the_paper() -> None:
    """B.1.2: 3 faster good agents and 1 slower adversary (mpe2's defaults are the reverse); B.1.3: 1 + 1;
    B.1.4: 2 good agents and 1 adversary; B.1.1: 3 agents."""
    from deep.envs.mpe import MPEEnv

    roles = {
        "simple_spread": ["agent_0", "agent_1", "agent_2"],
        "simple_tag": ["adversary_0", "agent_0", "agent_1", "agent_2"],
        "simple_push": ["adversary_0", "agent_0"],
        "simple_adversary": ["adversary_0", "agent_0", "agent_1"],
    }
    for name, names in roles.items():
        env = MPEEnv(name)
        assert env.agent_names == names
        if name == "simple_tag":
            speeds = [a.max_speed for a in env._agents]
            assert speeds[0] < min(speeds[1:])  # the adversary is slower
        env.close()
    discrete = MPEEnv("simple_spread", discrete=True)
    assert discrete.spec.discrete and discrete.spec.action_dims == (5, 5, 5)
    discrete.close()


def test_import_is_cheap() -> None:
    """``import deep.envs`` loads no simulator package (they are imported when an environment is built)."""
    code = "import sys, deep.envs; print(sorted(m for m in ('mpe2', 'mujoco', 'pettingzoo', 'gymnasium_robotics', "
    code += "'Box2D', 'torch') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == "[]"


# ------------------------------------------------------------------------------------------------------------
# The conformance check catches what it should (a toy environment with one flaw at a time)
# ------------------------------------------------------------------------------------------------------------


class PointEnv:
    """One agent on a line, x' = x + a + 0.1·ξ, a ∈ [−1, 1]; ``flaw`` breaks one rule of the interface."""

    def __init__(self, flaw: str | None = None) -> None:
        self.flaw = flaw
        self.spec = EnvSpec("point", 1, (2,), 2, (1,), False, -1.0, 1.0, 4, 2)
        self._rng = np.random.default_rng()
        self._x = np.zeros(2)
        self._buffer = np.zeros(2, dtype=np.float32)
        self._t = 0

    def reset(self, seed: int | None = None) -> list[np.ndarray]:
        if seed is not None and self.flaw != "unseeded":
            self._rng = np.random.default_rng(seed)
        self._x = np.array([self._rng.uniform(-1, 1), 0.0])
        self._t = 0
        return self.observe()

    def step(self, actions: list[Any]) -> StepResult:
        if len(actions) != 1:
            raise ValueError("one action")
        a = np.asarray(actions[0], dtype=np.float64)
        if a.shape != (1,) or not np.all(np.isfinite(a)):
            raise ValueError("bad action")
        if self.flaw == "clips":
            a = np.clip(a, -1.0, 1.0)
        elif np.any(np.abs(a) > 1):
            raise ValueError("out of bounds")
        self._x = self._x + np.array([a[0], 0.0])
        self._x[1] = 0.1 * self._rng.standard_normal()
        self._t += 1
        limit = self.spec.episode_length + (1 if self.flaw == "late_truncation" else 0)
        obs = self.observe()
        if self.flaw == "float64_obs":
            obs = [o.astype(np.float64) for o in obs]
        return StepResult(obs, np.array([-abs(self._x[0])]), False, self._t >= limit)

    def observe(self) -> list[np.ndarray]:
        if self.flaw == "aliasing":
            self._buffer[:] = self._x
            return [self._buffer]
        return [self._x.astype(np.float32)]

    def state(self) -> np.ndarray:
        return self._x.astype(np.float32)

    def perturb_physical_state(self, delta: np.ndarray) -> None:
        delta = np.asarray(delta, dtype=np.float64)
        if delta.shape != (2,) or not np.all(np.isfinite(delta)):
            raise ValueError("bad delta")
        if self.flaw != "ignores_delta":
            self._x = self._x + delta

    def close(self) -> None:
        pass


def test_conformance_passes_the_toy_and_through_noise() -> None:
    assert check_env(PointEnv).passed
    assert check_env(lambda: NoisyEnv(PointEnv(), rho_env=1.5, rho_int=1.5, seed=1)).passed


@pytest.mark.parametrize(
    ("flaw", "rule"),
    [
        ("unseeded", "determinism"),
        ("clips", "action-bounds"),
        ("float64_obs", "obs:step()"),
        ("late_truncation", "truncation"),
        ("aliasing", "aliasing"),
        ("ignores_delta", "perturb"),
    ],
)
def test_conformance_catches_each_flaw(flaw: str, rule: str) -> None:
    report = check_env(lambda: PointEnv(flaw), steps=10)
    assert not report.passed
    assert any(f.startswith(f"[{rule}]") and "Fix:" in f for f in report.failures), report.failures
    with pytest.raises(AssertionError, match=rule.split(":")[0]):
        assert_conforms(lambda: PointEnv(flaw), steps=10)


def test_conformance_reports_a_broken_factory_and_bad_steps() -> None:
    def broken() -> MultiAgentEnv:
        raise RuntimeError("no simulator")

    report = check_env(broken)
    assert not report.passed and "no simulator" in report.failures[0]
    with pytest.raises(ValueError, match="steps"):
        check_env(PointEnv, steps=0)


# ------------------------------------------------------------------------------------------------------------
# The ρ → noise mapping (deep.envs.noise docstring)
# ------------------------------------------------------------------------------------------------------------


def test_noise_levels_are_the_papers() -> None:
    """Appendix B.2–B.3: low, mid, high = 0.1, 0.5, 1.5 for both ρ_env and ρ_int."""
    assert NOISE_LEVELS == {"none": None, "low": 0.1, "mid": 0.5, "high": 1.5}
    assert NoiseSetting.from_level("high") == NoiseSetting(1.5, 1.5)
    assert NoiseSetting.from_level("mid", "env") == NoiseSetting(0.5, None)
    assert NoiseSetting.from_level("low", "interaction") == NoiseSetting(None, 0.1)
    assert NoiseSetting.from_level("none").is_off


def test_gaussian_scale_golden_values() -> None:
    """σ/σ_ref = √(2ρ): √0.2, 1, √3 at low, mid, high; 0 at ρ = 0."""
    np.testing.assert_allclose(
        [float(gaussian_noise_scale(r, 1.0)) for r in (0.1, 0.5, 1.5)], [math.sqrt(0.2), 1.0, math.sqrt(3.0)]
    )
    assert float(gaussian_noise_scale(0.0, 0.3)) == 0.0
    np.testing.assert_allclose(gaussian_noise_scale(0.5, [0.02, 0.05]), [0.02, 0.05])


def test_replacement_golden_values() -> None:
    """ε = 1 − e^{−ρ}: 0.0952, 0.3935, 0.7769 at low, mid, high."""
    np.testing.assert_allclose(
        [replacement_probability(r) for r in (0.1, 0.5, 1.5)], [0.09516258, 0.39346934, 0.77686984], atol=1e-8
    )
    assert replacement_probability(0.0) == 0.0


@given(rho=st.floats(1e-6, 20.0), sigma_ref=st.floats(1e-3, 10.0))
@PROPERTY
def test_gaussian_scale_is_the_kl_ball_boundary(rho: float, sigma_ref: float) -> None:
    """Property: σ(ρ) is the shift δ solving KL(N(μ+δ, σ_ref²) ‖ N(μ, σ_ref²)) = ρ, found independently by brentq."""
    root = brentq(lambda d: gaussian_shift_kl(d, sigma_ref) - rho, 0.0, 100.0 * sigma_ref, xtol=1e-14, rtol=1e-13)
    assert float(gaussian_noise_scale(rho, sigma_ref)) == pytest.approx(root, rel=1e-9)


@given(rho=st.floats(0.0, 20.0), n=st.integers(2, 9), a=st.integers(0, 8))
@PROPERTY
def test_replacement_is_the_kl_ball_boundary(rho: float, n: int, a: int) -> None:
    """Property: the executed distribution p_ε = (1 − ε)·1_a + ε·uniform(others) has KL(1_a ‖ p_ε) = ρ, computed
    by are_ref.entropy.kl_divergence on the explicit vectors."""
    a %= n
    eps = replacement_probability(rho)
    point = np.eye(n)[a]
    mixed = (1 - eps) * point + eps * (1 - point) / (n - 1)
    assert float(kl_divergence(point, mixed)) == pytest.approx(rho, rel=1e-9, abs=1e-12)
    assert replacement_kl(eps) == pytest.approx(rho, rel=1e-9, abs=1e-12)


@given(rhos=st.lists(st.floats(0.0, 10.0), min_size=2, max_size=2, unique=True))
@PROPERTY
def test_mappings_are_increasing(rhos: list[float]) -> None:
    """Property: both maps are strictly increasing in ρ, ε stays in [0, 1)."""
    lo, hi = sorted(rhos)
    assert float(gaussian_noise_scale(lo, 1.0)) < float(gaussian_noise_scale(hi, 1.0))
    assert replacement_probability(lo) < replacement_probability(hi) < 1.0


@st.composite
def continuous_batches(draw: st.DrawFn) -> tuple[list[np.ndarray], float, float, float]:
    """Intended actions within [low, high], a noise scale and the bounds."""
    low = draw(st.sampled_from([0.0, -1.0]))
    high = 1.0
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    dims = draw(st.lists(st.integers(1, 6), min_size=1, max_size=4))
    actions = [rng.uniform(low, high, d).astype(np.float32) for d in dims]
    return actions, draw(st.floats(0.0, 5.0)), low, high


@given(batch=continuous_batches(), seed=st.integers(0, 1000))
@PROPERTY
def test_executed_actions_stay_in_bounds(batch: tuple[list[np.ndarray], float, float, float], seed: int) -> None:
    """Property: noisy continuous actions keep shape, float32 and the bounds; discrete ones stay valid indices."""
    actions, sigma, low, high = batch
    out = perturb_continuous_actions(actions, sigma, low, high, np.random.default_rng(seed))
    for a, b in zip(actions, out, strict=True):
        assert b.shape == a.shape and b.dtype == np.float32 and np.all((low <= b) & (b <= high))
    n = tuple(a.size + 1 for a in actions)
    ints = [int(seed % k) for k in n]
    replaced = perturb_discrete_actions(ints, n, 0.99, np.random.default_rng(seed))
    assert all(0 <= r < k for r, k in zip(replaced, n, strict=True))


def test_bad_radii_and_levels_raise() -> None:
    for bad in (-0.1, float("nan"), float("inf"), "mid", True):
        with pytest.raises(ValueError, match="rho"):
            NoiseSetting(bad, None)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown noise level 'extreme'"):
        noise_level("extreme")
    with pytest.raises(ValueError, match="unknown noise source"):
        NoiseSetting.from_level("mid", "policy")
    with pytest.raises(ValueError, match="epsilon"):
        replacement_kl(1.0)


# ------------------------------------------------------------------------------------------------------------
# NoisyEnv: seeded, it changes trajectories, and each source changes only its part
# ------------------------------------------------------------------------------------------------------------


def _noisy(name: str, rho_env: float | None, rho_int: float | None, seed: int = 5, **kw: Any) -> NoisyEnv:
    env = make_env(name, rho_env=rho_env, rho_int=rho_int, seed=seed, **kw)
    assert isinstance(env, NoisyEnv)
    return env


@pytest.mark.parametrize("name", ["simple_spread", "halfcheetah_2x3"])
def test_noise_changes_trajectories_and_the_split_is_clean(name: str) -> None:
    bare = make_env(name)
    actions = seeded_actions(bare.spec, 10)
    nominal = rollout(bare, actions, seed=1)
    both = rollout(_noisy(name, 1.5, 1.5), actions, seed=1)
    env_only = rollout(_noisy(name, 1.5, None), actions, seed=1)
    int_only = rollout(_noisy(name, None, 1.5), actions, seed=1)
    zero = rollout(_noisy(name, 0.0, 0.0), actions, seed=1)

    def obs(traj: list[StepResult]) -> np.ndarray:
        return np.concatenate([np.concatenate(r.obs) for r in traj])

    for noisy in (both, env_only, int_only):
        assert not np.allclose(obs(noisy), obs(nominal))
    np.testing.assert_array_equal(obs(zero), obs(nominal))  # radius 0 = the source off
    for r, intended in zip(env_only, actions, strict=True):  # env-only: actions untouched, state moved
        assert r.info["env_delta"] is not None and np.any(r.info["env_delta"] != 0)
        for a, b in zip(r.info["executed_actions"], intended, strict=True):
            np.testing.assert_array_equal(a, b)
    for r in int_only:  # interaction-only: no state noise, actions moved
        assert r.info["env_delta"] is None
        assert any(
            not np.array_equal(a, b)
            for a, b in zip(r.info["executed_actions"], r.info["intended_actions"], strict=True)
        )
    for a, b in zip(both, env_only, strict=True):  # one generator per source: switching one leaves the other's draws
        np.testing.assert_array_equal(a.info["env_delta"], b.info["env_delta"])
    for a, b in zip(both, int_only, strict=True):
        for x, y in zip(a.info["executed_actions"], b.info["executed_actions"], strict=True):
            np.testing.assert_array_equal(x, y)


def test_noisy_env_is_seeded_by_reset() -> None:
    env = _noisy("simple_tag", 0.5, 0.5, seed=0)
    actions = seeded_actions(env.spec, 6)
    first = [r.info["env_delta"] for r in rollout(env, actions, seed=11)]
    again = [r.info["env_delta"] for r in rollout(env, actions, seed=11)]
    other = [r.info["env_delta"] for r in rollout(env, actions, seed=12)]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    assert not np.allclose(np.array(first), np.array(other))


def test_noise_scales_match_the_mapping_empirically() -> None:
    """Sample standard deviations of the injected noise ≈ σ(ρ) = σ_ref·√(2ρ) (3 000 draws each: ±5% at ~4 s.e.),
    and the discrete replacement rate ≈ ε(ρ) (binomial, 1 000 draws: ±0.06 at ~4 s.e.)."""
    env = _noisy("simple_spread", 0.5, 0.5, episode_length=200)
    centre = [np.full(5, 0.5, np.float32)] * 3  # ±5σ inside [0, 1]: clipping is negligible
    env.reset(0)
    shifts, deltas = [], []
    for _ in range(200):
        r = env.step(centre)
        shifts.append(np.concatenate(r.info["executed_actions"]) - 0.5)
        deltas.append(r.info["env_delta"] / env.env_sigma)
    assert env.action_sigma == pytest.approx(ACTION_NOISE_REF * 1.0)  # ρ = 0.5: σ = σ_ref
    assert np.std(shifts) == pytest.approx(env.action_sigma, rel=0.05)
    assert np.std(deltas) == pytest.approx(1.0, rel=0.05)
    np.testing.assert_allclose(env.env_sigma, np.tile([0.02, 0.02, 0.05, 0.05], 3))

    d = _noisy("simple_push", None, 1.5, discrete=True, episode_length=500)
    d.reset(0)
    changed = [np.mean([x != 0 for x in d.step([0, 0]).info["executed_actions"]]) for _ in range(500)]
    assert np.mean(changed) == pytest.approx(replacement_probability(1.5), abs=0.06)


def test_noisy_env_refuses_what_it_cannot_do() -> None:
    class NoState(PointEnv):
        def __init__(self) -> None:
            super().__init__()
            self.spec = EnvSpec("nostate", 1, (2,), 2, (2,), True, 0.0, 0.0, 4, 0)

    with pytest.raises(ValueError, match="noise_dim == 0"):
        NoisyEnv(NoState(), rho_env=0.5)
    NoisyEnv(NoState(), rho_int=0.5)  # interaction noise alone is fine
    env = _noisy("swimmer_2x1", 0.5, 0.5)
    env.reset(0)
    with pytest.raises(ValueError, match="outside the bounds"):  # validated before the noise, never clipped
        env.step([np.array([1.5], np.float32), np.array([0.0], np.float32)])


# ------------------------------------------------------------------------------------------------------------
# perturb_physical_state moves the physical state by exactly delta
# ------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", [*MPE, "multiwalker", *MAMUJOCO])
def test_perturb_moves_the_physical_state_by_delta(name: str) -> None:
    env: Any = make_env(name)
    env.reset(0)
    env.step(seeded_actions(env.spec, 1)[0])
    before = env.physical_state()
    obs_before = env.observe()
    delta = np.random.default_rng(0).normal(0.0, 0.05, env.spec.noise_dim)
    env.perturb_physical_state(delta)
    after = env.physical_state()
    atol = 1e-6 if name == "multiwalker" else 0.0  # Box2D stores velocities in float32
    np.testing.assert_allclose(after, before + delta, rtol=0, atol=atol)
    assert any(not np.array_equal(a, b) for a, b in zip(env.observe(), obs_before, strict=True))
    if name in ("simple_spread", "simple_tag"):  # these observe [self_vel, self_pos, ...]: the move shows at once
        for i, o in enumerate(env.observe()):
            np.testing.assert_allclose(o[:2], after[4 * i + 2 : 4 * i + 4], rtol=1e-6)
            np.testing.assert_allclose(o[2:4], after[4 * i : 4 * i + 2], rtol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        env.perturb_physical_state(np.zeros(env.spec.noise_dim + 1))
    env.close()


def test_mamujoco_perturbs_qvel_and_forwards() -> None:
    """The delta lands in data.qvel and mj_forward refreshes derived quantities (the state reads the new qvel)."""
    env: Any = make_env("halfcheetah_2x3")
    env.reset(0)
    delta = np.zeros(env.spec.noise_dim)
    delta[3] = 0.5  # the first back-leg joint (qvel index 3; 0–2 are the root's x, z, pitch)
    before = env.state()
    env.perturb_physical_state(delta)
    assert env._mj.data.qvel[3] == pytest.approx(before[8 + 3] + 0.5, abs=1e-6)  # state = qpos[1:] (8) + qvel (9)
    np.testing.assert_allclose(env.state()[8:], np.asarray(env._mj.data.qvel, np.float32))
    assert env.noise_scale[0] == pytest.approx(math.hypot(0.1, env.dt * 1.0))
    env.close()


# ------------------------------------------------------------------------------------------------------------
# Registry: names, arguments, tabular delegation
# ------------------------------------------------------------------------------------------------------------


def test_bad_names_and_arguments_raise() -> None:
    with pytest.raises(ValueError, match="unknown environment 'simple_spred'.*simple_spread.*walker2d_2x3"):
        make_env("simple_spred")
    with pytest.raises(ValueError, match="unknown noise level"):
        make_env("simple_spread", noise="extreme")
    with pytest.raises(ValueError, match="not both"):
        make_env("simple_spread", noise="mid", rho_env=0.1)
    with pytest.raises(ValueError, match="continuous actions only"):
        make_env("halfcheetah_2x3", discrete=True)
    with pytest.raises(ValueError, match="episode_length"):
        make_env("simple_spread", episode_length=0)
    with pytest.raises(ValueError, match="rho_env"):
        make_env("simple_spread", rho_env=-1.0)
    with pytest.raises(ValueError, match="unknown tabular game"):
        make_env("tabular:no_such_game")


def test_bad_actions_raise() -> None:
    env = make_env("simple_push")
    env.reset(0)
    good = [np.full(5, 0.5, np.float32)] * 2
    for bad, match in (
        ([good[0]], "expected 2 actions"),
        ([np.full(5, 1.01, np.float32), good[1]], "outside the bounds"),
        ([np.full(4, 0.5, np.float32), good[1]], "shape"),
        ([np.full(5, np.nan, np.float32), good[1]], "non-finite"),
    ):
        with pytest.raises(ValueError, match=match):
            env.step(bad)
    discrete = make_env("simple_push", discrete=True)
    discrete.reset(0)
    for bad, match in (([5, 0], "out of range"), ([0.0, 0], "must be an int"), ([True, 0], "must be an int")):
        with pytest.raises(ValueError, match=match):
            discrete.step(bad)
    with pytest.raises(RuntimeError, match="reset"):
        make_env("simple_push").step(good)


def test_first_reset_uses_the_construction_seed() -> None:
    a, b = make_env("simple_spread", seed=9), make_env("simple_spread", seed=9)
    np.testing.assert_array_equal(np.concatenate(a.reset()), np.concatenate(b.reset()))
    np.testing.assert_array_equal(np.concatenate(a.reset(4)), np.concatenate(b.reset(4)))


@pytest.mark.parametrize("noise", [None, "high"])
@pytest.mark.parametrize("game", ["matching_pennies", "two_state"])
def test_tabular_games_conform(game: str, noise: str | None) -> None:
    assert_conforms(lambda: make_env(f"tabular:{game}", noise=noise, episode_length=5), steps=12)


def test_tabular_names_delegate_to_tabular_env(tmp_path: Path) -> None:
    """``tabular:NAME`` builds are_ref's game, ``tabular:PATH`` loads the file; both run by
    ``deep.envs.tabular.TabularEnv(game, episode_length=...)``, with noise by its ``NoisyTabularEnv``."""
    from are_ref import games
    from deep.envs.tabular import NoisyTabularEnv, TabularEnv

    env = make_env("tabular:matching_pennies", episode_length=7)
    assert isinstance(env, TabularEnv) and env.spec.episode_length == 7 and env.game.n_agents == 2
    path = tmp_path / "mp.json"
    games.make("matching_pennies").save(path)
    from_file = make_env(f"tabular:{os.fspath(path)}")
    assert isinstance(from_file, TabularEnv) and from_file.spec.episode_length == 50
    noisy = make_env("tabular:matching_pennies", noise="mid", seed=3)
    assert isinstance(noisy, NoisyTabularEnv) and noisy.rho_env == noisy.rho_int == 0.5
    with pytest.raises(ValueError, match="discrete actions only"):
        make_env("tabular:matching_pennies", discrete=False)


def test_docs_cover_every_environment() -> None:
    text = (REPO / "docs" / "environments.md").read_text(encoding="utf-8")
    for name in (*ENV_NAMES, "tabular:", "σ_ref·√(2ρ)", "1 − e^{−ρ}", "Peng et al.", "mpe2", "SISL"):
        assert name in text, name


# ------------------------------------------------------------------------------------------------------------
# The wrappers' cache of observations and state
# ------------------------------------------------------------------------------------------------------------


def _uncached(env: Any) -> tuple[list[np.ndarray], np.ndarray]:
    """The observations and state of the current simulator state, computed from the simulator itself the way the
    wrappers did before caching (PettingZoo's ``state()`` and ``get_observation()``, mpe2's ``observe``,
    MaMuJoCo's ``_get_obs_agent`` and ``state()``)."""
    name = env.spec.name
    if name == "multiwalker":
        sim = env._sim
        obs = [
            np.concatenate([np.asarray(w.get_observation(), dtype=np.float32), np.asarray(last, dtype=np.float32)[24:]])
            for w, last in zip(sim.walkers, sim.last_obs, strict=True)
        ]
        return obs, np.asarray(sim.state(), dtype=np.float32)
    if name in MPE:
        obs = [np.array(env._raw.observe(a), dtype=np.float32) for a in env._names]
        return obs, np.asarray(env._env.state(), dtype=np.float32)
    obs = [np.array(env._env._get_obs_agent(i), dtype=np.float32) for i in range(env.spec.n_agents)]
    return obs, np.array(env._env.state(), dtype=np.float32)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("name", ["multiwalker", "simple_tag", "simple_push", "halfcheetah_2x3", "walker2d_2x3"])
def test_cached_observations_and_state_are_bit_identical_to_the_simulators(name: str) -> None:
    """Over a seeded episode at high noise (a perturbation after every step, which must invalidate the cache):
    what step, observe() and state() return equals, byte for byte, what the simulator computes from scratch; and
    the copies handed out do not alias the cache."""
    noisy = make_env(name, noise="high", seed=5, episode_length=30)
    assert isinstance(noisy, NoisyEnv)
    env: Any = noisy.env
    try:
        obs = noisy.reset(seed=5)
        ref_obs, ref_state = _uncached(env)
        assert all(_same(a, b) for a, b in zip(obs, ref_obs, strict=True))
        assert _same(noisy.state(), ref_state)
        for actions in seeded_actions(noisy.spec, 30):
            result = noisy.step(actions)
            ref_obs, ref_state = _uncached(env)
            for got in (result.obs, noisy.observe(), env.observe()):
                assert all(_same(a, b) for a, b in zip(got, ref_obs, strict=True))
            state = env.state()
            assert _same(state, ref_state) and _same(noisy.state(), ref_state)
            state[:] = 1e9  # a caller changing its copy
            env.observe()[0][:] = 1e9
            assert _same(env.state(), ref_state) and _same(env.observe()[0], ref_obs[0])
            if result.terminated or result.truncated:
                break
    finally:
        noisy.close()


def test_multiwalker_casts_no_lidar_beyond_pettingzoos_step(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without noise, PettingZoo's step casts each walker's lidar once (get_observation in scroll_subroutine);
    the wrapper's observe() and state(), read many times, cast none more. After a perturbation, once more."""
    env: Any = make_env("multiwalker", seed=3)
    calls = {"n": 0}
    walker_cls = type(env._sim.walkers[0])
    original = walker_cls.get_observation

    def counted(self: Any) -> Any:
        calls["n"] += 1
        return original(self)

    monkeypatch.setattr(walker_cls, "get_observation", counted)
    try:
        env.reset(seed=3)
        for actions in seeded_actions(env.spec, 5):
            calls["n"] = 0
            env.step(actions)
            for _ in range(3):
                env.observe()
                env.state()
            assert calls["n"] == 3  # PettingZoo's own, one per walker
        calls["n"] = 0
        env.perturb_physical_state(np.full(env.spec.noise_dim, 0.01))
        env.observe()
        env.state()
        env.observe()
        assert calls["n"] == 3  # re-read once after the bodies moved
    finally:
        env.close()
