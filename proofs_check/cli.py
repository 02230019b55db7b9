"""``are-ref check``: the audit from the command line (a thin layer over :func:`proofs_check.run_audit`).

``are_ref.cli`` adds it through the entry-point group ``are_ref.commands``
(``check = "proofs_check.cli:add_check_parser"`` in ``pyproject.toml``); ``run_check(args)`` returns the exit
status (:mod:`are_ref.cli_args`): 0 when the audit ran (whatever the verdicts), 1 when a check raised (recorded as
inconclusive), 2 on bad input (an unknown claim id, a ``--json`` or ``--out`` path that cannot be written — checked
before the audit runs —, an option given twice), with one line naming the problem, 3 a fault of the machine or the
files, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from are_ref.cli_args import check_output_dir, check_output_file, guarded, seed, strict

__all__ = ["add_check_parser", "run_check", "parse_claims"]


def parse_claims(text: str | None) -> list[str] | None:
    """``"thm3.2,eq7"`` → ``["thm3.2", "eq7"]``; None or "all" → None (every claim). Raises ValueError on an
    unknown id (listing the valid ones) or an empty list."""
    from proofs_check import CLAIMS

    if text is None or text.strip().lower() == "all":
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ValueError("--claims is empty; give comma-separated claim ids, e.g. thm3.2,eq7")
    unknown = [c for c in items if c not in CLAIMS]
    if unknown:
        raise ValueError(f"unknown claim(s) {', '.join(unknown)}; the claims are: {', '.join(CLAIMS)}")
    return list(dict.fromkeys(items))


def add_check_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``check`` subcommand to an argparse subparsers object and return its parser."""
    from proofs_check import CLAIMS

    p = subparsers.add_parser(
        "check",
        help="numerical audit of the paper's formal claims (writes DIR/audit.md, counterexample games)",
        description="Test each formal claim of the paper by computation under each reading of its definitions "
        "and report a verdict (holds / equality / fails / inconclusive) with evidence.",
    )
    p.add_argument("--quick", action="store_true", help="the small version (well under 2 minutes on 2 cores)")
    p.add_argument(
        "--claims",
        metavar="IDS",
        default=None,
        help=f"comma-separated claim ids (default: all): {','.join(CLAIMS)}",
    )
    p.add_argument(
        "--json",
        metavar="PATH",
        default=None,
        help="also write the verdicts as a JSON list of records (claim, reading, verdict, evidence, "
        "counterexample)",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        default="runs/audit",
        help="folder for audit.md, the plots, records/ and counterexamples/ (default: runs/audit)",
    )
    p.add_argument("--seed", type=seed, default=0,
                   help="random seed, 0..2**32-1 (default: 0); runs are reproducible")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (by default one is drawn when stderr is a terminal)")
    p.set_defaults(func=run_check)
    return strict(p)


@guarded("check")
def run_check(args: argparse.Namespace) -> int:
    """Run the audit for parsed ``args``; print the verdict table; return the exit status."""
    from proofs_check.report import format_table, run_audit

    claims = parse_claims(args.claims)
    if args.seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {args.seed}")
    json_path = check_output_file(args.json, "--json") if args.json is not None else None
    check_output_dir(args.out, "--out")
    report = run_audit(
        claims,
        quick=args.quick,
        seed=args.seed,
        out_dir=args.out,
        progress=not getattr(args, "no_progress", False) and sys.stderr.isatty(),  # a bar only on a terminal
    )
    print(format_table(report.verdicts))
    print(f"\n{len(report.verdicts)} verdicts in {report.runtime_s:.1f} s; report: {report.markdown_path}")
    if json_path is not None:
        from are_ref.io import write_atomic

        records = [
            {k: r[k] for k in ("claim", "reading", "verdict", "evidence", "counterexample")}
            for r in (v.to_record() for v in report.verdicts)
        ]
        write_atomic(json_path, json.dumps(records, indent=2) + "\n")
        print(f"records: {json_path}")
    return 1 if report.errors else 0
