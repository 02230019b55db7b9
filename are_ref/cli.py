"""The ``are-ref`` command line: a thin layer over importable functions.

Subcommands
-----------
``are-ref game GAME``      validate a game file (or a built-in game) and describe it.
``are-ref demo``           run the main job on its built-in default and write a report.

The other packages add theirs (``solve`` from :mod:`tabular`, ``check`` from :mod:`proofs_check`, ``train``,
``crossval``, ``sweep`` and ``report`` from :mod:`deep`) through the entry-point group ``are_ref.commands``
(``pyproject.toml``): each entry names a function ``add(subparsers)`` that adds one subcommand. This module reads
the group with :func:`importlib.metadata.entry_points` and imports none of those packages itself, so the arrows
between the packages point one way only (``docs/architecture.md``). A new entry point appears after the project
is reinstalled (``pip install --no-deps -e .``).

Every subcommand follows the exit codes of :mod:`are_ref.cli_args` (``README.md``, "Errors and exit codes"): 0 done,
1 not converged or diverged, 2 bad input (one line naming the problem), 3 a fault of the machine or the files, 130
interrupted. :func:`main` runs each through :func:`are_ref.cli_args.run_command`, and makes every option of every
subcommand once-only (:func:`are_ref.cli_args.strict`): an option given twice is refused, naming it.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from are_ref import games
from are_ref.cli_args import EXIT_INTERRUPTED, check_output_dir, check_output_file, key_values, run_command, strict
from are_ref.game import Game, load_game

__all__ = ["main", "build_parser", "resolve_game", "parse_params", "COMMAND_GROUP"]

#: The entry-point group through which a package adds a subcommand: ``name = "module:add"``, with
#: ``add(subparsers)`` adding the subcommand ``name`` to an :mod:`argparse` subparsers object.
COMMAND_GROUP = "are_ref.commands"

#: Top-level packages of this project: an entry point whose own package is absent is left out silently.
_PROJECT_PACKAGES = ("are_ref", "tabular", "deep", "proofs_check")


def parse_params(items: Sequence[str] | None) -> dict[str, Any]:
    """Turn ``["k=v", ...]`` into keyword arguments; values are parsed as int, float, bool, JSON (lists such as
    ``landmarks=[[0,0],[1,1]]``) or left as text. ValueError on an item without ``=``, an empty key or a key given
    twice."""
    out: dict[str, Any] = {}
    for key, raw in key_values(items, "--param"):  # a key given twice is refused, naming it
        value: Any = raw
        low = raw.lower()
        if low in ("true", "false"):
            value = low == "true"
        else:
            for cast in (int, float, json.loads):
                try:
                    value = cast(raw)
                    break
                except (ValueError, RecursionError):  # json.JSONDecodeError is a ValueError; nesting past the stack
                    continue
        out[key] = value
    return out


def resolve_game(spec: str, params: dict[str, Any] | None = None) -> Game:
    """A game from a path (``.json`` / ``.npz``) or a built-in name (with parameters).

    Raises ValueError naming the problem when neither works.
    """
    path = Path(spec)
    if path.suffix in (".json", ".npz") or path.exists():
        if params:
            raise ValueError("--param applies to built-in games only, not to a game file")
        if not path.exists():
            raise ValueError(f"{spec}: no such game file")
        return load_game(path)
    if spec in games.names():
        return games.make(spec, **(params or {}))
    raise ValueError(
        f"{spec!r} is neither a game file (.json/.npz) nor a built-in game; built-ins: {', '.join(games.names())}"
    )


def _cmd_game(args: argparse.Namespace) -> int:
    if args.list:
        print(games.describe_registry())
        return 0
    if args.game is None:
        raise ValueError("are-ref game: give a game file or built-in name (or --list)")
    params = parse_params(args.param)
    if args.save is not None:
        check_output_file(args.save, "--save")
    game = resolve_game(args.game, params)
    print(game.describe())
    if args.save:
        game.save(args.save)
        print(f"saved to {args.save}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from are_ref.demo import run_demo

    out = check_output_dir(args.out, "--out")  # before computing: a file, an empty path, an unwritable folder
    report = run_demo(out, quick=args.quick)
    print(f"\nreport written to {report}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="are-ref",
        description="Aleatoric Robust Equilibrium: exact robust Markov game solvers and the theory's audit.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p_game = sub.add_parser("game", help="validate a game file or built-in game and describe it")
    p_game.add_argument("game", nargs="?", help="a .json/.npz game file, or a built-in name (see --list)")
    p_game.add_argument("--param", action="append", metavar="KEY=VALUE", help="a built-in game's parameter")
    p_game.add_argument("--list", action="store_true", help="list the built-in games and their parameters")
    p_game.add_argument("--save", metavar="PATH", help="write the game to PATH (.json or .npz)")
    p_game.set_defaults(func=_cmd_game)

    p_demo = sub.add_parser("demo", help="run the main job on its built-in default and write a report")
    p_demo.add_argument("--out", default="runs/demo", help="folder for the report (default: runs/demo)")
    p_demo.add_argument("--quick", action="store_true", help="the smallest version (seconds)")
    p_demo.set_defaults(func=_cmd_demo)

    seen: set[str] = set()
    for ep in entry_points(group=COMMAND_GROUP):
        if ep.name in seen:  # the same project installed twice (an old wheel beside an editable install)
            continue
        seen.add(ep.name)
        try:
            add = ep.load()
        except ImportError as err:  # an optional extra (torch, ray) is not installed: say so in --help
            missing = err.name or ep.module
            if missing.split(".")[0] in _PROJECT_PACKAGES:
                continue  # a part of this project not present in this checkout
            note = sub.add_parser(ep.name, help=f"(unavailable: install the extra that provides {missing!r})")
            note.set_defaults(func=_unavailable(missing))
        else:
            add(sub)
    return strict(parser)


def _unavailable(missing: str) -> Any:
    def run(args: argparse.Namespace) -> int:
        raise ValueError(f"this subcommand needs {missing!r}, which is not installed (pip install -e '.[deep,sweep]')")

    return run


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit code (:mod:`are_ref.cli_args`: 0, 1, 2, 3 or 130)."""
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
    except KeyboardInterrupt:
        print("\nare-ref: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return run_command(args.command, args.func, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
