r"""The paper's tables and figures from a sweep folder: Table 1, Figs. 2–8, as Markdown, PNG and CSV.

Input: the done runs of a sweep (``runs/<id>/DONE.json``), each with its ``params.json`` and the ``metrics.csv``
written by ``deep.train`` (one row per episode or evaluation; blank cells where a row lacks a column) or the
``decomposition.json`` written by ``deep.decomposition``.

Definitions (what every number of the report is)
------------------------------------------------
- *Final evaluation return* of a run: the ``eval/return`` of deep.train's evaluation after the last episode
  (``final_eval`` in DONE.json's summary or in ``result.json``), else the last ``eval/return`` in its
  ``metrics.csv``. A run with neither falls back to the mean ``charts/episodic_return`` of its last 10
  episodes, and the report counts such runs. Cells of Table 1 are mean ± std of it over the seeds of
  (algorithm, environment, noise level), with std the sample standard deviation (``ddof=1``, the default;
  ``--ddof 0`` for the population one); a cell with one seed shows its mean only. Higher is better: the best
  mean of each column is in bold (ties: all). Runs that set radii instead of a level get the same table by
  radii (``returns_by_radius.csv``).
- *Noise* of a run: its ``noise`` level (low/mid/high = ρ 0.1/0.5/1.5, Appendix B.2), or its radii
  ``rho_env``/``rho_int`` (a radius not given is the source off, plotted as 0).
- *Learning curve* (Figs. 2–4): ``charts/episodic_return`` against ``episode``, smoothed per seed by a trailing
  moving average of ``smooth`` episodes, then mean ± std (same ddof) over seeds at the episodes all seeds have.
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
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from are_ref.demo import markdown_table, write_atomic
from deep.envs import ENV_NAMES, NOISE_LEVELS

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

ENV_LABELS: dict[str, str] = {
    "simple_spread": "Cooperative Navigation",
    "simple_push": "Keep-Away",
    "simple_adversary": "Physical Deception",
    "simple_tag": "Predator-Prey",
    "multiwalker": "Multiwalker",
    "halfcheetah_2x3": "Cheetah 2×3",
    "halfcheetah_6x1": "Cheetah 6×1",
    "swimmer_2x1": "Swimmer",
    "walker2d_2x3": "Walker",
}
ALGO_LABELS: dict[str, str] = {
    "are_ac": "ARE-AC",
    "rmaddpg": "R-MAD",
    "m3ddpg": "M3D",
    "maddpg": "MAD",
    "gum": "GUM",
    "eom": "EOM",
    "iom": "IOM",
}
#: Table 1's column order, then the other environments.
ENV_ORDER = ("simple_push", "simple_adversary", "simple_tag", "multiwalker", "simple_spread", *ENV_NAMES)
MAIN_ALGOS = ("are_ac", "rmaddpg", "m3ddpg", "maddpg")
ABLATION_ALGOS = ("are_ac", "gum", "eom", "iom")
MUJOCO_ENVS = ("halfcheetah_2x3", "halfcheetah_6x1", "swimmer_2x1", "walker2d_2x3")
EVAL_COLUMN = "eval/return"
CURVE_COLUMN = "charts/episodic_return"
ENTROPY_COLUMNS = ("entropy/interaction", "entropy/environment")
_COLORS = {
    "are_ac": "#d62728",
    "rmaddpg": "#1f77b4",
    "m3ddpg": "#2ca02c",
    "maddpg": "#7f7f7f",
    "gum": "#9467bd",
    "eom": "#ff7f0e",
    "iom": "#17becf",
}


# --------------------------------------------------------------------------------------------------------------
# records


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


# --------------------------------------------------------------------------------------------------------------
# statistics


@dataclass(frozen=True)
class CellStat:
    """Mean ± std (with ``ddof``) of the values of one cell over its ``n`` seeds (std NaN when n ≤ ddof)."""

    mean: float
    std: float
    n: int
    values: tuple[float, ...]
    ddof: int = 1

    @classmethod
    def of(cls, values: Iterable[float], ddof: int = 1) -> CellStat:
        v = np.asarray([x for x in values if math.isfinite(x)], dtype=np.float64)
        if v.size == 0:
            return cls(math.nan, math.nan, 0, (), ddof)
        std = float(v.std(ddof=ddof)) if v.size > ddof else math.nan
        return cls(float(v.mean()), std, int(v.size), tuple(float(x) for x in v), ddof)

    def text(self, digits: int = 2) -> str:
        if self.n == 0:
            return "—"
        if not math.isfinite(self.std):
            return f"{self.mean:.{digits}f}"
        return f"{self.mean:.{digits}f} ± {self.std:.{digits}f}"


def _noise_key(label: str) -> tuple[int, str]:
    order = list(NOISE_LEVELS)
    return (order.index(label), label) if label in order else (len(order), label)


def _env_key(env: str) -> tuple[int, str]:
    return (ENV_ORDER.index(env), env) if env in ENV_ORDER else (len(ENV_ORDER), env)


def _algo_key(algo: str) -> tuple[int, str]:
    order = (*MAIN_ALGOS, *ABLATION_ALGOS[1:])
    return (order.index(algo), algo) if algo in order else (len(order), algo)


def env_label(env: str) -> str:
    return ENV_LABELS.get(env, env)


def algo_label(algo: str) -> str:
    return ALGO_LABELS.get(algo, algo)


@dataclass(frozen=True)
class Table:
    """Table 1's layout: rows algorithms, columns (environment, noise), cells :class:`CellStat`.

    ``best`` holds the (algo, column) pairs whose mean is the highest of their column; ``fallbacks`` counts the
    runs whose final return fell back to training returns (:func:`final_return`).
    """

    algos: tuple[str, ...]
    columns: tuple[tuple[str, str], ...]
    cells: Mapping[tuple[str, tuple[str, str]], CellStat]
    best: frozenset[tuple[str, tuple[str, str]]]
    ddof: int
    fallbacks: int = 0

    def cell(self, algo: str, env: str, noise: str) -> CellStat:
        return self.cells.get((algo, (env, noise)), CellStat.of([], self.ddof))

    def markdown(self, digits: int = 2) -> str:
        header = ["Algorithm"] + [f"{env_label(e)} · {n}" for e, n in self.columns]
        rows = []
        for a in self.algos:
            row = [algo_label(a)]
            for col in self.columns:
                text = self.cell(a, *col).text(digits)
                row.append(f"**{text}**" if (a, col) in self.best else text)
            rows.append(row)
        return markdown_table(header, rows)

    def csv_rows(self) -> list[dict[str, Any]]:
        out = []
        for a in self.algos:
            for col in self.columns:
                c = self.cell(a, *col)
                out.append(
                    {
                        "algo": a,
                        "env": col[0],
                        "noise": col[1],
                        "n_seeds": c.n,
                        "mean": c.mean,
                        "std": c.std,
                        "ddof": self.ddof,
                        "best": (a, col) in self.best,
                        "values": ";".join(repr(v) for v in c.values),
                    }
                )
        return out


def table1(records: Sequence[RunRecord], ddof: int = 1, metric: str = EVAL_COLUMN) -> Table:
    """Table 1 of the done runs (see the module docstring)."""
    values: dict[tuple[str, tuple[str, str]], list[float]] = {}
    fallbacks = 0
    for r in records:
        fr = final_return(r.metrics, metric, recorded=r.final_eval)
        fallbacks += fr.fell_back
        values.setdefault((r.algo, (r.env, r.noise)), []).append(fr.value)
    cells = {k: CellStat.of(v, ddof) for k, v in values.items()}
    algos = tuple(sorted({k[0] for k in cells}, key=_algo_key))
    columns = tuple(sorted({k[1] for k in cells}, key=lambda c: (_env_key(c[0]), _noise_key(c[1]))))
    best = set()
    for col in columns:
        means = {a: cells[(a, col)].mean for a in algos if (a, col) in cells and math.isfinite(cells[(a, col)].mean)}
        if means:
            top = max(means.values())
            best |= {(a, col) for a, m in means.items() if m == top}
    return Table(algos, columns, cells, frozenset(best), ddof, fallbacks)


# --------------------------------------------------------------------------------------------------------------
# learning curves


@dataclass(frozen=True)
class Curve:
    """Mean ± std over ``n`` seeds of a smoothed learning curve at ``episodes``."""

    env: str
    noise: str
    algo: str
    episodes: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    n: int


def _trailing_mean(y: np.ndarray, window: int) -> np.ndarray:
    if window <= 1 or y.size == 0:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    idx = np.arange(1, y.size + 1)
    lo = np.maximum(idx - window, 0)
    return np.asarray((c[idx] - c[lo]) / (idx - lo), dtype=np.float64)


def _run_curve(metrics: Mapping[str, np.ndarray], column: str) -> tuple[np.ndarray, np.ndarray] | None:
    y = metrics.get(column)
    if y is None:
        return None
    x = metrics.get("episode", np.arange(1, y.size + 1, dtype=np.float64))
    keep = np.isfinite(y) & np.isfinite(x)
    if not keep.any():
        return None
    x, y = x[keep], y[keep]
    # one value per episode (the last logged), in episode order
    _, last = np.unique(x[::-1], return_index=True)
    order = np.sort(x.size - 1 - last)
    return x[order], y[order]


def learning_curves(
    records: Sequence[RunRecord], column: str = CURVE_COLUMN, smooth: int = 1, ddof: int = 1
) -> list[Curve]:
    """One :class:`Curve` per (env, noise, algo): see the module docstring."""
    per: dict[tuple[str, str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    for r in records:
        xy = _run_curve(r.metrics, column)
        if xy is not None:
            per.setdefault((r.env, r.noise, r.algo), []).append((xy[0], _trailing_mean(xy[1], smooth)))
    curves = []
    for (env, noise, algo), runs in per.items():
        common = runs[0][0]
        for x, _ in runs[1:]:
            common = np.intersect1d(common, x)
        if common.size == 0:
            continue
        ys = np.stack([y[np.searchsorted(x, common)] for x, y in runs])
        std = ys.std(axis=0, ddof=ddof) if len(runs) > ddof else np.full(common.size, np.nan)
        curves.append(Curve(env, noise, algo, common, ys.mean(axis=0), std, len(runs)))
    curves.sort(key=lambda c: (_env_key(c.env), _noise_key(c.noise), _algo_key(c.algo)))
    return curves


# --------------------------------------------------------------------------------------------------------------
# figures


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-")


def _save(fig: Any, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    tmp.replace(path)


def _plot_curves(panels: Sequence[tuple[str, Sequence[Curve]]], path: Path, title: str) -> None:
    plt = _pyplot()
    n = len(panels)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, (name, curves) in zip(axes.flat, panels, strict=False):
        for c in curves:
            color = _COLORS.get(c.algo)
            ax.plot(c.episodes, c.mean, label=f"{algo_label(c.algo)} (n={c.n})", color=color, lw=1.4)
            if np.isfinite(c.std).any():
                ax.fill_between(c.episodes, c.mean - c.std, c.mean + c.std, color=color, alpha=0.2, lw=0)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("episode")
        ax.set_ylabel("episodic return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _bars(ax: Any, groups: Sequence[str], series: Sequence[tuple[str, Sequence[CellStat]]], ylabel: str) -> None:
    width = 0.8 / max(len(series), 1)
    x = np.arange(len(groups))
    for i, (name, stats) in enumerate(series):
        means = [s.mean for s in stats]
        errs = [s.std if math.isfinite(s.std) else 0.0 for s in stats]
        ax.bar(
            x + (i - (len(series) - 1) / 2) * width,
            means,
            width,
            yerr=errs,
            capsize=3,
            label=name,
            color=_COLORS.get(name.lower().replace("-", "_")),
        )
    ax.set_xticks(x, groups)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7)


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
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(header), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(path, buf.getvalue())


def _curve_figures(curves: Sequence[Curve], out: Path, figures: list[str], skipped: list[str], md: list[str]) -> None:
    by: dict[tuple[str, str], list[Curve]] = {}
    for c in curves:
        by.setdefault((c.env, c.noise), []).append(c)

    def main_only(cs: Sequence[Curve]) -> list[Curve]:
        return [c for c in cs if c.algo in MAIN_ALGOS]

    mujoco = "MuJoCo tasks (halfcheetah_2x3, halfcheetah_6x1, swimmer_2x1, walker2d_2x3)"
    specs = [
        (
            "fig2_mujoco_mid.png",
            "Fig. 2: accumulated reward under mid-level noise, multi-agent MuJoCo",
            [(env_label(e), main_only(by.get((e, "mid"), []))) for e in MUJOCO_ENVS],
            f"{mujoco} at noise=mid (configs/mujoco.toml)",
        ),
        (
            "fig3_mujoco_high.png",
            "Fig. 3: accumulated reward under high-level noise, multi-agent MuJoCo",
            [(env_label(e), main_only(by.get((e, "high"), []))) for e in MUJOCO_ENVS],
            f"{mujoco} at noise=high (configs/mujoco.toml)",
        ),
        (
            "fig4_coop_nav.png",
            "Fig. 4: cumulative reward in Cooperative Navigation, mid and high noise",
            [(f"Cooperative Navigation · {n}", main_only(by.get(("simple_spread", n), []))) for n in ("mid", "high")],
            "simple_spread at noise=mid or high (configs/coop_nav.toml)",
        ),
    ]
    md += [f"ARE-AC and its baselines ({', '.join(algo_label(a) for a in MAIN_ALGOS)}) only.", ""]
    for name, title, panels, needs in specs:
        panels = [(t, cs) for t, cs in panels if cs]
        fig_name = title.split(":")[0]
        if panels:
            _plot_curves(panels, out / name, title)
            figures.append(name)
            md += [f"### {fig_name}", "", f"![{title}]({name})", ""]
        else:
            note = f"{fig_name} skipped: no learning curve of ARE-AC or a baseline on {needs} in this sweep."
            skipped.append(note)
            md += [f"_{note}_", ""]
    md += ["### Every environment, every algorithm", ""]
    envs = sorted({c.env for c in curves}, key=_env_key)
    for env in envs:
        panels = [
            (f"{env_label(env)} · {n}", by[(env, n)])
            for (e, n) in sorted(by, key=lambda k: _noise_key(k[1]))
            if e == env
        ]
        name = f"curves_{_slug(env)}.png"
        _plot_curves(panels, out / name, f"Learning curves: {env_label(env)} (mean ± std over seeds)")
        figures.append(name)
        md += [f"![learning curves {env}]({name})", ""]


def _ablation(table: Table, out: Path, figures: list[str], skipped: list[str], md: list[str]) -> None:
    envs = []
    for env in sorted({c[0] for c in table.columns}, key=_env_key):
        cols = [c for c in table.columns if c[0] == env]
        has_are = any(("are_ac", c) in table.cells for c in cols)
        has_ablated = any((a, c) in table.cells for a in ABLATION_ALGOS[1:] for c in cols)
        if has_are and has_ablated:
            envs.append(env)
    if not envs:
        note = "Fig. 5 skipped: the sweep has no environment with ARE-AC and an ablated variant (GUM, EOM, IOM)."
        skipped.append(note)
        md += [f"_{note}_", ""]
        return
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.4), squeeze=False)
    for ax, env in zip(axes.flat, envs, strict=True):
        noises = [n for (e, n) in table.columns if e == env]
        algos = [a for a in ABLATION_ALGOS if any((a, (env, n)) in table.cells for n in noises)]
        series = [(algo_label(a), [table.cell(a, env, n) for n in noises]) for a in algos]
        _bars(ax, noises, series, "final evaluation return")
        ax.set_title(env_label(env), fontsize=10)
        rows = [[algo_label(a)] + [table.cell(a, env, n).text() for n in noises] for a in algos]
        md += [f"{env_label(env)}:", "", markdown_table(["Algorithm", *noises], rows), ""]
    fig.suptitle("Fig. 5: ablation, final evaluation return (mean ± std over seeds)", fontsize=11)
    fig.tight_layout()
    _save(fig, out / "fig5_ablation.png")
    plt.close(fig)
    figures.append("fig5_ablation.png")
    md += ["![Fig. 5](fig5_ablation.png)", ""]


def _noise_scaling(
    records: Sequence[RunRecord],
    ddof: int,
    metric: str,
    out: Path,
    figures: list[str],
    skipped: list[str],
    md: list[str],
) -> None:
    panels = []  # (title, axis, {algo: (xs, stats)})
    groups: dict[tuple[str | None, str], list[RunRecord]] = {}
    for r in records:
        groups.setdefault((r.group, r.env), []).append(r)
    for (group, env), rs in sorted(groups.items(), key=lambda kv: (str(kv[0][0]), _env_key(kv[0][1]))):
        envs_rho = {r.rho_env for r in rs}
        ints_rho = {r.rho_int for r in rs}
        if len(envs_rho) >= 2 and len(ints_rho) == 1:
            axis, fixed = "rho_env", f"ρ_int = {next(iter(ints_rho)):g}"
        elif len(ints_rho) >= 2 and len(envs_rho) == 1:
            axis, fixed = "rho_int", f"ρ_env = {next(iter(envs_rho)):g}"
        else:
            continue
        series: dict[str, dict[float, list[float]]] = {}
        for r in rs:
            series.setdefault(r.algo, {}).setdefault(getattr(r, axis), []).append(
                final_return(r.metrics, metric, recorded=r.final_eval).value
            )
        panels.append((group, env, axis, fixed, series))
    if not panels:
        note = (
            "Fig. 8 skipped: no group of runs varies exactly one of ρ_env, ρ_int with the other fixed "
            "(see configs/noise_scaling.toml)."
        )
        skipped.append(note)
        md += [f"_{note}_", ""]
        return
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.4), squeeze=False)
    rows = []
    for ax, (group, env, axis, fixed, series) in zip(axes.flat, panels, strict=True):
        for algo in sorted(series, key=_algo_key):
            xs = sorted(series[algo])
            stats = [CellStat.of(series[algo][x], ddof) for x in xs]
            mean = np.array([s.mean for s in stats])
            std = np.array([s.std for s in stats])
            color = _COLORS.get(algo)
            ax.plot(xs, mean, marker="o", label=algo_label(algo), color=color)
            if np.isfinite(std).any():
                ax.fill_between(xs, mean - std, mean + std, color=color, alpha=0.2, lw=0)
            for x, s in zip(xs, stats, strict=True):
                rows.append([group or "—", env_label(env), algo_label(algo), axis, f"{x:g}", fixed, s.text(), s.n])
        part = "8a: increasing environmental noise" if axis == "rho_env" else "8b: increasing interaction noise"
        ax.set_title(f"{part}\n{env_label(env)} ({fixed})", fontsize=9)
        ax.set_xlabel("ρ_env" if axis == "rho_env" else "ρ_int")
        ax.set_ylabel("final evaluation return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Fig. 8: performance under increasing noise (mean ± std over seeds)", fontsize=11)
    fig.tight_layout()
    _save(fig, out / "fig8_noise_scaling.png")
    plt.close(fig)
    figures.append("fig8_noise_scaling.png")
    md += [
        markdown_table(["Group", "Environment", "Algorithm", "varied", "ρ", "fixed", "return", "n"], rows),
        "",
        "![Fig. 8](fig8_noise_scaling.png)",
        "",
    ]


def _entropy_of(metrics: Mapping[str, np.ndarray], column: str) -> float:
    col = metrics.get(column)
    if col is None:
        return math.nan
    finite = col[np.isfinite(col)]
    if finite.size == 0:
        return math.nan
    k = max(1, int(math.ceil(0.1 * finite.size)))
    return float(finite[-k:].mean())


def _decomposition(
    records: Sequence[RunRecord], ddof: int, out: Path, figures: list[str], skipped: list[str], md: list[str]
) -> None:
    # (env, rho_env, rho_int) -> [(H_int, H_env) per run]: from decomposition analyses when the sweep has any,
    # else from the entropy columns that training runs log
    acc: dict[tuple[str, float, float], list[tuple[float, float]]] = {}
    rs = [r for r in records if r.decomposition]
    if rs:
        source = "decomposition analyses (decomposition.json of deep.decomposition)"
        for r in rs:
            for rho_env, rho_int, h_int, h_env in r.decomposition:
                acc.setdefault((r.env, rho_env, rho_int), []).append((h_int, h_env))
    else:
        rs = [
            r for r in records if all(np.isfinite(r.metrics.get(c, np.array([np.nan]))).any() for c in ENTROPY_COLUMNS)
        ]
        if any(r.algo == "are_ac" for r in rs):
            rs = [r for r in rs if r.algo == "are_ac"]
        source = "the entropy columns of training runs (mean of each run's last 10 % of values)"
        for r in rs:
            acc.setdefault((r.env, r.rho_env, r.rho_int), []).append(
                (_entropy_of(r.metrics, ENTROPY_COLUMNS[0]), _entropy_of(r.metrics, ENTROPY_COLUMNS[1]))
            )
    if not rs:
        note = (
            "Figs. 6–7 skipped: no decomposition run (decomposition.json, configs/decomposition.toml) and no run"
            " logging both entropy/interaction and entropy/environment."
        )
        skipped.append(note)
        md += [f"_{note}_", ""]
        return
    used = sorted({r.algo for r in rs}, key=_algo_key)
    md += [f"Runs used: {len(rs)} ({', '.join(algo_label(a) for a in used)}), from {source}.", ""]
    stats = {k: (CellStat.of([v[0] for v in vs], ddof), CellStat.of([v[1] for v in vs], ddof)) for k, vs in acc.items()}
    envs = sorted({k[0] for k in stats}, key=_env_key)
    plt = _pyplot()
    # Fig. 7: heatmaps on the (rho_int, rho_env) grid
    heat_envs = [e for e in envs if len({(k[1], k[2]) for k in stats if k[0] == e}) >= 2]
    if heat_envs:
        fig, axes = plt.subplots(len(heat_envs), 2, figsize=(9, 3.6 * len(heat_envs)), squeeze=False)
        for row, env in zip(axes, heat_envs, strict=True):
            envs_r = sorted({k[1] for k in stats if k[0] == env})
            ints_r = sorted({k[2] for k in stats if k[0] == env})
            for j, (ax, label) in enumerate(
                zip(row, ("interaction entropy (Eq. 27)", "environmental entropy (Eq. 23)"), strict=True)
            ):
                grid = np.full((len(envs_r), len(ints_r)), np.nan)
                for (e, re_, ri), st in stats.items():
                    if e == env:
                        grid[envs_r.index(re_), ints_r.index(ri)] = st[j].mean
                im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
                ax.set_xticks(range(len(ints_r)), [f"{v:g}" for v in ints_r])
                ax.set_yticks(range(len(envs_r)), [f"{v:g}" for v in envs_r])
                ax.set_xlabel("ρ_int (interaction noise)")
                ax.set_ylabel("ρ_env (environmental noise)")
                ax.set_title(f"{env_label(env)}: {label}", fontsize=9)
                for (yi, xi), v in np.ndenumerate(grid):
                    if math.isfinite(v):
                        ax.text(xi, yi, f"{v:.2f}", ha="center", va="center", color="w", fontsize=7)
                fig.colorbar(im, ax=ax)
        fig.suptitle("Fig. 7: uncertainty decomposition (mean entropy over seeds)", fontsize=11)
        fig.tight_layout()
        _save(fig, out / "fig7_decomposition_heatmap.png")
        plt.close(fig)
        figures.append("fig7_decomposition_heatmap.png")
        md += ["![Fig. 7](fig7_decomposition_heatmap.png)", ""]
    else:
        note = "Fig. 7 skipped: the decomposition runs of each environment share one (ρ_env, ρ_int) point."
        skipped.append(note)
        md += [f"_{note}_", ""]
    # Fig. 6: original vs interaction-only vs environment-only noise
    conditions: dict[str, dict[str, tuple[CellStat, CellStat]]] = {}
    rows = []
    for env in envs:
        pts = [k for k in stats if k[0] == env]
        e_lo, e_hi = min(k[1] for k in pts), max(k[1] for k in pts)
        i_lo, i_hi = min(k[2] for k in pts), max(k[2] for k in pts)
        want = {
            "original": (env, e_lo, i_lo),
            "interaction noise": (env, e_lo, i_hi),
            "environmental noise": (env, e_hi, i_lo),
        }
        if e_hi > e_lo and i_hi > i_lo and all(w in stats for w in want.values()):
            conditions[env] = {name: stats[w] for name, w in want.items()}
            for name, w in want.items():
                rows.append(
                    [
                        env_label(env),
                        name,
                        f"{w[1]:g}",
                        f"{w[2]:g}",
                        stats[w][0].text(3),
                        stats[w][1].text(3),
                        stats[w][0].n,
                    ]
                )
    if not conditions:
        note = (
            "Fig. 6 skipped: no environment has the three conditions (original, interaction noise only, "
            "environmental noise only) among its decomposition runs."
        )
        skipped.append(note)
        md += [f"_{note}_", ""]
        return
    names = ("original", "interaction noise", "environmental noise")
    labels = ("interaction entropy (Eq. 27)", "environmental entropy (Eq. 23)")
    cenvs = list(conditions)
    if len(cenvs) >= 3:
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), subplot_kw={"projection": "polar"})
        angles = np.linspace(0, 2 * np.pi, len(cenvs), endpoint=False)
        for j, ax in enumerate(axes):
            vals = np.array([[conditions[e][c][j].mean for e in cenvs] for c in names])  # (3, n_envs)
            lo, hi = vals.min(axis=0), vals.max(axis=0)
            scaled = 0.2 + 0.8 * (vals - lo) / np.where(hi > lo, hi - lo, 1.0)
            for c, rads in zip(names, scaled, strict=True):
                closed = np.append(rads, rads[0])
                ax.plot(np.append(angles, angles[0]), closed, label=c, lw=1.4)
                ax.fill(np.append(angles, angles[0]), closed, alpha=0.1)
            ax.set_xticks(angles, [env_label(e) for e in cenvs], fontsize=7)
            ax.set_yticklabels([])
            ax.set_title(labels[j], fontsize=9)
        axes[0].legend(fontsize=7, loc="lower left", bbox_to_anchor=(-0.2, -0.2))
        kind = "radar"
    else:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), squeeze=False)
        for j, ax in enumerate(axes.flat):
            _bars(
                ax, [env_label(e) for e in cenvs], [(c, [conditions[e][c][j] for e in cenvs]) for c in names], labels[j]
            )
        kind = "bars (a radar needs at least 3 environments)"
    fig.suptitle("Fig. 6: uncertainty decomposition", fontsize=11)
    fig.tight_layout()
    _save(fig, out / "fig6_decomposition_radar.png")
    plt.close(fig)
    figures.append("fig6_decomposition_radar.png")
    md += [
        markdown_table(["Environment", "condition", "ρ_env", "ρ_int", "H_int", "H_env", "n"], rows),
        "",
        f"![Fig. 6 ({kind})](fig6_decomposition_radar.png)",
        "",
    ]


def build_report(
    sweep_dir: str | Path,
    out: str | Path | None = None,
    *,
    ddof: int = 1,
    smooth: int = 1,
    metric: str = EVAL_COLUMN,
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
        " column in bold.",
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
    curves = learning_curves(training, smooth=smooth, ddof=ddof)
    curve_rows = [
        {
            "env": c.env,
            "noise": c.noise,
            "algo": c.algo,
            "episode": float(x),
            "mean": float(m),
            "std": float(s),
            "n_seeds": c.n,
        }
        for c in curves
        for x, m, s in zip(c.episodes, c.mean, c.std, strict=True)
    ]
    _write_csv(out_dir / "curves.csv", curve_rows, ["env", "noise", "algo", "episode", "mean", "std", "n_seeds"])
    csvs.append("curves.csv")
    md += [
        "## Learning curves (Figs. 2–4)",
        "",
        f"`{CURVE_COLUMN}` per episode, trailing mean over {smooth} episode(s) per seed, mean ± std over seeds.",
        "",
    ]
    _curve_figures(curves, out_dir, figures, skipped, md)
    md += ["## Ablation (Fig. 5)", ""]
    _ablation(table, out_dir, figures, skipped, md)
    md += ["## Uncertainty decomposition (Figs. 6–7)", ""]
    _decomposition(records, ddof, out_dir, figures, skipped, md)
    md += ["## Performance under increasing noise (Fig. 8)", ""]
    _noise_scaling(training, ddof, metric, out_dir, figures, skipped, md)
    if notes:
        md += ["## Runs left out", ""] + [f"- {n}" for n in notes] + [""]
    report = out_dir / "report.md"
    write_atomic(report, "\n".join(md))
    return ReportResult(out_dir, report, tuple(figures), tuple(csvs), tuple(skipped), table)
