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
- **GFLOP** and **GFLOP/s**: the floating-point operations of one update round (matrix products, as
  :class:`torch.utils.flop_counter.FlopCounterMode` counts them: every multiply-add of ``mm``/``bmm``/``baddbmm``
  and their backward passes as two; the elementwise work, Adam and the Polyak averages are not counted) and that
  count over the fastest round's CPU time: how efficiently a round uses the processor, which
  :func:`matmul_peak` bounds (the rate of one batched product of the critics' widest layer, Table 3);
- with ``--loop``, **loop CPU steps/s**, **loop update ms** and **batched speed-up**: the same learner with
  per-agent-loop networks instead of stacked weights, and the ratio loop / batched of the update time.

Prints a Markdown table and, per environment, the two target ratios and :func:`ratio_ceiling`: the largest
``× MADDPG`` an implementation of ARE-AC's round could reach on this processor if its round ran at the peak matmul
rate and its acting cost no more than MADDPG's, and the matmul rate its round would need for the target at its
measured acting cost. ``--quick`` shortens the measurement (a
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
    update_gflop: float
    """Matrix-product GFLOP of one update round (:class:`torch.utils.flop_counter.FlopCounterMode`)."""

    @property
    def gflops(self) -> float:
        """The round's matrix-product GFLOP per CPU second of its fastest round."""
        return self.update_gflop / max(self.update_ms / 1000.0, 1e-12)


@dataclasses.dataclass(frozen=True)
class Ceiling:
    """What the matmul count says about a learner's ratio to MADDPG on one processor (:func:`ratio_ceiling`)."""

    ceiling: float
    """The largest × MADDPG reachable if the learner's round ran at ``peak_gflops`` and it acted at MADDPG's
    measured cost per step: MADDPG's time per step over act_MADDPG + GFLOP / (peak · update_every)."""
    needed_gflops: float
    """The matmul rate (GFLOP per CPU second) the learner's round would need for ``target`` × MADDPG at its own
    measured acting cost; ``inf`` where that acting cost alone exceeds the target's time per step."""
    needed_gflops_maddpg_acting: float
    """The same rate if the learner acted at MADDPG's measured cost per step."""
    peak_gflops: float
    target: float


def ratio_ceiling(maddpg: Measurement, other: Measurement, *, peak_gflops: float, update_every: int,
                  target: float = TARGET_MADDPG) -> Ceiling:
    """A ceiling on ``other``'s CPU throughput ratio to MADDPG from counted work: a round of G GFLOP takes at least
    G / peak seconds, and a learner that evaluates MADDPG's actors and steps the same environment spends at least
    MADDPG's acting time per step, so

        ratio ≤ t_MADDPG / (act_MADDPG + G / (peak · update_every)),   t_MADDPG = 1 / (MADDPG's CPU steps/s),

    and the target ratio r needs a rate G / (update_every · (t_MADDPG / r − act)) at an acting cost ``act`` per step
    (the learner's own, and MADDPG's). Times in seconds; ``peak_gflops`` from :func:`matmul_peak`."""
    if peak_gflops <= 0 or update_every < 1 or target <= 0:
        raise ValueError(f"need peak_gflops > 0, update_every >= 1 and target > 0; got {peak_gflops}, "
                         f"{update_every}, {target}")
    t_m = 1.0 / maddpg.steps_per_cpu_second
    best = maddpg.act_env_ms / 1000.0 + other.update_gflop / (peak_gflops * update_every)

    def needed(act_ms: float) -> float:
        room = t_m / target - act_ms / 1000.0
        return other.update_gflop / (update_every * room) if room > 0 else float("inf")

    return Ceiling(t_m / best, needed(other.act_env_ms), needed(maddpg.act_env_ms), peak_gflops, target)


def matmul_peak(batch: int = 64, widths: tuple[int, int] = (1024, 512), members: int = 3, repeats: int = 30) -> float:
    """GFLOP per CPU second of one batched product (members, batch, widths[0]) × (members, widths[0], widths[1]) —
    the critics' widest layer (Table 3: 1024 → 512) at Table 2's batch for three agents — the best of ``repeats``:
    the rate a round made only of such products would reach on this processor with the current torch threads."""
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(members, batch, widths[0], generator=gen)
    w = torch.randn(members, widths[0], widths[1], generator=gen)
    best = float("inf")
    for _ in range(repeats):
        t = time.process_time()
        torch.bmm(a, w)
        best = min(best, time.process_time() - t)
    return 2.0 * members * batch * widths[0] * widths[1] / max(best, 1e-9) / 1e9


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
        real_update = self.real_update = self.learner.update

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
                           self.block_act_ms[best], self.count_flops())

    def count_flops(self) -> float:
        """GFLOP of one more (untimed) update round, counted by torch's FLOP counter (matrix products only)."""
        from torch.utils.flop_counter import FlopCounterMode

        with FlopCounterMode(display=False) as counter:
            self.real_update()
        return counter.get_total_flops() / 1e9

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
        "update ms: CPU time of the fastest update round; act+env ms: CPU time per step outside the update rounds; "
        "GFLOP: matrix-product work of one update round (torch's FLOP counter); GFLOP/s: that over the fastest round.",
        "",
        "| env | algorithm | steps/s | CPU steps/s | × MADDPG | × reference | update ms | act+env ms | GFLOP "
        "| GFLOP/s |" + loop_head,
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|" + ("---:|---:|---:|" if loop else ""),
    ]
    summary: list[str] = []
    peak = matmul_peak()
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
            every = {k: int(r.learner.config.update_every) for k, r in runners.items()}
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
                       f"{m.steps_per_cpu_second / base:.2f} | {vs_ref} | {m.update_ms:.1f} | {m.act_env_ms:.2f} | "
                       f"{m.update_gflop:.2f} | {m.gflops:.0f} |")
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
        for algo in algos:
            if algo == "maddpg" or (algo, False, True) not in res:
                continue
            c = ratio_ceiling(res[("maddpg", False, True)], res[(algo, False, True)], peak_gflops=peak,
                              update_every=every[(algo, False, True)])
            m = res[(algo, False, True)]
            summary.append(
                f"- {env_name}: {algo}'s round {m.update_gflop:.2f} GFLOP at {m.gflops:.0f} GFLOP/s (maddpg "
                f"{res[('maddpg', False, True)].update_gflop:.2f} at {res[('maddpg', False, True)].gflops:.0f}); "
                f"ceiling on × MADDPG at the matmul peak {peak:.0f} GFLOP/s and MADDPG's acting cost: "
                f"{c.ceiling:.2f}; × MADDPG ≥ {c.target} needs {c.needed_gflops:.0f} GFLOP/s at its own acting "
                f"cost, {c.needed_gflops_maddpg_acting:.0f} at MADDPG's")
    return "\n".join([*lines, "", f"matmul peak (matmul_peak): {peak:.0f} GFLOP/s", *summary])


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
