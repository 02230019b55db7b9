"""The figures of a sweep's report (matplotlib, Agg): Figs. 2–8, each with its section of ``report.md``.

Each ``*_figure(s)`` function draws from the statistics of :mod:`deep.sweep.tables`, saves its PNGs into
``out`` (via a temporary file), appends their names to ``figures`` and the section's Markdown to ``md``; a figure
whose data the sweep lacks is not drawn, and a note saying what it needs goes to ``skipped`` and ``md``.
"""

from __future__ import annotations

import io
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from are_ref.io import markdown_table, write_atomic
from deep.sweep.results import TABLE1_COLUMN, RunRecord
from deep.sweep.tables import (
    ABLATION_ALGOS,
    CONDITIONS,
    MAIN_ALGOS,
    MUJOCO_ENVS,
    CellStat,
    Curve,
    Table,
    algo_key,
    algo_label,
    decomposition_stats,
    env_key,
    env_label,
    noise_key,
    noise_scaling_panels,
)

__all__ = ["ablation_figure", "curve_figures", "decomposition_figures", "noise_scaling_figure"]

_COLORS = {
    "are_ac": "#d62728",
    "rmaddpg": "#1f77b4",
    "m3ddpg": "#2ca02c",
    "maddpg": "#7f7f7f",
    "gum": "#9467bd",
    "eom": "#ff7f0e",
    "iom": "#17becf",
}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-")


def _save(fig: Any, path: Path) -> None:
    """The figure as a PNG at ``path``, written atomically (rendered in memory, then :func:`write_atomic`)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    write_atomic(path, buf.getvalue())


def _ylabel(column: str) -> str:
    """The y label of a curve of ``column``."""
    if column == TABLE1_COLUMN:
        return "evaluation return (Table 1's metric)"
    return column


def _plot_curves(panels: Sequence[tuple[str, Sequence[Curve]]], path: Path, title: str) -> None:
    """Each panel's curves: the mean over seeds and its 95 % t-interval as a band (none for one seed)."""
    plt = _pyplot()
    n = len(panels)
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, (name, curves) in zip(axes.flat, panels, strict=False):
        ylabel = "return"
        for c in curves:
            color = _COLORS.get(c.algo)
            ax.plot(c.episodes, c.mean, label=f"{algo_label(c.algo)} (n={c.n})", color=color, lw=1.4)
            if np.isfinite(c.ci).any():
                ax.fill_between(c.episodes, c.mean - c.ci, c.mean + c.ci, color=color, alpha=0.2, lw=0)
            ylabel = _ylabel(c.column)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("training episode")
        ax.set_ylabel(ylabel)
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


def curve_figures(curves: Sequence[Curve], out: Path, figures: list[str], skipped: list[str], md: list[str]) -> None:
    """Figs. 2–4 (ARE-AC and the baselines on the MuJoCo tasks and cooperative navigation) and one figure of
    every algorithm per environment, from the evaluation curves of :func:`deep.sweep.tables.learning_curves`
    (mean over seeds, 95 % t-interval band)."""
    by: dict[tuple[str, str], list[Curve]] = {}
    for c in curves:
        by.setdefault((c.env, c.noise), []).append(c)

    def main_only(cs: Sequence[Curve]) -> list[Curve]:
        return [c for c in cs if c.algo in MAIN_ALGOS]

    mujoco = "MuJoCo tasks (halfcheetah_2x3, halfcheetah_6x1, swimmer_2x1, walker2d_2x3)"
    specs = [
        (
            "fig2_mujoco_mid.png",
            "Fig. 2: evaluation return under mid-level noise, multi-agent MuJoCo",
            [(env_label(e), main_only(by.get((e, "mid"), []))) for e in MUJOCO_ENVS],
            f"{mujoco} at noise=mid (configs/mujoco.toml)",
        ),
        (
            "fig3_mujoco_high.png",
            "Fig. 3: evaluation return under high-level noise, multi-agent MuJoCo",
            [(env_label(e), main_only(by.get((e, "high"), []))) for e in MUJOCO_ENVS],
            f"{mujoco} at noise=high (configs/mujoco.toml)",
        ),
        (
            "fig4_coop_nav.png",
            "Fig. 4: evaluation return in Cooperative Navigation, mid and high noise",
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
            note = f"{fig_name} skipped: no evaluation curve of ARE-AC or a baseline on {needs} in this sweep."
            skipped.append(note)
            md += [f"_{note}_", ""]
    md += ["### Every environment, every algorithm", ""]
    envs = sorted({c.env for c in curves}, key=env_key)
    for env in envs:
        panels = [
            (f"{env_label(env)} · {n}", by[(env, n)])
            for (e, n) in sorted(by, key=lambda k: noise_key(k[1]))
            if e == env
        ]
        name = f"curves_{_slug(env)}.png"
        _plot_curves(panels, out / name, f"Evaluation curves: {env_label(env)} (mean, 95 % t-interval over seeds)")
        figures.append(name)
        md += [f"![learning curves {env}]({name})", ""]


def ablation_figure(table: Table, out: Path, figures: list[str], skipped: list[str], md: list[str]) -> None:
    """Fig. 5: bars of the final return of ARE-AC and its ablated variants per noise level, per environment."""
    envs = []
    for env in sorted({c[0] for c in table.columns}, key=env_key):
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


def noise_scaling_figure(
    records: Sequence[RunRecord],
    ddof: int,
    metric: str,
    out: Path,
    figures: list[str],
    skipped: list[str],
    md: list[str],
) -> None:
    """Fig. 8: final return against the varied radius, one panel per :class:`ScalingPanel`."""
    panels = noise_scaling_panels(records, metric)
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
    for ax, panel in zip(axes.flat, panels, strict=True):
        group, env, axis, fixed, series = panel.group, panel.env, panel.axis, panel.fixed, panel.series
        for algo in sorted(series, key=algo_key):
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


def decomposition_figures(
    records: Sequence[RunRecord], ddof: int, out: Path, figures: list[str], skipped: list[str], md: list[str]
) -> None:
    """Figs. 6–7 from :func:`deep.sweep.tables.decomposition_stats`: heatmaps of both entropies on the
    (ρ_int, ρ_env) grid per environment, and the three conditions as a radar (≥ 3 environments) or bars."""
    dec = decomposition_stats(records, ddof)
    if dec is None:
        note = (
            "Figs. 6–7 skipped: no decomposition run (decomposition.json, configs/decomposition.toml) and no run"
            " logging both entropy/interaction and entropy/environment."
        )
        skipped.append(note)
        md += [f"_{note}_", ""]
        return
    used = sorted({r.algo for r in dec.runs}, key=algo_key)
    md += [f"Runs used: {len(dec.runs)} ({', '.join(algo_label(a) for a in used)}), from {dec.source}.", ""]
    stats = dec.stats
    plt = _pyplot()
    # Fig. 7: heatmaps on the (rho_int, rho_env) grid
    heat_envs = dec.heat_envs()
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
    conditions = {env: {name: stats[w] for name, w in want.items()} for env, want in dec.conditions.items()}
    rows = dec.condition_rows()
    if not conditions:
        note = (
            "Fig. 6 skipped: no environment has the three conditions (original, interaction noise only, "
            "environmental noise only) among its decomposition runs."
        )
        skipped.append(note)
        md += [f"_{note}_", ""]
        return
    names = CONDITIONS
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
