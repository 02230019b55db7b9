"""Benchmark of the tabular solvers: ``python -m benchmarks.bench_tabular [--quick]``.

1. One robust Bellman sweep (rectangular, kl, ρ_int = ρ_env = 0.5) against one nominal sweep for agent 0 of the
   same random game (S = 1000, two agents with 5 actions each; ``--quick``: S = 200), printed as ratios: the
   evaluation sweep (x fixed), the optimality sweep from cold (no warm start: ``solve_stage`` from scratch; timed
   after one untimed sweep at another V, so one-time costs of the process are not charged) and warm-started
   from the previous sweep (as inside value / policy iteration). Target: robust at most 20× nominal. The
   environment part of a sweep (``environment_worst_case``: Q̲ of the 25,000 rows, shared-cost moment solver) is
   timed on its own, cold and warm-started from the previous multipliers (and warm for the entropy family);
   the rest of a sweep is the stage.
2. How the cost of ``solve_are`` grows with S (100, 300, 1000, 3000; ``--quick``: 50, 100, 200) and with the
   joint action count (S = 100, A_i = 2, 3, 5, 8), as Markdown tables. The game is a seeded random zero-sum
   game (R_1 = −R_0) under kl/rectangular ρ = 0.3 with ``method="minimax"``, the method that scales; the table
   reports the certificate too (minimax is not an ARE for robust sets in general: see ``docs/tabular.md``).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from are_ref import UncertaintySpec, games
from are_ref.game import Game
from are_ref.operators import environment_worst_case, evaluation_operator, nominal_operator, optimality_operator
from benchmarks.common import best_time, environment
from tabular import solve_are

__all__ = ["ScalingRow", "main", "scaling", "sweep_ratios"]


def _zero_sum(n_states: int, n_actions: int, seed: int = 0) -> Game:
    g = games.make("random", n_agents=2, n_states=n_states, n_actions=n_actions, seed=seed, gamma=0.9)
    return Game(rewards=np.stack([g.rewards[0], -g.rewards[0]]), transitions=g.transitions, gamma=g.gamma,
                initial=g.initial, name=f"random zero-sum S={n_states} A={n_actions}")


def sweep_ratios(n_states: int) -> list[tuple[str, float]]:
    """Seconds of one nominal and one robust sweep for agent 0; returns (label, seconds) rows."""
    g = games.make("random", n_agents=2, n_states=n_states, n_actions=5, seed=0, gamma=0.9)
    view = g.agent_view(0)
    R, P = np.asarray(view.rewards), np.asarray(view.transitions)
    rng = np.random.default_rng(0)
    pol = [rng.dirichlet(np.ones(5), size=n_states) for _ in range(2)]
    nu = view.joint_other(pol)
    V = rng.normal(size=n_states)
    spec = UncertaintySpec("kl", 0.5, 0.5)
    # the solvers validate once on entry and sweep with check=False; so does the benchmark
    t_nom_eval = best_time(lambda: nominal_operator(R, P, g.gamma, nu, V, pol[0], check=False))
    t_nom_opt = best_time(lambda: nominal_operator(R, P, g.gamma, nu, V, check=False))
    V2 = V + 1e-3 * rng.normal(size=n_states)
    # "cold" = no warm start from a previous sweep, not the process's first call: one untimed sweep at another V
    # first, so that lazy imports (HiGHS) and the first touch of the work buffers are not charged to it
    V0 = rng.normal(size=n_states)
    evaluation_operator(R, P, g.gamma, nu, V0, pol[0], spec, check=False)
    optimality_operator(R, P, g.gamma, nu, V0, spec, check=False)
    ev = evaluation_operator(R, P, g.gamma, nu, V, pol[0], spec, check=False)
    t_rob_eval_cold = best_time(lambda: evaluation_operator(R, P, g.gamma, nu, V, pol[0], spec, check=False),
                                repeat=2)
    t_rob_eval = best_time(lambda: evaluation_operator(R, P, g.gamma, nu, V2, pol[0], spec, warm=ev,
                                                       check=False), repeat=2)
    first = optimality_operator(R, P, g.gamma, nu, V, spec, check=False)
    t_rob_cold = best_time(lambda: optimality_operator(R, P, g.gamma, nu, V, spec, check=False), repeat=2)
    t_rob_warm = best_time(lambda: optimality_operator(R, P, g.gamma, nu, V2, spec, warm=first, check=False),
                           repeat=2)
    t_check = best_time(lambda: nominal_operator(R, P, g.gamma, nu, V))
    env = environment_worst_case(R, P, g.gamma, V, spec)
    t_env_cold = best_time(lambda: environment_worst_case(R, P, g.gamma, V, spec), repeat=2)
    t_env_warm = best_time(lambda: environment_worst_case(R, P, g.gamma, V2, spec, warm_multiplier=env.multiplier),
                           repeat=2)
    spec_h = UncertaintySpec("entropy", 0.5, 0.5)
    env_h = environment_worst_case(R, P, g.gamma, V, spec_h)
    t_env_h = best_time(lambda: environment_worst_case(R, P, g.gamma, V2, spec_h, warm_multiplier=env_h.multiplier),
                        repeat=2)
    return [
        ("nominal evaluation sweep", t_nom_eval),
        ("nominal optimality sweep", t_nom_opt),
        ("robust evaluation sweep, cold", t_rob_eval_cold),
        ("robust evaluation sweep, warm", t_rob_eval),
        ("robust optimality sweep, cold", t_rob_cold),
        ("robust optimality sweep, warm", t_rob_warm),
        ("environment part of a robust sweep, cold (vs optimality)", t_env_cold),
        ("environment part of a robust sweep, warm (vs optimality)", t_env_warm),
        ("environment part, entropy family, warm (vs optimality)", t_env_h),
        ("(nominal optimality sweep with input validation)", t_check),
    ]


@dataclass(frozen=True)
class ScalingRow:
    """One solve_are measurement: sizes, wall-clock seconds, iterations and the certificate."""

    S: int
    A_i: int
    seconds: float
    iterations: int
    exploitability: float
    certified: bool


def scaling(sizes: Sequence[tuple[int, int]]) -> list[ScalingRow]:
    """solve_are(method="minimax") on random zero-sum games of the given (S, A_i); one row per size."""
    rows = []
    spec = UncertaintySpec("kl", 0.3, 0.3)
    for S, A in sizes:
        g = _zero_sum(S, A)
        t0 = time.perf_counter()
        res = solve_are(g, spec, method="minimax")
        dt = time.perf_counter() - t0
        cert = res.exploitability
        rows.append(ScalingRow(S, A, dt, res.iterations, cert.total, cert.certified))
    return rows


def _table(rows: list[ScalingRow]) -> str:
    lines = ["| S | A_i | joint actions | solve_are (s) | iterations | exploitability | certified |",
             "|---:|---:|---:|---:|---:|---:|:---:|"]
    for r in rows:
        lines.append(f"| {r.S} | {r.A_i} | {r.A_i ** 2} | {r.seconds:.2f} | {r.iterations} | "
                     f"{r.exploitability:.3g} | {'yes' if r.certified else 'no'} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_tabular", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="smaller sizes")
    args = parser.parse_args(argv)
    env = environment()
    print(f"environment: python {env['python']}, numpy {env['numpy']}, {env['cpus']} CPUs, "
          f"load average {env['load_average']}")
    S = 200 if args.quick else 1000
    rows = sweep_ratios(S)
    nominal = {"evaluation": rows[0][1], "optimality": rows[1][1]}
    print(f"\n## One Bellman sweep, agent 0, random game S = {S}, 5 x 5 actions, kl/rectangular rho = 0.5\n")
    print("| sweep | seconds | ratio to the nominal sweep of the same kind |")
    print("|---|---:|---:|")
    for label, t in rows:
        kind = "evaluation" if "evaluation" in label else "optimality"
        print(f"| {label} | {t:.4f} | {t / nominal[kind]:.1f}x |")
    print("\n(target: robust at most 20x nominal)")
    sizes = [(50, 2), (100, 2), (200, 2)] if args.quick else [(100, 2), (300, 2), (1000, 2), (3000, 2)]
    print("\n## solve_are(method='minimax') against S (random zero-sum, 2 actions each, kl/rectangular "
          "0.3)\n")
    print(_table(scaling(sizes)))
    actions = [(100, 2), (100, 3), (100, 5)] if args.quick else [(100, 2), (100, 3), (100, 5), (100, 8)]
    print("\n## solve_are(method='minimax') against the joint action count (S = 100)\n")
    print(_table(scaling(actions)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
