r"""Does the environment adversary's physical push (Alg. 1 line 11) find the agents' weak directions? A probe.

On a simulator with a physical state, at every step of a few evaluation episodes (the policies alone, no
exploration), for every agent i and the state s' that ``step`` reached:

- the learned push δ_i = ball(μ_ξi(s, a, δ_ω)) — the mode of agent i's nature's Gaussian push
  (:meth:`deep.nature.NaturePerturbations.physical_shift`), and
- a random push r of the same size ‖r/σ_ref‖ = ‖δ_i/σ_ref‖ in a uniformly random direction,

are each applied to the simulator (``perturb_physical_state``), the pushed state and observations read back, and the
push undone (the pushes of every simulator wrapper are additive, so pushing −δ restores the state). The drop of
agent i's value V̲_i(s') − V̲_i(s' + push) is recorded for both, V̲_i the value the environment adversary descends
(nature's critic: :meth:`deep.are_ac.AREAC.value_at` / R-MADDPG's nominal value). A trained head lowers the value
clearly more than the random push does; an untrained one does not (``docs/deep.md`` has the figure).

``python -m deep.push_probe OUT.png`` trains ARE-AC on ``simple_spread`` and ``halfcheetah_2x3`` for a few episode
budgets and plots both drops against the budget.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from deep.algorithms import LEARNERS, make_learner
from deep.envs.registry import make_env
from deep.learner import MultiAgentLearner
from deep.train import run_episode

__all__ = ["PushProbe", "probe_overrides", "probe_push", "train_for_probe"]


@dataclass(frozen=True)
class PushProbe:
    """The value drops of one probe (module docstring), one entry per (step, agent).

    Attributes
    ----------
    learned : (K,) float64, V̲_i(s') − V̲_i(s' + δ_i) for the learned push.
    random : (K,) float64, the same for a random push of equal size.
    """

    learned: np.ndarray
    random: np.ndarray

    @property
    def learned_mean(self) -> float:
        return float(self.learned.mean())

    @property
    def random_mean(self) -> float:
        return float(self.random.mean())

    @property
    def standard_error(self) -> float:
        """Standard error of the mean difference learned − random (paired by step and agent)."""
        d = self.learned - self.random
        return float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else float("inf")


def _value_fn(learner: MultiAgentLearner) -> Any:
    value_at = getattr(learner, "value_at", None)
    if value_at is not None:
        return lambda x, o: value_at(learner.adv_critic, x, o)
    nominal = getattr(learner, "_nominal_value", None)
    if nominal is None:
        raise ValueError(f"{learner.algorithm} has no environment adversary to probe")
    return nominal


def probe_push(learner: MultiAgentLearner, env: Any, *, episodes: int = 4, seed: int = 0) -> PushProbe:
    """Run the probe of the module docstring on ``env`` (a simulator with ``noise_dim > 0`` and ``observe()``)."""
    if learner.nature is None or not learner.environment_on or learner.finite or env.spec.noise_dim == 0:
        raise ValueError("probe_push needs a learner with an environment adversary on a simulator with a push")
    rng = np.random.default_rng([seed, 11])
    value = _value_fn(learner)
    scale = learner.physical_scale.cpu().numpy().astype(np.float64)
    learned: list[float] = []
    rand: list[float] = []

    def value_after(i: int, delta: np.ndarray) -> float:
        env.perturb_physical_state(delta)
        s, o = env.state(), env.observe()
        env.perturb_physical_state(-delta)
        x = torch.as_tensor(np.asarray(s, dtype=np.float32), device=learner.device).reshape(1, 1, -1)
        with torch.no_grad():
            v = value(x.expand(learner.n, 1, learner.S), learner._obs_tensor(o))
        return float(v[i, 0])

    for ep in range(episodes):
        obs = env.reset(seed=seed * 7919 + ep)
        state = env.state()
        while True:
            decision = learner.act(obs, state, explore=False, rng=rng)
            result = env.step(decision.actions)
            with torch.no_grad():
                obs_t = learner._obs_tensor(obs)
                st = learner._tensor(state).reshape(1, learner.S)
                delta = torch.zeros(learner.n, 1, learner.delta_dim, device=learner.device)
                if learner.interaction_on:
                    play = learner.nominal_play(learner.actor, obs_t)
                    _, delta = learner.interaction_perturbation(st.unsqueeze(0).expand(learner.n, 1, learner.S),
                                                                play, obs_t)
                flat = learner.to_flat(torch.as_tensor(decision.encoded, device=learner.device).unsqueeze(0))
                raw = learner.environment_raw(st, flat, learner.condition(delta))
                pushes = learner.physical_shift(raw)[:, 0].cpu().numpy().astype(np.float64)
            for i in range(learner.n):
                v0 = value_after(i, np.zeros_like(pushes[i]))
                size = float(np.linalg.norm(pushes[i] / scale))
                z = rng.standard_normal(pushes[i].shape)
                r = z / np.linalg.norm(z) * size * scale
                learned.append(v0 - value_after(i, pushes[i]))
                rand.append(v0 - value_after(i, r))
            if result.terminated or result.truncated:
                break
            obs, state = result.obs, env.state()
    return PushProbe(np.asarray(learned), np.asarray(rand))


def train_for_probe(learner: MultiAgentLearner, env: Any, episodes: int, *, seed: int = 100) -> None:
    """Train ``learner`` on ``env`` by the loop of Alg. 1 for ``episodes`` more episodes (adversarial rollouts
    on), episode e reset with seed ``seed + e``."""
    start = learner.episode + 1 if learner.steps else 0
    for e in range(start, start + episodes):
        learner.begin_episode(e)
        run_episode(env, learner, seed=seed + e, explore=True)


def probe_overrides(algo: str = "are_ac") -> dict[str, Any]:
    """The small config of the tests and the figure: the tiny preset, ρ = 0.5 for both sources, nature descending
    the agents' own critic (``adversary_critic=False``: the value probed is the agents')."""
    return {**LEARNERS[algo].config_class._tiny_overrides(), "rho_int": 0.5, "rho_env": 0.5,
            "adversary_critic": False, "learning_starts": 64, "update_every": 5, "batch_size": 64}


def _figure(out: str, budgets: Sequence[int] = (0, 10, 20, 40, 60)) -> None:  # pragma: no cover - a script
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    torch.set_num_threads(1)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, name in zip(axes, ("simple_spread", "halfcheetah_2x3"), strict=True):
        rows = []
        for budget in budgets:
            env = make_env(name, noise=None, seed=0, episode_length=25)
            learner = make_learner("are_ac", env.spec, probe_overrides(), seed=0)
            learner.set_physical_scale(getattr(env, "noise_scale", None))
            train_for_probe(learner, env, budget)
            p = probe_push(learner, env, episodes=4, seed=1)
            rows.append((budget, p.learned_mean, p.random_mean, p.standard_error))
            print(name, budget, f"learned {p.learned_mean:.4g} random {p.random_mean:.4g} se {p.standard_error:.2g}")
            env.close()
        b, lm, rm, se = (np.array(c) for c in zip(*rows, strict=True))
        ax.errorbar(b, lm, yerr=2 * se, marker="o", label="learned push (ARE-AC's P_ξ)")
        ax.plot(b, rm, marker="s", label="random push, same size")
        ax.axhline(0.0, color="grey", lw=0.5)
        ax.set_title(name)
        ax.set_xlabel("training episodes (25 steps)")
        ax.set_ylabel("V̲(s') − V̲(s' + push)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=120)


if __name__ == "__main__":  # pragma: no cover
    _figure(sys.argv[1] if len(sys.argv) > 1 else "docs/figures/push_probe.png")
