"""``are-ref crossval``: the deep learners against the exact tabular ARE (a thin layer over :mod:`deep.crossval`).

::

    are-ref crossval [--games G ...] [--family kl|entropy ...] [--learners L ...] [--quick] [--out DIR]
                     [--json PATH] [--seed N] [--structure sequential|rectangular] [--suite e2e]

``--suite e2e``: check 3 only on the held-out multi-state suite (:data:`deep.crossval.E2E_SUITE`: seeded
general-sum ``random:SEED:S:A`` and zero-sum ``zerosum:SEED:S:A`` games, two_state, pursuit); its exploitabilities
are reported, not bounded (the exit status reflects check 3's bound on :data:`deep.crossval.E2E_GAMES` only).

Prints one row per (game, family, learner) — value error, exploitability, both as fractions of the reward range,
and the tabular reference — and writes ``DIR/report.md`` with learning curves (``DIR/curves/*.png``: robust
exploitability and agent 0's robust value along training, the tabular ARE value as a horizontal line), the learned
policies as ``DIR/policies/*.npz`` (``agent_0``, … of shape (S, A_i)), and with ``--json`` one record per row with
exactly the keys of :class:`deep.crossval.CrossvalRecord`. Every file is written atomically.

Exit codes (:mod:`are_ref.cli_args`): 0 every check of ARE-AC passed, 1 one failed, 2 bad input (including an
``--out`` or ``--json`` that cannot be written: checked before the suite runs), 3 a fault of the machine or the
files, 130 interrupted. The progress bar is drawn only when stderr is a terminal.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from are_ref.cli_args import check_output_dir, check_output_file, guarded, seed, strict

__all__ = ["QUICK_GAMES", "add_crossval_parser", "format_table", "run_crossval_cmd", "write_report"]

QUICK_GAMES = ("matching_pennies",)
"""The ``--quick`` suite (``make demo``): one game, the kl family, ARE-AC and MADDPG, small budgets (check 3 on
:data:`deep.crossval.QUICK_E2E_EPISODES` episodes)."""


def add_crossval_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``crossval`` on an ``argparse`` subparsers object; returns its parser."""
    from deep.adversary import torch_families
    from deep.crossval import DEFAULT_GAMES, LEARNERS, SUITES

    p = subparsers.add_parser("crossval", help="check the deep learners against the exact tabular ARE",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--games", nargs="+", default=None,
                   help=f"games (built-ins, or random:SEED[:S[:A]]); default: {' '.join(DEFAULT_GAMES)}")
    p.add_argument("--family", nargs="+", default=None, choices=torch_families(),
                   help="set families (default: kl and entropy)")
    p.add_argument("--learners", nargs="+", default=None, choices=LEARNERS, help="learners (all seven)")
    p.add_argument("--suite", choices=tuple(SUITES), default=None,
                   help="a named game list, check 3 only (e2e: the held-out multi-state suite of issue 16, kl, "
                        "ARE-AC and MADDPG unless --family/--learners say otherwise; --games adds to it)")
    p.add_argument("--quick", action="store_true", help="small budgets (about a minute on 2 cores)")
    p.add_argument("--out", default="runs/crossval", help="output folder (report, curves, policies)")
    p.add_argument("--json", default=None, help="write the records as JSON to this path")
    p.add_argument("--seed", type=seed, default=0, help="seed of the tables and of the learners (0..2**32-1)")
    p.add_argument("--structure", choices=("sequential", "rectangular"), default="sequential",
                   help="ARE-AC's structure (GUM is always rectangular; default: sequential)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (by default one is drawn when stderr is a terminal)")
    p.set_defaults(func=run_crossval_cmd)
    return strict(p)


def _frac(v: float, span: float) -> str:
    return "-" if not math.isfinite(v) else f"{v / span:.4f}"


def format_table(entries: Sequence[Any]) -> str:
    """The printed table: game, family, learner, value error / ΔR, exploitability / ΔR, ARE value (tabular)."""
    head = ("game", "family", "learner", "structure", "value err/ΔR", "expl/ΔR", "tabular V*(μ₀)", "ΔR")
    rows = [head]
    for e in entries:
        r = e.record
        rows.append((r.game, r.family, r.learner, r.structure, _frac(r.value_error, r.reward_range),
                     _frac(r.exploitability, r.reward_range), f"{e.reference_value:.4f}", f"{r.reward_range:g}"))
    widths = [max(len(row[k]) for row in rows) for k in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _plot(entry: Any, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from are_ref.io import write_atomic

    c, r = entry.curve, entry.record
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(8, 3))
    ax0.plot(c.episodes, c.value, marker="o", label="learned π (robust value, agent 0)")
    ax0.axhline(entry.reference_value, color="k", ls="--", label="tabular ARE value")
    ax0.set_xlabel("episode")
    ax0.set_ylabel("V(μ₀)")
    ax0.legend(fontsize=7)
    ax1.plot(c.episodes, c.exploitability, marker="o", label="averaged policy (certified)" if c.averaged else None)
    if c.averaged and c.last_exploitability:
        ax1.plot(c.episodes, c.last_exploitability, marker=".", ls=":", label="last iterate")
        ax1.legend(fontsize=7)
    ax1.axhline(0.0, color="k", ls="--")
    ax1.set_xlabel("episode")
    ax1.set_ylabel("robust exploitability")
    fig.suptitle(f"{r.game} / {r.family} / {r.learner}", fontsize=9)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def write_report(entries: Sequence[Any], out: Path) -> Path:
    """``out/report.md``: the table, the per-check errors, and one learning-curve figure per record."""
    from are_ref.io import write_atomic
    from deep.crossval import (
        ADVERSARY_TOL,
        CRITIC_TOL,
        E2E_FAMILY,
        E2E_GAMES,
        E2E_GAMMA,
        E2E_RHO,
        EXPLOITABILITY_TOL,
        RHO,
    )

    lines = ["# Cross-validation: deep learners against the exact tabular ARE", "",
             f"Tolerances (fractions of the reward range ΔR): adversaries {ADVERSARY_TOL}, critic {CRITIC_TOL} "
             f"(ρ = {RHO}, the game's γ); ARE-AC exploitability {EXPLOITABILITY_TOL} on the games with a unique ARE "
             f"({', '.join(E2E_GAMES)}; {E2E_FAMILY}), check 3 at γ = {E2E_GAMMA}, ρ = {E2E_RHO}. The table's "
             "exploitability and tabular value are check 3's.", "", "```",
             format_table(entries), "```", "", "## Checks", "",
             "| game | family | learner | check | error/ΔR | tolerance/ΔR | pass |", "|-|-|-|-|-|-|-|"]
    for e in entries:
        r = e.record
        for c in e.checks:
            detail = ", ".join(f"{k} {v / r.reward_range:.2e}" for k, v in c.detail.items())
            lines.append(f"| {r.game} | {r.family} | {r.learner} | {c.name} ({detail}) | "
                         f"{c.error / r.reward_range:.2e} | {c.tolerance / r.reward_range:.2g} | "
                         f"{'yes' if c.passed else '**no**'} |")
    lines += ["", "## Learning curves", ""]
    for e in entries:
        r = e.record
        name = f"{r.game.replace(':', '-')}__{r.family}__{r.learner}.png"
        _plot(e, out / "curves" / name)
        lines += [f"### {r.game} / {r.family} / {r.learner}", "", f"![curve](curves/{name})", "",
                  f"policy: `{r.policy_file}`", ""]
    return write_atomic(out / "report.md", "\n".join(lines) + "\n")


@guarded("crossval")
def run_crossval_cmd(args: argparse.Namespace) -> int:
    """Run the suite as the arguments say; print the table; write the report (and the JSON). Returns 0, or 1 when
    a check of ARE-AC fails its tolerance (checks 1–2 everywhere; check 3 on :data:`deep.crossval.E2E_GAMES`
    with the kl family)."""
    import torch

    from are_ref.io import write_atomic
    from deep.crossval import DEFAULT_GAMES, E2E_FAMILY, LEARNERS, SUITE_FAMILIES, SUITES, records_json, run_crossval

    torch.set_num_threads(1)
    quick = bool(args.quick)
    suite = getattr(args, "suite", None)
    games = tuple(args.games) if args.games else (QUICK_GAMES if quick else DEFAULT_GAMES)
    families = tuple(args.family) if args.family else (SUITE_FAMILIES[:1] if quick else SUITE_FAMILIES)
    learners = tuple(args.learners) if args.learners else (("are_ac", "maddpg") if quick else LEARNERS)
    if suite is not None:
        games = SUITES[suite] + (tuple(args.games) if args.games else ())
        families = tuple(args.family) if args.family else (E2E_FAMILY,)
        learners = tuple(args.learners) if args.learners else ("are_ac", "maddpg")
    out = check_output_dir(args.out, "--out")  # before the suite runs, not after
    if args.json:
        check_output_file(args.json, "--json")
    entries: list[Any] = []
    records = run_crossval(games=games, families=families, learners=learners, quick=quick, out_dir=out,
                           seed=args.seed, progress=False if args.no_progress else None, entries=entries,
                           structure=args.structure, checks12=suite is None)
    print(format_table(entries))
    report = write_report(entries, out)
    print(f"report: {report}")
    if args.json:
        write_atomic(Path(args.json), records_json(records) + "\n")
        print(f"json: {args.json}")
    failed = [e for e in entries if e.record.learner == "are_ac" and (any(not c.passed for c in e.checks)
                                                                      or not _bound_met(e.record))]
    return 1 if failed else 0


def _bound_met(record: Any) -> bool:
    """Check 3's bound (ARE-AC, kl, a game of :data:`deep.crossval.E2E_GAMES`): exploitability ≤ 5 % of ΔR; other
    records have no bound."""
    from deep.crossval import E2E_FAMILY, E2E_GAMES, EXPLOITABILITY_TOL

    if record.game not in E2E_GAMES or record.family != E2E_FAMILY:
        return True
    return bool(record.exploitability <= EXPLOITABILITY_TOL * record.reward_range)
