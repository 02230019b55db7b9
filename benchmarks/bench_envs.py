"""The environment wrappers' overhead over the raw simulators, noise off, measured in one process.

    python -m benchmarks.bench_envs [--quick] [--envs simple_spread,multiwalker,...] [--json FILE]

For every environment of :data:`deep.envs.ENV_NAMES` (default: all of them), the same pre-drawn uniform random
actions are stepped through

- **raw**: the simulator's own API as the wrapper drives it — mpe2's and MaMuJoCo's ``parallel_env``
  (``reset(seed)``, ``step({agent: action})``, which returns the observations), PettingZoo SISL's
  ``MultiWalkerEnv`` (one ``step(action, i, is_last)`` per walker, then ``observe(i)`` per walker); a reset every
  50 steps (Table 2's episode length) or when the simulator says the episode ended;
- **raw + state**: the same with the simulator's ``state()`` read once per step, as a centralised critic needs;
- **core** (MaMuJoCo only): the single-agent Gymnasium environment that MaMuJoCo's ``parallel_env`` wraps, stepped
  with the same global action (``map_local_actions_to_global_action``) and reset the same way: the MuJoCo physics,
  reward and the Gymnasium observation (= MaMuJoCo's ``state()``), without MaMuJoCo's per-agent observation
  building (``obsk.build_obs``), which the raw column pays on every step and the wrapper replaces by one index
  gather (:class:`deep.envs.mamujoco.ObsGather`). The wrapper cannot be faster than this floor; its overhead over
  it is the wrapper's whole cost, observations included;
- **wrapper**: ``make_env(name)`` (noise off) driven as ``deep.train.run_episode`` drives it: ``reset``,
  ``state()``, then per step ``step(actions)`` (validated actions, observations, rewards, flags, the info's
  nominal next state) and ``state()``.

Each is timed in interleaved blocks of CPU time (``time.process_time``: other processes on a shared machine do
not enter) and reports its best block; **overhead** = wrapper time per step / raw time per step − 1, the target
being ≤ 15 % on every environment; also shown against raw + state (what a centralised critic's loop must pay at
least) and, on MaMuJoCo, against the core. Prints a Markdown table; ``--json`` also writes the figures.
"""

from __future__ import annotations

import argparse
import importlib
import json
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from deep.envs import ENV_NAMES, make_env
from deep.envs.conformance import random_actions
from deep.envs.mamujoco import MAMUJOCO_TASKS

EPISODE = 50
TARGET = 0.15


@dataclass(frozen=True)
class EnvOverhead:
    """Steps per CPU second of the raw simulator, with its ``state()``, of the core (MaMuJoCo; else None) and of
    the wrapper (best blocks)."""

    env: str
    raw_steps_per_s: float
    raw_state_steps_per_s: float
    wrapper_steps_per_s: float
    core_steps_per_s: float | None = None

    @property
    def overhead(self) -> float:
        """Wrapper time per step over raw time per step, minus 1."""
        return self.raw_steps_per_s / self.wrapper_steps_per_s - 1.0

    @property
    def overhead_vs_state(self) -> float:
        """Wrapper time per step over raw + state() time per step, minus 1."""
        return self.raw_state_steps_per_s / self.wrapper_steps_per_s - 1.0

    @property
    def overhead_vs_core(self) -> float | None:
        """Wrapper time per step over the core's, minus 1 (MaMuJoCo; else None)."""
        return None if self.core_steps_per_s is None else self.core_steps_per_s / self.wrapper_steps_per_s - 1.0


def _raw_stepper(name: str, with_state: bool) -> tuple[Callable[[list[Any], int], None], Callable[[], None]]:
    """(step(actions, seed), close) of the raw simulator behind ``name``: resets every EPISODE steps."""
    count = {"t": 0}
    if name == "multiwalker":
        from pettingzoo.sisl.multiwalker.multiwalker_base import MultiWalkerEnv

        sim = MultiWalkerEnv(n_walkers=3, terminate_on_fall=True, remove_on_fall=False, max_cycles=EPISODE)
        n = sim.n_walkers

        def reset_mw(seed: int) -> None:
            sim._seed(seed)
            sim.reset()
            [sim.observe(i) for i in range(n)]
            if with_state:
                sim.state()

        def step_mw(actions: list[Any], seed: int) -> None:
            if count["t"] == 0:
                reset_mw(seed)
            for i, a in enumerate(actions):
                sim.step(a, i, i == n - 1)
            [sim.observe(i) for i in range(n)]
            if with_state:
                sim.state()
            count["t"] = 0 if (count["t"] + 1 >= EPISODE or any(sim.last_dones)) else count["t"] + 1

        return step_mw, sim.close
    if name in ("simple_spread", "simple_tag", "simple_push", "simple_adversary"):
        from deep.envs.mpe import MPE_SCENARIOS

        sc = MPE_SCENARIOS[name]
        env: Any = importlib.import_module(f"mpe2.{sc.module}").parallel_env(
            continuous_actions=True, max_cycles=EPISODE, **dict(sc.kwargs)
        )
    else:
        from gymnasium_robotics import mamujoco_v1

        scenario, conf = MAMUJOCO_TASKS[name]
        env = mamujoco_v1.parallel_env(scenario, conf, max_episode_steps=EPISODE)
    names = list(env.possible_agents)

    def step_pz(actions: list[Any], seed: int) -> None:
        if count["t"] == 0:
            env.reset(seed=seed)
            if with_state:
                env.state()
        _, _, term, trunc, _ = env.step(dict(zip(names, actions, strict=True)))
        if with_state:
            env.state()
        ended = any(term.values()) or any(trunc.values())
        count["t"] = 0 if (count["t"] + 1 >= EPISODE or ended) else count["t"] + 1

    return step_pz, env.close


def _core_stepper(name: str) -> tuple[Callable[[list[Any], int], None], Callable[[], None]]:
    """(step(actions, seed), close) of the Gymnasium environment inside MaMuJoCo's ``parallel_env`` (the module
    docstring's core): resets every EPISODE steps or when it terminates."""
    from gymnasium_robotics import mamujoco_v1

    scenario, conf = MAMUJOCO_TASKS[name]
    env: Any = mamujoco_v1.parallel_env(scenario, conf, max_episode_steps=EPISODE)
    gym, names = env.single_agent_env, list(env.possible_agents)
    count = {"t": 0}

    def step(actions: list[Any], seed: int) -> None:
        if count["t"] == 0:
            gym.reset(seed=seed)
        global_action = env.map_local_actions_to_global_action(dict(zip(names, actions, strict=True)))
        _, _, term, trunc, _ = gym.step(global_action)
        count["t"] = 0 if (count["t"] + 1 >= EPISODE or term or trunc) else count["t"] + 1

    return step, env.close


def _wrapper_stepper(name: str) -> tuple[Callable[[list[Any], int], None], Callable[[], None]]:
    env = make_env(name, seed=0, episode_length=EPISODE)
    live = {"on": False}

    def step(actions: list[Any], seed: int) -> None:
        if not live["on"]:
            env.reset(seed=seed)
            env.state()
            live["on"] = True
        result = env.step(actions)
        env.state()
        live["on"] = not (result.terminated or result.truncated)

    return step, env.close


def measure(name: str, *, rounds: int, block: int, seed: int = 0) -> EnvOverhead:
    """The three steppers of ``name`` on the same actions, interleaved blocks of ``block`` steps, best of
    ``rounds`` (see the module docstring)."""
    probe = make_env(name, seed=seed)
    rng = np.random.default_rng(seed)
    actions = [random_actions(probe.spec, rng) for _ in range(block)]
    probe.close()
    steppers = {
        "raw": _raw_stepper(name, with_state=False),
        "raw_state": _raw_stepper(name, with_state=True),
        "wrapper": _wrapper_stepper(name),
    }
    if name in MAMUJOCO_TASKS:
        steppers["core"] = _core_stepper(name)
    best = dict.fromkeys(steppers, 0.0)
    try:
        for r in range(rounds + 1):  # the first round warms up
            for key, (step, _) in steppers.items():
                t0 = time.process_time()
                for k, a in enumerate(actions):
                    step(a, seed + 1000 * r + k)
                rate = block / max(time.process_time() - t0, 1e-9)
                if r:
                    best[key] = max(best[key], rate)
    finally:
        for _, close in steppers.values():
            close()
    return EnvOverhead(name, best["raw"], best["raw_state"], best["wrapper"], best.get("core"))


def run(envs: Sequence[str], *, quick: bool, rounds: int | None = None, block: int | None = None
        ) -> tuple[str, list[EnvOverhead]]:
    """Measure ``envs`` (best of ``rounds`` blocks of ``block`` steps; defaults 3 × 300 with ``quick``, else
    7 × 1000) and return the Markdown table with the figures."""
    rounds = rounds if rounds is not None else (3 if quick else 7)
    block = block if block is not None else (300 if quick else 1000)
    results = [measure(name, rounds=rounds, block=block) for name in envs]
    lines = [
        f"Environment wrappers against the raw simulators, noise off, uniform random actions, episodes of {EPISODE}"
        f" steps; best of {rounds} interleaved blocks of {block} steps, per second of this process's CPU time.",
        "",
        "| env | raw steps/s | raw + state() steps/s | core steps/s | wrapper steps/s | overhead vs raw | ≤ 15 % "
        "| vs raw + state() | vs core |",
        "|---|---:|---:|---:|---:|---:|:---:|---:|---:|",
    ]
    for m in results:
        ok = "yes" if m.overhead <= TARGET else "no"
        core = "–" if m.core_steps_per_s is None else f"{m.core_steps_per_s:.0f}"
        vs_core = m.overhead_vs_core
        lines.append(
            f"| {m.env} | {m.raw_steps_per_s:.0f} | {m.raw_state_steps_per_s:.0f} | {core} | "
            f"{m.wrapper_steps_per_s:.0f} | {100 * m.overhead:+.1f} % | {ok} | {100 * m.overhead_vs_state:+.1f} % | "
            f"{'–' if vs_core is None else f'{100 * vs_core:+.1f} %'} |"
        )
    return "\n".join(lines), results


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_envs", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short measurement (a few seconds per environment)")
    parser.add_argument("--envs", default=",".join(ENV_NAMES), help="comma-separated environment names")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    unknown = [e for e in envs if e not in ENV_NAMES]
    if unknown:
        parser.error(f"unknown environment(s) {unknown}; expected some of {list(ENV_NAMES)}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        table, results = run(envs, quick=args.quick)
    print(table)
    if args.json is not None:
        figures = [{**asdict(m), "overhead": m.overhead, "overhead_vs_state": m.overhead_vs_state,
                    "overhead_vs_core": m.overhead_vs_core} for m in results]
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
