"""Conformance check of the :class:`deep.envs.base.MultiAgentEnv` interface, shipped with the package.

Like PettingZoo's ``api_test`` and ``seed_test``, run over every environment (``tests/test_deep_envs.py``), and
usable on a new one before any learner touches it::

    from deep.envs import assert_conforms, make_env
    assert_conforms(lambda: make_env("simple_spread", episode_length=5), steps=12)

What is checked (each failure names the rule and says how to fix it; nothing is only warned about):

1. **spec**: an :class:`EnvSpec` whose fields are consistent (one obs/action dim per agent, positive sizes,
   ``action_low < action_high`` for continuous actions, ``episode_length ≥ 1``, ``noise_dim ≥ 0``).
2. **API**: ``reset`` returns ``n_agents`` float32 arrays of shapes ``(obs_dims[i],)``; ``state()`` a float32
   ``(state_dim,)``; ``step`` a :class:`StepResult` with such observations, float64 rewards ``(n_agents,)``,
   Python-bool flags and a dict ``info``; all finite. ``truncated`` exactly when ``episode_length`` steps are done.
   Returned arrays are not overwritten by later calls (copies, not views of a simulator buffer).
   A :class:`deep.envs.base.PerturbableEnv`'s ``observe()`` equals what ``reset``/``step`` just returned.
3. **action bounds**: a wrong number of actions, an out-of-range or ill-shaped or non-finite action raises
   ValueError (not clipped, not another exception).
4. **physical state**: ``perturb_physical_state`` rejects a delta of the wrong shape or non-finite entries with
   ValueError, raises ValueError when ``noise_dim == 0``, and otherwise changes ``state()``.
5. **determinism**: two environments from the factory, reset with the same seed and fed the same seeded random
   actions, give identical observations, rewards, flags and states; so does one of them reset again.
"""

from __future__ import annotations

import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from deep.envs.base import EnvSpec, MultiAgentEnv, PerturbableEnv, StepResult

__all__ = ["ConformanceReport", "check_env", "assert_conforms", "random_actions"]


@dataclass(frozen=True)
class ConformanceReport:
    """Outcome of :func:`check_env`: ``passed`` iff ``failures`` is empty; each failure says how to fix it."""

    env_name: str
    passed: bool
    failures: tuple[str, ...]
    steps: int

    def __str__(self) -> str:
        if self.passed:
            return f"{self.env_name}: conforms ({self.steps} steps)"
        lines = [f"{self.env_name}: {len(self.failures)} conformance failure(s)"]
        lines += [f"  - {failure}" for failure in self.failures]
        return "\n".join(lines)


def random_actions(spec: EnvSpec, rng: np.random.Generator) -> list[Any]:
    """A uniformly random joint action within the spec's bounds (ints, or float32 arrays)."""
    if spec.discrete:
        return [int(rng.integers(0, n)) for n in spec.action_dims]
    return [rng.uniform(spec.action_low, spec.action_high, size=d).astype(np.float32) for d in spec.action_dims]


class _Failures:
    def __init__(self) -> None:
        self.items: list[str] = []
        self._keys: set[str] = set()

    def add(self, key: str, message: str, fix: str) -> None:
        if key not in self._keys:  # one report per rule, not one per step
            self._keys.add(key)
            self.items.append(f"[{key}] {message}. Fix: {fix}")

    def error(self, key: str, what: str, error: BaseException) -> None:
        where = traceback.format_exception_only(type(error), error)[-1].strip()
        self.add(key, f"{what} raised {where}", "make the call succeed on valid input (see the traceback)")


def _check_spec(spec: Any, f: _Failures) -> bool:
    if not isinstance(spec, EnvSpec):
        f.add("spec", f"env.spec is {type(spec).__name__}, not an EnvSpec", "set env.spec = EnvSpec(...)")
        return False
    ok = True

    def bad(message: str, fix: str) -> None:
        nonlocal ok
        ok = False
        f.add("spec", message, fix)

    if not isinstance(spec.name, str) or not spec.name:
        bad(f"spec.name {spec.name!r} is not a non-empty string", "use the registry name")
    if not isinstance(spec.n_agents, int) or spec.n_agents < 1:
        bad(f"spec.n_agents {spec.n_agents!r} is not an int ≥ 1", "count the learning agents")
        return False
    for field in ("obs_dims", "action_dims"):
        dims = getattr(spec, field)
        if not isinstance(dims, tuple) or len(dims) != spec.n_agents:
            bad(f"spec.{field} {dims!r} is not a tuple of n_agents={spec.n_agents} sizes", "give one size per agent")
        elif not all(isinstance(d, int) and not isinstance(d, bool) and d >= 1 for d in dims):
            bad(f"spec.{field} {dims!r} has an entry that is not an int ≥ 1", "use Python ints ≥ 1")
    for field in ("state_dim", "episode_length"):
        value = getattr(spec, field)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            bad(f"spec.{field} {value!r} is not an int ≥ 1", f"set {field} to a positive Python int")
    if not isinstance(spec.noise_dim, int) or isinstance(spec.noise_dim, bool) or spec.noise_dim < 0:
        bad(f"spec.noise_dim {spec.noise_dim!r} is not an int ≥ 0", "set noise_dim (0 if there is no physical state)")
    if not isinstance(spec.discrete, bool):
        bad(f"spec.discrete {spec.discrete!r} is not a bool", "use True or False")
    if not spec.discrete and not (np.isfinite(spec.action_low) and np.isfinite(spec.action_high)):
        bad("continuous action bounds are not finite", "give finite action_low/action_high")
    elif not spec.discrete and not spec.action_low < spec.action_high:
        bad(f"action_low {spec.action_low} ≥ action_high {spec.action_high}", "give bounds with low < high")
    return ok


def _check_obs(spec: EnvSpec, obs: Any, where: str, f: _Failures) -> None:
    if not isinstance(obs, list) or len(obs) != spec.n_agents:
        f.add(
            f"obs:{where}",
            f"{where} returned {type(obs).__name__} of length {len(obs) if hasattr(obs, '__len__') else '?'}",
            f"return a list of n_agents={spec.n_agents} arrays",
        )
        return
    for i, o in enumerate(obs):
        if not isinstance(o, np.ndarray) or o.dtype != np.float32 or o.shape != (spec.obs_dims[i],):
            desc = f"{o.dtype} {o.shape}" if isinstance(o, np.ndarray) else type(o).__name__
            f.add(
                f"obs:{where}",
                f"{where}: observation {i} is {desc}, expected float32 ({spec.obs_dims[i]},)",
                "return np.float32 arrays of shape (obs_dims[i],) (cast with .astype(np.float32))",
            )
        elif not np.all(np.isfinite(o)):
            f.add(f"obs:{where}", f"{where}: observation {i} has non-finite entries", "keep observations finite")


def _check_state(spec: EnvSpec, env: MultiAgentEnv, where: str, f: _Failures) -> np.ndarray | None:
    try:
        s = env.state()
    except Exception as error:  # any exception is a conformance failure to report
        f.error("state", f"state() {where}", error)
        return None
    if not isinstance(s, np.ndarray) or s.dtype != np.float32 or s.shape != (spec.state_dim,):
        desc = f"{s.dtype} {s.shape}" if isinstance(s, np.ndarray) else type(s).__name__
        f.add("state", f"state() {where} is {desc}, expected float32 ({spec.state_dim},)", "fix state() or state_dim")
        return None
    if not np.all(np.isfinite(s)):
        f.add("state", f"state() {where} has non-finite entries", "keep the state finite")
    return s.copy()


def _check_step(spec: EnvSpec, result: Any, t: int, f: _Failures) -> bool:
    """Check one StepResult (``t`` steps done since reset); returns whether the episode ended."""
    if not isinstance(result, StepResult):
        f.add("step", f"step() returned {type(result).__name__}", "return a deep.envs.base.StepResult")
        return True
    _check_obs(spec, result.obs, "step()", f)
    r = result.rewards
    if not isinstance(r, np.ndarray) or r.dtype != np.float64 or r.shape != (spec.n_agents,):
        desc = f"{r.dtype} {r.shape}" if isinstance(r, np.ndarray) else type(r).__name__
        f.add("rewards", f"rewards are {desc}, expected float64 ({spec.n_agents},)", "return np.float64 (n_agents,)")
    elif not np.all(np.isfinite(r)):
        f.add("rewards", "rewards have non-finite entries", "keep rewards finite")
    for flag in ("terminated", "truncated"):
        if not isinstance(getattr(result, flag), bool):
            f.add("flags", f"{flag} is {type(getattr(result, flag)).__name__}", f"return a Python bool: bool({flag})")
    if not isinstance(result.info, dict):
        f.add("info", f"info is {type(result.info).__name__}", "return a dict")
    if bool(result.truncated) != (t >= spec.episode_length):
        f.add(
            "truncation",
            f"truncated={result.truncated} after {t} steps with episode_length={spec.episode_length}",
            "set truncated exactly when episode_length steps have been taken since reset",
        )
    return bool(result.terminated) or bool(result.truncated) or t >= spec.episode_length


def _check_observe(env: MultiAgentEnv, expected: list[np.ndarray], where: str, f: _Failures) -> None:
    if not isinstance(env, PerturbableEnv):
        return
    try:
        again = env.observe()
    except Exception as error:
        f.error("observe", f"observe() after {where}", error)
        return
    if len(again) != len(expected) or not all(np.array_equal(a, b) for a, b in zip(again, expected, strict=False)):
        f.add("observe", f"observe() after {where} differs from what {where} returned", "re-read the same state")


def _bad_actions(spec: EnvSpec) -> list[tuple[str, list[Any]]]:
    good = random_actions(spec, np.random.default_rng(0))
    cases: list[tuple[str, list[Any]]] = [("one action too many", [*good, good[0]])]
    if spec.n_agents > 1:
        cases.append(("one action too few", good[:-1]))
    if spec.discrete:
        n = spec.action_dims[0]
        cases += [
            (f"action {n} (= action_dims[0])", [n, *good[1:]]),
            ("action -1", [-1, *good[1:]]),
            ("a float action 0.5", [0.5, *good[1:]]),
        ]
    else:
        d = spec.action_dims[0]
        width = spec.action_high - spec.action_low
        cases += [
            ("an action above action_high", [np.full(d, spec.action_high + 0.1 * width, np.float32), *good[1:]]),
            ("an action below action_low", [np.full(d, spec.action_low - 0.1 * width, np.float32), *good[1:]]),
            ("an action of the wrong shape", [np.full(d + 1, spec.action_low, np.float32), *good[1:]]),
            ("a NaN action", [np.full(d, np.nan, np.float32), *good[1:]]),
        ]
    return cases


def _check_bounds(env: MultiAgentEnv, spec: EnvSpec, seed: int, f: _Failures) -> None:
    for label, actions in _bad_actions(spec):
        env.reset(seed)
        try:
            env.step(actions)
        except ValueError:
            continue
        except Exception as error:
            f.add("action-bounds", f"{label} raised {type(error).__name__}: {error}", "raise ValueError instead")
            continue
        f.add("action-bounds", f"{label} was accepted", "validate actions in step() and raise ValueError")


def _check_perturb(env: MultiAgentEnv, spec: EnvSpec, seed: int, f: _Failures) -> None:
    env.reset(seed)
    if spec.noise_dim == 0:
        try:
            env.perturb_physical_state(np.zeros(0))
        except ValueError:
            return
        except Exception as error:
            f.add("perturb", f"noise_dim == 0 but perturb raised {type(error).__name__}", "raise ValueError")
            return
        f.add("perturb", "noise_dim == 0 but perturb_physical_state accepted a delta", "raise ValueError")
        return
    for label, delta in (
        ("a delta of the wrong shape", np.zeros(spec.noise_dim + 1)),
        ("a NaN delta", np.full(spec.noise_dim, np.nan)),
    ):
        try:
            env.perturb_physical_state(delta)
        except ValueError:
            continue
        except Exception as error:
            f.add("perturb", f"{label} raised {type(error).__name__}: {error}", "raise ValueError instead")
            continue
        f.add("perturb", f"{label} was accepted", "validate delta's shape (noise_dim,) and finiteness")
    env.reset(seed)
    before = _check_state(spec, env, "before perturbing", f)
    try:
        env.perturb_physical_state(np.full(spec.noise_dim, 0.1))
    except Exception as error:
        f.error("perturb", "perturb_physical_state(0.1·ones)", error)
        return
    after = _check_state(spec, env, "after perturbing", f)
    if before is not None and after is not None and np.array_equal(before, after):
        f.add("perturb", "a nonzero delta left state() unchanged", "move the physical state that state() reads")


@dataclass(frozen=True)
class _Trajectory:
    arrays: tuple[np.ndarray, ...]
    flags: tuple[tuple[bool, bool], ...]


def _rollout(env: MultiAgentEnv, spec: EnvSpec, steps: int, seed: int, f: _Failures, *, check: bool) -> _Trajectory:
    """Run ``steps`` seeded random steps (resetting with seed + k after the k-th episode), recording everything."""
    rng = np.random.default_rng(seed)
    arrays: list[np.ndarray] = []
    flags: list[tuple[bool, bool]] = []
    episode = 0
    obs = env.reset(seed)
    returned: list[np.ndarray] = [] if not check else [o for o in obs if isinstance(o, np.ndarray)]
    snapshots = [o.copy() for o in returned]
    if check:
        _check_obs(spec, obs, "reset()", f)
        _check_observe(env, obs, "reset()", f)
    arrays += [np.array(o, copy=True) for o in obs]
    state = _check_state(spec, env, "after reset()", f) if check else env.state().copy()
    if state is not None:
        arrays.append(state)
    t = 0
    for _ in range(steps):
        result = env.step(random_actions(spec, rng))
        t += 1
        done = _check_step(spec, result, t, f) if check else (result.terminated or result.truncated)
        if check and isinstance(result, StepResult):
            _check_observe(env, result.obs, "step()", f)
            returned += [o for o in result.obs if isinstance(o, np.ndarray)]
            snapshots += [o.copy() for o in result.obs if isinstance(o, np.ndarray)]
        arrays += [np.array(o, copy=True) for o in result.obs]
        arrays.append(np.array(result.rewards, copy=True))
        flags.append((bool(result.terminated), bool(result.truncated)))
        state = _check_state(spec, env, "after step()", f) if check else env.state().copy()
        if state is not None:
            arrays.append(state)
        if done:
            episode += 1
            obs = env.reset(seed + episode)
            arrays += [np.array(o, copy=True) for o in obs]
            t = 0
    if check and not all(np.array_equal(a, b, equal_nan=True) for a, b in zip(returned, snapshots, strict=True)):
        f.add(
            "aliasing",
            "an observation array returned earlier was overwritten by a later call",
            "return copies (np.array(x, dtype=np.float32)), not views of a simulator buffer",
        )
    return _Trajectory(tuple(arrays), tuple(flags))


def _same(a: _Trajectory, b: _Trajectory) -> bool:
    return (
        a.flags == b.flags
        and len(a.arrays) == len(b.arrays)
        and all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a.arrays, b.arrays, strict=True))
    )


def check_env(env_factory: Callable[[], MultiAgentEnv], *, steps: int = 20, seed: int = 0) -> ConformanceReport:
    """Run every check of the module docstring on environments built by ``env_factory``.

    ``steps`` random steps per rollout (keep ``episode_length`` below it to exercise truncation and reset).
    Exceptions raised by the environment are reported as failures, not propagated.
    """
    if steps < 1:
        raise ValueError(f"steps must be ≥ 1, got {steps}")
    f = _Failures()
    try:
        env = env_factory()
    except Exception as error:
        f.error("construct", "env_factory()", error)
        return ConformanceReport("?", False, tuple(f.items), steps)
    name = getattr(getattr(env, "spec", None), "name", type(env).__name__)
    others: list[MultiAgentEnv] = []
    try:
        if not isinstance(env, MultiAgentEnv):
            f.add("protocol", f"{type(env).__name__} lacks part of MultiAgentEnv", "implement spec, reset, step, ...")
        if not _check_spec(getattr(env, "spec", None), f):
            return ConformanceReport(str(name), False, tuple(f.items), steps)
        spec = env.spec
        try:
            first = _rollout(env, spec, steps, seed, f, check=True)
        except Exception as error:
            f.error("rollout", "a seeded random rollout", error)
            return ConformanceReport(str(name), False, tuple(f.items), steps)
        try:
            other = env_factory()
            others.append(other)
            if not _same(first, _rollout(other, spec, steps, seed, f, check=False)):
                f.add(
                    "determinism",
                    "two environments reset with the same seed diverged under the same actions",
                    "seed every random generator the environment uses from reset(seed)",
                )
            if not _same(first, _rollout(env, spec, steps, seed, f, check=False)):
                f.add(
                    "determinism",
                    "reset(seed) again on the same environment did not replay the trajectory",
                    "re-seed all state in reset(seed) (no state may leak across episodes)",
                )
        except Exception as error:
            f.error("determinism", "a repeated rollout", error)
        for check in (_check_bounds, _check_perturb):
            try:
                check(env, spec, seed, f)
            except Exception as error:
                f.error(check.__name__.removeprefix("_check_"), check.__name__, error)
    finally:
        for e in (env, *others):
            try:
                e.close()
            except Exception as error:
                f.error("close", "close()", error)
    return ConformanceReport(str(name), not f.items, tuple(f.items), steps)


def assert_conforms(env_factory: Callable[[], MultiAgentEnv], *, steps: int = 20, seed: int = 0) -> ConformanceReport:
    """:func:`check_env`, raising AssertionError listing the failures (with their fixes) when there are any."""
    report = check_env(env_factory, steps=steps, seed=seed)
    if not report.passed:
        raise AssertionError(str(report))
    return report
