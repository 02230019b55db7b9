"""The ``are-ref solve`` command: compute and certify an ARE of a game file or a built-in game.

A thin layer over :func:`tabular.are.solve_are`. The main CLI (``are_ref/cli.py``) adds it through the
entry-point group ``are_ref.commands`` (``solve = "tabular.cli:add_solve_parser"`` in ``pyproject.toml``)::

    add_solve_parser(subparsers)   # then args.func(args) runs run_solve

Exit codes (:mod:`are_ref.cli_args`): 0 converged (certified ARE within ``--tol``), 1 solved but not converged (the
certificate is printed all the same), 2 bad input (game file, builtin parameters, specification, an option given
twice, a ``--json`` path that cannot be written — checked before solving), with a one-line message, 3 a fault of
the machine or the files, 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from are_ref import games
from are_ref.cli_args import check_output_file, guarded, seed, strict
from are_ref.game import Game
from are_ref.io import write_atomic
from are_ref.spec import FAMILIES, STRUCTURES, UncertaintySpec
from tabular.are import METHODS, AREResult, solve_are

__all__ = ["add_solve_parser", "run_solve", "MAX_TABLE_STATES"]

#: States shown per agent in the printed table (all of them go to ``--json``).
MAX_TABLE_STATES = 30


def _radius(text: str) -> float | None:
    if text.strip().lower() == "off":
        return None
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"a radius must be a number >= 0 or 'off', got {text!r}") from exc
    if not np.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"a radius must be a number >= 0 or 'off', got {text!r}")
    return value


def add_solve_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``solve`` subcommand to an ``argparse`` subparsers object; returns its parser.

    The parser's default ``func`` is :func:`run_solve`.
    """
    p = subparsers.add_parser(
        "solve",
        help="compute and certify an Aleatoric Robust Equilibrium",
        description="Compute an ARE of GAME (a .json/.npz game file or a built-in name) under an uncertainty "
                    "specification, print each agent's policy and robust values, and the certificate (robust "
                    "exploitability computed by independent best responses and evaluations).",
    )
    p.add_argument("game", metavar="GAME_FILE_OR_BUILTIN",
                   help=f"a game file (.json or .npz) or one of: {', '.join(games.names())}")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="a parameter of a built-in game (repeatable), e.g. --param n_states=3")
    p.add_argument("--family", choices=FAMILIES, default="kl", help="uncertainty-set family (default kl)")
    p.add_argument("--rho-int", type=_radius, default=None, metavar="RHO|off",
                   help="interaction radius, or 'off' (default off)")
    p.add_argument("--rho-env", type=_radius, default=None, metavar="RHO|off",
                   help="environment radius, or 'off' (default off)")
    p.add_argument("--structure", choices=STRUCTURES, default="rectangular",
                   help="how the two sources combine (default rectangular)")
    p.add_argument("--perturb-own", action="store_true", help="nature also perturbs the agent's own action")
    p.add_argument("--method", choices=METHODS, default="auto", help="solver (default auto)")
    p.add_argument("--tol", type=float, default=1e-6, help="exploitability tolerance (default 1e-6)")
    p.add_argument("--max-iter", type=int, default=500, help="iteration budget of the method (default 500)")
    p.add_argument("--seed", type=seed, default=0,
                   help="the homotopy's prior: 0 uniform (default), k in 1..2**32-1 a seeded random prior")
    p.add_argument("--json", metavar="OUT.json", default=None, help="also write the result as JSON")
    bar = p.add_mutually_exclusive_group()
    bar.add_argument("--progress", dest="progress", action="store_true", default=None,
                     help="show a progress bar (default: when stderr is a terminal)")
    bar.add_argument("--no-progress", dest="progress", action="store_false", help="never show a progress bar")
    p.set_defaults(func=run_solve)
    return strict(p)


def _load(spec_text: str, params: list[str]) -> Game:
    """The game named on the command line: the core's file-or-built-in resolution (``are_ref.cli``)."""
    from are_ref.cli import parse_params, resolve_game

    return resolve_game(spec_text, parse_params(params))


def _table(game: Game, result: AREResult) -> str:
    lines = []
    for i in range(game.n_agents):
        names = (game.action_names[i] if game.action_names is not None
                 else tuple(f"a{b}" for b in range(game.action_counts[i])))
        head = f"{'state':>14s}  " + "  ".join(f"{n[:10]:>10s}" for n in names) + f"  {'robust value':>14s}"
        lines.append(f"{game.agent_label(i)}:")
        lines.append(head)
        for s in range(min(game.n_states, MAX_TABLE_STATES)):
            probs = "  ".join(f"{p:10.6f}" for p in result.policy[i][s])
            lines.append(f"{game.state_label(s)[:14]:>14s}  {probs}  {result.values[i, s]:14.8g}")
        if game.n_states > MAX_TABLE_STATES:
            lines.append(f"{'':>14s}  ... {game.n_states - MAX_TABLE_STATES} more states (see --json)")
    return "\n".join(lines)


def _certificate(game: Game, result: AREResult, tol: float) -> str:
    e = result.exploitability
    per = ", ".join(f"{game.agent_label(i)}: {v:.3e}" for i, v in enumerate(e.per_agent))
    return "\n".join([
        "certificate (robust exploitability, independent best responses and evaluations):",
        f"  per agent max_s (V_BR - V_pi): {per}",
        f"  total: {e.total:.6e}   mu0-weighted: {e.weighted_total:.6e}   tol: {tol:g}",
        f"  accuracy: {e.accuracy:.2e}   certified: {'yes' if e.certified else 'no'}   "
        f"converged: {'yes' if result.converged else 'no'}",
        f"  {result.message}",
        *([f"  existence: {result.existence}"] if result.existence else []),
    ])


def _to_json(game: Game, spec: UncertaintySpec, result: AREResult) -> dict[str, Any]:
    e = result.exploitability
    return {
        "game": game.name,
        "spec": {"family": spec.family, "rho_int": spec.rho_int, "rho_env": spec.rho_env,
                 "structure": spec.structure, "perturb_own": spec.perturb_own},
        "method": result.method,
        "converged": result.converged,
        "iterations": result.iterations,
        "message": result.message,
        "existence": result.existence or None,  # pure_search only (perturb_own with kl): what it decided
        "policy": [p.tolist() for p in result.policy],
        "values": result.values.tolist(),
        "exploitability": {
            "per_agent": e.per_agent.tolist(),
            "total": e.total,
            "weighted_per_agent": e.weighted_per_agent.tolist(),
            "weighted_total": e.weighted_total,
            "accuracy": e.accuracy if np.isfinite(e.accuracy) else None,
            "certified": e.certified,
            "br_values": e.br_values.tolist(),
        },
    }


@guarded("solve")
def run_solve(args: argparse.Namespace) -> int:
    """Run ``are-ref solve`` for parsed ``args``; returns the exit code (module docstring)."""
    if args.json is not None:
        check_output_file(args.json, "--json")  # before solving, not after
    game = _load(args.game, list(args.param))
    spec = UncertaintySpec(family=args.family, rho_int=args.rho_int, rho_env=args.rho_env,
                           structure=args.structure, perturb_own=bool(args.perturb_own))
    progress = sys.stderr.isatty() if args.progress is None else bool(args.progress)
    result = solve_are(game, spec, method=args.method, tol=args.tol, max_iter=args.max_iter,
                       progress=progress, seed=args.seed)
    print(f"game: {game.name or args.game}   spec: {spec.label()}   method: {result.method}   "
          f"iterations: {result.iterations}")
    print(_table(game, result))
    print(_certificate(game, result, args.tol))
    if args.json:
        write_atomic(args.json, json.dumps(_to_json(game, spec, result), indent=1) + "\n")
    return 0 if result.converged else 1
