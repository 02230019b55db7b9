"""Throughput of the inner solvers against their cvxpy definitions, measured as ratios in one run.

- ``worst_case`` on a batch of 100,000 rows of size 25 (both families) against one cvxpy/CLARABEL solve of the
  definition (mean over 20 solves); target ≥ 1000× per instance.
- ``solve_stage`` on a batch of 1,000 stage games with k = |A_i| = 5 own actions and n = |A_−i| = 25 joint
  actions of the others (both families) against cvxpy per game (mean over 10); target ≥ 100×.

Instances: costs / payoffs standard normal, nominal rows Dirichlet(1), radii log-uniform in [0.01, 1], from
a fixed seed. The fast solvers are timed on the whole batch (best of ``--repeat`` runs) and divided by its
size; cvxpy on the batch's first instances, after one untimed warm-up solve.

Usage: ``python -m benchmarks.bench_inner [--quick] [--only worst_case|stage] [--json PATH] [--repeat R]
[--clock wall|cpu]``.
``--quick`` shrinks the batches tenfold and the cvxpy samples to 5 (a smoke run; its ratios understate the
batched speed-up). ``--clock cpu`` times this process's CPU time instead of wall time: on cores shared with
other jobs, wall time inflates both sides, and not by the same factor. ``--only`` runs one of the two parts
(the instances are the same as in a full run).
"""

from __future__ import annotations

import argparse
import warnings
from collections.abc import Sequence

import numpy as np

from are_ref.sets import FAMILIES as SET_FAMILIES
from are_ref.stage import solve_stage, solve_stage_cvxpy
from are_ref.worst_case import worst_case, worst_case_cvxpy
from benchmarks.common import Comparison, best_time, markdown_table, mean_time, write_json

__all__ = ["main", "run"]

#: every built-in family, kl first (the order of the published tables)
FAMILIES: tuple[str, ...] = tuple(sorted(SET_FAMILIES, reverse=True))
DESCRIPTION = "Throughput of worst_case and solve_stage against their cvxpy definitions."
WORST_CASE_TARGET = 1000.0
STAGE_TARGET = 100.0


def _instances(
    rng: np.random.Generator, batch: int, shape: tuple[int, ...], n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    costs = rng.normal(size=(batch, *shape, n))
    nominal = rng.dirichlet(np.ones(n), size=batch)
    radius = np.exp(rng.uniform(np.log(0.01), np.log(1.0), size=batch))
    return costs, nominal, radius


def run(
    quick: bool = False, repeat: int = 3, seed: int = 0, clock: str = "wall", only: str | None = None
) -> list[Comparison]:
    """Measure every comparison (or those of ``only``: "worst_case" or "stage") and return them (see the
    module docstring for what is measured)."""
    if only not in (None, "worst_case", "stage"):
        raise ValueError(f"unknown part {only!r}: expected 'worst_case' or 'stage'")
    rng = np.random.default_rng(seed)
    rows_wc, n_wc, cvx_wc = (10_000, 25, 5) if quick else (100_000, 25, 20)
    rows_st, k_st, n_st, cvx_st = (100, 5, 25, 5) if quick else (1_000, 5, 25, 10)
    out: list[Comparison] = []

    c, nu, r = _instances(rng, rows_wc, (), n_wc)
    for family in FAMILIES if only != "stage" else ():

        def fast_wc(f: str = family) -> None:
            worst_case(c, nu, r, f)

        def one_wc(i: int, f: str = family) -> None:
            worst_case_cvxpy(c[i], nu[i], r[i], f)

        fast = best_time(fast_wc, repeat, clock) / rows_wc
        ref = mean_time(one_wc, cvx_wc, clock=clock)
        what = f"worst_case {family}, {rows_wc:,} rows × n={n_wc}"
        out.append(Comparison(what, fast, ref, WORST_CASE_TARGET))

    M, nu, r = _instances(rng, rows_st, (k_st,), n_st)
    for family in FAMILIES if only != "worst_case" else ():

        def fast_stage(f: str = family) -> None:
            solve_stage(M, nu, r, f)

        def one_stage(i: int, f: str = family) -> None:
            solve_stage_cvxpy(M[i], nu[i], r[i], f)

        fast = best_time(fast_stage, repeat, clock) / rows_st
        ref = mean_time(one_stage, cvx_st, clock=clock)
        what = f"solve_stage {family}, {rows_st:,} games k={k_st} × n={n_st}"
        out.append(Comparison(what, fast, ref, STAGE_TARGET))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark, print the Markdown table, optionally write JSON; exit status 0 (a report)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_inner", description=DESCRIPTION)
    parser.add_argument("--quick", action="store_true", help="tenfold smaller batches, 5 cvxpy solves")
    parser.add_argument("--json", metavar="PATH", help="also write the results to this JSON file")
    parser.add_argument("--repeat", type=int, default=3, help="best of R timed runs of each fast batch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", choices=("worst_case", "stage"), help="run one part only")
    parser.add_argument(
        "--clock", choices=("wall", "cpu"), default="wall",
        help="wall-clock time, or this process's CPU time (robust to other jobs on shared cores)",
    )
    args = parser.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # CLARABEL's "solution may be inaccurate"
        rows = run(quick=args.quick, repeat=args.repeat, seed=args.seed, clock=args.clock, only=args.only)
    print(f"clock: {args.clock}")
    print(markdown_table(rows))
    if args.json:
        write_json(args.json, rows, quick=args.quick, repeat=args.repeat, seed=args.seed, clock=args.clock)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
