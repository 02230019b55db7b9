r"""The paper's tables and figures from a sweep folder: Table 1, Figs. 2–8, as Markdown, PNG and CSV.

Input: the done runs of a sweep (``runs/<id>/DONE.json``), each with its ``params.json`` and the ``metrics.csv``
written by ``deep.train`` (one row per episode or evaluation; blank cells where a row lacks a column) or the
``decomposition.json`` written by ``deep.decomposition``.

Definitions (what every number of the report is)
------------------------------------------------
- *Table 1's metric* (``eval/table1``, :mod:`deep.envs.roles`): the return of the task's documented role —
  Keep-Away the adversary, Physical Deception and Predator-Prey the good agents, Multiwalker the walkers — mean
  over the role's agents, per step (the episode's return over its length), mean over the evaluation episodes;
  on the other environments all agents' per-episode return. ``--metric`` picks another column
  (``eval/return``: the mean over all agents, per episode; ``eval/return/<role>``).
- *Final evaluation return* of a run: the metric of deep.train's evaluation after the last episode
  (``final_eval`` in DONE.json's summary or in ``result.json``), else its last value in ``metrics.csv``. A run
  with neither falls back to the mean of the metric's training twin over its last 10 episodes
  (``charts/table1``, computed from the per-agent training returns, or ``charts/episodic_return``), and the
  report counts such runs. Cells of Table 1 are mean ± std of it over the seeds of
  (algorithm, environment, noise level), with std the sample standard deviation (``ddof=1``, the default;
  ``--ddof 0`` for the population one); a cell with one seed shows its mean only. Higher is better: the best
  mean of each column is in bold (ties: all). Runs that set radii instead of a level get the same table by
  radii (``returns_by_radius.csv``).
- *Noise* of a run: its ``noise`` level (low/mid/high = ρ 0.1/0.5/1.5, Appendix B.2), or its radii
  ``rho_env``/``rho_int`` (a radius not given is the source off, plotted as 0).
- *Learning curve* (Figs. 2–4): the metric of the periodic evaluations (``eval/table1`` rows of metrics.csv:
  the same injected noise for every algorithm, no exploration and no learner's own adversary) against the
  training episode, smoothed per seed by a trailing moving average of ``smooth`` evaluations, then over the seeds
  at the episodes all seeds have: the mean, and as its band the 95 % Student-t interval of the mean
  (t_{0.975, n−1} · s / √n, s the sample std; none for one seed). ``curves.csv`` has the mean, the std (same ddof
  as Table 1) and the interval.
- *Ablation* (Fig. 5): final evaluation return of ARE-AC, GUM, EOM, IOM per environment and noise level.
- *Noise scaling* (Fig. 8): in each group of runs (a grid's ``group``) where exactly one radius varies and the
  other is fixed, final return against the varying radius (8a: ρ_env, 8b: ρ_int).
- *Decomposition* (Figs. 6–7): the entropies H_env (Eq. 23) and H_int (Eq. 27) of each noise setting
  (ρ_env, ρ_int), mean ± std over seeds. They come from the ``decomposition.json`` of decomposition runs
  (``deep.decomposition``, configs/decomposition.toml; level none = ρ 0) when the sweep has any, else from
  training runs logging ``entropy/interaction`` and ``entropy/environment`` (a run's value: the mean of its last
  10 % of logged values; ARE-AC's runs when it has any). Fig. 7: heatmaps of both on the (ρ_int, ρ_env) grid, per
  environment. Fig. 6: the original setting (smallest ρ_env and ρ_int) against interaction noise only (largest
  ρ_int) and environmental noise only (largest ρ_env): a radar over the environments when there are at least 3
  (each axis scaled to [0.2, 1] across the three settings; the table gives the raw values), bars otherwise.

A figure whose data the sweep lacks is skipped with a note in ``report.md``, never drawn from anything else.

The work is split by concept: :mod:`deep.sweep.results` reads the run folders, :mod:`deep.sweep.tables` computes
the statistics and Table 1, :mod:`deep.sweep.figures` draws; this module writes the report from them (and
re-exports their public names).
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from are_ref.io import write_atomic
from deep.sweep.figures import ablation_figure, curve_figures, decomposition_figures, noise_scaling_figure
from deep.sweep.results import TABLE1_COLUMN, FinalReturn, RunRecord, final_return, load_runs, read_metrics
from deep.sweep.tables import ALGO_LABELS, CURVE_LEVEL, ENV_LABELS, CellStat, Curve, Table, learning_curves, table1

__all__ = [
    "ALGO_LABELS",
    "ENV_LABELS",
    "CellStat",
    "Curve",
    "ReportResult",
    "RunRecord",
    "Table",
    "build_report",
    "FinalReturn",
    "final_return",
    "learning_curves",
    "load_runs",
    "read_metrics",
    "table1",
]


@dataclass(frozen=True)
class ReportResult:
    """What :func:`build_report` wrote: the Markdown report, figures and CSVs, the table, the notes."""

    out_dir: Path
    report: Path
    figures: tuple[str, ...]
    csvs: tuple[str, ...]
    skipped: tuple[str, ...]
    table: Table


def _write_csv(path: Path, rows: Sequence[Mapping[str, Any]], header: Sequence[str]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(header), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, buf.getvalue())


def build_report(
    sweep_dir: str | Path,
    out: str | Path | None = None,
    *,
    ddof: int = 1,
    smooth: int = 1,
    metric: str = TABLE1_COLUMN,
) -> ReportResult:
    """Write ``report.md``, ``table1.csv``, ``curves.csv`` and the figures of a sweep into ``out``.

    ``out`` defaults to ``<sweep_dir>/report``; see the module docstring for every definition.
    """
    if isinstance(ddof, bool) or not isinstance(ddof, int) or ddof < 0:
        raise ValueError(f"ddof must be an integer ≥ 0, got {ddof!r}")
    if isinstance(smooth, bool) or not isinstance(smooth, int) or smooth < 1:
        raise ValueError(f"smooth must be an integer ≥ 1 (episodes), got {smooth!r}")
    sweep_dir = Path(sweep_dir)
    records, notes = load_runs(sweep_dir)
    out_dir = Path(out) if out is not None else sweep_dir / "report"
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        meta = json.loads((sweep_dir / "sweep.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        meta = {}
    name = meta.get("name", sweep_dir.name)
    runs_dir = sweep_dir / "runs"
    total = sum(1 for p in runs_dir.iterdir() if p.is_dir()) if runs_dir.is_dir() else 0
    figures: list[str] = []
    skipped: list[str] = []
    md = [f"# Sweep report: {name}", ""]
    if meta.get("description"):
        md += [meta["description"], ""]
    md += [
        f"Sweep folder `{sweep_dir}`: {len(records)} done run(s) with results, of {total} run folder(s).",
        "",
    ]
    training = [r for r in records if r.metrics]
    level_runs = [r for r in training if "noise" in r.params]
    radius_runs = [r for r in training if "noise" not in r.params]
    table = table1(level_runs, ddof=ddof, metric=metric)
    fallbacks = table.fallbacks
    std_name = "sample standard deviation (ddof=1)" if ddof == 1 else f"standard deviation with ddof={ddof}"
    header = ["algo", "env", "noise", "n_seeds", "mean", "std", "ddof", "best", "values"]
    md += [
        "## Table 1: final evaluation return",
        "",
        f"Mean ± {std_name} over seeds of each run's final `{metric}` (deep.train's evaluation after the last"
        " episode, else the last one in metrics.csv), for the runs at a named noise level; best mean of each"
        " column in bold."
        + (
            " `eval/table1` is the return of each task's documented role (Keep-Away: the adversary; Physical"
            " Deception, Predator-Prey: the good agents; Multiwalker: the walkers), per step, mean over the role's"
            " agents (deep/envs/roles.py); elsewhere all agents' return per episode."
            if metric == TABLE1_COLUMN
            else ""
        ),
        "",
    ]
    if level_runs:
        md += [
            table.markdown(),
            "",
            f"Seeds per cell: {', '.join(map(str, sorted({c.n for c in table.cells.values()})))}.",
            "",
        ]
    else:
        note = "Table 1 skipped: no done run at a named noise level (noise = low/mid/high)."
        skipped.append(note)
        md += [f"_{note}_", ""]
    _write_csv(out_dir / "table1.csv", table.csv_rows(), header)
    csvs = ["table1.csv"]
    if radius_runs:
        other = table1(radius_runs, ddof=ddof, metric=metric)
        fallbacks += other.fallbacks
        md += [
            "### Runs with explicit radii (ρ_env, ρ_int)",
            "",
            "The same statistics for runs that set rho_env / rho_int instead of a level"
            " (also in `returns_by_radius.csv`).",
            "",
            other.markdown(),
            "",
        ]
        _write_csv(out_dir / "returns_by_radius.csv", other.csv_rows(), header)
        csvs.append("returns_by_radius.csv")
    if fallbacks:
        md += [f"{fallbacks} run(s) had no `{metric}` and use the mean of their last 10 training returns.", ""]
    curves = learning_curves(training, column=metric, smooth=smooth, ddof=ddof)
    curve_rows = [
        {
            "env": c.env,
            "noise": c.noise,
            "algo": c.algo,
            "episode": float(x),
            "mean": float(m),
            "std": float(s),
            "ci95_low": float(m - h),
            "ci95_high": float(m + h),
            "n_seeds": c.n,
        }
        for c in curves
        for x, m, s, h in zip(c.episodes, c.mean, c.std, c.ci, strict=True)
    ]
    _write_csv(out_dir / "curves.csv", curve_rows,
               ["env", "noise", "algo", "episode", "mean", "std", "ci95_low", "ci95_high", "n_seeds"])
    csvs.append("curves.csv")
    md += [
        "## Learning curves (Figs. 2–4)",
        "",
        f"`{metric}` of the periodic evaluations (the same injected noise for every algorithm, no exploration, no"
        f" learner's own adversary) against the training episode, trailing mean over {smooth} evaluation(s) per"
        f" seed; line: mean over seeds, band: {100 * CURVE_LEVEL:g} % t-interval of the mean.",
        "",
    ]
    curve_figures(curves, out_dir, figures, skipped, md)
    md += ["## Ablation (Fig. 5)", ""]
    ablation_figure(table, out_dir, figures, skipped, md)
    md += ["## Uncertainty decomposition (Figs. 6–7)", ""]
    decomposition_figures(records, ddof, out_dir, figures, skipped, md)
    md += ["## Performance under increasing noise (Fig. 8)", ""]
    noise_scaling_figure(training, ddof, metric, out_dir, figures, skipped, md)
    if notes:
        md += ["## Runs left out", ""] + [f"- {n}" for n in notes] + [""]
    report = out_dir / "report.md"
    write_atomic(report, "\n".join(md))
    return ReportResult(out_dir, report, tuple(figures), tuple(csvs), tuple(skipped), table)
