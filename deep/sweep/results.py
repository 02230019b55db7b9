"""A sweep's results as records: the done runs of a sweep folder, their metrics and their final return.

Input: the done runs of a sweep (``runs/<id>/DONE.json``), each with its ``params.json`` and the ``metrics.csv``
written by ``deep.train`` (one row per episode or evaluation; blank cells where a row lacks a column) or the
``decomposition.json`` written by ``deep.decomposition``. :func:`load_runs` reads them into :class:`RunRecord`
values; :func:`final_return` is a run's final value of a metric (Table 1's by default: ``eval/table1``, the
role's return of :mod:`deep.envs.roles`; the definitions are in :mod:`deep.sweep.report`).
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
from deep.envs.roles import TABLE1_COLUMN, role_returns

__all__ = [
    "CURVE_COLUMN",
    "ENTROPY_COLUMNS",
    "EVAL_COLUMN",
    "TABLE1_COLUMN",
    "TRAIN_TABLE1_COLUMN",
    "TRAINING_TWIN",
    "FinalReturn",
    "RunRecord",
    "final_return",
    "load_runs",
    "read_metrics",
]

#: deep.train's evaluation return averaged over all agents, its training return, and the entropies training runs
#: may log (Figs. 6–7). Table 1 and the learning curves use :data:`TABLE1_COLUMN` (``eval/table1``, the metric of
#: :mod:`deep.envs.roles`).
EVAL_COLUMN = "eval/return"
CURVE_COLUMN = "charts/episodic_return"
ENTROPY_COLUMNS = ("entropy/interaction", "entropy/environment")
#: Table 1's metric of each training episode, derived at load time from the per-agent training returns
#: (``charts/episodic_return_<i>``) and ``charts/episode_length`` by :func:`deep.envs.roles.role_returns`.
TRAIN_TABLE1_COLUMN = "charts/table1"
#: The training column that stands in for an evaluation metric a run never logged (:func:`final_return`).
TRAINING_TWIN: dict[str, str] = {EVAL_COLUMN: CURVE_COLUMN, TABLE1_COLUMN: TRAIN_TABLE1_COLUMN}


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
    decomposition run; with :data:`TRAIN_TABLE1_COLUMN` derived when the per-agent training returns are there),
    the scalars of deep.train's final evaluation when the run recorded one (DONE.json or result.json; column →
    value, empty when none), and a decomposition run's rows (ρ_env, ρ_int, H_int, H_env) from its
    ``decomposition.json`` (level none = ρ 0)."""

    run_id: str
    params: Mapping[str, Any]
    group: str | None
    path: Path
    metrics: Mapping[str, np.ndarray] = field(repr=False)
    final_eval: Mapping[str, float] = field(default_factory=dict)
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


def _recorded_final(run_dir: Path) -> dict[str, float]:
    """The finite scalars of ``final_eval`` in the summary of DONE.json, else in deep.train's result.json ({}
    when neither has one)."""
    for name, key in (("DONE.json", "summary"), ("result.json", None)):
        try:
            data = json.loads((run_dir / name).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if key is not None:
            data = data.get(key) if isinstance(data, dict) else None
        final = data.get("final_eval") if isinstance(data, dict) else None
        if not isinstance(final, dict):
            continue
        values = {
            str(k): float(v)
            for k, v in final.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        }
        if values:
            return values
    return {}


def _with_training_table1(env: str, metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``metrics`` with :data:`TRAIN_TABLE1_COLUMN` added: Table 1's metric of every training row that has the
    per-agent returns and the length (NaN elsewhere); unchanged when the run logged none of them."""
    prefix = CURVE_COLUMN + "_"
    agents = sorted((int(k[len(prefix):]), k) for k in metrics if k.startswith(prefix) and k[len(prefix):].isdigit())
    lengths = metrics.get("charts/episode_length")
    if not agents or lengths is None or [i for i, _ in agents] != list(range(len(agents))):
        return metrics
    returns = np.stack([metrics[k] for _, k in agents], axis=1)
    rows = np.isfinite(returns).all(axis=1) & np.isfinite(lengths) & (lengths >= 1)
    out = np.full(lengths.shape, math.nan)
    if rows.any():
        try:
            out[rows] = role_returns(env, returns[rows], lengths[rows]).metric
        except ValueError:
            return metrics
    return {**metrics, TRAIN_TABLE1_COLUMN: out}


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
        if metrics:
            metrics = _with_training_table1(str(params["env"]), metrics)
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
    """A run's final value of a metric and where it comes from: ``"final evaluation"`` (deep.train's evaluation
    after the last episode), ``"last evaluation in metrics.csv"``, or ``"training returns"`` (the mean of the last
    values of the metric's training twin, :data:`TRAINING_TWIN`: the run never evaluated it; ``value`` NaN when
    it has none either)."""

    value: float
    source: str

    @property
    def fell_back(self) -> bool:
        return self.source == "training returns"


def final_return(
    metrics: Mapping[str, np.ndarray],
    metric: str = TABLE1_COLUMN,
    fallback_last: int = 10,
    recorded: float | None = None,
) -> FinalReturn:
    """``recorded`` (the final evaluation's value of ``metric``), else the last finite ``metric``, else the mean of
    the last ``fallback_last`` values of its training twin (:data:`TRAINING_TWIN`; none for other metrics)."""
    if recorded is not None:
        return FinalReturn(float(recorded), "final evaluation")
    col = metrics.get(metric)
    if col is not None:
        finite = col[np.isfinite(col)]
        if finite.size:
            return FinalReturn(float(finite[-1]), "last evaluation in metrics.csv")
    twin = TRAINING_TWIN.get(metric)
    train = metrics.get(twin) if twin is not None else None
    if train is not None:
        finite = train[np.isfinite(train)]
        if finite.size:
            return FinalReturn(float(finite[-fallback_last:].mean()), "training returns")
    return FinalReturn(math.nan, "training returns")
