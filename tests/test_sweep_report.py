"""``are-ref report`` on synthetic sweep folders with known values: Table 1's means and standard deviations
(sample std, ddof=1, checked against the formula) of the role metric ``eval/table1``, bold best per column, the
CSVs, the evaluation curves with their 95 % t-intervals, the figures, and figures skipped with a note when their
data are absent."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from deep.sweep.report import FinalReturn, build_report, final_return, read_metrics

SEEDS = (111, 112, 113)
OFFSETS = (-1.0, 0.0, 2.0)  # per seed, added to a cell's base value
# final evaluation return of (algo, env, noise) before the seed offset
BASE = {
    ("are_ac", "simple_push", "mid"): 3.0,
    ("maddpg", "simple_push", "mid"): 1.0,
    ("are_ac", "simple_push", "high"): 2.0,
    ("maddpg", "simple_push", "high"): 2.5,  # MADDPG best here
    ("are_ac", "simple_tag", "mid"): -0.5,
    ("maddpg", "simple_tag", "mid"): -0.5,  # a tie: both bold
}


def _sample_std(xs: Sequence[float]) -> float:
    """√(Σ (x − x̄)² / (n − 1)), written out (not numpy) as the independent check of ddof=1."""
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def _write_run(
    root: Path,
    run_id: str,
    params: dict[str, Any],
    rows: list[dict[str, Any]],
    *,
    group: str | None = None,
    done: bool = True,
) -> None:
    d = root / "runs" / run_id
    d.mkdir(parents=True)
    (d / "params.json").write_text(json.dumps({"run_id": run_id, "group": group, "params": params}))
    columns: list[str] = []
    for r in rows:
        columns += [c for c in r if c not in columns]
    with (d / "metrics.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        w.writerows(rows)
    if done:
        (d / "DONE.json").write_text(json.dumps({"run_id": run_id, "attempt": 1}))


def _rows(final: float, episodes: int = 6, *, entropy: tuple[float, float] | None = None) -> list[dict[str, Any]]:
    """Training rows (return = episode/10 + final + 50, not what the report shows) and an evaluation every 2
    episodes: ``eval/table1`` = final + (ep − episodes)/10, the last equal to ``final``; ``eval/return`` (all
    agents' mean) = that − 100, which Table 1 must not show."""
    rows: list[dict[str, Any]] = []
    for ep in range(1, episodes + 1):
        row: dict[str, Any] = {"episode": ep, "charts/episodic_return": ep / 10 + final + 50, "losses/critic_0": 0.1}
        if entropy:
            row["entropy/interaction"], row["entropy/environment"] = entropy
        rows.append(row)
        if ep % 2 == 0:
            value = final + (ep - episodes) / 10
            rows.append({"episode": ep, "eval/table1": value, "eval/return": value - 100.0})
    return rows


def _table_sweep(root: Path) -> None:
    for (algo, env, noise), base in BASE.items():
        for seed, off in zip(SEEDS, OFFSETS, strict=True):
            params = {"env": env, "algo": algo, "noise": noise, "seed": seed, "episodes": 6}
            _write_run(root, f"{env}-{algo}-{noise}-{seed}", params, _rows(base + off))
    # not done: left out, noted
    _write_run(root, "unfinished", {"env": "simple_push", "algo": "are_ac", "noise": "mid", "seed": 9},
               _rows(1e6), done=False)  # fmt: skip
    (root / "sweep.json").write_text(json.dumps({"name": "fixture", "description": "synthetic", "runs": []}))


def test_table1_means_stds_bold_and_csv(tmp_path: Path) -> None:
    _table_sweep(tmp_path)
    res = build_report(tmp_path, tmp_path / "rep")
    t = res.table
    assert t.algos == ("are_ac", "maddpg")
    assert t.columns == (("simple_push", "mid"), ("simple_push", "high"), ("simple_tag", "mid"))
    for (algo, env, noise), base in BASE.items():
        cell = t.cell(algo, env, noise)
        values = [base + o for o in OFFSETS]
        assert cell.n == 3
        assert cell.mean == pytest.approx(sum(values) / 3, abs=1e-12)
        assert cell.std == pytest.approx(_sample_std(values), abs=1e-12)
    assert t.cell("are_ac", "simple_push", "mid").std == pytest.approx(math.sqrt(7 / 3))
    assert t.best == {
        ("are_ac", ("simple_push", "mid")),
        ("maddpg", ("simple_push", "high")),
        ("are_ac", ("simple_tag", "mid")),
        ("maddpg", ("simple_tag", "mid")),
    }
    md = res.report.read_text()
    assert "**3.33 ± 1.53**" in md  # ARE-AC, Keep-Away mid: 3 + 1/3 ± √(7/3)
    assert "| MAD | 1.33 ± 1.53 | **2.83 ± 1.53** | **-0.17 ± 1.53** |" in md
    assert "Keep-Away · mid" in md and "ddof=1" in md
    assert "1 run(s) not done" in md and "unfinished" in md
    with (tmp_path / "rep" / "table1.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * 3
    for row in rows:
        base = BASE[(row["algo"], row["env"], row["noise"])]
        values = [base + o for o in OFFSETS]
        assert float(row["mean"]) == pytest.approx(sum(values) / 3, abs=1e-12)
        assert float(row["std"]) == pytest.approx(_sample_std(values), abs=1e-12)
        assert int(row["n_seeds"]) == 3 and row["ddof"] == "1"
        assert (row["best"] == "True") == ((row["algo"], (row["env"], row["noise"])) in t.best)
        assert sorted(float(v) for v in row["values"].split(";")) == pytest.approx(sorted(values))


def test_population_std_with_ddof_0(tmp_path: Path) -> None:
    _table_sweep(tmp_path)
    res = build_report(tmp_path, tmp_path / "rep", ddof=0)
    values = [3.0 + o for o in OFFSETS]
    m = sum(values) / 3
    assert res.table.cell("are_ac", "simple_push", "mid").std == pytest.approx(
        math.sqrt(sum((v - m) ** 2 for v in values) / 3)
    )
    assert "ddof=0" in res.report.read_text()


T_975_2 = 4.302652729911275  # Student-t 0.975 quantile, 2 degrees of freedom (printed tables: 4.303)


def test_curves_csv_and_pngs(tmp_path: Path) -> None:
    """The curves are the evaluation rows (episodes 2, 4, 6), not the training returns, with a t-interval."""
    _table_sweep(tmp_path)
    res = build_report(tmp_path, tmp_path / "rep", smooth=2)
    with (tmp_path / "rep" / "curves.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if (r["env"], r["algo"], r["noise"]) == ("simple_push", "are_ac", "mid")]
    assert [float(r["episode"]) for r in rows] == [2, 4, 6]
    # episode 4, smoothed over the evaluations at 2 and 4: per seed final − 0.3; mean and spread over seeds
    finals = [3.0 + o for o in OFFSETS]
    r4 = rows[1]
    mean = sum(finals) / 3 - 0.3
    half = T_975_2 * _sample_std(finals) / math.sqrt(3)
    assert float(r4["mean"]) == pytest.approx(mean)
    assert float(r4["std"]) == pytest.approx(_sample_std(finals))
    assert float(r4["ci95_low"]) == pytest.approx(mean - half) and float(r4["ci95_high"]) == pytest.approx(mean + half)
    assert "95 % t-interval" in res.report.read_text()
    for name in res.figures:
        png = tmp_path / "rep" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"({name})" in res.report.read_text()
    assert "curves_simple_push.png" in res.figures


def test_absent_figures_are_skipped_with_a_note(tmp_path: Path) -> None:
    _table_sweep(tmp_path)
    res = build_report(tmp_path, tmp_path / "rep")
    md = res.report.read_text()
    for fig, png in (("Fig. 2", "fig2"), ("Fig. 3", "fig3"), ("Fig. 4", "fig4"), ("Fig. 5", "fig5"),
                     ("Figs. 6–7", "fig6"), ("Fig. 8", "fig8")):  # fmt: skip
        assert any(n.startswith(f"{fig} skipped") for n in res.skipped), fig
        assert f"_{fig} skipped" in md
        assert not list((tmp_path / "rep").glob(f"{png}*.png"))


def _full_sweep(root: Path) -> None:
    """Runs for every figure: coop nav (Fig. 4, 5), MuJoCo (Fig. 2), noise scaling (Fig. 8), decomposition (6-7)."""
    for algo in ("are_ac", "rmaddpg", "m3ddpg", "maddpg", "gum", "eom", "iom"):
        for noise in ("mid", "high"):
            for seed in SEEDS:
                p: dict[str, Any] = {"env": "simple_spread", "algo": algo, "noise": noise, "seed": seed}
                _write_run(root, f"cn-{algo}-{noise}-{seed}", p, _rows(len(algo) + seed / 1000))
    for env in ("halfcheetah_2x3", "swimmer_2x1"):
        for seed in SEEDS:
            p = {"env": env, "algo": "are_ac", "noise": "mid", "seed": seed}
            _write_run(root, f"mj-{env}-{seed}", p, _rows(seed / 100))
    for algo in ("are_ac", "eom"):
        for rho in (0.1, 0.5, 1.5):
            for seed in SEEDS:
                p = {"env": "simple_spread", "algo": algo, "rho_env": rho, "rho_int": 0.5, "seed": seed}
                _write_run(root, f"ns-{algo}-{rho}-{seed}", p, _rows(-rho * (2 if algo == "eom" else 1)),
                           group="env_noise")  # fmt: skip
    for env in ("simple_tag", "simple_push", "simple_adversary"):
        for re_ in (0.0, 1.5):
            for ri in (0.0, 1.5):
                for seed in SEEDS:
                    p = {"env": env, "algo": "are_ac", "rho_env": re_, "rho_int": ri, "seed": seed}
                    _write_run(root, f"dc-{env}-{re_}-{ri}-{seed}", p, _rows(0.0, entropy=(1 + ri, 0.5 + 2 * re_)),
                               group="radar")  # fmt: skip


def test_every_figure_when_the_data_are_there(tmp_path: Path) -> None:
    _full_sweep(tmp_path)
    res = build_report(tmp_path, tmp_path / "rep")
    for name in ("fig2_mujoco_mid.png", "fig4_coop_nav.png", "fig5_ablation.png", "fig6_decomposition_radar.png",
                 "fig7_decomposition_heatmap.png", "fig8_noise_scaling.png"):  # fmt: skip
        assert name in res.figures, name
        assert (tmp_path / "rep" / name).read_bytes()[:4] == b"\x89PNG"
    assert [n for n in res.skipped if n.startswith("Fig. 3")]  # no MuJoCo run at high noise
    md = res.report.read_text()
    # Fig. 8's table: ARE-AC at ρ_env = 1.5 (ρ_int fixed at 0.5): all seeds return -1.5
    assert "| env_noise | Cooperative Navigation | ARE-AC | rho_env | 1.5 | ρ_int = 0.5 | -1.50 ± 0.00 | 3 |" in md
    # Fig. 6's table: the three conditions with their raw entropies
    assert "| Predator-Prey | interaction noise | 0 | 1.5 | 2.500 ± 0.000 | 0.500 ± 0.000 | 3 |" in md
    assert "| Predator-Prey | environmental noise | 1.5 | 0 | 1.000 ± 0.000 | 3.500 ± 0.000 | 3 |" in md


def test_final_return_rules(tmp_path: Path) -> None:
    _write_run(tmp_path, "r", {"env": "simple_spread", "algo": "are_ac", "seed": 1}, _rows(4.0))
    m = read_metrics(tmp_path / "runs" / "r" / "metrics.csv")
    assert final_return(m) == FinalReturn(4.0, "last evaluation in metrics.csv")  # eval/table1
    assert final_return(m, "eval/return") == FinalReturn(-96.0, "last evaluation in metrics.csv")
    assert final_return(m, recorded=5.0) == FinalReturn(5.0, "final evaluation")
    assert final_return(m, "charts/episodic_return").value == pytest.approx(54.6)
    no_eval = {k: v for k, v in m.items() if k != "eval/return"}
    fr = final_return(no_eval, "eval/return")
    assert fr.fell_back and fr.value == pytest.approx(54.0 + sum(range(1, 7)) / 60)  # mean of the (only 6) returns
    assert math.isnan(final_return({}).value)
    assert math.isnan(final_return({"charts/episodic_return": m["charts/episodic_return"]}).value)  # no twin
    # deep.train's final evaluation (DONE.json summary, else result.json) takes precedence in the tables
    (tmp_path / "runs" / "r" / "result.json").write_text(
        json.dumps({"final_eval": {"eval/table1": 7.5, "eval/return": -1.0}})
    )
    res = build_report(tmp_path, tmp_path / "rep")
    assert res.csvs == ("table1.csv", "returns_by_radius.csv", "curves.csv")  # run r has no noise level
    assert res.table.cells == {}
    with (tmp_path / "rep" / "returns_by_radius.csv").open() as fh:
        assert float(next(csv.DictReader(fh))["mean"]) == 7.5
    (tmp_path / "runs" / "r" / "DONE.json").write_text(json.dumps({"summary": {"final_eval": {"eval/table1": 9.5}}}))
    build_report(tmp_path, tmp_path / "rep")
    with (tmp_path / "rep" / "returns_by_radius.csv").open() as fh:
        assert float(next(csv.DictReader(fh))["mean"]) == 9.5
    with pytest.raises(ValueError, match="not a sweep folder"):
        build_report(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="ddof"):
        build_report(tmp_path, ddof=-1)


def _decomposition_json(run_dir: Path, h: dict[tuple[str, str], tuple[float, float]]) -> None:
    rows = [
        {"env_level": e, "int_level": i, "environment_entropy": he, "interaction_entropy": hi, "transitions": 10}
        for (e, i), (he, hi) in h.items()
    ]
    (run_dir / "decomposition.json").write_text(json.dumps({"level": "high", "rows": rows}))


def test_decomposition_runs_give_figs_6_and_7(tmp_path: Path) -> None:
    """Runs of deep.decomposition (decomposition.json, no metrics.csv): Fig. 6–7 from their rows, over seeds."""
    levels = ("none", "high")
    for env in ("simple_spread", "simple_tag", "simple_push"):
        for seed, off in ((111, 0.0), (112, 0.2)):
            d = tmp_path / "runs" / f"{env}-{seed}"
            d.mkdir(parents=True)
            params = {"env": env, "algo": "are_ac", "seed": seed, "train_episodes": 5}
            (d / "params.json").write_text(json.dumps({"run_id": d.name, "params": params}))
            # H_env rises with environmental noise only, H_int with interaction noise only
            h = {
                (e, i): (1.0 + 2.0 * (e == "high") + off, 0.5 + 1.0 * (i == "high") + off)
                for e in levels
                for i in levels
            }
            _decomposition_json(d, h)
            (d / "DONE.json").write_text("{}")
    res = build_report(tmp_path, tmp_path / "rep")
    assert {"fig6_decomposition_radar.png", "fig7_decomposition_heatmap.png"} <= set(res.figures)
    md = res.report.read_text()
    assert "from decomposition analyses" in md
    std = _sample_std([0.0, 0.2])
    # environmental noise only (ρ_env = 1.5 = high, ρ_int = 0 = none): H_int 0.6 ± std, H_env 3.1 ± std
    assert f"| Predator-Prey | environmental noise | 1.5 | 0 | 0.600 ± {std:.3f} | 3.100 ± {std:.3f} | 2 |" in md
    assert f"| Predator-Prey | interaction noise | 0 | 1.5 | 1.600 ± {std:.3f} | 1.100 ± {std:.3f} | 2 |" in md
    assert any(n.startswith("Table 1 skipped") for n in res.skipped)  # no training run in this sweep


def test_table1_from_training_rows_through_the_roles(tmp_path: Path) -> None:
    """A run that never evaluated: Table 1 falls back to the role metric of its last 10 training episodes,
    computed from the per-agent returns and lengths (Predator-Prey: the 3 good agents' mean, per step)."""
    rows = []
    for ep in range(1, 13):
        good = [-float(ep), -2.0 * ep, -3.0 * ep]  # mean over the good agents: −2·ep
        rows.append({"episode": ep, "charts/episodic_return": 99.0, "charts/episode_length": 50,
                     "charts/episodic_return_0": 10.0 * ep, **{f"charts/episodic_return_{i + 1}": g
                                                              for i, g in enumerate(good)}})
    _write_run(tmp_path, "tag", {"env": "simple_tag", "algo": "maddpg", "noise": "mid", "seed": 1}, rows)
    res = build_report(tmp_path, tmp_path / "rep")
    cell = res.table.cell("maddpg", "simple_tag", "mid")
    assert cell.n == 1 and cell.mean == pytest.approx(sum(-2.0 * ep / 50 for ep in range(3, 13)) / 10)
    assert res.table.fallbacks == 1
    assert "1 run(s) had no `eval/table1`" in res.report.read_text()
