"""The ``are-ref sweep`` and ``are-ref report`` subcommands: a thin layer over :mod:`deep.sweep`.

The main CLI (``are_ref/cli.py``) adds them with :func:`add_sweep_parser` / :func:`add_report_parser`; each sets
``func`` to :func:`run_sweep_cmd` / :func:`run_report_cmd`, which return the exit code: 0 when every run is done
(or the report is written), 1 when some runs are not done, 130 when interrupted. Bad input raises ValueError
(the main CLI prints it and exits with 2).

    are-ref sweep configs/table1.toml [--out DIR] [--address HOST:PORT|auto] [--max-retries N] [--resume]
    are-ref sweep configs/table1.toml --dry-run
    are-ref sweep configs/table1.toml --status [--out DIR]
    are-ref sweep configs/table1.toml --estimate [--steps-per-second FILE_OR_VALUE] [--cores N]
    are-ref report SWEEP_DIR [--out DIR] [--ddof 1] [--smooth 1]
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from deep.sweep.config import SweepConfig, load_config

__all__ = ["add_report_parser", "add_sweep_parser", "build_parser", "main", "run_report_cmd", "run_sweep_cmd"]


def add_sweep_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``sweep`` to an ``argparse`` subparsers object; returns its parser."""
    p = subparsers.add_parser("sweep", help="run a grid of training runs on Ray (resumable), or estimate its cost")
    p.add_argument("config", help="a sweep file (.toml or .yaml), e.g. configs/table1.toml")
    p.add_argument("--out", help="the sweep folder (default: runs/<sweep name>)")
    p.add_argument(
        "--address",
        help="a Ray cluster: HOST:PORT of its head (the --port of `ray start --head`), 'auto' or 'ray://HOST:PORT'"
        " (default: start a local Ray); its token authentication is the cluster's: give the token in RAY_AUTH_TOKEN",
    )
    p.add_argument("--num-cpus", type=int, help="cores of the local Ray (default: all of this machine's)")
    p.add_argument(
        "--max-retries", type=int, help="retries per run after its first attempt (default: the config's, else 2)"
    )
    p.add_argument("--resume", action="store_true", help="continue a sweep folder: skip done runs, retry failed ones")
    p.add_argument("--dry-run", action="store_true", help="list the runs and their state; run nothing")
    p.add_argument(
        "--status",
        action="store_true",
        help="every run's state, attempts and the host and Ray node of its last attempt (while a sweep runs, too)",
    )
    p.add_argument("--estimate", action="store_true", help="print the sweep's cost in CPU-hours; run nothing")
    p.add_argument(
        "--steps-per-second",
        metavar="FILE_OR_VALUE",
        help="throughput for --estimate: steps per second of one run, or a JSON file (default: the file "
        "`python -m benchmarks.bench_deep --json benchmarks/bench_deep.json` writes; without either, refused)",
    )
    p.add_argument("--cores", type=int, help="cores for --estimate's wall-clock figure (default: this machine's)")
    p.add_argument(
        "--run-fn", metavar="MODULE:FUNCTION", help="the run function (default: the config's, else deep.train)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_sweep_cmd)
    return p


def add_report_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``report`` to an ``argparse`` subparsers object; returns its parser."""
    p = subparsers.add_parser("report", help="Table 1 and Figs. 2–8 of a sweep folder (Markdown, PNG, CSV)")
    p.add_argument("sweep_dir", help="a sweep folder (the --out of are-ref sweep)")
    p.add_argument("--out", help="folder for report.md, table1.csv, curves.csv and figures (default: SWEEP_DIR/report)")
    p.add_argument("--ddof", type=int, default=1, help="delta degrees of freedom of the std over seeds (default: 1)")
    p.add_argument("--smooth", type=int, default=1,
                   help="trailing moving average of the evaluation curves, in evaluations")
    p.add_argument("--metric", default="eval/table1",
                   help="metrics.csv column of Table 1 and the curves (default: eval/table1, the role return of "
                        "deep/envs/roles.py)")
    p.set_defaults(func=run_report_cmd)
    return p


def _dry_run(config: SweepConfig, out: Path, args: argparse.Namespace) -> int:
    from deep.sweep.runner import resolve_run_fn, sweep_states

    retries = config.max_retries if args.max_retries is None else args.max_retries
    cap = 1 + retries
    states = {s.run_id: s for s in sweep_states(out, config)}
    counts: dict[str, int] = {}
    for s in states.values():
        counts[s.status] = counts.get(s.status, 0) + 1
    todo = [r for r in config.runs if states[r.run_id].status != "done" and states[r.run_id].attempts < cap]
    print(f"sweep {config.name} ({config.source}): {len(config)} runs, folder {out}")
    print("  state: " + ", ".join(f"{n} {k}" for k, n in sorted(counts.items())))
    print(f"  would run {len(todo)} (at most {cap} attempts per run)")
    fn = resolve_run_fn(args.run_fn or config.run_fn)
    check = getattr(fn, "check", None)
    if callable(check) and config.runs:
        try:
            check(dict(config.runs[0].params))
        except ValueError as err:
            print(f"  warning: the run function would refuse these runs: {err}")
    for spec in todo:
        res = spec.resources
        state = states[spec.run_id]
        extra = f"  [{state.status}, {state.attempts} attempt(s)]" if state.status != "pending" else ""
        print(f"  {spec.run_id}  (cpus={res.num_cpus:g}, gpus={res.num_gpus:g}){extra}")
    return 0


def _status(config: SweepConfig, out: Path) -> int:
    """``--status``: counts, then one line per run (state, attempts, host and node of its last attempt)."""
    from deep.sweep.runner import STARTED, sweep_running, sweep_states
    from deep.sweep.state import attempt_dirs, read_json

    running = sweep_running(out)
    states = sweep_states(out, config)
    counts: dict[str, int] = {}
    lines = []
    for s in states:
        status = "running" if running and s.status == "interrupted" else s.status
        counts[status] = counts.get(status, 0) + 1
        attempts = attempt_dirs(out / "runs" / s.run_id)
        last = read_json(attempts[-1][1] / STARTED) if attempts else None
        where = f"  host {last.get('host')} node {str(last.get('node_id'))[:12]}" if last else ""
        error = f"  {s.kind}: {s.error}" if s.error and status != "running" else ""
        lines.append(f"  {s.run_id}  {status}, {s.attempts} attempt(s){where}{error}")
    driver = "a sweep is running on it" if running else "no sweep is running on it"
    print(f"sweep {config.name}: {len(states)} runs in {out} ({driver})")
    print("  " + ", ".join(f"{n} {k}" for k, n in sorted(counts.items())))
    print("\n".join(lines))
    return 0


def run_sweep_cmd(args: argparse.Namespace) -> int:
    """``are-ref sweep``: estimate, dry-run, or run (see the module docstring for exit codes)."""
    config = load_config(args.config)
    if args.estimate:
        from deep.sweep.estimate import estimate_cost, load_throughput

        est = estimate_cost(config, load_throughput(args.steps_per_second), args.run_fn)
        print(est.describe(args.cores or os.cpu_count() or 1))
        return 0
    out = Path(args.out) if args.out else Path("runs") / config.name
    if args.status:
        return _status(config, out)
    if args.dry_run:
        return _dry_run(config, out, args)
    from deep.sweep.runner import run_sweep

    result = run_sweep(
        config,
        out,
        run_fn=args.run_fn,
        address=args.address,
        max_retries=args.max_retries,
        resume=args.resume,
        num_cpus=args.num_cpus,
        progress=not args.no_progress,
    )
    print(result.describe())
    if result.interrupted:
        return 130
    return 0 if result.ok else 1


def run_report_cmd(args: argparse.Namespace) -> int:
    """``are-ref report``: write the report of a sweep folder; prints where and what was skipped."""
    from deep.sweep.report import build_report

    result = build_report(args.sweep_dir, args.out, ddof=args.ddof, smooth=args.smooth, metric=args.metric)
    print(f"report written to {result.report} ({len(result.figures)} figure(s), {', '.join(result.csvs)})")
    for note in result.skipped:
        print(f"  {note}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """A parser with the two subcommands alone (``python -m deep.sweep``), as the main CLI adds them."""
    parser = argparse.ArgumentParser(
        prog="python -m deep.sweep", description="Sweeps of training runs and their report."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    add_sweep_parser(sub)
    add_report_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m deep.sweep sweep|report ...``: exit codes as the main CLI's (2 and one line on bad input)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, OSError) as err:
        print(f"{args.command}: error: {err}", file=sys.stderr)
        return 2
