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

Vectorised rollouts (``num_envs`` = K, :mod:`deep.envs.vector`): K copies of the environment run the episodes
together — in each segment of episodes between two checkpoints, copy c runs episodes first + c, first + c + K, …
with episode e's seed and nature e mod N, auto-reset when one ends — and every step is one
:func:`step_copies`: the K decisions from one forward pass per network
(:meth:`~deep.learner.MultiAgentLearner.act_batch`), the K environment steps, the K transitions stored, then the
update rounds due. The schedule is counted in environment steps, every copy's included
(:meth:`~deep.learner.MultiAgentLearner.updates_due`): a round for every ``update_every`` steps, i.e. every
update_every / K iterations when K ≤ update_every and about K / update_every rounds per iteration beyond, so Table
2's updates per environment step do not depend on K (tested for K = 1, 4, 64). metrics.csv keeps one row per
episode, in the order episodes end (the update rounds since the previous row are averaged into the rows that end
at one step); evaluation (K = 1, with its own seeds) and checkpoints come at the same episode counts as before. K = 1
is the unvectorised loop exactly (same seeds → identical metrics.csv, tested against it).

Outputs, under ``out``::

    config.json       the TrainConfig, the algorithm's full config, the environment spec, versions (python, torch,
                      numpy, packages, git commit) and the resumes
    metrics.csv       one row per episode: episode, global_step, charts/*, losses/*, entropy/*, sets/*, eval/*
    tb/               the same scalars for TensorBoard (step = global_step), the hyperparameters as text
    checkpoint.pt     the latest checkpoint (atomic: temporary file + os.replace)
    checkpoint.prev.pt  the one before it (kept so that a damaged checkpoint.pt has a fallback)
    result.json       the final evaluation and the run's status (finished / diverged / interrupted / fault, with
                      the message)
    MUJOCO_LOG.TXT    MuJoCo's warnings, on MaMuJoCo tasks (here rather than in the current folder)

Every file gets the mode ``0o666 & ~umask`` (:func:`are_ref.io.write_atomic`; TensorBoard's and MuJoCo's own files
are plain ``open`` calls, which the umask rules alike).

A checkpoint holds the learner (networks, optimisers, replay buffer, its generators and counters), the global
Python/numpy/torch generator states, the metric rows and the episode count, so that ``resume=True`` continues
exactly: N episodes straight and N/2 + resume + N/2 give identical metrics on CPU (tested). It holds tensors and
plain data only and is read with ``torch.load(weights_only=True)`` (:func:`deep.common.load_checkpoint`): a file
carrying any other Python object is refused, not run. A damaged ``checkpoint.pt`` (empty, truncated, random bytes)
is named and set aside as ``checkpoint.damaged.pt``, and the run resumes from ``checkpoint.prev.pt`` when that one
is whole. The folder's location is not part of the run's configuration: a moved or copied run folder resumes.

A NaN or inf in a loss or a parameter stops the run (:class:`deep.common.DivergenceError`, naming the network and
the step); the last good checkpoint is left as it was. Ctrl-C stops it cleanly: ``result.json`` says
"interrupted" and the KeyboardInterrupt carries a note naming the last checkpoint. A fault of the machine or the
files (an OSError: a folder made read-only, a full disk) stops it too: ``result.json`` says "fault" when the folder
still takes it, and the OSError carries a note saying what happened and what to do.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from are_ref.cli_args import SEED_MAX, progress_bar
from are_ref.io import write_atomic
from are_ref.sets import validate_radius
from deep.algorithms import ALGORITHMS, LEARNERS, make_learner
from deep.common import (
    CheckpointError,
    DivergenceError,
    load_checkpoint,
    mujoco_log_in,
    previous_checkpoint,
    rng_state,
    save_checkpoint,
    seed_everything,
    set_rng_state,
    versions,
)
from deep.envs.base import MultiAgentEnv, step_decision
from deep.envs.noise import NOISE_LEVELS
from deep.envs.registry import ENV_NAMES, TABULAR_PREFIX, make_env
from deep.envs.roles import evaluation_columns
from deep.envs.vector import VectorEnv, VectorStep, episode_seed, make_vector_env
from deep.learner import MultiAgentLearner

__all__ = ["CopiesStep", "TrainConfig", "TrainResult", "evaluate", "load_learner", "make_learner_for", "run_episode",
           "step_copies", "train"]

CHECKPOINT = "checkpoint.pt"
#: Where a damaged ``checkpoint.pt`` is set aside when the run resumes from the previous one.
DAMAGED_CHECKPOINT = "checkpoint.damaged.pt"
#: What a resume may change; everything else must match the run's configuration. ``out`` is the folder's location,
#: not part of the configuration: a moved or copied run folder resumes.
RESUMABLE_CHANGES = frozenset({"episodes", "resume", "progress", "tensorboard", "device", "threads", "out"})
#: The value a field had in runs written before it existed (a resume compares a missing field with it).
_FIELD_DEFAULTS: dict[str, Any] = {"num_envs": 1}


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
    progress: bool | None = None
    """Show a tqdm progress bar: True always, False never, None (default) when stderr is a terminal."""
    tensorboard: bool = True
    """Write TensorBoard events under ``out/tb``."""
    threads: int | None = None
    """torch.set_num_threads, 1 or more (None: leave torch's default)."""
    num_envs: int = 1
    """K, the environment copies stepped together (vectorised rollouts, :mod:`deep.envs.vector`): every network is
    evaluated once per step on the K observations; the update schedule counts every copy's steps (one round per
    ``update_every`` environment steps, :meth:`~deep.learner.MultiAgentLearner.updates_due`), so Table 2's
    updates per step do not change. 1 (the default) is the single environment, exactly as before."""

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
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed <= SEED_MAX:
            raise ValueError(f"seed must be an integer in 0..{SEED_MAX}, got {self.seed!r}")
        if isinstance(self.num_envs, bool) or not isinstance(self.num_envs, int) or self.num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer (the environment copies K), got {self.num_envs!r}")
        if self.threads is not None and (isinstance(self.threads, bool) or not isinstance(self.threads, int)
                                         or self.threads < 1):
            raise ValueError(f"threads must be a positive integer (or None: torch's default), got {self.threads!r}")
        if not isinstance(self.out, str | os.PathLike) or not os.fspath(self.out).strip():
            raise ValueError(f"out must name a folder, got {self.out!r}")
        if not isinstance(self.config, Mapping):
            raise ValueError(f"config must be a mapping of field -> value, got {self.config!r}")
        self.config = dict(self.config)


@dataclass(frozen=True)
class TrainResult:
    """What a run produced.

    Attributes
    ----------
    out : the output folder.
    status : "finished" or "diverged" (an interruption or a fault raises, after writing ``result.json``).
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
    """Training episode e's reset seed (:func:`deep.envs.vector.episode_seed`, the rule of every run)."""
    return episode_seed(seed, episode)


def _eval_seed(seed: int, k: int) -> int:
    return (seed * 1_000_003 + 500_000_000 + k) % (2**31 - 1)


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
        result = step_decision(env, decision.actions, next_state_distribution=decision.next_state_distribution,
                               physical_delta=decision.physical_delta)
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


@dataclass(frozen=True)
class CopiesStep:
    """One training step of the K copies (:func:`step_copies`): the vector step and the update rounds it made due
    (each round's metrics, as :meth:`~deep.learner.MultiAgentLearner.run_updates` returns them)."""

    step: VectorStep
    rounds: list[dict[str, float]]


def step_copies(vec: VectorEnv, learner: MultiAgentLearner, obs: np.ndarray, states: np.ndarray) -> CopiesStep:
    """One training step of every active copy of ``vec`` (Alg. 1 lines 4–22, vectorised): the K decisions in one
    :meth:`~deep.learner.MultiAgentLearner.act_batch` (copy c's active nature: its episode mod N), the K
    environment steps (kernel rows, physical pushes), the K transitions stored, then the update rounds due
    (:meth:`~deep.learner.MultiAgentLearner.updates_due`: counted in environment steps). ``obs`` (K, N, obs_max)
    and ``states`` (K, S) are what the copies act on (``vec.obs``/``vec.states``, or the previous step's)."""
    live = np.flatnonzero(vec.active)
    episodes = vec.episode[live]
    learner.begin_episode(int(episodes.max()))  # the counter a checkpoint keeps (acting reads ``natures``)
    rows_fn = vec.transition_rows()
    decisions = learner.act_batch(obs[live], states[live], natures=episodes, explore=True,
                                  transition_rows=[rows_fn[c] for c in live])
    k = vec.num_envs
    actions: list[list[Any] | None] = [None] * k
    kernels: list[np.ndarray | None] = [None] * k
    pushes: list[np.ndarray | None] = [None] * k
    for c, d in zip(live, decisions, strict=True):
        actions[c], kernels[c], pushes[c] = d.actions, d.next_state_distribution, d.physical_delta
    step = vec.step(actions, next_state_distributions=kernels, physical_deltas=pushes)
    steps_before, size_before = learner.steps, len(learner.buffer)
    results = [r for r in (step.results[c] for c in live) if r is not None]
    learner.store_batch(obs[live], states[live], decisions, results, step.next_states[live])
    return CopiesStep(step, learner.run_updates(learner.updates_due(steps_before, size_before)))


def evaluate(learner: MultiAgentLearner, env: MultiAgentEnv, episodes: int, seed: int) -> dict[str, float]:
    """Mean return over ``episodes`` evaluation episodes (no exploration, no adversaries; the env's noise on),
    with fixed seeds and a private generator, so that the learner's own randomness is untouched."""
    rng = np.random.default_rng([seed, 2])
    totals = []
    per_agent = np.zeros(env.spec.n_agents)
    returns, lengths = [], []
    for k in range(episodes):
        ret, length, _ = run_episode(env, learner, seed=_eval_seed(seed, k), explore=False, rng=rng)
        totals.append(float(ret.mean()))
        per_agent += ret
        returns.append(ret)
        lengths.append(length)
    out = {"eval/return": float(np.mean(totals)), "eval/return_std": float(np.std(totals))}
    out |= {f"eval/return_{i}": float(v / episodes) for i, v in enumerate(per_agent)}
    out |= evaluation_columns(env.spec.name, returns, lengths)  # every role's return and Table 1's metric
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
    ckpt, _ = read_checkpoint(ckpt_path, map_location=device)
    cfg = TrainConfig(**{**ckpt["train_config"], "device": device, "out": str(ckpt_path.parent)})
    env = make_env_for(cfg, noise=None, seed=cfg.seed)
    try:
        learner = make_learner_for(cfg, env)
    finally:
        env.close()
    learner.load_state_dict(ckpt["learner"])
    return learner, cfg


def read_checkpoint(path: Path, *, map_location: Any = "cpu", set_aside: bool = False) -> tuple[dict[str, Any], Path]:
    """The checkpoint at ``path``, or — when that file is damaged or missing — the previous one beside it
    (:func:`deep.common.previous_checkpoint`), with a warning on stderr naming both; returns it and the file read.

    ``set_aside``: move a damaged ``path`` to ``checkpoint.damaged.pt`` first (a resume does, so that its next
    checkpoint does not make the damaged file the previous one). Raises ValueError (a
    :class:`deep.common.CheckpointError` for a file refused or damaged with nothing to fall back on) naming the
    file.
    """
    prev = previous_checkpoint(path)
    try:
        if not path.exists():
            raise FileNotFoundError(path)
        return load_checkpoint(path, map_location=map_location), path
    except FileNotFoundError:
        if not prev.exists():
            raise ValueError(f"{path}: no checkpoint") from None
        problem = f"{path} does not exist"
    except CheckpointError as err:
        if not err.damaged:
            raise
        if not prev.exists():
            raise CheckpointError(path, f"{err.problem}; there is no previous checkpoint ({prev.name}) to fall "
                                  "back on", damaged=True) from None
        problem = str(err)
    try:
        ckpt = load_checkpoint(prev, map_location=map_location)
    except CheckpointError as err:
        raise ValueError(f"{problem}; the previous checkpoint cannot be used either: {err}") from None
    note = ""
    if set_aside and path.exists():
        os.replace(path, path.with_name(DAMAGED_CHECKPOINT))
        note = f" (the damaged file is kept as {DAMAGED_CHECKPOINT})"
    print(f"warning: {problem}; using the previous checkpoint {prev} (episode {ckpt.get('episode')}){note}",
          file=sys.stderr)
    return ckpt, prev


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
    if out.exists() and not out.is_dir():
        raise ValueError(f"out: {out} is a file, not a folder")
    if ckpt_path.exists() and not cfg.resume:
        raise ValueError(f"{out} already holds a run ({CHECKPOINT}); pass resume=True (--resume) or another out")
    if cfg.resume and not ckpt_path.exists() and not previous_checkpoint(ckpt_path).exists():
        raise ValueError(f"resume: {ckpt_path} does not exist")
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    out.mkdir(parents=True, exist_ok=True)
    with mujoco_log_in(out):
        # every copy is built as the single environment always was (its construction seed only serves a reset
        # without a seed, which the loop never makes); each episode's reset seed re-seeds the simulator and the
        # injected noise, and the episodes' seeds differ (deep.envs.vector's rule)
        vec = make_vector_env(lambda _c: make_env_for(cfg, noise=cfg.noise if cfg.train_noise else None,
                                                      seed=cfg.seed), cfg.num_envs, seed=cfg.seed)
        try:
            eval_env = make_env_for(cfg, noise=cfg.noise, seed=cfg.seed + 1)
        except BaseException:
            vec.close()
            raise
        try:
            return _train(cfg, out, ckpt_path, vec, eval_env)
        finally:
            vec.close()
            eval_env.close()


def _train(cfg: TrainConfig, out: Path, ckpt_path: Path, vec: VectorEnv, eval_env: MultiAgentEnv) -> TrainResult:
    env = vec.envs[0]
    learner = make_learner_for(cfg, env)
    rows: list[dict[str, float]] = []
    start = 0
    info: dict[str, Any]
    if cfg.resume:
        ckpt, _ = read_checkpoint(ckpt_path, map_location=learner.device, set_aside=True)
        saved = ckpt["train_config"]
        mine = dataclasses.asdict(cfg)
        changed = sorted(k for k in mine if k not in RESUMABLE_CHANGES
                         and _plain(mine[k]) != _plain(saved.get(k, _FIELD_DEFAULTS.get(k))))
        if changed:
            raise ValueError(f"resume: the run in {out} was configured differently in {changed}")
        if cfg.episodes < ckpt["episode"]:
            raise ValueError(f"resume: the checkpoint is at episode {ckpt['episode']}, beyond episodes={cfg.episodes}")
        learner.load_state_dict(ckpt["learner"])
        set_rng_state(ckpt["rng"])
        rows = list(ckpt["rows"])
        start = int(ckpt["episode"])
        info = _read_info(out / "config.json")
        before = info.get("train", saved)
        changes = {k: v for k, v in mine.items()
                   if _plain(v) != _plain(before.get(k, _FIELD_DEFAULTS.get(k))) and k != "resume"}
        info["train"] = mine  # the run as it now stands; "resumes" keeps what each resume changed
        info.setdefault("resumes", []).append({"episode": start, "changes": changes, "versions": versions()})
    else:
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

    saved_episode = start if cfg.resume else None

    def checkpoint(episode: int) -> None:
        nonlocal saved_episode
        save_checkpoint(
            {"train_config": dataclasses.asdict(cfg), "episode": episode, "learner": learner.state_dict(),
             "rng": rng_state(), "rows": rows},
            ckpt_path,
        )
        saved_episode = episode
        _write_csv(rows, out / "metrics.csv")

    def last_checkpoint() -> str:
        if saved_episode is None:
            return "no checkpoint was written yet"
        return (f"the last checkpoint is {ckpt_path} (episode {saved_episode}); continue with "
                f"are-ref train --resume --out {out}")

    bar = progress_bar(None, enabled=cfg.progress, initial=start, total=cfg.episodes,
                       desc=f"{cfg.algo}/{cfg.env}", unit="ep", dynamic_ncols=True)
    status, message = "finished", None
    done_episodes = start
    t_start, steps_start = time.perf_counter(), learner.steps
    n_agents, k_envs = env.spec.n_agents, vec.num_envs
    try:
        while done_episodes < cfg.episodes:
            # a segment of episodes ends at the next checkpoint, so that no checkpoint falls inside an episode
            stop = min(cfg.episodes, (done_episodes // cfg.checkpoint_every + 1) * cfg.checkpoint_every)
            obs = vec.reset(done_episodes, stop)
            states = vec.states
            returns = np.zeros((k_envs, n_agents))
            lengths = np.zeros(k_envs, dtype=np.int64)
            rounds: list[dict[str, float]] = []
            while not vec.done:
                live = np.flatnonzero(vec.active)
                out_step = step_copies(vec, learner, obs, states)
                step = out_step.step
                rounds += out_step.rounds
                returns[live] += step.rewards[live]
                lengths[live] += 1
                obs, states = step.obs, step.states
                ended = np.flatnonzero(step.ended)
                if ended.size == 0:
                    continue
                averaged = _averaged(rounds)  # the update rounds since the last row, shared by the rows ending now
                rounds = []
                for c in ended:
                    ret = returns[c].copy()
                    row: dict[str, float] = {"episode": done_episodes + 1, "global_step": learner.steps,
                                             "charts/episodic_return": float(ret.mean()),
                                             "charts/episode_length": int(lengths[c])}
                    row |= {f"charts/episodic_return_{i}": float(v) for i, v in enumerate(ret)}
                    row |= averaged
                    returns[c], lengths[c] = 0.0, 0
                    if cfg.eval_every and (done_episodes + 1) % cfg.eval_every == 0:
                        row |= evaluate(learner, eval_env, cfg.eval_episodes, cfg.seed)
                    rows.append(row)
                    sps = (learner.steps - steps_start) / max(time.perf_counter() - t_start, 1e-9)
                    if writer is not None:
                        for key, v in row.items():
                            if key not in ("episode", "global_step") and math.isfinite(v):
                                writer.add_scalar(key, v, learner.steps)
                        writer.add_scalar("charts/steps_per_second", sps, learner.steps)
                    critic = row.get("losses/critic_0")
                    bar.set_postfix(ret=f"{row['charts/episodic_return']:.3g}",
                                    critic="-" if critic is None else f"{critic:.3g}", sps=f"{sps:.0f}")
                    bar.update(1)
                    done_episodes += 1
            checkpoint(done_episodes)
    except DivergenceError as err:
        status, message = "diverged", f"{err} (training stopped; the last good checkpoint is kept)"
        done_episodes = saved_episode or 0
        rows = rows[:done_episodes]
    except KeyboardInterrupt as err:
        bar.close()
        _stop_record(out, "interrupted", f"interrupted at episode {done_episodes}", done_episodes, learner.steps)
        err.add_note(last_checkpoint())
        raise
    except OSError as err:
        bar.close()
        written = _stop_record(out, "fault", f"{err}", done_episodes, learner.steps)
        err.add_note(last_checkpoint())
        err.add_note(f"{out / 'result.json'} records the fault" if written is None
                     else f"{out / 'result.json'} could not be written either ({written})")
        err.add_note(f"a fault of the machine or the files, not of the input: make {out} writable (permissions, "
                     "free space), then continue with --resume")
        raise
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


def _read_info(path: Path) -> dict[str, Any]:
    """A run's ``config.json`` ({} when missing); ValueError naming the file when it is not a JSON object."""
    if not path.exists():
        return {}
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, RecursionError) as err:
        raise ValueError(f"{path}: damaged ({err}); restore it or remove it to resume") from None
    if not isinstance(info, dict):
        raise ValueError(f"{path}: damaged (not a JSON object); restore it or remove it to resume")
    return info


def _stop_record(out: Path, status: str, message: str, episodes: int, steps: int) -> str | None:
    """Write ``result.json`` for a run stopped by an interruption or a fault; returns None when written, else why
    not (the folder may be the fault)."""
    try:
        write_atomic(out / "result.json", json.dumps({"status": status, "message": message, "episodes": episodes,
                                                      "steps": steps, "final_eval": {}}, indent=2))
    except OSError as err:
        return str(err)
    return None


def _plain(v: Any) -> Any:
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v
