r"""The uncertainty-decomposition analysis of §4.4 (Fig. 6–7): does each entropy estimate respond to its own noise
source only?

Procedure (``run_decomposition``):

1. Train a learner on the nominal environment (or take a given one): its policies are then held fixed.
2. For every noise setting (ρ_env, ρ_int) on a grid of levels (none/low/mid/high by default), collect rollouts of
   the fixed policies under that injected noise (:mod:`deep.envs.noise`; no exploration, no adversaries) and fit,
   from scratch and with the same seed, the dynamics model φ (Eq. 24, on the *executed* actions) and the behaviour
   model P̂(a_i | o_i) (on the executed actions).
3. Report the environmental entropy of Eq. 23 (mean over the collected transitions) and the interaction entropy of
   Eq. 27 (K sampled joint actions per state, mean over the visited states; also per agent).

Because φ conditions on the executed joint action, interaction noise (which changes the executed actions) should
leave Eq. 23 unchanged, while environmental noise (which moves the next state) raises it; the behaviour model sees
only the actions, so Eq. 27 should respond to interaction noise alone. The paper's Fig. 6 is the radar plot of the
three settings nominal / environment-only (high) / interaction-only (high); Fig. 7 the heatmaps of both entropies
over the grid. Outputs in ``out``: ``decomposition.json``, ``decomposition.csv``, ``radar.png``, ``heatmap.png``
and the trained policy under ``policy/``.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from are_ref.io import write_atomic
from deep.buffer import ReplayBuffer
from deep.common import mujoco_log_in
from deep.config import RobustConfig
from deep.dynamics import BehaviourModel, GaussianDynamics
from deep.entropy_estimates import joint_entropy_mc, sample_log_probs
from deep.envs.noise import NOISE_LEVELS
from deep.envs.registry import make_env
from deep.learner import MultiAgentLearner
from deep.train import CHECKPOINT, TrainConfig, load_learner, run_episode, train

__all__ = ["DecompositionReport", "DecompositionRow", "measure_entropies", "run_decomposition"]


@dataclass(frozen=True)
class DecompositionRow:
    """The two entropy estimates under one noise setting."""

    env_level: str
    """Environmental noise level (none/low/mid/high)."""
    int_level: str
    """Interaction noise level."""
    environment_entropy: float
    """Eq. 23: mean over transitions of ½ log((2πe)^d |diag σ²_φ(s, a)|)."""
    interaction_entropy: float
    """Eq. 27: mean over visited states of the Monte Carlo joint-action entropy of the behaviour models."""
    agent_entropies: tuple[float, ...]
    """Eq. 27 restricted to each agent."""
    transitions: int
    """Transitions the models were fitted on."""


@dataclass(frozen=True)
class DecompositionReport:
    """All rows, the output folder and the files written."""

    rows: tuple[DecompositionRow, ...]
    out: Path
    files: dict[str, Path]
    level: str

    def row(self, env_level: str, int_level: str) -> DecompositionRow:
        for r in self.rows:
            if r.env_level == env_level and r.int_level == int_level:
                return r
        raise ValueError(f"no row for env={env_level!r}, interaction={int_level!r}")

    def grid(self, which: str, levels: Sequence[str]) -> np.ndarray:
        """(len(levels), len(levels)) array, rows = environmental level, columns = interaction level."""
        if which not in ("environment", "interaction"):
            raise ValueError(f"which must be 'environment' or 'interaction', got {which!r}")
        attr = f"{which}_entropy"
        return np.array([[getattr(self.row(e, i), attr) for i in levels] for e in levels])

    def summary(self) -> str:
        """A Markdown table of the three settings of Fig. 6."""
        lines = ["| setting | H_env (Eq. 23) | H_int (Eq. 27) |", "|---|---:|---:|"]
        for name, (e, i) in self.settings().items():
            r = self.row(e, i)
            lines.append(f"| {name} | {r.environment_entropy:.3f} | {r.interaction_entropy:.3f} |")
        return "\n".join(lines)

    def settings(self) -> dict[str, tuple[str, str]]:
        return {"nominal": ("none", "none"), f"environment ({self.level})": (self.level, "none"),
                f"interaction ({self.level})": ("none", self.level)}


def _collect(env: Any, learner: MultiAgentLearner, episodes: int, seed: int) -> ReplayBuffer:
    cap = episodes * env.spec.episode_length
    buf = ReplayBuffer(cap, n_agents=learner.n, obs_max=learner.obs_max, act_max=learner.act_max,
                       state_dim=learner.S, delta_dim=learner.delta_dim, row_dim=learner.S if learner.finite else 0)
    rng = np.random.default_rng([seed, 3])

    def on_step(obs: Any, state: Any, decision: Any, result: Any, next_state: Any) -> None:
        buf.add(**learner.encode_transition(obs, state, decision, result, next_state))

    for k in range(episodes):
        run_episode(env, learner, seed=seed * 7919 + k, explore=False, rng=rng, on_step=on_step)
    return buf


def measure_entropies(
    learner: MultiAgentLearner, buffer: ReplayBuffer, *, fit_steps: int, seed: int, samples: int = 16,
    batch_size: int = 256,
) -> tuple[float, float, tuple[float, ...]]:
    """Fit fresh φ and behaviour models on ``buffer`` and return (Eq. 23 mean, Eq. 27 mean, per-agent Eq. 27)."""
    data = buffer.all()
    cfg = learner.config
    dyn_hidden = cfg.dynamics_hidden if isinstance(cfg, RobustConfig) else (200, 200)
    beh_hidden = cfg.behaviour_hidden if isinstance(cfg, RobustConfig) else (64, 64)
    dev = learner.device
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        dyn = GaussianDynamics(learner.S, learner.F, dyn_hidden).to(dev)
        beh = BehaviourModel(learner.obs_dims, learner.act_dims, learner.discrete, beh_hidden).to(dev)
    opt = torch.optim.Adam([*dyn.parameters(), *beh.parameters()], lr=1e-3)
    t = learner.tensor_batch(data)
    gen = torch.Generator(device=dev)
    gen.manual_seed(seed)
    m = t.state.shape[0]
    for _ in range(fit_steps):
        idx = torch.randint(0, m, (min(batch_size, m),), generator=gen, device=dev)
        loss = dyn.nll(t.state[idx], t.flat[idx], t.next_state[idx]) + beh.nll(t.obs[:, idx], t.actions[:, idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        h_env = float(dyn.entropy(t.state, t.flat).mean())
        if learner.discrete:
            lp = sample_log_probs(logits=beh.logits(t.obs), k=samples, generator=gen)
        else:
            mean, logvar = beh.gaussian(t.obs)
            lp = sample_log_probs(mean=mean, logvar=logvar, mask=beh.valid, k=samples, generator=gen)
        h_int = float(joint_entropy_mc(lp).mean())
        per = joint_entropy_mc(lp, torch.eye(learner.n, device=dev)).mean(dim=1)
    return h_env, h_int, tuple(float(v) for v in per)


def _radar(report: DecompositionReport, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = report.settings()
    rows = [report.row(*v) for v in settings.values()]
    n_agents = len(rows[0].agent_entropies)
    axes = ["H_int (Eq. 27)", "H_env (Eq. 23)", *[f"H_int agent {i}" for i in range(n_agents)]]
    values = np.array([[r.interaction_entropy, r.environment_entropy, *r.agent_entropies] for r in rows])
    lo, hi = values.min(axis=0), values.max(axis=0)
    norm = np.where(hi > lo, (values - lo) / np.where(hi > lo, hi - lo, 1.0), 0.5)
    angles = np.linspace(0, 2 * np.pi, len(axes), endpoint=False)
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(111, polar=True)
    for name, v in zip(settings, norm, strict=True):
        ax.plot(np.append(angles, angles[0]), np.append(v, v[0]), label=name)
        ax.fill(np.append(angles, angles[0]), np.append(v, v[0]), alpha=0.1)
    ax.set_xticks(angles)
    ax.set_xticklabels(axes, fontsize=8)
    ax.set_yticklabels([])
    ax.set_title("Uncertainty decomposition (each axis min-max scaled over the settings)", fontsize=9)
    ax.legend(loc="lower right", fontsize=8, bbox_to_anchor=(1.25, -0.1))
    fig.tight_layout()
    _save_png(fig, path)


def _save_png(fig: Any, path: Path) -> None:
    """The figure as a PNG through the project's one writer (atomic; mode 0o666 & ~umask like every output)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def _heatmap(report: DecompositionReport, levels: Sequence[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, which, title in zip(axes, ("interaction", "environment"),
                                ("interaction entropy (Eq. 27)", "environmental entropy (Eq. 23)"), strict=True):
        g = report.grid(which, levels)
        im = ax.imshow(g, cmap="viridis", origin="lower")
        ax.set_xticks(range(len(levels)), levels)
        ax.set_yticks(range(len(levels)), levels)
        ax.set_xlabel("interaction noise")
        ax.set_ylabel("environmental noise")
        ax.set_title(title)
        for r in range(len(levels)):
            for c in range(len(levels)):
                ax.text(c, r, f"{g[r, c]:.2f}", ha="center", va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    _save_png(fig, path)


def run_decomposition(
    env: str,
    *,
    out: str | Path,
    algo: str = "are_ac",
    seed: int = 111,
    train_episodes: int = 100,
    rollout_episodes: int = 10,
    fit_steps: int = 500,
    level: str = "high",
    grid_levels: Sequence[str] = ("none", "low", "mid", "high"),
    preset: str = "paper",
    config: Mapping[str, Any] | None = None,
    device: str = "cpu",
    episode_length: int | None = None,
    discrete: bool | None = None,
    progress: bool | None = False,
    learner: MultiAgentLearner | None = None,
) -> DecompositionReport:
    """The analysis of the module docstring; returns the report and writes it to ``out``.

    ``learner``: use these (fixed) policies instead of training; otherwise a run of ``train_episodes`` on the
    nominal environment is trained (or reused, if ``out/policy`` already holds one).
    """
    levels = list(dict.fromkeys([*grid_levels, "none", level]))
    for lv in levels:
        if lv not in NOISE_LEVELS:
            raise ValueError(f"unknown noise level {lv!r}: expected one of {', '.join(NOISE_LEVELS)}")
    if level == "none":
        raise ValueError("level must be a noise level other than 'none' (the perturbed settings)")
    for name, v in (("rollout_episodes", rollout_episodes), ("fit_steps", fit_steps)):
        if v < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if learner is None:
        policy = out / "policy"
        if not (policy / CHECKPOINT).exists():
            train(TrainConfig(env=env, algo=algo, noise="none", seed=seed, episodes=train_episodes, out=str(policy),
                              device=device, eval_every=0, eval_episodes=1, checkpoint_every=train_episodes,
                              preset=preset, config=dict(config or {}), episode_length=episode_length,
                              discrete=discrete, progress=progress, tensorboard=False))
        learner, _ = load_learner(policy, device=device)
    samples = learner.config.entropy_samples if isinstance(learner.config, RobustConfig) else 16
    rows = []
    with mujoco_log_in(out):  # MuJoCo's warnings in the run folder, not the current one
        for e in levels:
            for i in levels:
                env_obj = make_env(env, rho_env=NOISE_LEVELS[e], rho_int=NOISE_LEVELS[i], seed=seed,
                                   discrete=discrete, episode_length=episode_length)
                try:
                    buf = _collect(env_obj, learner, rollout_episodes, seed)
                finally:
                    env_obj.close()
                h_env, h_int, per = measure_entropies(learner, buf, fit_steps=fit_steps, seed=seed, samples=samples)
                rows.append(DecompositionRow(e, i, h_env, h_int, per, len(buf)))
    files = {"json": out / "decomposition.json", "csv": out / "decomposition.csv", "radar": out / "radar.png",
             "heatmap": out / "heatmap.png"}
    report = DecompositionReport(tuple(rows), out, files, level)
    payload = {"env": env, "algo": algo, "seed": seed, "level": level, "levels": levels,
               "rows": [asdict(r) for r in rows]}
    write_atomic(files["json"], json.dumps(payload, indent=2))
    buf_csv = io.StringIO()
    w = csv.writer(buf_csv, lineterminator="\n")
    w.writerow(["env_level", "int_level", "environment_entropy", "interaction_entropy", "transitions",
                *[f"agent_{k}_interaction_entropy" for k in range(learner.n)]])
    for r in rows:
        w.writerow([r.env_level, r.int_level, repr(r.environment_entropy), repr(r.interaction_entropy),
                    r.transitions, *[repr(v) for v in r.agent_entropies]])
    write_atomic(files["csv"], buf_csv.getvalue())
    _radar(report, files["radar"])
    _heatmap(report, levels, files["heatmap"])
    return report
