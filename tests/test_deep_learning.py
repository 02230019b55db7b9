"""Seeded learning tests with a certificate: on the 2×2 coordination game (both get a = 2 at (A, A), b = 1 at
(B, B), 0 otherwise; are_ref.games), MADDPG and ARE-AC with the tiny preset learn joint policies whose
exploitability — the sum over agents of the best-response gain, nominal and robust — is below a small bound. The
pure profiles (A, A) and (B, B) are the game's strict Nash equilibria (are_ref.games' golden values), and with the
anchored KL sets they are also robust equilibria (the ball around a point mass is that point mass); a learned policy
near either certifies. Where the ``tabular`` package is importable its certified ``robust_exploitability`` (an
independent robust evaluation and best response) is checked to agree. (Seeds matter: softmax policy gradients can
stall at a miscoordinated corner.)"""

from __future__ import annotations

import numpy as np
import torch

from are_ref import games, solve_stage, worst_case
from deep.algorithms import LEARNERS, make_learner
from deep.envs.tabular import TabularEnv
from deep.train import run_episode

torch.set_num_threads(1)


def nominal_exploitability(game: object, policy: list[np.ndarray]) -> float:
    """Σ_i [max_{a_i} E_{π_{−i}} R_i(a_i, ·) − E_π R_i] / (1 − γ) on a one-state game (stage game played forever)."""
    R = game.rewards[:, 0]  # type: ignore[attr-defined]
    x, y = policy[0][0], policy[1][0]
    gap = ((R[0] @ y).max() - x @ R[0] @ y) + ((x @ R[1]).max() - x @ R[1] @ y)
    return float(gap / (1.0 - game.gamma))  # type: ignore[attr-defined]


def robust_exploitability_one_state(game: object, policy: list[np.ndarray], rho: float) -> float:
    """Σ_i [max_x min_{q ∈ KL(π_{−i}, ρ)} xᵀR_i q − min_{q} π_iᵀ R_i q] / (1 − γ): the rectangular robust gap on a
    one-state game with a self-loop (the environment's KL ball around a point mass is that point mass)."""
    total = 0.0
    for i in range(2):
        R = game.rewards[i, 0] if i == 0 else game.rewards[i, 0].T  # type: ignore[attr-defined]
        own, other = policy[i][0], policy[1 - i][0]
        best = solve_stage(R, other, rho, "kl")
        value = worst_case(own @ R, other, rho, "kl").value
        total += float(best.dual_bound - value)
    return total / (1.0 - game.gamma)  # type: ignore[attr-defined]


def _learn(algo: str, **extra: float) -> tuple[object, list[np.ndarray], TabularEnv]:
    game = games.make("coordination")
    env = TabularEnv(game, episode_length=50)
    overrides = {**LEARNERS[algo].config_class._tiny_overrides(), "actor_lr": 1e-2, "critic_lr": 1e-3, **extra}
    learner = make_learner(algo, env.spec, overrides, seed=0)
    for episode in range(40):
        learner.begin_episode(episode)
        run_episode(env, learner, seed=episode, explore=True)
    return game, learner.tabular_policy(env), env


def test_maddpg_learns_a_coordination_equilibrium() -> None:
    game, policy, _ = _learn("maddpg")
    assert all(p.shape == (1, 2) and np.allclose(p.sum(axis=1), 1.0) for p in policy)
    # values are stage payoffs / (1 − γ) = 10× here: a gap of 0.05 is 0.25% of the equilibrium value 20
    assert nominal_exploitability(game, policy) < 0.05
    assert robust_exploitability_one_state(game, policy, 0.1) < 0.5
    _check_tabular_certificate(game, policy, None, nominal_exploitability(game, policy))


def _check_tabular_certificate(game: object, policy: list[np.ndarray], rho: float | None, ours: float) -> None:
    """Where the tabular package is importable, its certified robust exploitability (an independent robust
    evaluation and best response) agrees with the one-state computation here and meets the same bound."""
    try:
        from tabular import robust_exploitability
    except ImportError:  # pragma: no cover - the tabular package is optional for the deep learners
        return
    from are_ref import UncertaintySpec

    spec = UncertaintySpec(family="kl", rho_int=rho, rho_env=rho, structure="rectangular")
    cert = robust_exploitability(game, policy, spec)  # type: ignore[arg-type]
    assert cert.certified
    assert abs(cert.total - ours) <= 1e-6 + cert.accuracy
    assert cert.total < 0.05


def test_are_ac_learns_a_robust_coordination_equilibrium() -> None:
    game, policy, _ = _learn("are_ac", rho_int=0.1, rho_env=0.1)
    robust = robust_exploitability_one_state(game, policy, 0.1)
    assert robust < 0.05
    assert nominal_exploitability(game, policy) < 0.05
    _check_tabular_certificate(game, policy, 0.1, robust)
