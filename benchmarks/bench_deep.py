"""Training throughput of the deep learners, as ratios against MADDPG and against ARE-AC's reference update round,
measured in the same process.

    python -m benchmarks.bench_deep [--quick] [--envs simple_spread,halfcheetah_2x3] [--algos ...]
                                    [--reference are_ac] [--loop] [--json FILE]

For each environment (default: cooperative navigation ``simple_spread`` and multi-agent MuJoCo ``halfcheetah_2x3``,
both under the "mid" noise of training) and each algorithm, with the paper's network sizes (Tables 2–3) on the CPU:

- **steps/s**: environment steps per second of the training loop, updates included (Alg. 1's cadence, one update
  round per 50 steps), after a warm-up that fills the buffer past ``learning_starts``; all learners of an
  environment run in interleaved blocks and each reports its best block; **CPU steps/s** the same per second of
  this process's CPU time, which other processes on a shared machine disturb far less;
- **× MADDPG**: the CPU throughput divided by MADDPG's (issue 14's target for ARE-AC: ≥ 0.65);
- **× reference**: the CPU throughput of a learner with the fused update round (``AREACConfig.update_impl``, the
  default) divided by the same learner with the reference round (the round as first written), which the rows
  "<algo> (reference)" measure (issue 14's target for ARE-AC: ≥ 1.5);
- **update ms**: the CPU time of the fastest update round; **act+env ms**: the CPU time per environment step
  outside the update rounds (acting, the environment, storing);
- with ``--loop``, **loop CPU steps/s**, **loop update ms** and **batched speed-up**: the same learner with
  per-agent-loop networks instead of stacked weights, and the ratio loop / batched of the update time.

Prints a Markdown table and, per environment, the two target ratios. ``--quick`` shortens the measurement (a
100-step warm-up with ``learning_starts`` lowered to it — the update rounds cost the same, their batch is full — and 3
blocks unless ``--rounds``); numbers are noisy on a shared machine, which is why only ratios within one process are
reported as the result. ``--json FILE`` also writes the CPU steps/s of every (env, algo) for
``are-ref sweep --estimate`` (``benchmarks/bench_deep.json`` is the file it reads by default;
:func:`deep.sweep.estimate.write_throughput`), with the machine (host, processor, cores, load) in its ``how``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from collections.abc import Sequence

import numpy as np
import torch

from deep.algorithms import ALGORITHMS, LEARNERS, make_learner
from deep.are_ac import AREACConfig
from deep.envs.registry import make_env
from deep.train import run_episode

ORDER = ["maddpg", "m3ddpg", "rmaddpg", "are_ac", "gum", "eom", "iom"]
REFERENCE = " (reference)"
"""The suffix of a row measured with the reference update round (``AREACConfig.update_impl = "reference"``)."""
TARGET_MADDPG, TARGET_REFERENCE = 0.65, 1.5
"""Issue 14's targets for ARE-AC: CPU throughput ≥ 0.65 × MADDPG's and ≥ 1.5 × the reference round's."""


@dataclasses.dataclass(frozen=True)
class Measurement:
    """One learner's timings on one environment (the best of the interleaved blocks)."""

    env: str
    algo: str
    """The algorithm, with :data:`REFERENCE` appended for the reference update round."""
    batched: bool
    steps_per_second: float
    """Environment steps per wall-clock second (best block)."""
    steps_per_cpu_second: float
    """Environment steps per second of this process's CPU time (best block): insensitive to other processes."""
    update_ms: float
    """CPU milliseconds of the fastest update round."""
    act_env_ms: float
    """CPU milliseconds per environment step outside the update rounds (the block with the best CPU rate)."""


class _Runner:
    """A learner with its environment, warmed up, that can run timed blocks of training steps."""

    def __init__(self, env_name: str, algo: str, *, batched: bool, warmup: int, reference: bool = False,
                 seed: int = 0) -> None:
        self.env_name, self.algo, self.batched = env_name, algo, batched
        self.label = algo + (REFERENCE if reference else "")
        self.env = make_env(env_name, noise="mid", seed=seed)
        cls = LEARNERS[algo]
        cfg = cls.config_class(**{**getattr(cls, "variant", {})})
        cfg = dataclasses.replace(cfg, batched=batched, learning_starts=min(cfg.learning_starts, warmup))
        if reference:
            if not isinstance(cfg, AREACConfig):
                raise ValueError(f"{algo} has no reference update round (only ARE-AC and its ablations)")
            cfg = dataclasses.replace(cfg, update_impl="reference")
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
        self.block_act_ms: list[float] = []

    def _episode(self) -> None:
        self.learner.begin_episode(self.episode)
        run_episode(self.env, self.learner, seed=self.episode, explore=True)
        self.episode += 1

    def block(self, steps: int) -> None:
        start, t0, c0 = self.learner.steps, time.perf_counter(), time.process_time()
        u0 = len(self.update_times)
        while self.learner.steps - start < steps:
            self._episode()
        done, cpu = self.learner.steps - start, max(time.process_time() - c0, 1e-9)
        self.block_rates.append(done / (time.perf_counter() - t0))
        self.block_cpu_rates.append(done / cpu)
        self.block_act_ms.append(1000.0 * (cpu - sum(self.update_times[u0:])) / done)

    def result(self) -> Measurement:
        ups = sorted(self.update_times)
        best = int(np.argmax(self.block_cpu_rates))
        return Measurement(self.env_name, self.label, self.batched, max(self.block_rates),
                           self.block_cpu_rates[best], 1000.0 * ups[0] if ups else float("nan"),
                           self.block_act_ms[best])

    def close(self) -> None:
        self.env.close()


def run(envs: Sequence[str], algos: Sequence[str], *, quick: bool, references: Sequence[str] = ("are_ac",),
        loop: bool = False, rounds: int | None = None, record: dict[str, dict[str, float]] | None = None) -> str:
    """Measure and return the Markdown table and the target ratios. All learners of an environment are timed in
    interleaved blocks of 100 steps (two update rounds each), and each reports its best block: a fair comparison
    under a varying load. ``references``: the algorithms also measured with the reference update round;
    ``rounds``: the number of blocks (default 3 with ``quick``, else 10)."""
    default_rounds, warmup = (3, 100) if quick else (10, 1100)
    rounds = default_rounds if rounds is None else rounds
    block = 100
    loop_head = " loop CPU steps/s | loop update ms | batched speed-up (update) |" if loop else ""
    lines = [
        f"Training throughput on CPU (torch {torch.__version__}, {torch.get_num_threads()} thread(s), "
        f"{os.cpu_count()} cores), noise mid; best of {rounds} interleaved blocks of {block} steps after {warmup} "
        "warm-up steps; Tables 2–3 network sizes; one update round per 50 steps. steps/s: wall clock; CPU steps/s: "
        "per second of this process's CPU time (the ratios use it: other load on the machine barely enters); "
        "update ms: CPU time of the fastest update round; act+env ms: CPU time per step outside the update rounds.",
        "",
        "| env | algorithm | steps/s | CPU steps/s | × MADDPG | × reference | update ms | act+env ms |" + loop_head,
        "|---|---|---:|---:|---:|---:|---:|---:|" + ("---:|---:|---:|" if loop else ""),
    ]
    summary: list[str] = []
    for env_name in envs:
        keys = [(a, False, True) for a in algos]
        keys += [(a, True, True) for a in algos if a in references]
        keys += [(a, False, False) for a in algos] if loop else []
        runners = {k: _Runner(env_name, k[0], reference=k[1], batched=k[2], warmup=warmup) for k in keys}
        try:
            for _ in range(rounds):
                for r in runners.values():
                    r.block(block)
            res = {k: r.result() for k, r in runners.items()}
        finally:
            for r in runners.values():
                r.close()
        base = res[("maddpg", False, True)].steps_per_cpu_second
        for algo in algos:
            for ref in (False, True):
                if (algo, ref, True) not in res:
                    continue
                m = res[(algo, ref, True)]
                if record is not None:
                    record.setdefault(env_name, {})[m.algo] = m.steps_per_cpu_second
                fast = res.get((algo, False, True))
                slow = res.get((algo, True, True))
                vs_ref = f"{m.steps_per_cpu_second / slow.steps_per_cpu_second:.2f}" if slow is not None else ""
                row = (f"| {env_name} | {m.algo} | {m.steps_per_second:.0f} | {m.steps_per_cpu_second:.0f} | "
                       f"{m.steps_per_cpu_second / base:.2f} | {vs_ref} | {m.update_ms:.1f} | {m.act_env_ms:.2f} |")
                if loop:
                    lp = res[(algo, False, False)]
                    row += (f" {lp.steps_per_cpu_second:.0f} | {lp.update_ms:.1f} | "
                            f"{lp.update_ms / max(m.update_ms, 1e-9):.2f}× |" if not ref else " | | |")
                lines.append(row)
                if ref and fast is not None:
                    summary.append(
                        f"- {env_name}: {algo} / maddpg = {fast.steps_per_cpu_second / base:.2f} (target ≥ "
                        f"{TARGET_MADDPG}); {algo} / {algo}{REFERENCE} = "
                        f"{fast.steps_per_cpu_second / m.steps_per_cpu_second:.2f} (target ≥ {TARGET_REFERENCE}); "
                        f"update round {m.update_ms:.1f} → {fast.update_ms:.1f} ms "
                        f"({m.update_ms / max(fast.update_ms, 1e-9):.2f}×), maddpg's "
                        f"{res[('maddpg', False, True)].update_ms:.1f} ms")
    return "\n".join([*lines, "", *summary])


def machine() -> str:
    """Where the figures were measured: host, processor, cores and the load average at the end."""
    import platform

    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return (f"{platform.node()}, {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
            f"{load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f} (1/5/15 min)")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_deep", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short measurement (seconds per row)")
    parser.add_argument("--envs", default="simple_spread,halfcheetah_2x3", help="comma-separated environment names")
    parser.add_argument("--algos", default=",".join(ORDER), help="comma-separated algorithms (maddpg first)")
    parser.add_argument("--reference", default="are_ac",
                        help="comma-separated ARE-AC variants also measured with the reference update round "
                             "(default: are_ac; '' for none)")
    parser.add_argument("--loop", action="store_true", help="also measure per-agent-loop networks")
    parser.add_argument("--rounds", type=int, help="timed blocks per learner (default: 3 with --quick, else 10)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")
    parser.add_argument("--json", help="also write the CPU steps/s per (env, algo) for are-ref sweep --estimate")
    args = parser.parse_args(argv)
    if args.rounds is not None and args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    references = [a.strip() for a in args.reference.split(",") if a.strip()]
    unknown = [a for a in algos + references if a not in ALGORITHMS]
    if unknown:
        parser.error(f"unknown algorithm(s) {unknown}; expected some of {sorted(ALGORITHMS)}")
    no_ref = [a for a in references if not issubclass(LEARNERS[a].config_class, AREACConfig)]
    if no_ref:
        parser.error(f"--reference: {no_ref} have no reference update round (ARE-AC and its ablations do)")
    if "maddpg" in algos:
        algos.remove("maddpg")
    algos.insert(0, "maddpg")
    algos += [a for a in references if a not in algos]
    torch.set_num_threads(args.threads)
    np.random.seed(0)  # noqa: NPY002 — nothing here draws from it; fixed for completeness
    record: dict[str, dict[str, float]] = {}
    print(run([e.strip() for e in args.envs.split(",") if e.strip()], algos, quick=args.quick,
              references=references, loop=args.loop, rounds=args.rounds, record=record))
    where = machine()
    print(f"\nmeasured on {where}")
    if args.json:
        from deep.sweep.estimate import write_throughput

        how = (f"python -m benchmarks.bench_deep {' '.join(argv if argv is not None else sys.argv[1:])}: steps per "
               f"second of this process's CPU time, {args.threads} torch thread(s), noise mid, batched networks; "
               f"'<algo>{REFERENCE}' is the reference update round; on {where}")
        print(f"throughput written to {write_throughput(args.json, record, how=how)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
