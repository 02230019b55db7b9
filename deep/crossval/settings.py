"""The cross-validation suite's settings: its games, the tabular spec of each learner, the tolerances of the
three checks and their budgets (:mod:`deep.crossval`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from are_ref import Game, UncertaintySpec, games

ADVERSARY_TOL = 0.01
"""Check 1: |learned − exact worst-case value| ≤ 1 % of the reward range."""
CRITIC_TOL = 0.02
"""Check 2: |learned − exact robust Q| ≤ 2 % of the reward range."""
EXPLOITABILITY_TOL = 0.05
"""Check 3: ARE-AC's robust exploitability ≤ 5 % of the reward range (games with a unique ARE)."""

ROBUST_LEARNERS = ("are_ac", "gum", "eom", "iom")
"""Learners whose adversaries and critic are checked against the tabular oracle (checks 1–2)."""
BASELINES = ("maddpg", "m3ddpg", "rmaddpg")
LEARNERS = ROBUST_LEARNERS + BASELINES

DEFAULT_GAMES = ("matching_pennies", "coordination", "rps", "biased_rps", "two_state", "pursuit", "random")
RHO = 0.1
"""The small radius of both sources in the suite (the unique-ARE regime of the one-state games)."""

#: Checks 1–2 budgets (adversary steps, critic rounds) of the full suite where (300, 120) is too small: pursuit has
#: 400 (s, a) pairs against 4–9 on the one-state games; at (300, 120) its critic misses (0.21 ΔR), at (600, 400) the
#: adversaries reach 0.003–0.006 ΔR and the critic 0.004–0.006 ΔR (docs/crossval.md).
SUITE_BUDGETS: dict[str, tuple[int, int]] = {"pursuit": (600, 400)}
_GAME_PARAMS: dict[str, dict[str, Any]] = {"pursuit": {"width": 2, "height": 2}, "random": {"n_states": 4}}

SUITE_FAMILIES = ("kl", "entropy")
"""The set families of the full suite, in the order of its records (``--family`` may name any family of
:func:`deep.adversary.torch_families`)."""
E2E_FAMILY = "kl"
"""The family under which check 3's bound is asserted (the unique-ARE regime of :data:`E2E_GAMES`)."""

E2E_GAMES = ("matching_pennies", "biased_rps")
"""Check 3's games with a unique ARE (at :data:`E2E_GAMMA`, :data:`E2E_RHO`, kl): every converged run of
:func:`tabular.solve_are` (minimax, best-response dynamics, homotopy from priors 0, 2, 3) returns the same policy —
uniform, and (1/16, 10/16, 5/16) for both players (``docs/crossval.md``)."""
E2E_GAMMA = 0.5
"""Check 3's discount: the bound is a fraction of ΔR while values scale as ΔR/(1 − γ), so γ = 0.5 asks for the
policy's values to 2.5 % of their scale (γ = 0.9 would ask for 0.25 %)."""
E2E_RHO = 0.5
"""Check 3's radius of both sources (Appendix B.2's "mid" level)."""
E2E_EPISODES = 250
"""Check 3's budget: episodes of :data:`E2E_EPISODE_LENGTH` steps (≈ 30 s of one core per run)."""
E2E_EPISODE_LENGTH = 20
QUICK_E2E_EPISODES = 100
"""``--quick`` (``make demo``): check 3 on 100 episodes (≈ 12 s of one core per learner)."""
E2E_OVERRIDES: dict[str, Any] = {
    "discrete_actor_gradient": "expected", "actor_lr": 2e-3, "actor_lr_decay": 250.0, "critic_lr": 3e-3,
    "adversary_lr": 3e-3, "tau": 0.05, "update_every": 5, "learning_starts": 64, "epsilon_decay": 300.0,
    "score_penalty": 0.1, "policy_average": 0.01,
}
"""Check 3's config, for every learner (fields a learner does not have are skipped: ``adversary_lr`` for MADDPG and
M3DDPG, ``score_penalty`` for all but ARE-AC and its ablations). The two-timescale choice: the actor at
2e-3 / (1 + k/250) after k update rounds (4e-4 until issue 16: on the multi-state random:2024:3:2, whose ARE is
pure, that step left the actors at 0.39 ΔR after 250 episodes and 0.19 after 1000 with the critic and both
adversaries exact to 0.04 ΔR; at 2e-3 it is 0.013 ΔR, and matching pennies / biased RPS stay at 0.016 / 0.009,
``docs/crossval.md``) (``actor_lr_decay``, :class:`deep.config.LearnerConfig`: with a constant
step the last iterate chatters around the kinked robust equilibrium, up to 0.16 ΔR on matching pennies and growing
over 500 episodes), the critic and nature at 3e-3, one update round every 5 steps; nature's scores kept at O(1) by
``score_penalty`` (:class:`deep.are_ac.AREACConfig`) so that a two-action adversary turns as soon as the actor
crosses the equilibrium (``docs/crossval.md``: without it ARE-AC cycles on matching pennies); the certified policy
is the moving average of the iterates, ``policy_average`` 0.01 per update round (≈ 25 episodes); the last iterate
is reported beside it."""

E2E_SUITE_GENERAL = ("random:11:2:2", "random:12:3:3", "random:13:4:2", "random:14:5:3", "random:15:6:2")
"""The held-out end-to-end suite's general-sum games (``random:SEED:S:A``, issue 16): S = 2…6, 2–3 actions, the
seeds fixed here. No hyperparameter was tuned on them: :data:`E2E_OVERRIDES` was tuned on matching pennies and
biased RPS, and the diagnosis of ``docs/crossval.md`` used random:2024:3:2 (a seed outside the suite)."""
E2E_SUITE_ZERO_SUM = ("zerosum:21:2:3", "zerosum:22:3:2", "zerosum:23:4:3", "zerosum:24:5:2", "zerosum:25:6:3")
"""The held-out suite's zero-sum games (``zerosum:SEED:S:A``: ``games.make("random", …, zero_sum=True)``,
R_2 = −R_1); seeds fixed here, none used for tuning."""
E2E_ZERO_SUM_EPISODES = 1000
"""Check 3's budget on the ``zerosum:…`` games (:func:`e2e_setting`): chosen on the tuning games, where with
:data:`E2E_ZERO_SUM_OVERRIDES` the worst of seven rows is 0.059 ΔR at 500 episodes (zerosum:33:6:3 seed 1); run
on to 1,000, that game's two seeds are at most 0.042 at 750 and 0.030 at 1,000 (``docs/crossval.md``)."""
E2E_ZERO_SUM_OVERRIDES: dict[str, Any] = {
    "actor_magnet": 1.0, "score_penalty": 1.0, "nature_steps": 3, "critic_lr_decay": 250.0,
}
"""Check 3's config on the two-player zero-sum ``zerosum:…`` games, on top of :data:`E2E_OVERRIDES` (issue 16;
tuned on the non-suite games zerosum:31:4:3, 32:6:3, 33:6:3 and 34:5:3, ``docs/crossval.md``): on a multi-state
zero-sum game simultaneous gradient play circles a mixed equilibrium, so each actor is pulled toward its policy
average (``actor_magnet``, magnetic mirror descent, whose last-iterate guarantee is for two-player zero-sum games:
Sokota et al. 2023); the critics and nature are put on the faster timescale — three nature steps per update round
(``nature_steps``) and the critics' and nature's rates decayed as 1/√(1 + k/250) against the actor's
1/(1 + k/250) (``critic_lr_decay``, Borkar 1997) — because with constant rates their mini-batch noise left the
learned critic 0.05–0.06 ΔR and the interaction worst case 0.04–0.09 ΔR off at the end, a floor under the
certified policy; nature's scores are held at O(1) more firmly (``score_penalty`` 1.0). Fields a learner does
not have are skipped (MADDPG keeps ``actor_magnet`` and ``critic_lr_decay``)."""


@dataclass(frozen=True)
class E2ESetting:
    """Check 3's budget and config overrides (on top of :data:`E2E_OVERRIDES`) for one game of the suite."""

    episodes: int
    overrides: dict[str, Any]


def e2e_setting(name: str, learner: str, *, quick: bool = False) -> E2ESetting:
    """The check-3 setting of the suite's game ``name`` (a :func:`make_game` name) for ``learner``: the
    ``zerosum:…`` games get :data:`E2E_ZERO_SUM_EPISODES` and :data:`E2E_ZERO_SUM_OVERRIDES` (the fields of the
    learner's config only), every other game :data:`E2E_EPISODES` and no overrides; ``quick``:
    :data:`QUICK_E2E_EPISODES` with the same overrides."""
    from deep.algorithms import LEARNERS as LEARNER_CLASSES

    if learner not in LEARNER_CLASSES:
        raise ValueError(f"unknown learner {learner!r}: expected one of {', '.join(LEARNER_CLASSES)}")
    zero_sum = name.split(":")[0] == "zerosum"
    fields = {f.name for f in dataclasses.fields(LEARNER_CLASSES[learner].config_class)}
    over = {k: v for k, v in E2E_ZERO_SUM_OVERRIDES.items() if k in fields} if zero_sum else {}
    episodes = QUICK_E2E_EPISODES if quick else (E2E_ZERO_SUM_EPISODES if zero_sum else E2E_EPISODES)
    return E2ESetting(episodes, over)


E2E_SUITE = E2E_SUITE_GENERAL + E2E_SUITE_ZERO_SUM + ("two_state", "pursuit")
"""``are-ref crossval --suite e2e``: check 3 (kl, ARE-AC and MADDPG) on the multi-state games above, two_state and
pursuit (width = height = 2)."""
SUITES: dict[str, tuple[str, ...]] = {"e2e": E2E_SUITE}
"""Named game lists of ``are-ref crossval --suite``."""


STRUCTURES = ("sequential", "rectangular")
"""The structures the deep learners train (``are-ref crossval --structure``): ARE-AC takes the one named, GUM is
always ``rectangular`` (the max-of-both), the one-source ablations are the same under both."""

HIERARCHY_GAME = "gamble"
"""A suite-local game whose ``sequential`` and ``rectangular`` values differ by much (:func:`gamble`): the test
that ARE-AC learns the hierarchy and GUM the max-of-both."""


def gamble(gamma: float = 0.5, safe_reward: float = -0.3) -> Game:
    """Two agents, common reward, four states. At the start state 0 agent 1 (the other, for agent 0) either gambles
    (action 0: to the good state 1 or the bad state 2 with probability ½ each) or plays safe (action 1: to state 3);
    agent 0's action does nothing; states 1, 2, 3 are absorbing with rewards +1, −1 and ``safe_reward`` per step.

    For agent 0 at state 0 nominally the safe play is the worse one (γ·safe_reward/(1 − γ) < 0 = the gamble's mean)
    but robustly the gamble is (its row can be tilted toward the bad state), so the interaction adversary's
    answer depends on which value it answers: toward the safe play under ``sequential`` (Q_nom, Eq. 9–10), toward
    the gamble under ``rectangular``. At ρ = 0.5 and the uniform policy the two values of state 0 are about
    −0.33 and −0.87."""
    S = 4
    rewards = np.zeros((2, S, 2, 2))
    for s, r in ((1, 1.0), (2, -1.0), (3, safe_reward)):
        rewards[:, s] = r
    P = np.zeros((S, 2, 2, S))
    P[0, :, 0, 1] = P[0, :, 0, 2] = 0.5
    P[0, :, 1, 3] = 1.0
    for s in (1, 2, 3):
        P[s, :, :, s] = 1.0
    return Game(rewards=rewards, transitions=P, gamma=gamma, initial=np.eye(S)[0], name=HIERARCHY_GAME)


def make_game(name: str, gamma: float | None = None) -> Game:
    """A suite game by name: a built-in (pursuit at width = height = 2), ``random:SEED[:S[:A]]`` (general-sum),
    ``zerosum:SEED[:S[:A]]`` (the same draws with R_2 = −R_1), or :data:`HIERARCHY_GAME`;
    ``gamma`` overrides the game's default discount."""
    disc: dict[str, Any] = {} if gamma is None else {"gamma": float(gamma)}
    if name == HIERARCHY_GAME:
        return gamble(**disc)
    if name.startswith(("random:", "zerosum:")):
        parts = [int(p) for p in name.split(":")[1:]]
        seed = parts[0]
        n_states = parts[1] if len(parts) > 1 else 4
        n_actions = parts[2] if len(parts) > 2 else 2
        if not (1 <= n_states <= 6 and 1 <= n_actions <= 3):
            raise ValueError(f"{name}: the suite keeps random games small (S <= 6, <= 3 actions)")
        zero_sum = name.startswith("zerosum:")
        return games.make("random", n_states=n_states, n_actions=n_actions, seed=seed, zero_sum=zero_sum, **disc)
    return games.make(name, **_GAME_PARAMS.get(name, {}), **disc)


def reward_range(game: Game) -> float:
    """ΔR = max R − min R over every agent, state and joint action (1 for a constant reward, so ratios exist)."""
    r = np.asarray(game.rewards, dtype=np.float64)
    span = float(r.max() - r.min())
    return span if span > 0 else 1.0


def learner_structure(learner: str, structure: str = "sequential") -> str:
    """The structure ``learner`` trains when the suite asks for ``structure``: GUM always ``rectangular`` (the
    max-of-both over the product set), every other learner ``structure`` (the one-source ablations and the
    baselines are judged under it; with one source off the two structures coincide)."""
    if structure not in STRUCTURES:
        raise ValueError(f"unknown structure {structure!r}: expected one of {', '.join(STRUCTURES)}")
    return "rectangular" if learner == "gum" else structure


def spec_for(learner: str, family: str, rho: float = RHO, structure: str = "sequential") -> UncertaintySpec:
    """The tabular spec a learner corresponds to (:func:`learner_structure`; EOM = interaction off, IOM =
    environment off; the baselines are judged under ARE-AC's spec)."""
    rho_int: float | None = None if learner == "eom" else rho
    rho_env: float | None = None if learner == "iom" else rho
    return UncertaintySpec(family=family, rho_int=rho_int, rho_env=rho_env,
                           structure=learner_structure(learner, structure))  # type: ignore[arg-type]


