"""What every ``are-ref`` subcommand shares: exit codes, the error wrapper, strict options, value types, output
checks and the progress bar.

One home for the rules of the command line (``README.md``, "Errors and exit codes")::

    0    done
    1    not converged, diverged, or a check failed (the result is reported all the same)
    2    bad input: a file, an option or a value; one line naming it, nothing computed
    3    a fault of the machine or the files (a folder made read-only, a full disk, out of memory): not the
         input's fault; the message says what to do
    130  interrupted (Ctrl-C): the run stopped cleanly; a training run says where its last checkpoint is

- :func:`run_command` (and :func:`guarded`, the same as a decorator) runs a subcommand and maps what it raises to
  those codes: :class:`ValueError` → 2, :class:`OSError` and :class:`MemoryError` → 3, :class:`KeyboardInterrupt`
  → 130, each with one line on stderr and no traceback (a note added with ``add_note`` is printed after it).
  Anything else is a bug and keeps its traceback.
- :func:`strict` makes every option of a parser a once-only option: ``--rho-int 0.5 --rho-int 0.1`` is refused
  (exit 2, naming the option) instead of the last one winning silently; options meant to repeat (``--param``,
  ``--config``: ``action="append"``) may, and :func:`key_values` refuses a repeated key among them. It also records
  which options the command line gave (:func:`given`), so that a resume can read the rest from its folder.
- :func:`seed` and :func:`positive_int` are ``type=`` functions naming the bound they enforce.
- :func:`check_output_file` / :func:`check_output_dir`: refuse an output path that cannot be written *before*
  anything is computed (an empty path, a folder where a file is wanted, a file where a folder is wanted, an
  ancestor that is a file, an unwritable folder).
- :func:`progress_bar`: the one tqdm factory; drawn when asked, or — by default — only when stderr is a terminal.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "EXIT_OK",
    "EXIT_FAILED",
    "EXIT_BAD_INPUT",
    "EXIT_FAULT",
    "EXIT_INTERRUPTED",
    "SEED_MAX",
    "run_command",
    "guarded",
    "strict",
    "given",
    "key_values",
    "seed",
    "positive_int",
    "check_output_file",
    "check_output_dir",
    "progress_bar",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_FAULT = 3
EXIT_INTERRUPTED = 130

#: The largest seed accepted: numpy's legacy ``np.random.seed`` takes 0 … 2**32 − 1, the narrowest of the
#: generators a run seeds (Python's ``random``, numpy's, torch's).
SEED_MAX = 2**32 - 1

_FAULT_HINT = ("a fault of the machine or the files, not of the input: check the folder's permissions and the free "
               "space, then run the command again")


def _notes(err: BaseException) -> str:
    return "".join(f"\n  {n}" for n in getattr(err, "__notes__", ()))


def run_command(name: str, func: Callable[[argparse.Namespace], int | None], args: argparse.Namespace) -> int:
    """Run ``func(args)`` for the subcommand ``name``; return its exit code, mapping exceptions to the codes of the
    module docstring with one line on stderr (``are-ref NAME: error: …``) instead of a traceback."""
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt as err:
        print(f"\nare-ref {name}: interrupted{_notes(err)}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except ValueError as err:
        print(f"are-ref {name}: error: {' '.join(str(err).split())}{_notes(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (OSError, MemoryError) as err:
        what = str(err) or type(err).__name__
        print(f"are-ref {name}: fault: {what} ({_FAULT_HINT}){_notes(err)}", file=sys.stderr)
        return EXIT_FAULT


F = TypeVar("F", bound=Callable[[argparse.Namespace], int])


def guarded(name: str) -> Callable[[F], F]:
    """Decorator form of :func:`run_command`: ``@guarded("solve") def run_solve(args) -> int``."""

    def wrap(func: F) -> F:
        @functools.wraps(func)
        def run(args: argparse.Namespace) -> int:
            return run_command(name, func, args)

        run.__wrapped_command__ = name  # type: ignore[attr-defined]
        return run  # type: ignore[return-value]

    return wrap


# ----------------------------------------------------------------------------------------------------------------
# once-only options

#: The namespace attribute where the actions record the options given on the command line: id(action) →
#: (destination, the option string used).
_GIVEN = "_are_ref_given"
#: Action classes whose option may be repeated (each occurrence adds to the value).
_REPEATABLE = (argparse._AppendAction, argparse._AppendConstAction, argparse._CountAction, argparse._ExtendAction)
_SKIP = (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)
_ONCE_CLASSES: dict[type, type] = {}


def _once_class(base: type[argparse.Action]) -> type[argparse.Action]:
    """A subclass of ``base`` that records its destination in the namespace and, unless ``base`` accumulates,
    refuses a second occurrence (``argparse.ArgumentError``, which argparse turns into exit 2 and the usage)."""
    if base in _ONCE_CLASSES:
        return _ONCE_CLASSES[base]
    repeatable = issubclass(base, _REPEATABLE)

    def __call__(self: argparse.Action, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        seen: dict[int, tuple[str, str]] = namespace.__dict__.setdefault(_GIVEN, {})
        if id(self) in seen and not repeatable:
            first = seen[id(self)][1]
            also = "" if first == option_string else f" (first as {first})"
            raise argparse.ArgumentError(self, f"given more than once{also}; give it once")
        seen[id(self)] = (self.dest, option_string or self.dest)
        base.__call__(self, parser, namespace, values, option_string)

    cls = type(f"Once{base.__name__}", (base,), {"__call__": __call__, "_are_ref_once": True})
    _ONCE_CLASSES[base] = cls
    return cls


def strict(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Make every option of ``parser`` (and of its subcommands' parsers) once-only, recording what is given.

    Idempotent; options added later are not covered (call it after the last ``add_argument``). Returns ``parser``.
    """
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                strict(sub)
            continue
        if not action.option_strings or isinstance(action, _SKIP) or getattr(action, "_are_ref_once", False):
            continue
        action.__class__ = _once_class(type(action))
    return parser


def given(args: argparse.Namespace) -> set[str]:
    """The destinations of the options given on the command line (by a :func:`strict` parser)."""
    return {dest for dest, _ in getattr(args, _GIVEN, {}).values()}


def key_values(items: Sequence[str] | None, option: str) -> list[tuple[str, str]]:
    """``["k=v", …]`` of a repeatable ``option`` as ``[(k, v), …]``; ValueError on an item without ``=``, an empty
    key, or a key given twice (naming the option and the key)."""
    out: list[tuple[str, str]] = []
    seen: set[str] = set()
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"{option} expects key=value, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ValueError(f"{option} has an empty key in {item!r}")
        if key in seen:
            raise ValueError(f"{option} {key} is given more than once; give each key once")
        seen.add(key)
        out.append((key, raw))
    return out


# ----------------------------------------------------------------------------------------------------------------
# value types


def seed(text: str) -> int:
    """``type=`` of a ``--seed`` option: an integer in 0 … :data:`SEED_MAX`."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a seed is an integer in 0..{SEED_MAX}, got {text!r}") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"a seed is an integer in 0..{SEED_MAX}, got {text}")
    return value


def positive_int(text: str) -> int:
    """``type=`` of a count that must be at least 1 (``--threads``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer (1 or more), got {text}")
    return value


# ----------------------------------------------------------------------------------------------------------------
# outputs, checked before computing


def _writable_ancestor(path: Path, option: str) -> None:
    """ValueError unless the nearest existing ancestor of ``path`` is a folder this process may write into."""
    parent = path.parent
    while not parent.exists():
        if parent == parent.parent:
            break
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise ValueError(f"{option} {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {path}: the folder {parent} is not writable")


def check_output_file(path: str | os.PathLike[str], option: str) -> Path:
    """The output file ``path`` of ``option``, checked before anything is computed (nothing is created).

    Raises ValueError for an empty path, a path ending in a separator or naming an existing folder, or one whose
    folder cannot be created or written.
    """
    text = os.fspath(path)
    if not text.strip():
        raise ValueError(f"{option} is empty: give a file path")
    p = Path(text)
    if text.endswith(("/", os.sep)) or p.is_dir():
        raise ValueError(f"{option} {text}: is a folder, give a file path")
    _writable_ancestor(p, option)
    return p


def check_output_dir(path: str | os.PathLike[str], option: str) -> Path:
    """The output folder ``path`` of ``option``, checked before anything is computed (nothing is created).

    Raises ValueError for an empty path, an existing file, or a folder that cannot be created or written.
    """
    text = os.fspath(path)
    if not text.strip():
        raise ValueError(f"{option} is empty: give a folder")
    p = Path(text)
    if p.exists():
        if not p.is_dir():
            raise ValueError(f"{option} {text}: is a file, not a folder")
        if not os.access(p, os.W_OK | os.X_OK):
            raise ValueError(f"{option} {text}: the folder is not writable")
        return p
    _writable_ancestor(p, option)
    return p


# ----------------------------------------------------------------------------------------------------------------
# progress bars


def progress_bar(iterable: Iterable[Any] | None = None, *, enabled: bool | None = None, **kwargs: Any) -> Any:
    """A tqdm bar on stderr: drawn when ``enabled`` is True, never when False, and by default (None) only when
    stderr is a terminal (a log file or a pipe gets no bar). ``kwargs`` go to :class:`tqdm.tqdm`."""
    from tqdm import tqdm

    show = sys.stderr.isatty() if enabled is None else bool(enabled)
    return tqdm(iterable, disable=not show, file=sys.stderr, **kwargs)
