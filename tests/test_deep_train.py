"""``deep.train``: the outputs of a run, exact resume, determinism under a seed, divergence detection."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import deep.train as train_module
from deep.common import load_checkpoint
from deep.train import TrainConfig, evaluate, load_learner, train

torch.set_num_threads(1)

BASE: dict[str, Any] = {
    "env": "tabular:two_state", "algo": "are_ac", "noise": "mid", "seed": 5, "preset": "tiny", "eval_every": 3,
    "eval_episodes": 2, "checkpoint_every": 3, "progress": False, "episode_length": 12,
    "config": {"batch_size": 16, "learning_starts": 16, "update_every": 6},
}


def _cfg(tmp_path: Path, name: str, **kw: Any) -> TrainConfig:
    return TrainConfig(**{**BASE, "out": str(tmp_path / name), **kw})


def test_outputs_layout_and_namespaced_metrics(tmp_path: Path) -> None:
    result = train(_cfg(tmp_path, "run", episodes=6))
    out = tmp_path / "run"
    assert result.status == "finished" and result.episodes == 6 and result.steps == 72
    for name in ("config.json", "metrics.csv", "checkpoint.pt", "result.json"):
        assert (out / name).exists(), name
    assert list((out / "tb").glob("events.out.tfevents.*"))
    info = json.loads((out / "config.json").read_text())
    assert info["train"]["algo"] == "are_ac" and info["algorithm"]["config"]["rho_int"] == 0.5  # from noise "mid"
    for key in ("python", "torch", "numpy", "packages", "git_commit"):
        assert key in info["versions"]
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert len(rows) == 6 and rows[-1]["episode"] == "6"
    header = rows[0].keys()
    for key in ("charts/episodic_return", "losses/critic_0", "losses/actor_1", "entropy/interaction",
                "entropy/environment", "eval/return", "sets/interaction_kl"):
        assert key in header, key
    assert rows[2]["eval/return"] != "" and rows[1]["eval/return"] == ""
    done = json.loads((out / "result.json").read_text())
    assert done["status"] == "finished" and "eval/return" in done["final_eval"]
    learner, cfg = load_learner(out)
    assert learner.steps == 72 and cfg.algo == "are_ac"
    with pytest.raises(ValueError, match="already holds a run"):
        train(_cfg(tmp_path, "run", episodes=6))


def test_resume_continues_exactly(tmp_path: Path) -> None:
    """N episodes straight and N/2 + resume + N/2 give identical metric rows (and the same final evaluation)."""
    straight = train(_cfg(tmp_path, "a", episodes=8, checkpoint_every=4))
    train(_cfg(tmp_path, "b", episodes=4, checkpoint_every=4))
    resumed = train(_cfg(tmp_path, "b", episodes=8, checkpoint_every=4, resume=True))
    assert resumed.metrics == straight.metrics
    assert resumed.final_eval == straight.final_eval
    assert (tmp_path / "a" / "metrics.csv").read_text() == (tmp_path / "b" / "metrics.csv").read_text()
    info = json.loads((tmp_path / "b" / "config.json").read_text())
    assert [r["episode"] for r in info["resumes"]] == [4]
    with pytest.raises(ValueError, match="configured differently"):
        train(_cfg(tmp_path, "b", episodes=10, resume=True, seed=6))
    with pytest.raises(ValueError, match="does not exist"):
        train(_cfg(tmp_path, "nothing", episodes=2, resume=True))


def test_same_seed_same_metrics_other_seed_differs(tmp_path: Path) -> None:
    kw = {"algo": "maddpg", "env": "tabular:pursuit", "episodes": 3}
    a = train(_cfg(tmp_path, "a", **kw))
    b = train(_cfg(tmp_path, "b", **kw))
    c = train(_cfg(tmp_path, "c", seed=6, **kw))
    assert a.metrics == b.metrics and a.final_eval == b.final_eval
    assert a.metrics != c.metrics


class _NaNRewards:
    """Delegates to an environment; rewards become NaN after ``after`` steps (to force a divergence)."""

    def __init__(self, env: Any, after: int) -> None:
        self._env, self._after, self._t = env, after, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._env, name)

    def step(self, actions: Any, **kw: Any) -> Any:
        result = self._env.step(actions, **kw)
        self._t += 1
        if self._t > self._after:
            result = dataclasses.replace(result, rewards=np.full_like(result.rewards, np.nan))
        return result


def test_divergence_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    real = train_module.make_env_for

    def poisoned(cfg: TrainConfig, *, noise: str | None, seed: int) -> Any:
        env = real(cfg, noise=noise, seed=seed)
        return _NaNRewards(env, after=5 * 12) if seed == cfg.seed else env

    monkeypatch.setattr(train_module, "make_env_for", poisoned)
    result = train(_cfg(tmp_path, "nan", episodes=10, algo="maddpg", checkpoint_every=2))
    assert result.status == "diverged"
    assert "losses/critic_0" in (result.message or "") and "step" in (result.message or "")
    assert result.episodes == 4  # the last checkpoint before the NaNs reached an update
    ckpt = load_checkpoint(tmp_path / "nan" / "checkpoint.pt")
    assert ckpt["episode"] == 4
    done = json.loads((tmp_path / "nan" / "result.json").read_text())
    assert done["status"] == "diverged" and "divergence in losses/critic_0" in done["message"]
    rows = list(csv.DictReader((tmp_path / "nan" / "metrics.csv").open()))
    assert len(rows) == 4


def test_evaluation_leaves_the_learner_untouched(tmp_path: Path) -> None:
    train(_cfg(tmp_path, "e", episodes=3))
    learner, cfg = load_learner(tmp_path / "e")
    before = learner.np_rng.bit_generator.state, learner.torch_gen.get_state().clone(), learner.steps
    env = train_module.make_env_for(cfg, noise="high", seed=1)
    a = evaluate(learner, env, 2, 0)
    b = evaluate(learner, env, 2, 0)
    assert a == b
    assert learner.np_rng.bit_generator.state == before[0] and torch.equal(learner.torch_gen.get_state(), before[1])
    assert learner.steps == before[2]


def test_bad_configs_are_named() -> None:
    for kw, match in (({"algo": "ddpg"}, "unknown algorithm"), ({"env": "pong"}, "unknown environment"),
                      ({"noise": "extreme"}, "unknown noise level"), ({"episodes": 0}, "episodes"),
                      ({"preset": "huge"}, "preset"), ({"eval_every": -1}, "eval_every")):
        with pytest.raises(ValueError, match=match):
            TrainConfig(**kw)


def test_per_source_radii_reach_env_and_adversaries() -> None:
    """Fig. 8's scaling study: rho_env / rho_int replace the single level, per source."""
    from deep.train import TrainConfig, algorithm_overrides, make_env_for

    cfg = TrainConfig(env="tabular:matching_pennies", algo="are_ac", noise="mid", rho_env=1.5, rho_int=None,
                      preset="tiny", progress=False, tensorboard=False)
    over = algorithm_overrides(cfg)
    assert over["rho_env"] == 1.5 and "rho_int" not in over
    env = make_env_for(cfg, noise=cfg.noise, seed=0)
    assert env.rho_env == 1.5 and env.rho_int is None  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="rho_env"):
        TrainConfig(env="tabular:matching_pennies", rho_env=-1.0)
