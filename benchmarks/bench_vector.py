"""Vectorised rollouts: training throughput of ARE-AC and MADDPG with K environment copies, as ratios against K = 1
measured in the same process.

    python -m benchmarks.bench_vector [--quick] [--env simple_spread] [--algos are_ac,maddpg] [--ks 1,8,64]
                                      [--device cpu|cuda] [--threads 1]

For each algorithm and each K, with the paper's network sizes (Tables 2–3), noise "mid" in training, the loop of
``deep.train`` itself (:func:`deep.train.step_copies` on a :class:`deep.envs.vector.VectorEnv`: one forward pass
per network per step on the K observations, Table 2's one update round per 50 environment steps counting every
copy's steps), after a warm-up that fills the buffer past ``learning_starts``:

- **training CPU steps/s**: environment steps per second of this process's CPU time, updates included, and
  **× K=1**, the ratio to the same algorithm with one environment;
- **rollout CPU steps/s**: the same without the CPU time spent in update rounds (acting, the K environment
  steps, storing): the part vectorising changes, and its ratio to K = 1;
- **act ms/step**: CPU milliseconds of ``act_batch`` per environment step (the networks' batch-1 cost that a GPU
  needs amortised);
- **update ms**: CPU milliseconds of the median update round.

Every (algorithm, K) runs in interleaved blocks of the same number of environment steps and reports its best
block, so that a varying load on a shared machine enters every row alike; only ratios within one run are the
result. ``--device cuda`` runs the learners on a GPU (the environments stay on the CPU); the CPU-time figures then
miss the GPU's own time, so read the wall steps/s column.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from collections.abc import Sequence

import numpy as np
import torch

from deep.algorithms import ALGORITHMS
from deep.envs.vector import VectorEnv, make_vector_env
from deep.learner import MultiAgentLearner
from deep.train import TrainConfig, make_env_for, make_learner_for, step_copies


@dataclasses.dataclass(frozen=True)
class Measurement:
    """One (algorithm, K)'s timings, from its best block."""

    algo: str
    k: int
    steps_per_second: float
    """Environment steps per wall-clock second, updates included."""
    steps_per_cpu_second: float
    """Environment steps per second of this process's CPU time, updates included."""
    rollout_steps_per_cpu_second: float
    """The same, less the CPU time of the update rounds."""
    act_ms_per_step: float
    """CPU milliseconds in ``act_batch`` per environment step."""
    update_ms: float
    """CPU milliseconds of the median update round."""


class _Runner:
    """A learner on K copies, warmed up, that runs timed blocks of training steps."""

    def __init__(self, env: str, algo: str, k: int, *, warmup: int, device: str, seed: int = 0) -> None:
        self.algo, self.k = algo, k
        cfg = TrainConfig(env=env, algo=algo, noise="mid", seed=seed, device=device, num_envs=k, out="unused",
                          config={"learning_starts": warmup})
        self.vec: VectorEnv = make_vector_env(lambda _c: make_env_for(cfg, noise="mid", seed=seed), k, seed=seed)
        with torch.random.fork_rng():
            self.learner: MultiAgentLearner = make_learner_for(cfg, self.vec.envs[0])
        self.update_times: list[float] = []
        self.act_time = 0.0
        learner = self.learner
        real_update, real_act = learner.run_updates, learner.act_batch

        def timed_update(rounds: int) -> list[dict[str, float]]:
            t = time.process_time()
            out = real_update(rounds)
            if rounds:
                self.update_times += [(time.process_time() - t) / rounds] * rounds
            return out

        def timed_act(*args: object, **kwargs: object) -> object:
            t = time.process_time()
            out = real_act(*args, **kwargs)  # type: ignore[arg-type]
            self.act_time += time.process_time() - t
            return out

        learner.run_updates = timed_update  # type: ignore[method-assign]
        learner.act_batch = timed_act  # type: ignore[method-assign, assignment]
        self.obs = self.vec.reset(0, 10**12)  # copies never run out of episodes
        self.states = self.vec.states
        self._run(warmup + k)
        self.update_times.clear()
        self.blocks: list[Measurement] = []

    def _run(self, steps: int) -> None:
        start = self.learner.steps
        while self.learner.steps - start < steps:
            out = step_copies(self.vec, self.learner, self.obs, self.states)
            self.obs, self.states = out.step.obs, out.step.states

    def block(self, steps: int) -> None:
        start, n_up, self.act_time = self.learner.steps, len(self.update_times), 0.0
        t0, c0 = time.perf_counter(), time.process_time()
        self._run(steps)
        wall, cpu = time.perf_counter() - t0, max(time.process_time() - c0, 1e-9)
        done = self.learner.steps - start
        up = float(sum(self.update_times[n_up:]))
        self.blocks.append(Measurement(self.algo, self.k, done / wall, done / cpu, done / max(cpu - up, 1e-9),
                                       1000.0 * self.act_time / done, float("nan")))

    def result(self) -> Measurement:
        best = max(self.blocks, key=lambda m: m.steps_per_cpu_second)
        ups = self.update_times
        return dataclasses.replace(
            best, steps_per_second=max(m.steps_per_second for m in self.blocks),
            rollout_steps_per_cpu_second=max(m.rollout_steps_per_cpu_second for m in self.blocks),
            act_ms_per_step=min(m.act_ms_per_step for m in self.blocks),
            update_ms=1000.0 * statistics.median(ups) if ups else float("nan"))

    def close(self) -> None:
        self.vec.close()


def run(env: str, algos: Sequence[str], ks: Sequence[int], *, quick: bool, device: str = "cpu") -> str:
    """Measure and return the Markdown table (module docstring)."""
    repeats, block = (2, 640) if quick else (3, 3200)
    warmup = 256 if quick else 1024
    lines = [
        f"Vectorised rollouts on {env} ({device}; torch {torch.__version__}, {torch.get_num_threads()} thread(s)), "
        f"noise mid, Tables 2–3 network sizes, one update round per 50 environment steps (every copy's counted); "
        f"best of {repeats} interleaved blocks of {block} environment steps after {warmup} warm-up steps. CPU "
        "steps/s are per second of this process's CPU time; x K=1 divides by the same algorithm's K = 1 figure.",
        "",
        "| algorithm | K | steps/s (wall) | training CPU steps/s | x K=1 | rollout CPU steps/s | x K=1 | act ms/step "
        "| update ms |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    runners = {(a, k): _Runner(env, a, k, warmup=warmup, device=device) for a in algos for k in ks}
    try:
        for _ in range(repeats):
            for r in runners.values():
                r.block(block)
        res = {key: r.result() for key, r in runners.items()}
    finally:
        for r in runners.values():
            r.close()
    for a in algos:
        base = res[(a, ks[0])]
        for k in ks:
            m = res[(a, k)]
            lines.append(
                f"| {a} | {k} | {m.steps_per_second:.0f} | {m.steps_per_cpu_second:.0f} | "
                f"{m.steps_per_cpu_second / base.steps_per_cpu_second:.2f} | {m.rollout_steps_per_cpu_second:.0f} | "
                f"{m.rollout_steps_per_cpu_second / base.rollout_steps_per_cpu_second:.2f} | "
                f"{m.act_ms_per_step:.3f} | {m.update_ms:.1f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_vector", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short measurement (a check of the script)")
    parser.add_argument("--env", default="simple_spread", help="environment (default: simple_spread)")
    parser.add_argument("--algos", default="are_ac,maddpg", help="comma-separated algorithms (default: are_ac,maddpg)")
    parser.add_argument("--ks", default="1,8,64", help="comma-separated K, the first is the reference (default 1,8,64)")
    parser.add_argument("--device", default="cpu", help="torch device of the learners (default: cpu)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")
    args = parser.parse_args(argv)
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    unknown = [a for a in algos if a not in ALGORITHMS]
    if unknown:
        parser.error(f"unknown algorithm(s) {unknown}; expected some of {sorted(ALGORITHMS)}")
    try:
        ks = [int(k) for k in args.ks.split(",") if k.strip()]
    except ValueError:
        parser.error(f"--ks: comma-separated positive integers, got {args.ks!r}")
    if not ks or min(ks) < 1:
        parser.error(f"--ks: comma-separated positive integers, got {args.ks!r}")
    torch.set_num_threads(args.threads)
    np.random.seed(0)  # noqa: NPY002 — nothing here draws from it; fixed for completeness
    print(run(args.env, algos, ks, quick=args.quick, device=args.device))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
