r"""Training (the loop of Alg. 1) with evaluation, logging, checkpoints and exact resume.

``train(TrainConfig(...)) -> TrainResult``; the command line (:mod:`deep.cli`) is a thin layer over it.

The loop, per episode e (Alg. 1 lines 1–23): reset the environment with a seed derived from (seed, e); select the
active nature (e mod N); for each step choose the joint action (:meth:`~deep.learner.MultiAgentLearner.act`:
policies, exploration, the active nature's interaction perturbation, its environment perturbation), step the
environment — with the perturbed kernel row on finite games, then the physical shift through
``perturb_physical_state`` and ``observe()`` elsewhere — store the transition and run an update round whenever one
is due (every ``update_every`` steps; Alg. 1 updates once per 50-step episode). Injected noise (Appendix B.3,
:mod:`deep.envs.noise`) is on during training (``train_noise``) and during every evaluation (the combined setting:
both sources at the level's ρ).

Outputs, under ``out``::

    config.json       the TrainConfig, the algorithm's full config, the environment spec, versions (python, torch,
                      numpy, packages, git commit) and the resumes
    metrics.csv       one row per episode: episode, global_step, charts/*, losses/*, entropy/*, sets/*, eval/*
    tb/               the same scalars for TensorBoard (step = global_step), the hyperparameters as text
    checkpoint.pt     the latest checkpoint (atomic: temporary file + os.replace)
    result.json       the final evaluation and the run's status (finished / diverged, with the message)

A checkpoint holds the learner (networks, optimisers, replay buffer, its generators and counters), the global
Python/numpy/torch generator states, the metric rows and the episode count, so that ``resume=True`` continues
exactly: N episodes straight and N/2 + resume + N/2 give identical metrics on CPU (tested). A NaN or inf in a loss
or a parameter stops the run (:class:`deep.common.DivergenceError`, naming the network and the step); the last
good checkpoint is left as it was.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from are_ref.io import write_atomic
from are_ref.sets import validate_radius
from deep.algorithms import ALGORITHMS, LEARNERS, make_learner
from deep.common import (
    DivergenceError,
    atomic_torch_save,
    rng_state,
    seed_everything,
    set_rng_state,
    versions,
)
from deep.envs.base import MultiAgentEnv, StepResult
from deep.envs.noise import NOISE_LEVELS
from deep.envs.registry import ENV_NAMES, TABULAR_PREFIX, make_env
from deep.learner import MultiAgentLearner

__all__ = ["TrainConfig", "TrainResult", "evaluate", "load_learner", "make_learner_for", "run_episode", "train"]

CHECKPOINT = "checkpoint.pt"
_RESUMABLE_CHANGES = {"episodes", "resume", "progress", "tensorboard", "device", "threads"}


@dataclass
class TrainConfig:
    """One training run (the command line ``are-ref train`` fills it)."""

    env: str = "simple_spread"
    """Environment: one of ``deep.envs.registry.ENV_NAMES``, or ``tabular:NAME`` / ``tabular:PATH``."""
    algo: str = "are_ac"
    """Algorithm: one of ``deep.algorithms.ALGORITHMS``."""
    noise: str = "mid"
    """Noise level (Appendix B.2: none/low/mid/high = ρ None/0.1/0.5/1.5) for both sources."""
    seed: int = 111
    """Seed of everything (the paper's seeds are 111–120)."""
    episodes: int = 1000
    """Training episodes (Alg. 1's M)."""
    out: str = "runs/train"
    """Output folder (see the module docstring for its layout)."""
    device: str = "cpu"
    """"cpu", "cuda", "cuda:N" or "auto"."""
    resume: bool = False
    """Continue the run in ``out`` from its checkpoint (exactly), up to ``episodes``."""
    eval_every: int = 50
    """Evaluate every K episodes (0: only the final evaluation)."""
    eval_episodes: int = 10
    """M episodes per evaluation."""
    checkpoint_every: int = 50
    """Checkpoint every K episodes (and always at the end)."""
    preset: str = "paper"
    """Algorithm config preset: "paper" (Tables 2–3) or "tiny" (small networks, for tests and CI)."""
    config: dict[str, Any] = field(default_factory=dict)
    """Algorithm config overrides, field → value (strings are parsed to the field's type)."""
    rho_env: float | None = None
    """Per-source injected noise (Fig. 8's scaling study): environmental ρ. When this or ``rho_int`` is set,
    the two radii replace ``noise`` (a source left None is off)."""
    rho_int: float | None = None
    """Per-source injected noise: interaction ρ (see ``rho_env``)."""
    train_noise: bool = True
    """Inject the noise during training too (Appendix B.3); False trains on the nominal environment."""
    radii_follow_noise: bool = True
    """Set the adversaries' ρ_int and ρ_env to the noise level's ρ (unless ``config`` names them; level "none"
    keeps the config's radii)."""
    episode_length: int | None = None
    """Steps per episode (default: the environment's, Table 2's 50)."""
    discrete: bool | None = None
    """MPE only: discrete actions."""
    progress: bool = True
    """Show a tqdm progress bar."""
    tensorboard: bool = True
    """Write TensorBoard events under ``out/tb``."""
    threads: int | None = None
    """torch.set_num_threads (None: leave torch's default)."""

    def __post_init__(self) -> None:
        if self.algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algo!r}: expected one of {', '.join(sorted(ALGORITHMS))}")
        if self.env not in ENV_NAMES and not self.env.startswith(TABULAR_PREFIX):
            raise ValueError(
                f"unknown environment {self.env!r}: expected one of {', '.join(ENV_NAMES)}, or tabular:NAME|PATH"
            )
        if self.noise not in NOISE_LEVELS:
            raise ValueError(f"unknown noise level {self.noise!r}: expected one of {', '.join(NOISE_LEVELS)}")
        for name in ("rho_env", "rho_int"):
            v = getattr(self, name)
            if v is not None:
                validate_radius(v, name)  # a float >= 0 and finite (inf, NaN and bool are refused)
        if self.preset not in ("paper", "tiny"):
            raise ValueError(f"unknown preset {self.preset!r}: expected 'paper' or 'tiny'")
        for name in ("episodes", "eval_episodes", "checkpoint_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if isinstance(self.eval_every, bool) or not isinstance(self.eval_every, int) or self.eval_every < 0:
            raise ValueError(f"eval_every must be an integer >= 0, got {self.eval_every!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"seed must be an integer, got {self.seed!r}")
        if not isinstance(self.config, Mapping):
            raise ValueError(f"config must be a mapping of field -> value, got {self.config!r}")
        self.config = dict(self.config)


@dataclass(frozen=True)
class TrainResult:
    """What a run produced.

    Attributes
    ----------
    out : the output folder.
    status : "finished" or "diverged".
    message : the divergence message (None when finished).
    episodes : episodes completed (and checkpointed, when diverged: up to the last good checkpoint).
    steps : environment steps taken.
    metrics : the metric rows (one dict per episode, as in metrics.csv).
    final_eval : the final evaluation (``eval/return``, its std, per-agent returns); empty when diverged.
    """

    out: Path
    status: str
    message: str | None
    episodes: int
    steps: int
    metrics: list[dict[str, float]]
    final_eval: dict[str, float]


# ----------------------------------------------------------------------------------------------------------------
# building blocks


def _level(noise: str) -> float | None:
    return NOISE_LEVELS[noise]


def make_env_for(cfg: TrainConfig, *, noise: str | None, seed: int) -> MultiAgentEnv:
    """The run's environment with the named noise level (None or "none": nominal)."""
    level = None if noise in (None, "none") else noise
    if level is not None and _per_source(cfg):
        return make_env(cfg.env, rho_env=cfg.rho_env, rho_int=cfg.rho_int, seed=seed, discrete=cfg.discrete,
                        episode_length=cfg.episode_length)
    return make_env(cfg.env, noise=level, seed=seed, discrete=cfg.discrete, episode_length=cfg.episode_length)


def _per_source(cfg: TrainConfig) -> bool:
    """Whether the run names per-source radii (``rho_env`` / ``rho_int``) instead of one level."""
    return cfg.rho_env is not None or cfg.rho_int is not None


def algorithm_overrides(cfg: TrainConfig) -> dict[str, Any]:
    """The algorithm config overrides of a run: the preset, the radii from the noise level, then ``cfg.config``."""
    cls = LEARNERS[cfg.algo]
    out: dict[str, Any] = dict(cls.config_class._tiny_overrides()) if cfg.preset == "tiny" else {}
    names = {f.name for f in dataclasses.fields(cls.config_class)}
    rho = _level(cfg.noise)
    if cfg.radii_follow_noise and _per_source(cfg):
        for key in ("rho_int", "rho_env"):
            value = getattr(cfg, key)
            if key in names and key not in cfg.config and value is not None:
                out[key] = value
    elif cfg.radii_follow_noise and rho is not None:
        for key in ("rho_int", "rho_env"):
            if key in names and key not in cfg.config:
                out[key] = rho
    out.update(cfg.config)
    return out


def make_learner_for(cfg: TrainConfig, env: MultiAgentEnv) -> MultiAgentLearner:
    """The run's learner for ``env`` (its physical scale set from the environment's ``noise_scale``)."""
    learner = make_learner(cfg.algo, env.spec, algorithm_overrides(cfg), seed=cfg.seed, device=cfg.device)
    learner.set_physical_scale(getattr(env, "noise_scale", None))
    return learner


def _episode_seed(seed: int, episode: int) -> int:
    return (seed * 1_000_003 + episode) % (2**31 - 1)


def _eval_seed(seed: int, k: int) -> int:
    return (seed * 1_000_003 + 500_000_000 + k) % (2**31 - 1)


def _observe(env: MultiAgentEnv, result: StepResult) -> StepResult:
    observe = getattr(env, "observe", None)
    if observe is None:
        return result
    return dataclasses.replace(result, obs=list(observe()))


def run_episode(
    env: MultiAgentEnv,
    learner: MultiAgentLearner,
    *,
    seed: int,
    explore: bool,
    rng: np.random.Generator | None = None,
    on_step: Any = None,
) -> tuple[np.ndarray, int, list[dict[str, float]]]:
    """One episode (Alg. 1 lines 2–14). Training (``explore=True``) stores transitions and runs the due updates;
    evaluation only acts. ``on_step(obs, state, decision, result, next_state)`` is called after every step.
    Returns the per-agent returns, the episode length and the update rounds' metrics."""
    obs = env.reset(seed=seed)
    state = env.state()
    returns = np.zeros(env.spec.n_agents)
    rounds: list[dict[str, float]] = []
    row_fn = getattr(env, "transition_row", None)
    t = 0
    while True:
        decision = learner.act(obs, state, explore=explore, transition_row=row_fn, rng=rng)
        if decision.next_state_distribution is not None:
            result = env.step(decision.actions, next_state_distribution=decision.next_state_distribution)  # type: ignore[call-arg]
        else:
            result = env.step(decision.actions)
        if decision.physical_delta is not None:
            env.perturb_physical_state(decision.physical_delta)
            result = _observe(env, result)
        next_state = env.state()
        t += 1
        if explore:
            learner.store(obs, state, decision, result, next_state)
            metrics = learner.maybe_update()
            if metrics is not None:
                rounds.append(metrics)
        if on_step is not None:
            on_step(obs, state, decision, result, next_state)
        returns += np.asarray(result.rewards, dtype=np.float64)
        obs, state = result.obs, next_state
        if result.terminated or result.truncated:
            return returns, t, rounds


def evaluate(learner: MultiAgentLearner, env: MultiAgentEnv, episodes: int, seed: int) -> dict[str, float]:
    """Mean return over ``episodes`` evaluation episodes (no exploration, no adversaries; the env's noise on),
    with fixed seeds and a private generator, so that the learner's own randomness is untouched."""
    rng = np.random.default_rng([seed, 2])
    totals = []
    per_agent = np.zeros(env.spec.n_agents)
    for k in range(episodes):
        ret, _, _ = run_episode(env, learner, seed=_eval_seed(seed, k), explore=False, rng=rng)
        totals.append(float(ret.mean()))
        per_agent += ret
    out = {"eval/return": float(np.mean(totals)), "eval/return_std": float(np.std(totals))}
    out |= {f"eval/return_{i}": float(v / episodes) for i, v in enumerate(per_agent)}
    return out


def _write_csv(rows: list[dict[str, float]], path: Path) -> None:
    first = ["episode", "global_step"]
    keys = sorted({k for r in rows for k in r} - set(first))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=first + keys, restval="", lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    write_atomic(path, buf.getvalue())


def _json_default(obj: Any) -> Any:
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, tuple | set):
        return list(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def load_learner(path: str | Path, device: str = "cpu") -> tuple[MultiAgentLearner, TrainConfig]:
    """The learner of a run folder (or checkpoint file), and the run's config."""
    p = Path(path)
    ckpt_path = p / CHECKPOINT if p.is_dir() else p
    if not ckpt_path.exists():
        raise ValueError(f"{ckpt_path}: no checkpoint")
    ckpt = torch.load(ckpt_path, map_location=device, weights_only=False)
    cfg = TrainConfig(**{**ckpt["train_config"], "device": device})
    env = make_env_for(cfg, noise=None, seed=cfg.seed)
    try:
        learner = make_learner_for(cfg, env)
    finally:
        env.close()
    learner.load_state_dict(ckpt["learner"])
    return learner, cfg


def _averaged(rounds: list[dict[str, float]]) -> dict[str, float]:
    if not rounds:
        return {}
    keys = sorted({k for r in rounds for k in r})
    return {k: float(np.mean([r[k] for r in rounds if k in r])) for k in keys}


# ----------------------------------------------------------------------------------------------------------------
# the run


def train(cfg: TrainConfig) -> TrainResult:
    """Run (or resume) training as configured; see the module docstring for the outputs."""
    out = Path(cfg.out)
    ckpt_path = out / CHECKPOINT
    if ckpt_path.exists() and not cfg.resume:
        raise ValueError(f"{out} already holds a run ({CHECKPOINT}); pass resume=True (--resume) or another out")
    if cfg.resume and not ckpt_path.exists():
        raise ValueError(f"resume: {ckpt_path} does not exist")
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    env = make_env_for(cfg, noise=cfg.noise if cfg.train_noise else None, seed=cfg.seed)
    eval_env = make_env_for(cfg, noise=cfg.noise, seed=cfg.seed + 1)
    try:
        return _train(cfg, out, ckpt_path, env, eval_env)
    finally:
        env.close()
        eval_env.close()


def _train(cfg: TrainConfig, out: Path, ckpt_path: Path, env: MultiAgentEnv, eval_env: MultiAgentEnv) -> TrainResult:
    learner = make_learner_for(cfg, env)
    rows: list[dict[str, float]] = []
    start = 0
    info: dict[str, Any]
    if cfg.resume:
        ckpt = torch.load(ckpt_path, map_location=learner.device, weights_only=False)
        saved = ckpt["train_config"]
        mine = dataclasses.asdict(cfg)
        changed = sorted(k for k in mine if k not in _RESUMABLE_CHANGES and _plain(mine[k]) != _plain(saved.get(k)))
        if changed:
            raise ValueError(f"resume: the run in {out} was configured differently in {changed}")
        if cfg.episodes < ckpt["episode"]:
            raise ValueError(f"resume: the checkpoint is at episode {ckpt['episode']}, beyond episodes={cfg.episodes}")
        learner.load_state_dict(ckpt["learner"])
        set_rng_state(ckpt["rng"])
        rows = list(ckpt["rows"])
        start = int(ckpt["episode"])
        info = json.loads((out / "config.json").read_text()) if (out / "config.json").exists() else {}
        info.setdefault("resumes", []).append({"episode": start, "versions": versions()})
    else:
        out.mkdir(parents=True, exist_ok=True)
        info = {
            "train": dataclasses.asdict(cfg),
            "algorithm": {"name": cfg.algo, "class": type(learner).__name__,
                          "config": dataclasses.asdict(learner.config)},
            "env_spec": dataclasses.asdict(env.spec),
            "versions": versions(),
            "resumes": [],
        }
    write_atomic(out / "config.json", json.dumps(info, indent=2, default=_json_default))

    writer = None
    if cfg.tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"), purge_step=learner.steps if cfg.resume else None)
        if not cfg.resume:
            table = "\n".join(f"|{k}|{v}|" for k, v in dataclasses.asdict(learner.config).items())
            writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + table)

    def checkpoint(episode: int) -> None:
        atomic_torch_save(
            {"train_config": dataclasses.asdict(cfg), "episode": episode, "learner": learner.state_dict(),
             "rng": rng_state(), "rows": rows},
            ckpt_path,
        )
        _write_csv(rows, out / "metrics.csv")

    from tqdm import tqdm

    bar = tqdm(range(start, cfg.episodes), initial=start, total=cfg.episodes, disable=not cfg.progress,
               desc=f"{cfg.algo}/{cfg.env}", unit="ep", dynamic_ncols=True)
    status, message = "finished", None
    done_episodes = start
    t_start, steps_start = time.perf_counter(), learner.steps
    try:
        for ep in bar:
            learner.begin_episode(ep)
            ret, length, rounds = run_episode(env, learner, seed=_episode_seed(cfg.seed, ep), explore=True)
            row: dict[str, float] = {"episode": ep + 1, "global_step": learner.steps,
                                     "charts/episodic_return": float(ret.mean()), "charts/episode_length": length}
            row |= {f"charts/episodic_return_{i}": float(v) for i, v in enumerate(ret)}
            row |= _averaged(rounds)
            if cfg.eval_every and (ep + 1) % cfg.eval_every == 0:
                row |= evaluate(learner, eval_env, cfg.eval_episodes, cfg.seed)
            rows.append(row)
            sps = (learner.steps - steps_start) / max(time.perf_counter() - t_start, 1e-9)
            if writer is not None:
                for k, v in row.items():
                    if k not in ("episode", "global_step") and math.isfinite(v):
                        writer.add_scalar(k, v, learner.steps)
                writer.add_scalar("charts/steps_per_second", sps, learner.steps)
            critic = row.get("losses/critic_0")
            bar.set_postfix(ret=f"{row['charts/episodic_return']:.3g}",
                            critic="-" if critic is None else f"{critic:.3g}", sps=f"{sps:.0f}")
            done_episodes = ep + 1
            if done_episodes % cfg.checkpoint_every == 0 or done_episodes == cfg.episodes:
                checkpoint(done_episodes)
    except DivergenceError as err:
        status, message = "diverged", f"{err} (training stopped; the last good checkpoint is kept)"
        done_episodes = int(torch.load(ckpt_path, weights_only=False)["episode"]) if ckpt_path.exists() else 0
        rows = rows[:done_episodes]
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    final: dict[str, float] = {}
    if status == "finished":
        final = evaluate(learner, eval_env, cfg.eval_episodes, cfg.seed)
    result = {"status": status, "message": message, "episodes": done_episodes, "steps": learner.steps,
              "final_eval": final}
    write_atomic(out / "result.json", json.dumps(result, indent=2, default=_json_default))
    return TrainResult(out, status, message, done_episodes, learner.steps, rows, final)


def _plain(v: Any) -> Any:
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v
