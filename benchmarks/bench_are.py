"""Benchmark of ``solve_are`` on seeded random general-sum robust Markov games (issue 18).

The benchmark: for each cell (family ∈ {kl, entropy}) × (structure ∈ {rectangular, pooled}) × (perturb_own off/on),
``--per-cell`` games drawn from ``numpy.random.default_rng(18)``: N ∈ {2, 3}, S ∈ {1, …, 6}, A ∈ {2, 3} (A = 2 when
N = 3 and S > 3, to keep the dense Newton small), ρ_int and ρ_env each ∈ {0.1, 0.5, 1.5} (the paper's low / mid /
high), γ ∈ {0.9, 0.95}, game seed ∈ [0, 10⁶). A call succeeds when the certificate is certified and the robust
exploitability is ≤ 1e-6 · ΔR/(1 − γ) (ΔR = range of the rewards). Wall and CPU time per call
(``time.perf_counter``, ``time.process_time``; the machine is shared, so CPU time is the fairer figure).

The sequential structure (both sources on) has no certified best response (a search), so its cells report how
often the bracket closes: the certificate's lower bound E_lo ≤ tol and the certified upper bound of the one-step
optimality operator at V^π within tol (1 − γ) of V^π.

With ``.venv-oracles`` (``make oracles``), the nominal versions of the first ``--nominal`` games are also solved by
sgamesolver's QRE homotopy, and the ratio of the median times is reported (same run, same machine).

    python -m benchmarks.bench_are [--per-cell 25] [--nominal 10] [--sequential 6] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np

from are_ref import games
from are_ref.game import Game
from are_ref.operators import optimality_operator
from are_ref.spec import UncertaintySpec
from tabular.are import solve_are

RADII = (0.1, 0.5, 1.5)


@dataclass(frozen=True)
class Case:
    family: str
    structure: str
    perturb_own: bool
    n_agents: int
    n_states: int
    n_actions: int
    rho_int: float
    rho_env: float
    gamma: float
    seed: int

    def game(self) -> Game:
        return games.make("random", n_agents=self.n_agents, n_states=self.n_states, n_actions=self.n_actions,
                          seed=self.seed, gamma=self.gamma)

    def spec(self) -> UncertaintySpec:
        return UncertaintySpec(self.family, rho_int=self.rho_int, rho_env=self.rho_env,
                               structure=self.structure, perturb_own=self.perturb_own)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Outcome:
    case: Case
    converged: bool
    exploitability: float
    tol: float
    method: str
    wall: float
    cpu: float
    message: str
    existence: str = ""  # pure_search's status (perturb_own with kl), "" otherwise


def draw_cases(per_cell: int, cells: list[tuple[str, str, bool]], seed: int = 18) -> list[Case]:
    """``per_cell`` seeded cases for every cell (see the module docstring)."""
    rng = np.random.default_rng(seed)
    out = []
    for family, structure, own in cells:
        for _ in range(per_cell):
            n = int(rng.choice([2, 3]))
            s = int(rng.integers(1, 7))
            a = int(rng.choice([2, 3]))
            if n == 3 and s > 3:
                a = 2
            out.append(Case(family, structure, own, n, s, a, float(rng.choice(RADII)), float(rng.choice(RADII)),
                            float(rng.choice([0.9, 0.95])), int(rng.integers(0, 1_000_000))))
    return out


def tolerance(game: Game) -> float:
    return 1e-6 * float(np.ptp(game.rewards)) / (1.0 - game.gamma)


def run_case(case: Case) -> Outcome:
    g, spec = case.game(), case.spec()
    tol = tolerance(g)
    t0, c0 = time.perf_counter(), time.process_time()
    res = solve_are(g, spec, tol=tol)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return Outcome(case, res.converged, res.exploitability.total, tol, res.method, wall, cpu, res.message,
                   res.existence)


def sequential_bracket(case: Case) -> tuple[bool, bool, float, float]:
    """(E_lo ≤ tol, the one-step bracket closes, wall seconds, E_lo) for a sequential case."""
    g, spec = case.game(), case.spec()
    tol = tolerance(g)
    t0 = time.perf_counter()
    res = solve_are(g, spec, tol=tol)
    wall = time.perf_counter() - t0
    cert = res.exploitability
    closes = True
    for i in range(g.n_agents):
        view = g.agent_view(i)
        nu = view.joint_other(res.policy)
        op = optimality_operator(view.rewards, view.transitions, g.gamma, nu, cert.policy_values[i], spec)
        closes &= bool(np.max(op.upper - cert.policy_values[i]) <= tol * (1.0 - g.gamma))
    return bool(cert.total <= tol), closes, wall, float(cert.total)


def _summary(rows: list[Outcome]) -> dict[str, float]:
    walls = [r.wall for r in rows]
    cpus = [r.cpu for r in rows]
    return {"n": len(rows), "certified": sum(r.converged for r in rows) / max(len(rows), 1),
            "median_wall": statistics.median(walls), "worst_wall": max(walls),
            "median_cpu": statistics.median(cpus), "worst_cpu": max(cpus)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-cell", type=int, default=25)
    ap.add_argument("--nominal", type=int, default=10, help="games compared with sgamesolver (0: none)")
    ap.add_argument("--sequential", type=int, default=6, help="sequential cases per family (0: none)")
    ap.add_argument("--cells", default="all",
                    help="comma list of family/structure/own, e.g. kl/pooled/off (the same games as in the full run)")
    ap.add_argument("--json", default=None, help="write every outcome here")
    ap.add_argument("--shard", default="0/1", help="K/N: run every N-th game from the K-th (parallel runs; the "
                    "same games as the full run)")
    args = ap.parse_args(argv)
    shard, n_shards = (int(v) for v in args.shard.split("/"))
    cells = [(f, s, o) for f in ("kl", "entropy") for s in ("rectangular", "pooled") for o in (False, True)]
    cases = draw_cases(args.per_cell, cells)  # drawn for every cell, then filtered: a subset replays the same games
    if args.cells != "all":
        wanted = {tuple(c.split("/")) for c in args.cells.split(",")}
        cells = [c for c in cells if (c[0], c[1], "on" if c[2] else "off") in wanted]
        cases = [c for c in cases if (c.family, c.structure, c.perturb_own) in cells]
    cases = cases[shard::n_shards]
    outcomes: list[Outcome] = []
    for k, case in enumerate(cases):
        out = run_case(case)
        outcomes.append(out)
        flag = "ok " if out.converged else "FAIL"
        print(f"[{k + 1}/{len(cases)}] {flag} {case.family}/{case.structure}{' own' if case.perturb_own else ''} "
              f"N={case.n_agents} S={case.n_states} A={case.n_actions} int={case.rho_int} env={case.rho_env} "
              f"g={case.gamma} seed={case.seed}: E={out.exploitability:.2e} (tol {out.tol:.1e}) {out.method} "
              f"{out.wall:.2f}s wall {out.cpu:.2f}s cpu" + ("" if out.converged else f" | {out.message[:160]}"),
              flush=True)
    print("\n| family | structure | perturb_own | games | certified | median wall (s) | worst wall (s) | "
          "median CPU (s) | worst CPU (s) |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")
    for cell in cells:
        rows = [o for o in outcomes if (o.case.family, o.case.structure, o.case.perturb_own) == cell]
        if rows:
            sm = _summary(rows)
            print(f"| {cell[0]} | {cell[1]} | {'on' if cell[2] else 'off'} | {sm['n']} | {100 * sm['certified']:.1f} % "
                  f"| {sm['median_wall']:.2f} | {sm['worst_wall']:.2f} | {sm['median_cpu']:.2f} | "
                  f"{sm['worst_cpu']:.2f} |")
    if outcomes:
        sm = _summary(outcomes)
        print(f"| all | | | {sm['n']} | {100 * sm['certified']:.1f} % | {sm['median_wall']:.2f} | "
              f"{sm['worst_wall']:.2f} | {sm['median_cpu']:.2f} | {sm['worst_cpu']:.2f} |")
    for cell in cells:  # pure_search's cells: certified AREs, certified non-existence, undecided (existence field)
        rows = [o for o in outcomes if (o.case.family, o.case.structure, o.case.perturb_own) == cell and o.existence]
        if rows and cell[2]:
            ok, no = sum(r.converged for r in rows), sum(r.existence == "no_pure_equilibrium" for r in rows)
            print(f"{cell[0]}/{cell[1]}/on: {ok} certified ARE ("
                  f"{sum(r.existence == 'mixed_equilibrium' for r in rows)} mixed), {no} certified no pure ARE, "
                  f"{len(rows) - ok - no} undecided; decided {100 * (ok + no) / len(rows):.1f} %")
        elif rows:  # tracing's kl cells: the pure enumeration ran after a first path that did not certify
            pure = sum(r.existence == "pure_equilibrium" for r in rows)
            mixed = sum(r.existence == "mixed_equilibrium" for r in rows)
            none = sum(r.existence == "no_pure_equilibrium" for r in rows)
            print(f"{cell[0]}/{cell[1]}/off: the pure enumeration ran on {len(rows)} game(s) (first path not "
                  f"certified): {pure} pure ARE, {mixed} no pure ARE and a mixed one certified later, {none} no pure "
                  f"ARE and none certified")
    seq_rows = []
    if args.sequential > 0:
        seq_cases = draw_cases(args.sequential, [("kl", "sequential", False), ("entropy", "sequential", False)],
                               seed=19)
        for case in seq_cases:
            lo_ok, closes, wall, e_lo = sequential_bracket(case)
            seq_rows.append((case, lo_ok, closes, wall, e_lo))
            print(f"sequential {case.family} N={case.n_agents} S={case.n_states} A={case.n_actions} "
                  f"int={case.rho_int} env={case.rho_env}: E_lo={e_lo:.2e} lower<=tol={lo_ok} closes={closes} "
                  f"{wall:.2f}s", flush=True)
        n = len(seq_rows)
        print(f"\nsequential: E_lo <= tol in {sum(r[1] for r in seq_rows)}/{n}, bracket closes to tol in "
              f"{sum(r[2] for r in seq_rows)}/{n}")
    ratio = None
    if args.nominal > 0:
        from tabular.oracles import oracle_python, sgamesolver_solve

        if oracle_python() is None:
            print("\nsgamesolver: .venv-oracles is absent (run `make oracles`); no comparison")
        else:
            nominal = [c for c in cases if c.n_states > 0][: args.nominal]
            ours, theirs = [], []
            for case in nominal:
                g = case.game()
                t0 = time.perf_counter()
                res = solve_are(g, UncertaintySpec.nominal(), tol=tolerance(g))
                ours.append(time.perf_counter() - t0)
                sol = sgamesolver_solve(g)
                theirs.append(sol.seconds)
                print(f"nominal N={case.n_agents} S={case.n_states} A={case.n_actions}: ours {ours[-1]:.3f}s "
                      f"({'certified' if res.converged else 'NOT certified'}), sgamesolver {sol.seconds:.3f}s",
                      flush=True)
            ratio = statistics.median(ours) / statistics.median(theirs)
            print(f"\nnominal games: median ours {statistics.median(ours):.3f}s, sgamesolver "
                  f"{statistics.median(theirs):.3f}s, ratio {ratio:.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"outcomes": [asdict(o) for o in outcomes],
                       "sequential": [dict(case=asdict(r[0]), lower_ok=r[1], closes=r[2], wall=r[3], e_lo=r[4])
                                      for r in seq_rows],
                       "nominal_ratio": ratio}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
