"""Sweep configs: grid expansion, stable and unique run ids, errors naming the key, the shipped configs, cost."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest

from deep.sweep.config import load_config, parse_config, run_id_for
from deep.sweep.estimate import estimate_cost, load_throughput
from deep.sweep.runner import resolve_run_fn

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


def _base(**grid: Any) -> dict[str, Any]:
    return {
        "sweep": {"name": "t"},
        "fixed": {"episodes": 3},
        "grid": grid or {"env": ["simple_spread"], "algo": ["are_ac", "maddpg"], "seed": [111, 112]},
    }


def test_grid_size_order_and_params() -> None:
    cfg = parse_config(
        {
            "sweep": {"name": "t"},
            "fixed": {"episodes": 7, "eval_every": 2},
            "grid": {
                "env": ["simple_tag", "simple_push"],
                "algo": ["are_ac", "maddpg", "m3ddpg"],
                "noise": ["mid", "high"],
                "seed": [111, 112, 113, 114, 115],
            },
        }
    )
    assert len(cfg) == 2 * 3 * 2 * 5
    first = cfg.runs[0]
    assert first.run_id == "env=simple_tag__algo=are_ac__noise=mid__seed=111"
    assert dict(first.params) == {
        "env": "simple_tag",
        "algo": "are_ac",
        "noise": "mid",
        "seed": 111,
        "episodes": 7,
        "eval_every": 2,
    }
    assert first.axes == ("env", "algo", "noise", "seed")
    # the last axis varies fastest
    assert cfg.runs[1].params["seed"] == 112
    assert len(set(cfg.run_ids)) == len(cfg)


def test_run_ids_stable_when_the_grid_grows() -> None:
    small = parse_config(_base(env=["simple_spread"], algo=["are_ac"], seed=[111, 112]))
    large = parse_config(_base(env=["simple_spread"], algo=["are_ac", "maddpg"], seed=[111, 112, 113]))
    assert set(small.run_ids) <= set(large.run_ids)
    # and across processes: the id is a pure function of the point
    assert (
        run_id_for({"env": "tabular:rps", "x": 0.5, "b": True}, ("env", "x", "b")) == "env=tabular-rps__x=0.5__b=true"
    )
    assert (
        small.fingerprint()
        == parse_config(_base(env=["simple_spread"], algo=["are_ac"], seed=[111, 112])).fingerprint()
    )


def test_groups_prefix_ids_and_grids_override_fixed() -> None:
    cfg = parse_config(
        {
            "sweep": {"name": "t"},
            "fixed": {"env": "simple_spread", "episodes": 5},
            "resources": {"num_cpus": 2},
            "grid": [
                {"group": "a", "algo": ["are_ac"], "rho_env": [0.1, 0.5], "seed": [1]},
                {
                    "group": "b",
                    "algo": ["are_ac"],
                    "rho_int": [0.5],
                    "seed": [1],
                    "fixed": {"episodes": 9},
                    "resources": {"num_gpus": 0.5},
                },
            ],
        }
    )
    assert cfg.run_ids == (
        "a__algo=are_ac__rho_env=0.1__seed=1",
        "a__algo=are_ac__rho_env=0.5__seed=1",
        "b__algo=are_ac__rho_int=0.5__seed=1",
    )
    assert cfg.runs[2].params["episodes"] == 9 and cfg.runs[0].params["episodes"] == 5
    assert cfg.runs[2].resources.num_gpus == 0.5 and cfg.runs[2].resources.num_cpus == 2
    assert cfg.runs[0].resources.ray_options() == {"num_cpus": 2.0, "num_gpus": 0.0}


def test_long_ids_are_cut_with_a_hash() -> None:
    cfg = parse_config(_base(env=["simple_spread"], algo=["are_ac"], seed=[1], note=["x" * 300, "y" * 300]))
    assert len(cfg.run_ids) == 2 and all(len(r) <= 150 for r in cfg.run_ids)
    assert cfg.run_ids[0] != cfg.run_ids[1]


@pytest.mark.parametrize(
    ("mutate", "key"),
    [
        (lambda c: c.update(bogus={}), "bogus"),
        (lambda c: c["sweep"].update(name=""), "sweep.name"),
        (lambda c: c["sweep"].update(colour="red"), "sweep.colour"),
        (lambda c: c["sweep"].update(max_retries=-1), "sweep.max_retries"),
        (lambda c: c.pop("grid"), "grid"),
        (lambda c: c["grid"].update(env=["simple_spred"]), "grid.env"),
        (lambda c: c["grid"].update(algo=["ppo"]), "grid.algo"),
        (lambda c: c["grid"].update(seed=[1.5]), "grid.seed"),
        (lambda c: c["grid"].update(seed=[]), "grid.seed"),
        (lambda c: c["grid"].update(seed=111), "grid.seed"),
        (lambda c: c["grid"].update(seed=[1, 1]), "grid.seed"),
        (lambda c: c["grid"].update(noise=["extreme"]), "grid.noise"),
        (lambda c: c["grid"].update(episodes=[0]), "grid.episodes"),
        (lambda c: c["fixed"].update(episodes=-3), "fixed.episodes"),
        (lambda c: c["fixed"].update(seed=5), "seed"),
        (lambda c: c["fixed"].update(rho_env=-1.0), "fixed.rho_env"),
        (lambda c: (c["grid"].update(noise=["mid"]), c["fixed"].update(rho_int=0.5)), "rho_int"),
        (lambda c: c["grid"].pop("algo"), "'algo'"),
        (lambda c: c.update(resources={"num_cpus": 0}), "resources.num_cpus"),
        (lambda c: c.update(resources={"cpus": 1}), "resources.cpus"),
        (lambda c: c["grid"].update(group="a b"), "grid.group"),
        (lambda c: c["grid"].update(**{"bad-name": [1]}), "bad-name"),
    ],
)
def test_bad_config_names_the_key(mutate: Any, key: str) -> None:
    raw = _base()
    mutate(raw)
    with pytest.raises(ValueError, match=key.replace(".", r"\.").replace("[", r"\[")):
        parse_config(raw)


def test_duplicate_ids_across_grids_are_refused() -> None:
    grid = {"env": ["simple_spread"], "algo": ["are_ac"], "seed": [1]}
    with pytest.raises(ValueError, match="two runs get the id"):
        parse_config({"sweep": {"name": "t"}, "grid": [grid, dict(grid)]})


def test_toml_and_yaml_give_the_same_sweep(tmp_path: Path) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text(
        '[sweep]\nname = "s"\n[fixed]\nepisodes = 2\n[grid]\nenv = ["simple_spread"]\nalgo = ["are_ac", "iom"]\n'
        "seed = [111, 112]\n"
    )
    yaml_path = tmp_path / "s.yaml"
    yaml_path.write_text(
        "sweep: {name: s}\nfixed: {episodes: 2}\ngrid:\n  env: [simple_spread]\n  algo: [are_ac, iom]\n"
        "  seed: [111, 112]\n"
    )
    a, b = load_config(toml), load_config(yaml_path)
    assert a.run_ids == b.run_ids and a.fingerprint() == b.fingerprint()
    bad = tmp_path / "bad.toml"
    bad.write_text("[sweep\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ValueError, match="no such sweep config"):
        load_config(tmp_path / "missing.toml")
    (tmp_path / "s.json").write_text("{}")
    with pytest.raises(ValueError, match=r"\.toml, \.yaml or \.yml"):
        load_config(tmp_path / "s.json")


@pytest.mark.parametrize(
    ("name", "size"),
    [
        ("table1", 4 * 4 * 2 * 5),
        ("ablation", 4 * 2 * 5),
        ("coop_nav", 4 * 2 * 5),
        ("noise_scaling", 2 * 3 * 6 * 5),
        ("mujoco", 4 * 4 * 2 * 5),
        ("decomposition", 4 * 5),
        ("smoke", 2 * 1 * 2),
    ],
)
def test_shipped_configs(name: str, size: int) -> None:
    cfg = load_config(CONFIGS / f"{name}.toml")
    assert cfg.name == name and len(cfg) == size
    seeds = {r.params["seed"] for r in cfg.runs}
    assert seeds == ({111, 112} if name == "smoke" else {111, 112, 113, 114, 115})


def test_table1_grid_is_the_papers() -> None:
    cfg = load_config(CONFIGS / "table1.toml")
    assert {r.params["env"] for r in cfg.runs} == {"simple_push", "simple_adversary", "simple_tag", "multiwalker"}
    assert {r.params["algo"] for r in cfg.runs} == {"are_ac", "rmaddpg", "m3ddpg", "maddpg"}
    assert {r.params["noise"] for r in cfg.runs} == {"mid", "high"}


def test_table1_small_is_table1_at_a_reduced_budget() -> None:
    """configs/table1_small.toml (docs/results/table1_small.md): Table 1's grid, seeds 111-113, 500 episodes."""
    small, full = load_config(CONFIGS / "table1_small.toml"), load_config(CONFIGS / "table1.toml")
    assert small.name == "table1_small" and len(small) == 4 * 4 * 2 * 3
    strip = {"seed", "episodes", "eval_every", "eval_episodes"}
    grid = {tuple(sorted((k, v) for k, v in r.params.items() if k not in strip)) for r in small.runs}
    assert grid == {tuple(sorted((k, v) for k, v in r.params.items() if k not in strip)) for r in full.runs}
    assert {r.params["seed"] for r in small.runs} == {111, 112, 113}
    assert {r.params["episodes"] for r in small.runs} == {500}


def test_ablation_small_is_fig5_at_table1_smalls_budget() -> None:
    """configs/ablation_small.toml (docs/results/ablation_small.md): configs/ablation.toml's grid (Fig. 5), seeds
    111-113, at configs/table1_small.toml's budget."""
    small, full = load_config(CONFIGS / "ablation_small.toml"), load_config(CONFIGS / "ablation.toml")
    budget = load_config(CONFIGS / "table1_small.toml")
    assert small.name == "ablation_small" and len(small) == 4 * 2 * 3
    strip = {"seed", "episodes", "eval_every", "eval_episodes"}
    grid = {tuple(sorted((k, v) for k, v in r.params.items() if k not in strip)) for r in small.runs}
    assert grid == {tuple(sorted((k, v) for k, v in r.params.items() if k not in strip)) for r in full.runs}
    assert {r.params["seed"] for r in small.runs} == {111, 112, 113}
    for key in ("episodes", "eval_every", "eval_episodes", "episode_length"):
        assert {r.params[key] for r in small.runs} == {r.params[key] for r in budget.runs}


def test_coop_nav_and_ablation_share_their_are_ac_runs() -> None:
    a, b = load_config(CONFIGS / "coop_nav.toml"), load_config(CONFIGS / "ablation.toml")
    shared = set(a.run_ids) & set(b.run_ids)
    assert len(shared) == 2 * 5
    pa = {r.run_id: dict(r.params) for r in a.runs}
    pb = {r.run_id: dict(r.params) for r in b.runs}
    assert all(pa[i] == pb[i] for i in shared)


def test_estimate_from_a_number_and_from_benchmark_json(tmp_path: Path) -> None:
    cfg = parse_config(
        {
            "sweep": {"name": "t"},
            "fixed": {"episodes": 100, "episode_length": 50, "eval_every": 10, "eval_episodes": 2},
            "resources": {"num_cpus": 2},
            "grid": {"env": ["simple_spread", "simple_tag"], "algo": ["are_ac", "maddpg"], "seed": [1, 2, 3]},
        }
    )
    steps = 50 * (100 + 2 * (100 // 10 + 1))  # per run: training, 10 evaluations of 2 episodes and the final one
    est = estimate_cost(cfg, load_throughput("1000"))
    assert est.runs == 12 and est.steps == 12 * steps
    assert est.cpu_hours == pytest.approx(12 * steps / 1000 / 3600 * 2)
    assert est.wall_hours(4) == pytest.approx(est.cpu_hours / 4)
    bench = tmp_path / "bench.json"
    bench.write_text(
        json.dumps({"simple_spread": {"are_ac": 500, "maddpg": {"steps_per_second": 1000}}, "simple_tag": 2000})
    )
    est2 = estimate_cost(cfg, load_throughput(str(bench)))
    expected = 3 * steps * 2 / 3600 * (1 / 500 + 1 / 1000 + 2 / 2000)
    assert est2.cpu_hours == pytest.approx(expected)
    assert "CPU-hours" in est2.describe(2)
    bench.write_text(json.dumps({"simple_spread": {"are_ac": 500}}))
    with pytest.raises(ValueError, match="simple_spread.*maddpg"):
        estimate_cost(cfg, load_throughput(str(bench)))
    with pytest.raises(ValueError, match="neither a number nor a JSON file"):
        load_throughput("no-such-file.json")
    with pytest.raises(ValueError, match="positive"):
        load_throughput("-3")


def test_estimate_says_which_runs_are_vectorised() -> None:
    """Runs with num_envs > 1 are counted and named in the estimate (the benchmark's figure is one copy's: an upper
    bound on their cost); a sweep without them prints no such line."""
    base = {"sweep": {"name": "v"}, "fixed": {"episodes": 10}, "grid": {"env": ["simple_spread"], "algo": ["maddpg"],
                                                                       "seed": [1, 2]}}
    plain = estimate_cost(parse_config(base), load_throughput("1000"))
    assert plain.vectorised_runs == 0 and "num_envs" not in plain.describe()
    vec = parse_config({**base, "grid": {**base["grid"], "num_envs": [1, 8]}})
    est = estimate_cost(vec, load_throughput("1000"))
    assert est.runs == 4 and est.vectorised_runs == 2
    assert "2 run(s) set num_envs > 1" in est.describe() and "upper bound" in est.describe()


@pytest.mark.parametrize(
    "name", ["table1", "coop_nav", "ablation", "mujoco", "decomposition", "smoke", "noise_scaling"]
)
def test_shipped_configs_pass_their_run_functions_check(name: str) -> None:
    """Every run of a shipped config is accepted by its run function (parameter names and values), before any
    run starts."""
    from deep.train import TrainConfig

    cfg = load_config(CONFIGS / f"{name}.toml")
    fn = resolve_run_fn(cfg.run_fn)
    assert {"rho_env", "rho_int"} <= {f.name for f in dataclasses.fields(TrainConfig)}
    for spec in cfg.runs:
        fn.check(dict(spec.params))  # type: ignore[attr-defined]
    assert estimate_cost(cfg, load_throughput(1000.0)).steps > 0
