"""Training throughput of the deep learners, as ratios against MADDPG measured in the same process.

    python -m benchmarks.bench_deep [--quick] [--envs simple_spread,halfcheetah_2x3] [--algos ...] [--json FILE]

For each environment (default: cooperative navigation ``simple_spread`` and multi-agent MuJoCo ``halfcheetah_2x3``,
both under the "mid" noise of training) and each algorithm, with the paper's network sizes (Tables 2–3) on the CPU:

- **steps/s**: environment steps per second of the training loop, updates included (Alg. 1's cadence, one update
  round per 50 steps), after a warm-up that fills the buffer past ``learning_starts``; all learners of an
  environment run in interleaved blocks and each reports its best block; **CPU steps/s** the same per second of
  this process's CPU time, which other processes on a shared machine do not disturb;
- **× MADDPG**: the CPU throughput divided by MADDPG's (the target for ARE-AC is ≥ 0.4);
- **update ms**: the CPU time of the fastest update round;
- **loop CPU steps/s**, **loop update ms** and **batched speed-up**: the same learner with per-agent-loop networks
  instead of stacked weights, and the ratio loop / batched of the update time (what batching the agents' networks
  buys).

Prints a Markdown table. ``--quick`` shortens the measurement (seconds per row); numbers are noisy on a shared
machine, which is why only ratios within one process are reported as the result. ``--json FILE`` also writes the
CPU steps/s of every (env, algo) for ``are-ref sweep --estimate`` (``benchmarks/bench_deep.json`` is the file it
reads by default; :func:`deep.sweep.estimate.write_throughput`).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence

import numpy as np
import torch

from deep.algorithms import ALGORITHMS, LEARNERS, make_learner
from deep.envs.registry import make_env
from deep.train import run_episode

ORDER = ["maddpg", "m3ddpg", "rmaddpg", "are_ac", "gum", "eom", "iom"]


@dataclasses.dataclass(frozen=True)
class Measurement:
    """One learner's timings on one environment (the best of the interleaved blocks)."""

    env: str
    algo: str
    batched: bool
    steps_per_second: float
    """Environment steps per wall-clock second (best block)."""
    steps_per_cpu_second: float
    """Environment steps per second of this process's CPU time (best block): insensitive to other processes."""
    update_ms: float
    """CPU milliseconds of the fastest update round."""


class _Runner:
    """A learner with its environment, warmed up, that can run timed blocks of training steps."""

    def __init__(self, env_name: str, algo: str, *, batched: bool, warmup: int, seed: int = 0) -> None:
        self.env_name, self.algo, self.batched = env_name, algo, batched
        self.env = make_env(env_name, noise="mid", seed=seed)
        cfg = LEARNERS[algo].config_class(**{**getattr(LEARNERS[algo], "variant", {})})
        cfg = dataclasses.replace(cfg, batched=batched, learning_starts=min(cfg.learning_starts, warmup))
        with torch.random.fork_rng():
            self.learner = make_learner(algo, self.env.spec, cfg, seed=seed)
        self.learner.set_physical_scale(getattr(self.env, "noise_scale", None))
        self.episode = 0
        self.update_times: list[float] = []
        real_update = self.learner.update

        def timed_update() -> dict[str, float]:
            t = time.process_time()
            out = real_update()
            self.update_times.append(time.process_time() - t)
            return out

        self.learner.update = timed_update  # type: ignore[method-assign]
        while self.learner.steps < warmup:
            self._episode()
        self.update_times.clear()
        self.block_rates: list[float] = []
        self.block_cpu_rates: list[float] = []

    def _episode(self) -> None:
        self.learner.begin_episode(self.episode)
        run_episode(self.env, self.learner, seed=self.episode, explore=True)
        self.episode += 1

    def block(self, steps: int) -> None:
        start, t0, c0 = self.learner.steps, time.perf_counter(), time.process_time()
        while self.learner.steps - start < steps:
            self._episode()
        self.block_rates.append((self.learner.steps - start) / (time.perf_counter() - t0))
        self.block_cpu_rates.append((self.learner.steps - start) / max(time.process_time() - c0, 1e-9))

    def result(self) -> Measurement:
        ups = sorted(self.update_times)
        return Measurement(self.env_name, self.algo, self.batched, max(self.block_rates), max(self.block_cpu_rates),
                           1000.0 * ups[0] if ups else float("nan"))

    def close(self) -> None:
        self.env.close()


def run(envs: Sequence[str], algos: Sequence[str], *, quick: bool, record: dict[str, dict[str, float]] | None = None
        ) -> str:
    """Measure and return the Markdown table. All learners of an environment are timed in interleaved blocks of
    100 steps (two update rounds each), and each reports its best block: a fair comparison under a varying load."""
    rounds, warmup = (3, 100) if quick else (10, 1100)
    block = 100
    lines = [
        f"Training throughput on CPU (torch {torch.__version__}, {torch.get_num_threads()} thread(s)), noise mid; "
        f"best of {rounds} interleaved blocks of {block} steps after {warmup} warm-up steps; Tables 2–3 network "
        "sizes; one update round per 50 steps. steps/s: wall clock; CPU steps/s: per second of this process's CPU "
        "time (the ratio × MADDPG uses it: other load on the machine does not enter); update ms: CPU time of the "
        "fastest update round.",
        "",
        "| env | algorithm | steps/s | CPU steps/s | × MADDPG | update ms | loop CPU steps/s | loop update ms "
        "| batched speed-up (update) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for env_name in envs:
        runners = {(a, b): _Runner(env_name, a, batched=b, warmup=warmup) for a in algos for b in (True, False)}
        try:
            for _ in range(rounds):
                for r in runners.values():
                    r.block(block)
            res = {k: r.result() for k, r in runners.items()}
        finally:
            for r in runners.values():
                r.close()
        base = res[("maddpg", True)].steps_per_cpu_second
        for algo in algos:
            m, loop = res[(algo, True)], res[(algo, False)]
            if record is not None:
                record.setdefault(env_name, {})[algo] = m.steps_per_cpu_second
            lines.append(
                f"| {env_name} | {algo} | {m.steps_per_second:.0f} | {m.steps_per_cpu_second:.0f} | "
                f"{m.steps_per_cpu_second / base:.2f} | {m.update_ms:.1f} | {loop.steps_per_cpu_second:.0f} | "
                f"{loop.update_ms:.1f} | {loop.update_ms / max(m.update_ms, 1e-9):.2f}× |"
            )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_deep", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short measurement (seconds per row)")
    parser.add_argument("--envs", default="simple_spread,halfcheetah_2x3", help="comma-separated environment names")
    parser.add_argument("--algos", default=",".join(ORDER), help="comma-separated algorithms (maddpg first)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")
    parser.add_argument("--json", help="also write the CPU steps/s per (env, algo) for are-ref sweep --estimate")
    args = parser.parse_args(argv)
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    unknown = [a for a in algos if a not in ALGORITHMS]
    if unknown:
        parser.error(f"unknown algorithm(s) {unknown}; expected some of {sorted(ALGORITHMS)}")
    if "maddpg" in algos:
        algos.remove("maddpg")
    algos.insert(0, "maddpg")
    torch.set_num_threads(args.threads)
    np.random.seed(0)  # noqa: NPY002 — nothing here draws from it; fixed for completeness
    record: dict[str, dict[str, float]] = {}
    print(run([e.strip() for e in args.envs.split(",") if e.strip()], algos, quick=args.quick, record=record))
    if args.json:
        from deep.sweep.estimate import write_throughput

        how = (f"python -m benchmarks.bench_deep {' '.join(argv if argv is not None else sys.argv[1:])}: steps per "
               f"second of this process's CPU time, {args.threads} torch thread(s), noise mid, batched networks")
        print(f"throughput written to {write_throughput(args.json, record, how=how)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
