"""Statistics and tables of a sweep's results: Table 1, the learning curves, and the data of Figs. 5–8.

Every statistic is mean ± std over seeds (:class:`CellStat`, std with ``ddof``, 1 by default) of a per-run value
read by :mod:`deep.sweep.results`, by default Table 1's metric of :mod:`deep.envs.roles` (``eval/table1``); the
learning curves add a 95 % t-interval over seeds. The definitions are in :mod:`deep.sweep.report`. Nothing here
draws: the figures are in :mod:`deep.sweep.figures`. The labels and orders (the paper's names of the
environments, Table 1's column order) are shared by both.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats as scipy_stats

from are_ref.io import markdown_table
from deep.envs import ENV_NAMES, NOISE_LEVELS
from deep.envs.roles import TABLE1_ENVS
from deep.sweep.results import ENTROPY_COLUMNS, TABLE1_COLUMN, RunRecord, final_return

__all__ = [
    "ABLATION_ALGOS",
    "ALGO_LABELS",
    "CONDITIONS",
    "ENV_LABELS",
    "ENV_ORDER",
    "MAIN_ALGOS",
    "MUJOCO_ENVS",
    "CellStat",
    "Curve",
    "Decomposition",
    "ScalingPanel",
    "Table",
    "CURVE_LEVEL",
    "algo_key",
    "algo_label",
    "decomposition_stats",
    "entropy_of",
    "env_key",
    "env_label",
    "learning_curves",
    "noise_key",
    "noise_scaling_panels",
    "t_interval",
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
ENV_ORDER = (*TABLE1_ENVS, "simple_spread", *ENV_NAMES)
MAIN_ALGOS = ("are_ac", "rmaddpg", "m3ddpg", "maddpg")
ABLATION_ALGOS = ("are_ac", "gum", "eom", "iom")
MUJOCO_ENVS = ("halfcheetah_2x3", "halfcheetah_6x1", "swimmer_2x1", "walker2d_2x3")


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


def noise_key(label: str) -> tuple[int, str]:
    """Sort key of a noise label: the levels in their order (none, low, mid, high), then the others by name."""
    order = list(NOISE_LEVELS)
    return (order.index(label), label) if label in order else (len(order), label)


def env_key(env: str) -> tuple[int, str]:
    """Sort key of an environment: Table 1's column order, then the others by name."""
    return (ENV_ORDER.index(env), env) if env in ENV_ORDER else (len(ENV_ORDER), env)


def algo_key(algo: str) -> tuple[int, str]:
    """Sort key of an algorithm: ARE-AC, the three baselines, the ablated variants, then the others by name."""
    order = (*MAIN_ALGOS, *ABLATION_ALGOS[1:])
    return (order.index(algo), algo) if algo in order else (len(order), algo)


def env_label(env: str) -> str:
    """The paper's name of an environment (the id itself when it has none)."""
    return ENV_LABELS.get(env, env)


def algo_label(algo: str) -> str:
    """Table 1's abbreviation of an algorithm (the id itself when it has none)."""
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


def table1(records: Sequence[RunRecord], ddof: int = 1, metric: str = TABLE1_COLUMN) -> Table:
    """Table 1 of the done runs (see the module docstring): each run's final ``metric``."""
    values: dict[tuple[str, tuple[str, str]], list[float]] = {}
    fallbacks = 0
    for r in records:
        fr = final_return(r.metrics, metric, recorded=r.final_eval.get(metric))
        fallbacks += fr.fell_back
        values.setdefault((r.algo, (r.env, r.noise)), []).append(fr.value)
    cells = {k: CellStat.of(v, ddof) for k, v in values.items()}
    algos = tuple(sorted({k[0] for k in cells}, key=algo_key))
    columns = tuple(sorted({k[1] for k in cells}, key=lambda c: (env_key(c[0]), noise_key(c[1]))))
    best = set()
    for col in columns:
        means = {a: cells[(a, col)].mean for a in algos if (a, col) in cells and math.isfinite(cells[(a, col)].mean)}
        if means:
            top = max(means.values())
            best |= {(a, col) for a, m in means.items() if m == top}
    return Table(algos, columns, cells, frozenset(best), ddof, fallbacks)


# --------------------------------------------------------------------------------------------------------------
# learning curves


#: Confidence level of the learning curves' bands.
CURVE_LEVEL = 0.95


def t_interval(values: np.ndarray, level: float = CURVE_LEVEL) -> np.ndarray:
    """Half-width of the two-sided Student-t confidence interval of the mean over axis 0.

    ``values``: (n, ...) float, n seeds. Returns t_{(1+level)/2, n−1} · s / √n with s the sample standard deviation
    (ddof 1), shape ``values.shape[1:]``; NaN when n < 2. ValueError unless 0 < level < 1.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    v = np.asarray(values, dtype=np.float64)
    n = v.shape[0]
    if n < 2:
        return np.full(v.shape[1:], math.nan)
    q = float(scipy_stats.t.ppf(0.5 + level / 2.0, n - 1))
    return np.asarray(q * v.std(axis=0, ddof=1) / math.sqrt(n), dtype=np.float64)


@dataclass(frozen=True)
class Curve:
    """A learning curve over ``n`` seeds at ``episodes``: the mean, the std (with the report's ddof) and ``ci``, the
    half-width of the 95 % t-interval of the mean (:func:`t_interval`; NaN for one seed); ``column`` is the
    metrics.csv column it was drawn from."""

    env: str
    noise: str
    algo: str
    episodes: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    n: int
    ci: np.ndarray
    column: str = TABLE1_COLUMN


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
    records: Sequence[RunRecord], column: str = TABLE1_COLUMN, smooth: int = 1, ddof: int = 1
) -> list[Curve]:
    """One :class:`Curve` per (env, noise, algo) of ``column`` against the episode: by default the evaluation
    episodes' Table 1 metric (the same injected noise for every algorithm, no learner's own adversary), each run
    smoothed by a trailing mean over ``smooth`` of its logged points, then over the seeds at the episodes all of
    them logged: mean, std (``ddof``) and the 95 % t-interval."""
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
        curves.append(Curve(env, noise, algo, common, ys.mean(axis=0), std, len(runs), t_interval(ys), column))
    curves.sort(key=lambda c: (env_key(c.env), noise_key(c.noise), algo_key(c.algo)))
    return curves


def entropy_of(metrics: Mapping[str, np.ndarray], column: str) -> float:
    """A training run's value of a logged entropy: the mean of its last 10 % of finite values (NaN if none)."""
    col = metrics.get(column)
    if col is None:
        return math.nan
    finite = col[np.isfinite(col)]
    if finite.size == 0:
        return math.nan
    k = max(1, int(math.ceil(0.1 * finite.size)))
    return float(finite[-k:].mean())


# --------------------------------------------------------------------------------------------------------------
# the data of Figs. 6–8


@dataclass(frozen=True)
class ScalingPanel:
    """One panel of Fig. 8: the runs of one (group, env) where exactly one radius varies (``axis``, ``"rho_env"``
    or ``"rho_int"``) and the other is fixed (``fixed``, its text); ``series[algo][radius]`` are the runs' final
    returns."""

    group: str | None
    env: str
    axis: str
    fixed: str
    series: Mapping[str, Mapping[float, tuple[float, ...]]]


def noise_scaling_panels(records: Sequence[RunRecord], metric: str = TABLE1_COLUMN) -> list[ScalingPanel]:
    """The panels of Fig. 8, by group then environment (see :class:`ScalingPanel`); groups varying both radii,
    or neither, have none."""
    panels = []
    groups: dict[tuple[str | None, str], list[RunRecord]] = {}
    for r in records:
        groups.setdefault((r.group, r.env), []).append(r)
    for (group, env), rs in sorted(groups.items(), key=lambda kv: (str(kv[0][0]), env_key(kv[0][1]))):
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
                final_return(r.metrics, metric, recorded=r.final_eval.get(metric)).value
            )
        frozen = {a: {x: tuple(v) for x, v in by_x.items()} for a, by_x in series.items()}
        panels.append(ScalingPanel(group, env, axis, fixed, frozen))
    return panels


#: Fig. 6's three settings, in order.
CONDITIONS = ("original", "interaction noise", "environmental noise")


@dataclass(frozen=True)
class Decomposition:
    """The entropies of Figs. 6–7, mean ± std over seeds.

    ``stats[(env, rho_env, rho_int)]`` is (H_int, H_env) of that noise setting; ``runs`` the records used and
    ``source`` where their values come from. ``conditions[env][name]`` is the (env, rho_env, rho_int) key of each
    of Fig. 6's :data:`CONDITIONS` (original: the smallest radii; interaction noise: the largest ρ_int;
    environmental noise: the largest ρ_env), for the environments that have all three.
    """

    runs: tuple[RunRecord, ...]
    source: str
    stats: Mapping[tuple[str, float, float], tuple[CellStat, CellStat]]
    conditions: Mapping[str, Mapping[str, tuple[str, float, float]]]

    @property
    def envs(self) -> list[str]:
        """The environments with a setting, in Table 1's order."""
        return sorted({k[0] for k in self.stats}, key=env_key)

    def heat_envs(self) -> list[str]:
        """The environments with at least two settings (a heatmap of Fig. 7 each)."""
        return [e for e in self.envs if len({(k[1], k[2]) for k in self.stats if k[0] == e}) >= 2]

    def condition_rows(self) -> list[list[Any]]:
        """Fig. 6's table: environment, condition, ρ_env, ρ_int, H_int, H_env, n."""
        rows = []
        for env, want in self.conditions.items():
            for name, w in want.items():
                h_int, h_env = self.stats[w]
                rows.append([env_label(env), name, f"{w[1]:g}", f"{w[2]:g}", h_int.text(3), h_env.text(3), h_int.n])
        return rows


def decomposition_stats(records: Sequence[RunRecord], ddof: int = 1) -> Decomposition | None:
    """The entropies of every noise setting (see :class:`Decomposition`), or None when the sweep has none.

    From the ``decomposition.json`` of decomposition runs when the sweep has any, else from the entropy columns
    that training runs log (:func:`entropy_of`; ARE-AC's runs when there are any).
    """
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
                (entropy_of(r.metrics, ENTROPY_COLUMNS[0]), entropy_of(r.metrics, ENTROPY_COLUMNS[1]))
            )
    if not rs:
        return None
    stats = {k: (CellStat.of([v[0] for v in vs], ddof), CellStat.of([v[1] for v in vs], ddof)) for k, vs in acc.items()}
    conditions: dict[str, dict[str, tuple[str, float, float]]] = {}
    for env in sorted({k[0] for k in stats}, key=env_key):
        pts = [k for k in stats if k[0] == env]
        e_lo, e_hi = min(k[1] for k in pts), max(k[1] for k in pts)
        i_lo, i_hi = min(k[2] for k in pts), max(k[2] for k in pts)
        want = dict(zip(CONDITIONS, ((env, e_lo, i_lo), (env, e_lo, i_hi), (env, e_hi, i_lo)), strict=True))
        if e_hi > e_lo and i_hi > i_lo and all(w in stats for w in want.values()):
            conditions[env] = want
    return Decomposition(tuple(rs), source, stats, conditions)
