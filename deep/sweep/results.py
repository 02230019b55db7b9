"""A sweep's results as records: the done runs of a sweep folder, their metrics and their final return.

Input: the done runs of a sweep (``runs/<id>/DONE.json``), each with its ``params.json`` and the ``metrics.csv``
written by ``deep.train`` (one row per episode or evaluation; blank cells where a row lacks a column) or the
``decomposition.json`` written by ``deep.decomposition``. :func:`load_runs` reads them into :class:`RunRecord`
values; :func:`final_return` is a run's final evaluation return (the definition is in :mod:`deep.sweep.report`).
The statistics over seeds are in :mod:`deep.sweep.tables`, the figures in :mod:`deep.sweep.figures`.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from deep.envs import NOISE_LEVELS

__all__ = [
    "CURVE_COLUMN",
    "ENTROPY_COLUMNS",
    "EVAL_COLUMN",
    "FinalReturn",
    "RunRecord",
    "final_return",
    "load_runs",
    "read_metrics",
]

#: deep.train's evaluation return (Table 1's statistic), its training return (the learning curves), and the
#: entropies training runs may log (Figs. 6–7).
EVAL_COLUMN = "eval/return"
CURVE_COLUMN = "charts/episodic_return"
ENTROPY_COLUMNS = ("entropy/interaction", "entropy/environment")


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """``metrics.csv`` as column → float64 array (one entry per row; NaN where the row has no number)."""
    with Path(path).open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        columns: dict[str, list[float]] = {name: [] for name in reader.fieldnames or []}
        for row in reader:
            for name in columns:
                raw = row.get(name)
                try:
                    columns[name].append(float(raw) if raw not in (None, "") else math.nan)
                except ValueError:
                    columns[name].append(math.nan)
    return {k: np.asarray(v, dtype=np.float64) for k, v in columns.items()}


def _noise_radius(params: Mapping[str, Any], which: str) -> float:
    if which in params:
        return float(params[which])
    level = params.get("noise")
    if level is not None:
        return float(NOISE_LEVELS.get(str(level)) or 0.0)
    return 0.0


@dataclass(frozen=True)
class RunRecord:
    """A done run: id, parameters, group, folder, metrics (column → float array, NaN for blanks; empty for a
    decomposition run), the ``eval/return`` of deep.train's final evaluation when the run recorded one (DONE.json
    or result.json), and a decomposition run's rows (ρ_env, ρ_int, H_int, H_env) from its ``decomposition.json``
    (level none = ρ 0)."""

    run_id: str
    params: Mapping[str, Any]
    group: str | None
    path: Path
    metrics: Mapping[str, np.ndarray] = field(repr=False)
    final_eval: float | None = None
    decomposition: tuple[tuple[float, float, float, float], ...] = ()

    @property
    def env(self) -> str:
        return str(self.params["env"])

    @property
    def algo(self) -> str:
        return str(self.params["algo"])

    @property
    def seed(self) -> int:
        return int(self.params["seed"])

    @property
    def rho_env(self) -> float:
        return _noise_radius(self.params, "rho_env")

    @property
    def rho_int(self) -> float:
        return _noise_radius(self.params, "rho_int")

    @property
    def noise(self) -> str:
        """The noise column label: the level's name, else the radii."""
        if "noise" in self.params:
            return str(self.params["noise"])
        return f"ρenv={self.rho_env:g} ρint={self.rho_int:g}"


def _recorded_final(run_dir: Path) -> float | None:
    """``final_eval["eval/return"]`` from the summary in DONE.json, else from deep.train's result.json."""
    for name, key in (("DONE.json", "summary"), ("result.json", None)):
        try:
            data = json.loads((run_dir / name).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if key is not None:
            data = data.get(key) if isinstance(data, dict) else None
        final = data.get("final_eval") if isinstance(data, dict) else None
        value = final.get(EVAL_COLUMN) if isinstance(final, dict) else None
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
    return None


def _decomposition_rows(path: Path) -> tuple[tuple[float, float, float, float], ...]:
    """(ρ_env, ρ_int, H_int, H_env) per row of a ``deep.decomposition`` report; () when there is none."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return ()
    out = []
    for row in data.get("rows", []) if isinstance(data, dict) else []:
        try:
            rho_env = float(NOISE_LEVELS[row["env_level"]] or 0.0)
            rho_int = float(NOISE_LEVELS[row["int_level"]] or 0.0)
            out.append((rho_env, rho_int, float(row["interaction_entropy"]), float(row["environment_entropy"])))
        except (KeyError, TypeError, ValueError):
            continue
    return tuple(out)


def load_runs(sweep_dir: Path) -> tuple[list[RunRecord], list[str]]:
    """The done runs of a sweep folder with a ``metrics.csv``, and notes on the runs left out."""
    runs_dir = Path(sweep_dir) / "runs"
    if not runs_dir.is_dir():
        raise ValueError(f"{sweep_dir}: not a sweep folder (no runs/ inside)")
    records, notes, not_done, no_metrics = [], [], [], []
    for rdir in sorted(p for p in runs_dir.iterdir() if p.is_dir()):
        if not (rdir / "DONE.json").exists():
            not_done.append(rdir.name)
            continue
        try:
            meta = json.loads((rdir / "params.json").read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            notes.append(f"run {rdir.name}: params.json unreadable ({err}); left out")
            continue
        params = meta.get("params", {})
        missing = [k for k in ("env", "algo", "seed") if k not in params]
        if missing:
            notes.append(f"run {rdir.name}: no {', '.join(missing)} parameter; left out")
            continue
        decomposition = _decomposition_rows(rdir / "decomposition.json")
        if not (rdir / "metrics.csv").is_file() and not decomposition:
            no_metrics.append(rdir.name)
            continue
        metrics = read_metrics(rdir / "metrics.csv") if (rdir / "metrics.csv").is_file() else {}
        records.append(
            RunRecord(rdir.name, params, meta.get("group"), rdir, metrics, _recorded_final(rdir), decomposition)
        )
    if not_done:
        notes.append(f"{len(not_done)} run(s) not done (no DONE.json) are left out: {_short_list(not_done)}")
    if no_metrics:
        notes.append(
            f"{len(no_metrics)} done run(s) have neither metrics.csv nor decomposition.json and are left out:"
            f" {_short_list(no_metrics)}"
        )
    return records, notes


def _short_list(items: Sequence[str], n: int = 5) -> str:
    return ", ".join(items[:n]) + (f", … ({len(items) - n} more)" if len(items) > n else "")


@dataclass(frozen=True)
class FinalReturn:
    """A run's final evaluation return and where it comes from: ``"final evaluation"`` (deep.train's evaluation
    after the last episode), ``"last evaluation in metrics.csv"``, or ``"training returns"`` (the mean of the last
    ones, the run never evaluated; ``value`` NaN when it has none either)."""

    value: float
    source: str

    @property
    def fell_back(self) -> bool:
        return self.source == "training returns"


def final_return(
    metrics: Mapping[str, np.ndarray],
    metric: str = EVAL_COLUMN,
    fallback_last: int = 10,
    recorded: float | None = None,
) -> FinalReturn:
    """``recorded`` (for ``eval/return``), else the last finite ``metric``, else the mean of the last
    ``fallback_last`` training returns."""
    if recorded is not None and metric == EVAL_COLUMN:
        return FinalReturn(float(recorded), "final evaluation")
    col = metrics.get(metric)
    if col is not None:
        finite = col[np.isfinite(col)]
        if finite.size:
            return FinalReturn(float(finite[-1]), "last evaluation in metrics.csv")
    train = metrics.get(CURVE_COLUMN)
    if train is not None:
        finite = train[np.isfinite(train)]
        if finite.size:
            return FinalReturn(float(finite[-fallback_last:].mean()), "training returns")
    return FinalReturn(math.nan, "training returns")
