"""This project's MADDPG against BenchMARL's on Multiwalker, at matched sizes, the ratio measured in one process.

    .venv-peer/bin/python -m benchmarks.bench_peer [--quick] [--rounds R] [--block STEPS] [--json FILE]
    .venv-peer/bin/python -m benchmarks.bench_peer --sizes      # the parameter counts only (tests/test_peer.py)

BenchMARL (Bettini et al., "BenchMARL: Benchmarking Multi-Agent Reinforcement Learning", JMLR 2024; version 1.5.2,
on torchrl) is the maintained MADDPG a user would pick instead of this project's. It is not a dependency of the
project: ``make peer`` installs it into its own virtualenv ``.venv-peer`` (pinned by ``peer.lock``), with this
project installed there too, so that both run in one process.

Matched (both sides): Multiwalker (PettingZoo SISL ``multiwalker_v10``, 3 walkers, shared reward,
``terminate_on_fall``, episodes of 50 steps, as :mod:`deep.envs.multiwalker`), noise off; per-agent networks (no
parameter sharing) of Table 3's sizes — actors obs 31 → 500 → 128 → 4 (ReLU, Tanh output: BenchMARL's TanhDelta),
critics on the global state (75) and the joint action (12) → 1024 → 512 → 300 → 1; Table 2's batch of 64, γ 0.95,
τ 0.001, replay memory 1e5; one update round (one mini-batch per agent) per 50 environment steps, after a warm-up
of more than 1,024 steps, Gaussian exploration; the CPU, 1 torch thread. BenchMARL's Multiwalker task feeds its
critic the concatenated observations (it does not read PettingZoo's ``state()``); it is told here that the task
has a state (torchrl's PettingZoo wrapper then returns it), so that the two critics have the same input and the
same parameter count (:func:`sizes`). Left as each library has them: BenchMARL's Adam ε and grad clipping, the
replay and exploration implementations, torchrl's collector.

Timing: each side runs in interleaved blocks of ``block`` environment steps (updates included); **CPU steps/s**
is the steps per second of this process's CPU time (``time.process_time``, which other load on the machine does
not enter) of a block, and each side reports the median of its ``rounds`` blocks; the ratio is ours / BenchMARL's.
BenchMARL's blocks drive its own collector and ``Experiment._optimizer_loop`` the way ``Experiment._collection_loop``
does (collect a batch of 50 frames, ``process_batch``, extend the group's buffer, the optimizer steps, the
exploration annealing, ``update_policy_weights_``), without its logging, evaluation and checkpointing (all off).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from deep.algorithms import make_learner
from deep.envs.registry import make_env
from deep.maddpg import MADDPGConfig
from deep.train import run_episode

ENV = "multiwalker"
EPISODE = 50
"""Steps per episode (Table 2); also the steps between update rounds (Alg. 1: one round per episode)."""
WARMUP = 1100
"""Environment steps each side runs before timing (past ``LearnerConfig.learning_starts`` = 1024)."""


@dataclass(frozen=True)
class Sizes:
    """Trainable parameter counts of each side's actors and critics (all agents together)."""

    ours_actor: int
    ours_critic: int
    benchmarl_actor: int
    benchmarl_critic: int


@dataclass(frozen=True)
class PeerResult:
    """Median CPU steps/s of each side over its blocks, the blocks themselves, and the versions measured."""

    ours_steps_per_cpu_s: float
    benchmarl_steps_per_cpu_s: float
    ours_blocks: tuple[float, ...]
    benchmarl_blocks: tuple[float, ...]
    sizes: Sizes
    versions: dict[str, str]

    @property
    def ratio(self) -> float:
        """Ours over BenchMARL's (median CPU steps/s)."""
        return self.ours_steps_per_cpu_s / self.benchmarl_steps_per_cpu_s


def _count(params: Any) -> int:
    return int(sum(p.numel() for p in params if p.requires_grad))


# -- this project's MADDPG ---------------------------------------------------------------------------------------


class OurRunner:
    """This project's MADDPG on its Multiwalker wrapper, driven as ``deep.train`` drives it (``run_episode``)."""

    def __init__(self, seed: int = 0) -> None:
        self.env = make_env(ENV, seed=seed, episode_length=EPISODE)
        cfg = MADDPGConfig()  # Tables 2-3: sizes, batch 64, gamma 0.95, tau 0.001, one round per 50 steps
        self.learner: Any = make_learner("maddpg", self.env.spec, cfg, seed=seed)
        self.learner.set_physical_scale(getattr(self.env, "noise_scale", None))
        self.episode = 0

    def sizes(self) -> tuple[int, int]:
        return _count(self.learner.actor.parameters()), _count(self.learner.critic.parameters())

    def steps(self, n: int) -> int:
        """Run whole episodes until at least ``n`` more environment steps are done; return how many."""
        start = self.learner.steps
        while self.learner.steps - start < n:
            self.learner.begin_episode(self.episode)
            run_episode(self.env, self.learner, seed=self.episode, explore=True)
            self.episode += 1
        return int(self.learner.steps - start)

    def close(self) -> None:
        self.env.close()


# -- BenchMARL's MADDPG --------------------------------------------------------------------------------------------


def _get_env_fun(self: Any, num_envs: int, continuous_actions: bool, seed: int | None, device: Any) -> Any:
    """BenchMARL's ``PettingZooClass.get_env_fun`` with PettingZoo's ``multiwalker_v10`` module handed to torchrl's
    ``PettingZooWrapper`` directly: torchrl's ``PettingZooEnv(task=...)`` first imports PettingZoo's list of all
    environments, which on PettingZoo 1.28 raises (MPE has moved to its own package, mpe2). The wrapper and its
    arguments are those ``PettingZooEnv`` would use, with the state returned (``return_state=True``)."""
    from pettingzoo.sisl import multiwalker_v10
    from torchrl.envs import PettingZooWrapper

    kwargs = {k: v for k, v in self.config.items() if k != "task"}
    return lambda: PettingZooWrapper(
        env=multiwalker_v10.parallel_env(render_mode="rgb_array", **kwargs),
        categorical_actions=True, device=device, seed=seed, return_state=True,
    )


def _task_with_state(base: type) -> type:
    """BenchMARL's PettingZoo task class for Multiwalker, told that the task has a global state (PettingZoo's
    ``state()``) and built through :func:`_get_env_fun`.

    Made once, on first use (benchmarl is importable only in .venv-peer), and bound at module level under its own
    name, because the Experiment pickles its task."""
    cls = globals().get("_MultiwalkerWithState")
    if cls is None:
        cls = type("_MultiwalkerWithState", (base,), {
            "has_state": lambda self: True, "get_env_fun": _get_env_fun, "__module__": __name__,
        })
        globals()["_MultiwalkerWithState"] = cls
    return cls


def _benchmarl_experiment(folder: Path, seed: int) -> Any:
    """BenchMARL's MADDPG Experiment on Multiwalker with the matched settings of the module docstring."""
    from benchmarl.algorithms import MaddpgConfig
    from benchmarl.environments import PettingZooTask
    from benchmarl.environments.pettingzoo.common import PettingZooClass
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    base = PettingZooTask.MULTIWALKER.get_task()
    config = dict(base.config)
    # pettingzoo 1.28 ships multiwalker_v10 (BenchMARL's yaml names v9: _get_env_fun builds v10); the rest as
    # deep.envs.multiwalker.
    config.update(task="multiwalker_v10", max_cycles=EPISODE, shared_reward=True, terminate_on_fall=True,
                  remove_on_fall=False)
    task = _task_with_state(PettingZooClass)(name=base.name, config=config)

    experiment_config = ExperimentConfig.get_from_yaml()
    ours = MADDPGConfig()
    for key, value in {
        "sampling_device": "cpu", "train_device": "cpu", "buffer_device": "cpu",
        "share_policy_params": False, "gamma": ours.gamma, "polyak_tau": ours.tau, "soft_target_update": True,
        "off_policy_collected_frames_per_batch": ours.update_every, "off_policy_n_envs_per_worker": 1,
        "off_policy_n_optimizer_steps": ours.updates_per_round, "off_policy_train_batch_size": ours.batch_size,
        "off_policy_memory_size": ours.buffer_size, "off_policy_init_random_frames": 0,
        "max_n_frames": 10_000_000, "max_n_iters": None, "exploration_anneal_frames": 10_000,
        "evaluation": False, "render": False, "loggers": [], "create_json": False,
        "checkpoint_interval": 0, "checkpoint_at_end": False, "save_folder": str(folder),
    }.items():
        setattr(experiment_config, key, value)
    algorithm_config = MaddpgConfig.get_from_yaml()
    algorithm_config.share_param_critic = False
    actor = MlpConfig(num_cells=list(ours.actor_hidden), activation_class=torch.nn.ReLU, layer_class=torch.nn.Linear)
    critic = MlpConfig(num_cells=list(ours.critic_hidden), activation_class=torch.nn.ReLU,
                       layer_class=torch.nn.Linear)
    return Experiment(task=task, algorithm_config=algorithm_config, model_config=actor, critic_model_config=critic,
                      seed=seed, config=experiment_config)


class BenchMARLRunner:
    """BenchMARL's MADDPG, one collection iteration (50 frames, one update round) at a time."""

    def __init__(self, folder: Path, seed: int = 0) -> None:
        self.exp = _benchmarl_experiment(folder, seed)
        self.iterator = iter(self.exp.collector)
        self.frames = 0

    def sizes(self) -> tuple[int, int]:
        (group,) = self.exp.group_map.keys()
        loss = self.exp.losses[group]
        return (_count(loss.actor_network_params.flatten_keys().values()),
                _count(loss.value_network_params.flatten_keys().values()))

    def _iteration(self) -> int:
        """The body of BenchMARL's ``Experiment._collection_loop`` for one batch (logging off)."""
        exp = self.exp
        batch = next(self.iterator).detach()
        frames = int(batch.numel())
        for group in exp.train_group_map:
            group_batch = batch.exclude(*exp._get_excluded_keys(group)).to(exp.config.train_device)
            group_batch = exp.algorithm.process_batch(group, group_batch).reshape(-1)
            buffer = exp.replay_buffers[group]
            buffer.extend(group_batch.to(buffer.storage.device))
            for _ in range(exp.config.n_optimizer_steps(exp.on_policy)):
                exp._optimizer_loop(group)
            explore = exp.group_policies[group]
            explore = explore[-1] if hasattr(explore, "__getitem__") else explore
            if hasattr(explore, "step"):
                explore.step(frames)
        exp.collector.update_policy_weights_()
        return frames

    def steps(self, n: int) -> int:
        start = self.frames
        while self.frames - start < n:
            self.frames += self._iteration()
        return self.frames - start

    def close(self) -> None:
        self.exp.close()


# -- the measurement ---------------------------------------------------------------------------------------------


def versions() -> dict[str, str]:
    from importlib.metadata import version

    return {p: version(p) for p in ("benchmarl", "torchrl", "tensordict", "torch", "pettingzoo", "numpy")}


def sizes(ours: OurRunner, peer: BenchMARLRunner) -> Sizes:
    """Both sides' parameter counts (actors, critics: all agents together)."""
    (oa, oc), (ba, bc) = ours.sizes(), peer.sizes()
    return Sizes(ours_actor=oa, ours_critic=oc, benchmarl_actor=ba, benchmarl_critic=bc)


def _timed(step: Callable[[int], int], n: int) -> float:
    t0 = time.process_time()
    done = step(n)
    return done / max(time.process_time() - t0, 1e-9)


def measure(*, rounds: int, block: int, seed: int = 0) -> PeerResult:
    """Warm both sides up, then ``rounds`` interleaved timed blocks of ``block`` steps each (module docstring)."""
    with tempfile.TemporaryDirectory(prefix="bench_peer_") as folder:
        ours, peer = OurRunner(seed), BenchMARLRunner(Path(folder), seed)
        try:
            ours.steps(WARMUP)
            peer.steps(WARMUP)
            ours_rates: list[float] = []
            peer_rates: list[float] = []
            for r in range(rounds):  # alternate which side goes first
                pair = [(ours.steps, ours_rates), (peer.steps, peer_rates)]
                for step, rates in pair if r % 2 == 0 else pair[::-1]:
                    rates.append(_timed(step, block))
            return PeerResult(
                ours_steps_per_cpu_s=statistics.median(ours_rates),
                benchmarl_steps_per_cpu_s=statistics.median(peer_rates),
                ours_blocks=tuple(ours_rates), benchmarl_blocks=tuple(peer_rates),
                sizes=sizes(ours, peer), versions=versions(),
            )
        finally:
            ours.close()
            peer.close()


def table(result: PeerResult, *, rounds: int, block: int) -> str:
    s, v = result.sizes, result.versions
    return "\n".join([
        f"MADDPG on {ENV} (episodes of {EPISODE}, noise off), Table 3 sizes, one update round per {EPISODE} steps, "
        f"batch 64; CPU, {torch.get_num_threads()} torch thread; median of {rounds} interleaved blocks of {block} "
        f"steps after {WARMUP} warm-up steps, per second of this process's CPU time. "
        + ", ".join(f"{k} {val}" for k, val in v.items()) + ".",
        "",
        "| MADDPG | CPU steps/s (median) | blocks | actor params | critic params |",
        "|---|---:|---|---:|---:|",
        f"| this project | {result.ours_steps_per_cpu_s:.0f} | {', '.join(f'{x:.0f}' for x in result.ours_blocks)} "
        f"| {s.ours_actor} | {s.ours_critic} |",
        f"| BenchMARL {v['benchmarl']} | {result.benchmarl_steps_per_cpu_s:.0f} | "
        f"{', '.join(f'{x:.0f}' for x in result.benchmarl_blocks)} | {s.benchmarl_actor} | {s.benchmarl_critic} |",
        "",
        f"ratio (this project / BenchMARL): {result.ratio:.2f}×",
    ])


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_peer", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 blocks of 200 steps (a check that it runs)")
    parser.add_argument("--rounds", type=int, default=6, help="timed blocks per side (default 6)")
    parser.add_argument("--block", type=int, default=1000, help="environment steps per block (default 1000)")
    parser.add_argument("--sizes", action="store_true", help="print both sides' parameter counts as JSON and stop")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    if args.rounds < 1 or args.block < 1:
        parser.error("--rounds and --block must be >= 1")
    torch.set_num_threads(1)
    np.random.seed(0)  # noqa: NPY002 — nothing here draws from it; fixed for completeness
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if args.sizes:
            with tempfile.TemporaryDirectory(prefix="bench_peer_") as folder:
                ours, peer = OurRunner(), BenchMARLRunner(Path(folder))
                try:
                    print(json.dumps(dataclasses.asdict(sizes(ours, peer))))
                finally:
                    ours.close()
                    peer.close()
            return 0
        rounds, block = (3, 200) if args.quick else (args.rounds, args.block)
        result = measure(rounds=rounds, block=block)
    print(table(result, rounds=rounds, block=block))
    if args.json is not None:
        args.json.write_text(json.dumps({**dataclasses.asdict(result), "ratio": result.ratio}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
